"""The frame-time decision (pipeline.track.timing): records, the frame_times CSV, and the
inference for a plain video on synthetic base travel (a spring push sampled at 1 kHz)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.track import timing as tm
from pipeline.track.events import savgol

FPS = 1000.0
STROKE = 0.06  # m
OMEGA = math.pi / 2 / 0.27  # rad/s: separation after 0.27 s
T0 = 0.030  # s: the push starts 30 frames in


def travel(t: np.ndarray) -> np.ndarray:
    """Spring push from rest at T0, then flight at the separation speed (m)."""
    tau = np.clip(t - T0, 0.0, None)
    t_r = math.pi / 2 / OMEGA
    push = STROKE * (1 - np.cos(OMEGA * np.minimum(tau, t_r)))
    return push + STROKE * OMEGA * np.clip(tau - t_r, 0.0, None)


def clip(captures: np.ndarray, noise: float = 20e-6, seed: int = 0):
    """(travel (F,) m, picture change (F,)) of the decoded frames showing ``captures``."""
    rng = np.random.default_rng(seed)
    s = travel(captures / FPS) + noise * rng.standard_normal(len(captures))
    s[1:][np.diff(captures) == 0] = s[:-1][np.diff(captures) == 0]  # a repeat is the same picture
    change = 1.0 + 0.1 * rng.standard_normal(len(captures))
    change[1:][np.diff(captures) == 0] = 0.0
    change[0] = np.nan
    return s, change


def test_keyframe_spikes_are_outliers_not_lost_frames():
    # the other writer's fault: the tracked position jumps 0.08 mm for one frame every 12
    captures = np.arange(450)
    s, change = clip(captures, noise=10e-6)
    spikes = np.arange(36, 450, 12)
    s[spikes] += 80e-6
    timing = tm.infer(s, change, FPS)
    assert np.array_equal(timing.capture, captures)
    assert timing.lost == 0 and not timing.repeated.any()
    assert timing.outlier[spikes[spikes > 120]].mean() > 0.8  # seen as outliers once the base moves
    assert timing.u_t_extra_s * FPS < 0.3


@pytest.mark.parametrize("at", [120, 250, 400])
def test_a_lost_capture_is_found_where_the_motion_confirms_it(at):
    captures = np.delete(np.arange(451), at)
    s, change = clip(captures, seed=at)
    timing = tm.infer(s, change, FPS)
    assert np.array_equal(timing.capture, captures)
    assert timing.lost == 1
    assert at in timing.frames_affected()



@pytest.mark.parametrize("frames", [2.5, 1.5])
def test_a_position_step_that_is_no_whole_capture_moves_no_time(frames, monkeypatch):
    """The base's picture moved for good by 2.5 (or 1.5) frames of motion at frame 150 (a
    marker that leaves its group's fit, a glint): the step test measures it, it refutes a lost
    capture as much as none, and the frames are taken as they come; with the fit check off
    (:data:`timing.FIT_SIGMAS` infinite) the normal law's tails chose a whole capture."""
    captures = np.arange(450)
    s, change = clip(captures, seed=3)
    v = (travel(np.array([0.151])) - travel(np.array([0.150])))[0]  # m per frame at frame 150
    s[150:] += frames * v
    timing = tm.infer(s, change, FPS)
    assert np.array_equal(timing.capture, captures)
    ev = [e for e in timing.events if e.frame == 150]
    assert ev and abs(ev[0].step_frames - frames) < 0.5 and ev[0].shift == 0
    monkeypatch.setattr(tm, "FIT_SIGMAS", np.inf)
    assert not np.array_equal(tm.infer(s, change, FPS).capture, captures)

def test_inserted_and_replaced_repeats_are_told_apart():
    inserted = np.insert(np.arange(450), 201, 200)  # an extra copy of capture 200
    replaced = np.arange(450)
    replaced[300] = 299  # capture 300 replaced by the previous picture
    for captures, kind, shift in ((inserted, "inserted", -1), (replaced, "replaced", 0)):
        s, change = clip(captures, seed=3)
        timing = tm.infer(s, change, FPS)
        r = int(np.flatnonzero(np.r_[False, np.diff(captures) == 0])[0])
        assert timing.repeated[r]
        ev = [e for e in timing.events if e.frame == r][0]
        assert ev.decision == kind and ev.shift == shift and ev.decided
        shown = ~timing.repeated
        expect = captures if kind == "inserted" else np.arange(450)
        assert np.array_equal(timing.capture[shown], expect[shown])


def test_a_repeat_in_lossy_video_is_a_recorder_fault_only_where_the_time_base_is_at_stake():
    """A picture the same as the one before, in place of a capture: from lossless frames the
    recorder's fault (a warning); from a lossy video possibly the codec's skipped frame, the
    time base the same either way (information). An inserted one moves the time base: a
    warning whatever the coding."""
    replaced = np.arange(450)
    replaced[300] = 299
    inserted = np.insert(np.arange(450), 201, 200)
    severity = {}
    for name, captures in (("replaced", replaced), ("inserted", inserted)):
        s, change = clip(captures, seed=3)
        for lossy in (False, True):
            _, findings = tm.decide(len(captures), FPS, s, change, source="clip.mp4", lossy=lossy)
            rep = [f for f in findings if f.code == "repeated_frames"]
            assert len(rep) == 1 and rep[0].value == 1.0
            severity[name, lossy] = rep[0].severity
            if name == "inserted" and lossy:  # names the one the motion shows inserted
                assert "1 inserted by the recorder at [201]" in rep[0].message
    assert severity == {("replaced", False): "warning", ("replaced", True): "info",
                        ("inserted", False): "warning", ("inserted", True): "warning"}


def test_a_repeat_at_rest_cannot_be_decided_and_widens_the_uncertainty():
    captures = np.insert(np.arange(450), 11, 10)  # before the push: nothing moves
    s, change = clip(captures, seed=5)
    timing, findings = tm.decide(len(captures), FPS, s, change, source="clip.mp4")
    assert timing.repeated[11]
    assert 0.6 <= timing.u_t_extra_s * FPS < 0.9  # about 50/50: sqrt(0.5) frame, plus the prior's share
    assert "timing_ambiguous" in {f.code for f in findings}
    # it counts for times after it, not for intervals that do not span it
    assert timing.u_between(-1.0, 0.3) * FPS >= 0.6 and timing.u_between(0.05, 0.3) * FPS < 0.4
    js = timing.to_json()
    assert js["method"] == "inferred" and js["repeated"] == 1 and 11 in js["frames_affected"]
    (said,) = [f for f in findings if f.code == "timing_ambiguous"]
    assert "frames taken as they come" in said.message
    # an undecided gap taken as the likelier reading (a lost capture) is said to be taken
    from dataclasses import replace

    taken = replace(timing, events=[*timing.events, tm.TimingEvent(300, "gap", "lost", 1, 1.2, 0.3, False, 0.6)])
    (said,) = [f for f in tm._findings(taken) if f.code == "timing_ambiguous"]
    assert "at [300] the likelier reading, a step of the time base, is taken" in said.message
    assert "elsewhere the frames as they come" in said.message


def test_in_lossy_video_an_undecided_repeat_is_less_likely_inserted():
    """A lossy codec's own still pictures hold their capture's slot, so in lossy video a repeat
    the motion cannot decide is taken as replacing one with a tenth's doubt (sqrt(0.1) frame
    about that choice, not sqrt(0.5)); one the motion shows inserted is still taken so."""
    at_rest = np.insert(np.arange(450), 11, 10)
    s, change = clip(at_rest, seed=5)
    u = {lossy: tm.infer(s, change, FPS, lossy).u_t_extra_s * FPS for lossy in (False, True)}
    assert u[False] >= 0.6 and 0.25 < u[True] < 0.45
    inserted = np.insert(np.arange(450), 201, 200)
    s, change = clip(inserted, seed=3)
    timing = tm.infer(s, change, FPS, lossy=True)
    (ev,) = [e for e in timing.events if e.frame == 201]
    assert ev.decision == "inserted" and ev.decided
    assert tm.inserted_shown_below(lossy=True) < tm.inserted_shown_below() == pytest.approx(0.48, abs=0.01)


def test_a_codec_that_copies_many_still_pictures_leaves_the_time_base_decided():
    """An encoder with B-frames copies the picture in the last three frames of every 12 (x264
    with a short keyframe interval, where little changes): 25 % of the frames. A recorder
    inserts a repeat far more rarely than that, so such a still is taken as holding its own
    capture's slot with well under a percent's doubt: the time base is decided (no
    timing_ambiguous finding, its extra uncertainty under 0.3 frame), where a single still
    picture at rest leaves it in doubt (0.3 frame from it alone)."""
    shown = np.arange(450)
    stale = shown % 12 >= 9  # the codec's copies
    shown = np.where(stale, shown - shown % 12 + 8, shown)
    s, change = clip(shown, seed=4)
    change[::12] = 3.0  # a keyframe shows the picture afresh
    assert tm.prior_inserted(True, 0.25) < 0.01 < tm.prior_inserted(True)
    timing, findings = tm.decide(len(shown), FPS, s, change, source="clip.mp4", lossy=True)
    assert not (timing.repeated & ~stale).any() and timing.repeated.sum() > 0.8 * stale.sum()
    assert np.array_equal(timing.capture, np.arange(450)) and timing.u_t_extra_s * FPS < 0.3
    assert "timing_ambiguous" not in {f.code for f in findings}
    one = np.insert(np.arange(449), 11, 10)
    s, change = clip(one, seed=4)
    assert tm.infer(s, change, FPS, lossy=True).u_t_extra_s * FPS > 0.25


def test_the_codec_stills_rate_is_the_one_at_the_repeats_place_in_the_keyframe_interval():
    """Where keyframes mark ten intervals or more, a repeat's rate of codec stills is that of
    the other frames at its place in the interval: high where the codec copies pictures, none
    at a place where only this one repeat is (its prior there stays one in ten); without
    keyframes, the clip's rate, or with the base's speed the rate over the frames no faster
    (at least 8). The frame itself is never counted."""
    F = 240
    key = np.arange(F) % 12 == 0
    repeat = np.arange(F) % 12 == 10
    repeat[5] = True  # a lone repeat at place 5
    rates = tm._still_rates(repeat, key)
    assert rates[10] == pytest.approx(19 / 19) and rates[22] == pytest.approx(1.0)
    assert rates[5] == 0.0 and tm.prior_inserted(True, rates[5]) == tm.PRIOR_INSERTED_LOSSY
    clipwide = tm._still_rates(repeat, None)
    assert clipwide[5] == pytest.approx(20 / 239) and clipwide[6] == pytest.approx(21 / 239)
    # by speed: stills where the base is slow bear on a repeat there, not on one in fast motion
    speed = np.arange(F, dtype=float)  # the base speeding up
    slow = np.arange(F) % 4 == 0
    slow[40:] = False  # the codec copies every fourth frame in the first 40
    slow[200] = True  # ... and a repeat in fast motion
    rates = tm._still_rates(slow, None, speed)
    assert rates[36] == pytest.approx(9 / 36) and rates[200] == pytest.approx(10 / 200)
    assert rates[0] == pytest.approx(2 / 8)  # the slowest: over the 8 slowest others


def test_a_repeat_ending_the_clip_moves_no_time():
    """A stale picture as the clip's last frame: whether it was inserted or replaced a capture
    moves no frame that is used, so it is decided (nothing at stake) and widens nothing."""
    captures = np.r_[np.arange(450), 449]
    s, change = clip(captures, seed=7)
    timing, findings = tm.decide(len(captures), FPS, s, change, source="clip.mp4")
    assert timing.repeated[-1] and timing.u_t_extra_s * FPS < 0.1
    ev = [e for e in timing.events if e.frame == 450][0]
    assert ev.decided and ev.u_frames == 0.0
    assert "timing_ambiguous" not in {f.code for f in findings}
    # ... nor one three frames before the end, which the motion cannot examine
    captures = np.r_[np.arange(448), 447, np.arange(448, 451)]
    s, change = clip(captures, seed=7)
    timing, findings = tm.decide(len(captures), FPS, s, change, source="clip.mp4", lossy=True)
    ev = [e for e in timing.events if e.frame == 448][0]
    assert timing.repeated[448] and ev.decided and ev.u_frames == 0.0
    assert "timing_ambiguous" not in {f.code for f in findings}


def test_where_the_motion_could_not_show_a_lost_capture():
    """Frames at rest and early in the push, where the base moves too little against the
    tracking noise for a lost capture to show, are mapped as blind; with ten times the noise
    the blind stretch runs far further into the push."""
    captures = np.arange(450)
    reach = {}
    for noise in (20e-6, 200e-6):
        s, change = clip(captures, noise=noise, seed=11)
        timing = tm.infer(s, change, FPS)
        blind = timing.blind
        assert blind[:30].all()  # at rest (the push starts at frame 30)
        reach[noise] = int(np.flatnonzero(blind)[-1])
    assert 30 < reach[20e-6] < 80 and reach[200e-6] > reach[20e-6] + 40


def test_a_capture_lost_unseen_moves_the_velocity_as_predicted():
    """The velocity's account of a capture lost unseen: with one really lost before frame b
    (the frames from b on taken a frame later than the time base says), the velocity read
    off the frames is off from the truth by what ``lost_capture_rates`` predicts from those
    same frames; a capture lost before the fit's window moves every sample alike and
    changes nothing."""
    from pipeline.track.events import crossing
    from pipeline.track.measure import lost_capture_rates

    idx = np.arange(500)
    t = idx / FPS
    v_true = STROKE * OMEGA
    t_r = T0 + math.pi / 2 / OMEGA  # 0.30 s: frame 300
    for b, least in ((290, 0.003), (330, 0.001), (250, 0.0005)):
        s = travel((idx + (idx >= b)) / FPS)
        actual = crossing(t, s, STROKE, 0.1).rate - v_true
        (predicted,) = lost_capture_rates(t, s, STROKE, 0.1, np.array([b]))
        assert abs(actual) > least * v_true  # the account has something to predict
        assert predicted == pytest.approx(actual, rel=0.05)  # seen: within 3.4 % at these three
    s = travel((idx + (idx >= 150)) / FPS)
    assert abs(t[150] - t_r) > 0.1
    assert lost_capture_rates(t, s, STROKE, 0.1, np.array([150]))[0] == 0.0
    assert abs(crossing(t, s, STROKE, 0.1).rate - v_true) < 5e-4 * v_true  # the fit's own model bias


def test_an_undecided_step_in_the_velocity_window_is_in_its_uncertainty():
    """A place the decision could not settle inside the velocity's fit window (taken as a lost
    capture at a posterior spread of 0.5 frame): the velocity's `timing` term is that spread
    times what one capture more there moves the velocity; a place before the window (which
    moves every sample of the fit alike) adds nothing, and a place in no doubt is not examined."""
    from types import SimpleNamespace

    from pipeline.track.measure import lost_capture_rates

    idx = np.arange(500)
    t = idx / FPS
    s = travel((idx + (idx >= 290)) / FPS)

    def event(frame, u):
        return tm.TimingEvent(frame, "gap", "lost", 1, 1.2, 0.3, False, u)

    timing = SimpleNamespace(events=[event(290, 0.5), event(150, 0.5), event(300, 0.0), event(600, 0.5)])
    places = tm.examined(timing, len(idx))
    assert [e.frame for e in places] == [290, 150]
    effects = lost_capture_rates(t, s, STROKE, 0.1, np.array([e.frame for e in places]))
    assert abs(effects[0]) > 0.003 * STROKE * OMEGA and effects[1] == 0.0
    assert tm.decision_velocity(places, effects) == pytest.approx(0.5 * abs(effects[0]))
    assert tm.decision_velocity([], np.zeros(0)) == 0.0


def test_the_loss_account_is_a_poisson_mixture():
    """loss_rms is the rms, about nothing lost, of sum_b N_b e_b with independent Poisson counts
    N_b of mean RECORDER_LOSS (a Monte-Carlo draw agrees within its own scatter), and for one
    frame per place the separation instant's sqrt(lam + lam^2)."""
    rng = np.random.default_rng(3)
    effects = rng.uniform(-1.0, 2.0, 60)
    draws = rng.poisson(tm.RECORDER_LOSS, size=(400_000, 60)) @ effects
    assert tm.loss_rms(effects) == pytest.approx(math.sqrt(np.mean(draws**2)), rel=0.03)
    lam = 60 * tm.RECORDER_LOSS
    assert tm.loss_rms(np.ones(60)) == pytest.approx(math.sqrt(lam + lam**2))
    assert tm.loss_rms(np.zeros(0)) == 0.0


def test_the_record_says_where_the_velocity_is_unconfirmed():
    frames = np.arange(180, 240)
    effects = np.where(frames >= 200, 0.002 * np.cos((frames - 200) / 40.0), 0.0)  # m/s
    (f,), u = tm.unconfirmed_velocity(frames, effects, 0.5)
    assert f.code == "velocity_unconfirmed" and f.frames == (200, 239) and f.value == 40
    assert "0.40 %" in f.message and u == pytest.approx(tm.loss_rms(effects))
    assert tm.unconfirmed_velocity(frames, np.zeros(len(frames)), 0.5) == ([], 0.0)


def test_the_record_says_where_the_time_base_is_unconfirmed():
    """The finding counts the blind frames between the clock's origin and the separation
    instant only, repeats left out, with the chance of a lost capture there and the
    uncertainty that allows for it."""
    F = 200
    blind = np.zeros(F, bool)
    blind[:60] = True
    blind[150:] = True  # after separation: not counted
    repeated = np.zeros(F, bool)
    repeated[40] = True
    idx = np.arange(F)
    timing = tm.FrameTiming(idx, idx / FPS, repeated, np.zeros(F, bool), FPS, "inferred", "", blind=blind)
    (f,), u = tm.unconfirmed(timing, -1.0, 0.120)
    assert f.code == "timing_unconfirmed" and f.value == 59 and f.frames == (0, 59)
    lam = 59 * 1e-3  # a Poisson count of lost captures, each a frame
    assert f"{100 * (1 - math.exp(-lam)):.0f} %" in f.message
    assert u == pytest.approx(math.sqrt(lam + lam**2) / FPS)
    assert tm.unconfirmed(timing, 0.070, 0.120) == ([], 0.0)  # from the push start on, nothing blind
    recorded = tm.FrameTiming(idx, idx / FPS, repeated, np.zeros(F, bool), FPS, "frame_times", "")
    assert tm.unconfirmed(recorded, -1.0, 0.120) == ([], 0.0)


def test_a_static_clip_is_taken_as_it_comes():
    s = np.full(100, 0.1)
    timing = tm.infer(s, np.ones(100), FPS)
    assert np.array_equal(timing.capture, np.arange(100)) and timing.u_t_extra_s == 0.0


# --------------------------------------------------------------------------------------------
# records


def write_csv(path, rows, header="frame,capture_index,time_s"):
    path.write_text("# camera export\n" + header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def test_frame_times_csv_gives_lost_and_repeated_frames(tmp_path):
    captures = [0, 1, 2, 4, 5, 5, 6]
    f = write_csv(tmp_path / "ft.csv", [(i, c + 100, f"{(c - 30) / FPS:.6f}") for i, c in enumerate(captures)])
    timing, findings = tm.decide(7, FPS, np.zeros(7), None, frame_times=f, source="clip")
    assert timing.method == "frame_times"
    assert timing.capture.tolist() == [0, 1, 2, 4, 5, 5, 6]
    assert timing.repeated.tolist() == [False] * 5 + [True, False]
    assert timing.lost == 1
    assert {"lost_captures", "repeated_frames"} <= {x.code for x in findings}


def test_times_only_are_put_on_the_capture_grid(tmp_path):
    f = write_csv(tmp_path / "ft.csv", [(0, 0.0), (1, 0.001), (2, 0.003)], header="frame,time_s")
    ci, t = tm.read_frame_times(f)
    assert ci is None
    timing = tm.from_records(ci, t, FPS, 3, f, "frame_times", "")
    assert timing.capture.tolist() == [0, 1, 3]


@pytest.mark.parametrize("rows, header, match", [
    ([(0, 0, 0.0), (1, 1, 0.001)], "frame,capture_index,time_s", "2 rows for 3 decoded frames"),
    ([(0, 0, 0.0), (1, 1, 0.001), (2, 2, 0.001)], "frame,capture_index,time_s", "time_s: not increasing"),
    ([(0, 0.0), (1, 0.002), (2, 0.001)], "frame,time_s", "time_s: not increasing"),
    ([(0, 5), (1, 4), (2, 6)], "frame,capture_index", "capture_index: decreases"),
    ([(0, 0, 0.0), (1, 1, 0.0015), (2, 2, 0.002)], "frame,capture_index,time_s", "off the 1000 Hz capture grid"),
    ([(0, 0), (2, 1), (1, 2)], "frame,capture_index", "one row per decoded frame"),
    ([(0, 0), (1, 1), (2, 2)], "frame,when", "expected 'frame' and 'capture_index'"),
])
def test_bad_frame_times_are_one_line_errors_naming_the_file(tmp_path, rows, header, match):
    f = write_csv(tmp_path / "bad.csv", rows, header)
    with pytest.raises(InputError, match=match) as err:
        tm.decide(3, FPS, np.zeros(3), None, frame_times=f)
    assert str(f) in str(err.value) and "\n" not in str(err.value)


def test_source_records_are_used_and_stale_pictures_left_out():
    from pipeline.track.frames import SourceTimes

    captures = np.arange(450)
    captures[300] = 299  # a numbered sequence whose file 300 holds the picture of 299
    s, change = clip(captures, seed=7)
    st = SourceTimes(np.arange(450), None, 1000.0, "file numbers")
    timing, findings = tm.decide(450, FPS, s, change, source_times=st, source="seq")
    assert timing.method == "source" and np.array_equal(timing.capture, np.arange(450))
    assert timing.repeated[300] and timing.repeated.sum() == 1


def test_savgol_is_exact_on_a_cubic():
    t = np.arange(60) / FPS
    y = 1 + 2 * t - 30 * t**2 + 400 * t**3
    assert np.allclose(savgol(y, 7, 3, 0, 1 / FPS), y, atol=1e-12)
    assert np.allclose(savgol(y, 7, 3, 1, 1 / FPS), 2 - 60 * t + 1200 * t**2, atol=1e-8)


# --------------------------------------------------------------------------------------------
# end to end: a rendered H.264 clip (keyframe every 12 frames) with a lost capture and an
# inserted repeat, tracked with the camera's frame_times and without


@pytest.mark.slow
def test_rendered_h264_clip_timing_with_and_without_frame_times(tmp_path):
    from dataclasses import replace

    import pandas as pd

    from pipeline import render, track
    from pipeline.workflow.job import clip_of, make_test

    out = tmp_path / "h264.mp4"
    render.render("attitude1", out_path=out, seed=5, duration=0.03 + 0.273 + 0.08, progress=False, writer="h264",
                  keyframe_interval=12, lost=1, inserted=1, frame_times=True)
    truth = pd.read_csv(out.with_suffix(".truth.csv"))["capture_index"].to_numpy()
    shown = np.r_[True, np.diff(truth) != 0]
    test = make_test(out, out=tmp_path)
    assert test.sidecar.frame_times is not None
    results = {}
    for how, ft in (("frame_times", test.sidecar.frame_times), ("inferred", None)):
        r = track.track(test.source, replace(clip_of(test), frame_times=ft), progress=False)
        timing = r.measured["timing"]
        assert timing["method"] == how
        t = r.tracks.drop_duplicates("frame").t_s.to_numpy()
        idx = np.rint((t - t[0]) * 1000.0).astype(int)
        lost_at = int(np.flatnonzero(np.diff(truth) > 1)[0]) + 1
        if how == "frame_times" or timing["lost"] == 1:
            assert np.array_equal(idx[shown], truth[shown])
        else:  # never invented: the motion could not confirm it, so it is reported undecided
            assert np.array_equal(idx[:lost_at][shown[:lost_at]], truth[:lost_at][shown[:lost_at]])
            ev = [e for e in timing["events"] if abs(e["frame"] - lost_at) <= 4 and e["kind"] == "gap"]
            assert ev and max(e["u_frames"] for e in ev) > 0.3
        assert timing["repeated"] >= 1
        # recorded times confirm every frame; inferred ones leave at least the rest unconfirmed,
        # which the separation instant's uncertainty allows for
        unconfirmed = [f for f in r.findings if f.code == "timing_unconfirmed"]
        if how == "frame_times":
            assert not unconfirmed and timing["u_t_r_unconfirmed_s"] == 0.0
            assert timing["u_v_unconfirmed_m_s"] == 0.0
        else:
            assert unconfirmed and unconfirmed[0].value >= 30 and timing["u_t_r_unconfirmed_s"] > 0
            assert r.measured["ejection_time_s_unc"] >= timing["u_t_r_unconfirmed_s"]
            assert r.measured["ejection_velocity_mm_s_unc"] >= 1e3 * timing["u_v_unconfirmed_m_s"]
        results[how] = r.measured
    tr = pd.read_json(out.with_suffix(".truth.json"), typ="series")
    for m in results.values():
        err = abs(m["ejection_time_s"] - tr["ejection_time_s"]) * 1000.0
        assert err < 1.0 and err < 2 * m["ejection_time_s_unc"] * 1000.0 + 0.3


def test_recorded_times_a_still_picture_at_rest_is_no_repeat(tmp_path):
    """With frame times recorded, a codec's exact copies of the still scene at rest show the
    right position: no repeated frame, no warning; the same stale picture while the base moves
    is left out as a repeat."""
    captures = np.arange(300)
    s, change = clip(captures, noise=5e-6, seed=5)
    change[5:25:2] = 0.0  # copies at rest (before the push at frame 30)
    s[201] = s[200]  # the recorder showed frame 200's picture again in 201's slot
    change[201] = 0.0
    f = write_csv(tmp_path / "ft.csv", [(i, c, f"{c / FPS:.6f}") for i, c in enumerate(captures)])
    timing, findings = tm.decide(300, FPS, s, change, frame_times=f, source="clip")
    assert not timing.repeated[:30].any()
    assert timing.repeated[201]
    rep = [x for x in findings if x.code == "repeated_frames"]
    assert rep and rep[0].value == 1.0


@pytest.mark.parametrize("at", [144, 264])
def test_a_lost_capture_at_a_keyframe_is_found(at):
    """A lossy video with a keyframe every 12 frames (the picture changes most there, and the
    tracked position stands 0.1 mm off the predicted frames'), a capture lost just before a
    keyframe: the motion across the keyframe confirms it (an offset per keyframe interval
    could not tell the step from the interval's offset), and nothing is invented."""
    captures = np.delete(np.arange(451), at)
    s, change = clip(captures, noise=15e-6, seed=at)
    key = np.arange(0, len(captures), 12)
    s[key] += 1e-4
    change[key[1:]] *= 4.0
    timing = tm.infer(s, change, FPS)
    assert np.array_equal(timing.capture, captures)
    assert timing.lost == 1 and not timing.repeated.any()


def test_the_early_push_s_wander_is_not_taken_for_a_lost_capture():
    """The base travel (m) and picture change of a lossless rendered clip (heights rig through a
    camera tilted 6 deg, nothing lost; tests/data/early_push_travel.npz): 20 ms into the push
    the base moves 55 um per frame and the camera shake's estimate wanders by 30-50 um over a few
    frames. With windows starting 6 frames before the tested one the step test read +1.56 +-
    0.24 frames at frame 50 and took a lost capture there."""
    from pathlib import Path

    data = np.load(Path(__file__).parents[1] / "data" / "early_push_travel.npz")
    ft = tm.infer(data["travel_m"], data["change_grey"], float(data["fps"]))
    assert np.array_equal(ft.capture, np.arange(len(data["travel_m"])))
    assert not any(e.decision == "lost" for e in ft.events)


def wandering_clip(captures: np.ndarray, seed: int, rho: float = 0.8, wander: float = 25e-6,
                   white: float = 10e-6):
    """(travel (F,) m, picture change (F,)) of the frames showing ``captures``, the travel off
    by an AR(1) wander (correlation ``rho`` frame to frame, ``wander`` m rms, from the push on:
    a shake estimate's error correlated over a few frames) and white noise ``white`` m."""
    rng = np.random.default_rng(seed)
    n = int(captures.max()) + 1
    w = np.zeros(n)
    kick = rng.normal(0.0, wander * math.sqrt(1 - rho**2), n)
    for i in range(1, n):
        w[i] = rho * w[i - 1] + kick[i]
    w[: int(T0 * FPS)] = 0.0  # the camera stands still before the push
    s = travel(captures / FPS) + w[captures] + rng.normal(0.0, white, len(captures))
    change = np.full(len(captures), 1.0)
    change[0] = np.nan
    return s, change


def test_a_wander_correlated_over_a_few_frames_takes_no_lost_capture():
    """Pushes whose travel wanders as an AR(1) of correlation 0.8 (25 um): the step test's
    statistic at frames where nothing happened scatters 1.2-2.3 times wider than a unit normal
    (median 1.4 over 40 seeds), and with its uncertainty scaled so no lost capture is taken and a capture lost 150 ms into
    the push is found, on each of 40 seeds (here eight). Unscaled, seed 25 took a lost capture
    at frame 75 (step 1.00 +- 0.23) and seeds 5, 17, 29 and 30 missed the real one."""
    captures = np.arange(600)
    for seed in (0, 1, 2, 5, 17, 25, 29, 30):
        s, change = wandering_clip(captures, seed)
        ft = tm.infer(s, change, FPS)
        assert not any(e.decision == "lost" for e in ft.events), seed
        assert "uncertainty x" in ft.evidence  # the scale is reported
        s, change = wandering_clip(np.delete(captures, int(T0 * FPS) + 150), seed)
        ft = tm.infer(s, change, FPS)
        assert ft.lost == 1 and abs(int(np.flatnonzero(np.diff(ft.capture) == 2)[0]) - 179) <= 1, seed


def test_the_step_test_is_scaled_where_noise_makes_every_third_frame_a_place_to_examine():
    """Travel as noisy as a sparse rig's through H.264 at crf 23 (white 100 um a frame, over a
    wander of 150 um): a third of the frames step a third further than their neighbours and
    are examined. The null tests once kept three frames clear of every such place, found
    fewer than NULL_MIN, and left the scale at 1: seed 3 took two lost captures (7 of 40
    seeds one or more; now 1 of 40, undecided, at a scale of 1.0-1.9, median 1.3)."""
    captures = np.arange(600)
    for seed in range(6):
        s, change = wandering_clip(captures, seed, wander=150e-6, white=100e-6)
        ft = tm.infer(s, change, FPS)
        assert sum(e.kind == "gap" for e in ft.events) > 150, seed
        assert "uncertainty x" in ft.evidence, seed
        assert ft.lost == 0, seed


def test_the_step_test_s_scale_stays_near_one_on_white_noise():
    """Without correlation the statistic's spread is a unit normal's (1.0-1.2 measured on five
    pushes); with the AR(1) wander above, 1.2-2.3 (median 1.4 over 40)."""
    captures = np.arange(600)
    onset = int(T0 * FPS) + 10

    def scale(**kw):
        s, _ = wandering_clip(captures, kw.pop("seed"), **kw)
        return tm.null_scale(s, np.isfinite(s), np.zeros(len(s), int), onset, [])

    assert max(scale(seed=k, rho=0.0, wander=0.0, white=30e-6) for k in range(5)) < 1.3
    assert np.median([scale(seed=k) for k in range(5)]) > 1.3
