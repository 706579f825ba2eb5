"""The measurement's own corrections, on synthetic signals with a known error: the
pixel-locking error of the rest frames (events.locking), the offset of a lossy video's
predicted frames against its keyframes (codec.inter_offset), and the base markers' image
motion along the rail (measure.rail_pixels)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.track import codec
from pipeline.track import events as ev
from pipeline.track.measure import rail_pixels

FPS = 1000.0
PX = 6.85e-3  # m of travel per image pixel


def _push(n=400, seed=0):
    """Times (n,) s and a smooth spring-push travel (n,) m: 0.1 m in 0.3 s, from rest."""
    t = np.arange(n) / FPS
    travel = 0.05 * (1 - np.cos(math.pi * np.minimum(t / 0.3, 1.0)))
    return t, travel


@pytest.mark.parametrize("phase0", [0.0, 1.1, 2.5])
def test_locking_recovers_the_rest_error(phase0):
    """A periodic error of 0.03 mm amplitude in the image phase (one pixel period) plus white
    noise: the error at phase zero comes back to 10 % of the amplitude, within 3 u."""
    t, travel = _push()
    rng = np.random.default_rng(1)
    amp = 3e-5
    phase = np.column_stack([0.01 * travel / PX, travel / PX])  # px; the rail is along image v
    error = amp * np.cos(2 * math.pi * phase[:, 1] + phase0)
    y = 0.2 + travel + error + rng.normal(0, 1e-5, len(t))
    sel = (t > 0.005) & (t < 0.3) & (phase[:, 1] > 0.5)  # the push, up to the stroke
    lock = ev.locking(t, y, phase, sel)
    truth = amp * math.cos(phase0)
    assert lock.axes == (1,)  # the u axis moved by a fraction of a pixel: no terms
    assert abs(lock.at_zero - truth) < 0.1 * amp
    assert abs(lock.at_zero - truth) < 3 * lock.at_zero_unc + 1e-6
    assert lock.amplitude == pytest.approx(amp, rel=0.1)


def test_locking_without_motion_corrects_nothing():
    t = np.arange(200) / FPS
    lock = ev.locking(t, np.zeros_like(t), np.zeros((200, 2)), np.ones(200, bool))
    assert (lock.at_zero, lock.at_zero_unc, lock.axes) == (0.0, 0.0, ())


def _coded(offset, every, seed=2):
    """A push whose predicted frames sit ``offset`` m from the truth; keyframes every
    ``every`` frames (None: only frame 0) carry the true position."""
    t, travel = _push()
    rng = np.random.default_rng(seed)
    y = travel + rng.normal(0, 1.5e-5, len(t))
    key = np.zeros(len(t), bool)
    key[0] = True
    if every:
        key[::every] = True
    y = np.where(key, y, y + offset * (travel > 1e-4))
    return t, y, np.where(key, y, np.nan), travel > 0.5 * PX


def test_inter_offset_from_keyframes():
    """Keyframes every 12 frames measure a 0.1 mm offset to within 3 u, and u < 0.02 mm."""
    t, y, kv, moving = _coded(-1e-4, 12)
    off = codec.inter_offset(t, y, kv, moving, allowance=2e-4)
    assert off.n > 20
    assert abs(off.value - (-1e-4)) < 3 * off.unc
    assert off.unc < 2e-5


def test_inter_offset_unmeasured_is_allowed_for():
    """No keyframe while moving: nothing corrected, the allowance stated."""
    t, y, kv, moving = _coded(-1e-4, None)
    off = codec.inter_offset(t, y, kv, moving, allowance=2e-4)
    assert (off.value, off.unc, off.n) == (0.0, 2e-4, 0)


def test_rail_pixels_is_the_markers_image_slope():
    """Marker centres moving 146 px/m along v and -1.8 px/m along u with the rail coordinate
    (and a spin after the stroke that must not enter): the slope comes back."""
    t, travel = _push(600)
    z = 0.3 + travel
    slope = np.array([-1.8, 146.0])
    centres = np.stack([np.array([400.0 + 30 * m, 300.0]) + (z - 0.3)[:, None] * slope for m in range(3)], axis=1)
    after = travel >= 0.09
    centres[after] += np.array([5.0, -3.0]) * (t[after, None, None] - 0.2)
    got = rail_pixels(centres, z, 0.09)
    assert got == pytest.approx(slope, rel=1e-3, abs=1e-3)


def test_offset_curve_follows_a_drift():
    """Keyframes every 12 frames measuring an offset that drifts linearly (0.1 -> 0.2 mm over
    0.4 s): the curve follows it within 3 u in the middle, with its rate; with fewer keyframes
    than a curve needs it stays at their mean."""
    t = np.arange(400) / FPS
    kt = t[12::12]
    drift = -1e-4 - 2.5e-4 * kt
    rng = np.random.default_rng(4)
    off = codec.Offset(float(drift.mean()), 1e-6, len(kt), kt, drift + rng.normal(0, 1e-5, len(kt)), 1e-5)
    value, rate, u_value, u_rate = codec.offset_curve(off, t, 0.1)
    mid = slice(100, 300)
    truth = -1e-4 - 2.5e-4 * t[mid]
    assert np.all(np.abs(value[mid] - truth) < 3 * u_value[mid] + 1e-7)
    assert np.all(np.abs(rate[mid] + 2.5e-4) < 3 * u_rate[mid] + 1e-6)
    few = codec.Offset(-1e-4, 3e-5, 2, kt[:2], drift[:2], 1e-5)
    value, rate, u_value, u_rate = codec.offset_curve(few, t, 0.1)
    assert np.all(value == -1e-4) and np.all(rate == 0.0) and np.all(u_value == 3e-5)
    # ... and its rate is allowed the line through the keyframes, with that slope's own
    # uncertainty: two keyframes 12 ms apart on the drift of -0.25 mm/s, scatter 0.01 mm
    assert np.allclose(u_rate, np.hypot(2.5e-4, 1e-5 / np.sqrt(2 * 0.006**2)), rtol=1e-9)


def test_offset_curve_allows_for_a_drift_between_sparse_keyframes():
    """Three keyframes 161 frames apart (AV1's, as in the track bench) whose offsets go -0.12,
    -0.26, -0.10 mm: the mean stands in, and its rate is allowed the line's slope together with
    its uncertainty from the keyframes' scatter; one keyframe allows nothing."""
    t = np.arange(600) / FPS
    kt = np.array([0.131, 0.292, 0.453])
    values = np.array([-1.2e-4, -2.6e-4, -1.0e-4])
    scatter = float(np.std(values, ddof=1))
    off = codec.Offset(float(values.mean()), scatter / np.sqrt(3), 3, kt, values, scatter)
    value, rate, _, u_rate = codec.offset_curve(off, t, 0.1)
    tc = kt - kt.mean()
    slope = float(tc @ values) / float(tc @ tc)
    assert np.all(value == values.mean()) and np.all(rate == 0.0)
    assert np.allclose(u_rate, np.hypot(slope, scatter / np.sqrt(tc @ tc)))
    assert 3e-4 < u_rate[0] < 6e-4  # m/s: about 0.07 % of the clip's 0.58 m/s
    one = codec.Offset(-1e-4, 3e-5, 1, kt[:1], values[:1], 3e-5)
    assert np.all(codec.offset_curve(one, t, 0.1)[3] == 0.0)


def test_coding_of_the_sample_and_of_no_video(tmp_path):
    """The container's own account: the committed sample is MPEG-4 part 2 (lossy, inter-frame)
    with one flag per decoded frame; a file that is no video has none."""
    from pipeline.common import PROJECT_ROOT

    c = codec.coding(PROJECT_ROOT / "videos" / "attitude1.mp4")
    assert c is not None and c.lossy and c.codec == "mpeg4"
    assert c.keyframe is not None and c.keyframe[0] and c.keyframe.sum() >= 1
    fake = tmp_path / "clip.mp4"
    fake.write_text("not a video")
    assert codec.coding(fake) is None


def test_coding_in_presentation_order_with_b_frames(tmp_path):
    """A clip with B-frames (decode order is not presentation order): OpenCV's packets, put
    in presentation order, flag the same frames as PyAV's (keyframes at most 12 apart)."""
    av = pytest.importorskip("av")
    path = tmp_path / "b.mp4"
    with av.open(str(path), "w") as box:
        st = box.add_stream("mpeg4", rate=1000)
        st.width, st.height, st.pix_fmt = 96, 64, "yuv420p"
        st.codec_context.options.update({"bf": "2", "g": "12"})
        rng = np.random.default_rng(1)
        for i in range(40):
            img = np.full((64, 96, 3), 40, np.uint8)
            img[20:40, i:i + 20] = 220
            img += rng.integers(0, 20, img.shape, dtype=np.uint8)
            for p in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                box.mux(p)
        for p in st.encode():
            box.mux(p)
    with av.open(str(path)) as box:  # the file does hold B-frames: packets out of order
        pts = [p.pts for p in box.demux(box.streams.video[0]) if p.pts is not None]
    assert pts != sorted(pts)
    cv, py = codec._coding_opencv(path), codec._coding_pyav(path)
    assert cv is not None and py is not None
    assert (cv.codec, cv.lossy) == (py.codec, py.lossy) == ("mpeg4", True)
    assert np.array_equal(cv.keyframe, py.keyframe)
    assert cv.keyframe[0] and len(cv.keyframe) == 40 and np.diff(np.flatnonzero(cv.keyframe)).max() <= 12


def _slide_then_stick(ts, decel, rate0, n=600, sigma=3e-5, seed=0):
    """A joint angle (n,) rad at 1 kHz: sliding at ``rate0`` rad/s, decelerating at ``decel``
    rad/s^2 from when it must to stop at ``ts`` s, at rest after; white noise ``sigma``."""
    t = np.arange(n) / FPS
    t_dec = ts - rate0 / decel
    q = rate0 * t
    late = t > t_dec
    q[late] = rate0 * t[late] - 0.5 * decel * (t[late] - t_dec) ** 2
    q[t >= ts] = rate0 * ts - 0.5 * decel * (ts - t_dec) ** 2
    return t, q + np.random.default_rng(seed).normal(0, sigma, n)


@pytest.mark.parametrize("ts, decel", [(0.300, 8.0), (0.3414, 20.0), (0.2607, 3.0), (0.300, 100.0)])
def test_stick_time_finds_the_end_of_a_slide(ts, decel):
    """A slide that ends in a stick, from a hard stop (1 ms of deceleration) to a slow landing
    (30 ms): the instant within 5 ms (+0.3, +3.0, -1.2 and +4.6 ms on average over ten noise
    draws). The hinge's shape is not a constant deceleration's, and a hard stop reads late;
    until session 16 the hinge's window moved with each trial instant and these read +7, +11,
    +0.2 and +12 ms."""
    t, q = _slide_then_stick(ts, decel, 0.09)
    got = ev.stick_time(t, q, 0.15, 0.08)
    assert got is not None
    assert abs(got[0] - ts) < 5e-3


def test_stick_time_none_for_a_held_or_a_moving_joint():
    """No stick where the joint only scatters about its rest (held throughout) or keeps
    sliding to the end of the clip."""
    t = np.arange(600) / FPS
    noise = np.random.default_rng(2).normal(0, 3e-5, 600)
    assert ev.stick_time(t, noise, 0.15, 0.08) is None
    assert ev.stick_time(t, 0.09 * t - 0.05 * t**2 + noise, 0.15, 0.08) is None


@pytest.mark.parametrize("name", ["attitude2", "attitude5"])
def test_stick_time_on_the_simulated_joint_2(am, attitudes, name):
    """Joint 2's angle from the simulation (1 kHz, 70 urad of white noise, ten draws) where it
    sticks in flight (attitude 2: 43 ms after separation; attitude 5: 12 ms): the instant
    within 0.6 ms of the simulated on average (+0.26, +0.30 ms), each draw within 2 of its
    stated u (at most 1.5; the window that moved with each trial instant read them -5.7 and
    +6.7 ms off at u 0.2 ms)."""
    from pipeline.model.simulate import simulate

    sim = simulate(am, attitudes[name].q, t_max=1.0)
    stick = next(t for t, what in sim.events if what == "joint 2 sticks")
    t = np.arange(0.0, 0.7, 1 / FPS)
    q2 = sim.sample(t).q[:, am.joint_index(2)]
    errors = []
    for seed in range(10):
        noisy = q2 + np.random.default_rng(seed).normal(0, 7e-5, len(t))
        got = ev.stick_time(t, noisy, sim.separation_time - 0.1, 0.08)
        assert got is not None
        errors.append(got[0] - stick)
        assert abs(got[0] - stick) < 2 * got[1]
    assert abs(np.mean(errors)) < 0.6e-3
