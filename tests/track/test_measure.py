"""measure.analyse on group poses from the model's own simulation (no images): what it takes
from the push frames of a held joint, and what it says where the travel disagrees with the
model's acceleration jump at separation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pipeline.model.simulate import simulate
from pipeline.track import events as ev
from pipeline.track import joints as jt
from pipeline.track import measure as ms

FPS = 1000.0


@pytest.fixture(scope="module")
def clip(am, attitudes):
    """Times (F,) s from 30 ms before the push, group poses (F, G, 3) of attitude 1 (joint 6
    held by friction throughout) and the simulation."""
    q0 = attitudes["attitude1"].q
    sim = simulate(am, q0, t_max=1.0)
    t = np.arange(-0.03, 0.55, 1 / FPS)
    bodies = sim.sample(t).bodies
    first = [g[0] for g in am.arm.rigid_groups()]
    return t, bodies[:, first].copy(), sim, q0


def _noisy(poses, seed, sigma_m=2e-5, sigma_rad=5e-5):
    rng = np.random.default_rng(seed)
    out = poses.copy()
    out[..., :2] += rng.normal(0, sigma_m, out[..., :2].shape)
    out[..., 2] += rng.normal(0, sigma_rad, out[..., 2].shape)
    return out


def test_held_joint_takes_its_rest_from_the_push(clip, am, monkeypatch):
    """A static error of 0.03 deg in the last link's heading in every frame at rest (one draw
    of a tracker's or codec's error, shared by them all): joint 6, held throughout, takes its
    rest angle from the push, and its change at separation is right to 0.002 deg (0.0003 on this
    draw); from the
    frames at rest alone it is off by more than 0.01 deg."""
    t, poses, sim, q0 = clip
    bad = _noisy(poses, 1)
    bad[t < 0.0, -1, 2] += math.radians(0.03)
    truth = sim.characteristics.joint_change_at_separation[6]
    m = ms.analyse(t, bad, am, q0, push_clock=True)
    assert 6 in m.extra["held_rest"] and 2 not in m.extra["held_rest"]
    assert abs(math.degrees(m.characteristics.joint_change_at_separation[6] - truth)) < 0.002
    monkeypatch.setattr(ms, "HELD_SPAN", 0.0)  # nothing counts as held
    at_rest = ms.analyse(t, bad, am, q0, push_clock=True)
    assert not at_rest.extra["held_rest"]
    assert abs(math.degrees(at_rest.characteristics.joint_change_at_separation[6] - truth)) > 0.01


def test_the_base_takes_its_rest_heading_from_the_rail(clip, am, monkeypatch):
    """A static error of 0.01 deg in the base's heading in every frame at rest (one draw of
    the tracker's error, the same in every clip where the base rests at the same pixels): the
    base's rest heading comes from the push, where the rail holds it, and joint 2's change at
    separation is right to 0.002 deg (+0.8 mdeg at u 4.9 here), within 2u; from the frames at
    rest (and the push's first frames, which the rest fit reads too) it is off by more than
    0.004 deg (-5.4 mdeg)."""
    t, poses, sim, q0 = clip
    bad = _noisy(poses, 3)
    bad[t < 0.0, 0, 2] += math.radians(0.01)
    truth = sim.characteristics.joint_change_at_separation[2]
    m = ms.analyse(t, bad, am, q0, push_clock=True)
    err = m.characteristics.joint_change_at_separation[2] - truth
    assert m.extra["rail_heading"] is not None
    assert abs(err) < math.radians(0.002) and abs(err) < 2 * m.uncertainty["joint_change_at_separation"][2]
    monkeypatch.setattr(ms, "rail_heading", lambda *a, **k: None)
    at_rest = ms.analyse(t, bad, am, q0, push_clock=True)
    assert abs(at_rest.characteristics.joint_change_at_separation[2] - truth) > math.radians(0.004)


def test_travel_against_the_model_jump_widens_u_of_the_velocity(clip, am):
    """The model's jump is used as a prior: the velocity is right to 0.03 % (its u is 0.037 %
    here). A travel whose acceleration after separation is 0.5 m/s^2 off the model's disagrees
    with it by more than the tension rule's full weight (JUMP_TENSION[1] standard deviations):
    u(v) then holds the difference of the fits and covers the error, over the usual window."""
    t, poses, sim, q0 = clip
    v_true = sim.characteristics.ejection_velocity
    good = ms.analyse(t, _noisy(poses, 2), am, q0, push_clock=True)
    assert abs(good.characteristics.ejection_velocity / v_true - 1) < 3e-4
    assert good.extra["separation_jump_tension"][1] == 0.0
    bent = poses.copy()
    tau = np.maximum(t - sim.separation_time, 0.0)
    bent[:, :, 1] += (0.5 * 0.5 * tau**2)[:, None]  # every group, so the joints do not see it
    m = ms.analyse(t, _noisy(bent, 2), am, q0, push_clock=True)
    z, u_extra = m.extra["separation_jump_tension"]
    assert abs(z) > ms.JUMP_TENSION[1] and u_extra > 0
    assert m.extra["velocity_window"] == good.extra["velocity_window"]
    assert m.extra["velocity_budget"]["tension"] == pytest.approx(u_extra)
    assert abs(m.characteristics.ejection_velocity - v_true) < 2 * m.uncertainty["ejection_velocity"]


def test_the_tension_rule_weighs_rather_than_switches(clip, am):
    """The tension rule's weight is 0 up to JUMP_TENSION[0] deviations, 1 from JUMP_TENSION[1]
    and linear between; at half weight u(v) holds half the fits' difference, rather than all or
    nothing, and the velocity is read from the same fit over the same window at every weight."""
    lo, hi = ms.JUMP_TENSION
    assert ms.tension_weight(lo) == 0.0 and ms.tension_weight(-hi) == 1.0 and ms.tension_weight(5 * hi) == 1.0
    assert ms.tension_weight((lo + hi) / 2) == pytest.approx(0.5)
    t, poses, sim, q0 = clip
    travel = _noisy(poses, 4)[:, 0, 1] - poses[0, 0, 1]
    stroke, half = am.arm.esd.compression, ms.HALF_SEPARATION
    jump = (0.5, 0.05)  # far from this travel's own
    fits = {w: ms.velocity_fit(t, travel, stroke, half, 0.0, jump, weight=w) for w in (0.0, 0.5, 1.0)}
    assert all(f.half == half for f in fits.values())
    assert fits[0.0].budget["tension"] == 0.0 and fits[1.0].budget["tension"] > 0
    assert fits[0.5].budget["tension"] == pytest.approx(fits[1.0].budget["tension"] / 2)
    free = ev.crossing(t, travel, stroke, half, 0.0)
    assert fits[1.0].budget["tension"] == pytest.approx(abs(fits[1.0].sep.rate - free.rate))
    assert fits[0.5].fit.rate == fits[0.0].fit.rate == fits[1.0].fit.rate


def _coded(poses, t, every, shared_m, seed):
    """The poses as a lossy video with a keyframe every ``every`` frames shows them: white noise
    of 40 um on the keyframes, and on the predicted frames moreover an offset of ``shared_m``
    (standard deviation) along the rail, one draw per keyframe interval while the base moves
    (the codec's motion compensation drifting between keyframes). Returns the poses and the
    keyframes' rail coordinate (F,) (NaN elsewhere)."""
    rng = np.random.default_rng(seed)
    out = _noisy(poses, seed, sigma_m=4e-5)
    interval = np.arange(len(t)) // every
    key = np.arange(len(t)) % every == 0
    moving = t > 0.0
    drift = rng.normal(0, shared_m, interval.max() + 1)[interval]
    out[~key & moving, :, 1] += drift[~key & moving, None]
    return out, np.where(key, out[:, 0, 1], np.nan)


def test_velocity_from_the_keyframes_where_predicted_frames_share_their_errors(clip, am):
    """Keyframes every 12 frames and predicted frames 150 um off, one draw per interval: the
    velocity is read from the keyframes alone (their u the smaller), within 2u of the truth
    (u about 0.1 %); the fit to all frames, whose u holds the intervals' scatter, covers its
    own error too. With the predicted frames as good as the keyframes, all frames are read."""
    t, poses, sim, q0 = clip
    v_true = sim.characteristics.ejection_velocity
    rail_px = np.array([0.0, 5000.0])  # px per m of travel
    coded, key_z = _coded(poses, t, 12, 150e-6, 3)
    m = ms.analyse(t, coded, am, q0, push_clock=True, rail_px=rail_px, keyframe_z=key_z)
    vel = m.extra["velocity_fit"]
    assert vel.frames.endswith("keyframes") and vel.other is not None and vel.unc < vel.other.unc
    assert abs(vel.fit.rate - v_true) < 2 * vel.unc
    assert abs(vel.other.fit.rate - v_true) < 2 * vel.other.unc
    plain, key_z = _coded(poses, t, 12, 0.0, 3)
    m = ms.analyse(t, plain, am, q0, push_clock=True, rail_px=rail_px, keyframe_z=key_z)
    assert m.extra["velocity_fit"].frames == "all frames"
    assert abs(m.characteristics.ejection_velocity - v_true) < 2 * m.uncertainty["ejection_velocity"]


def test_keyframes_that_cannot_be_fitted_leave_the_velocity_to_all_frames(clip, am):
    """Keyframes dense in the window before separation and none after it: their own fit cannot
    be made (the keyframes never reach the stroke), so there is no choice and all frames are
    read, without an error."""
    t, poses, sim, q0 = clip
    coded, key_z = _coded(poses, t, 8, 150e-6, 4)
    key_z[t > sim.separation_time] = np.nan
    m = ms.analyse(t, coded, am, q0, push_clock=True, rail_px=np.array([0.0, 5000.0]), keyframe_z=key_z)
    assert m.extra["velocity_fit"].frames == "all frames" and m.extra["velocity_fit"].other is None


def test_keyframe_footing_takes_the_predicted_frames_heading_offset_out():
    """Three groups, a keyframe every 12 frames; after the push start the predicted frames
    show the second relative heading 0.01 deg off (a codec's offset while the links move): it is
    measured from the keyframes (to 0.001 deg) and taken out of the predicted frames in motion,
    the keyframes and the frames at rest keep their values. With a keyframe every 250 frames
    too few measure it: nothing is changed."""
    rng = np.random.default_rng(5)
    t = np.arange(-0.03, 0.5, 1e-3)
    truth = np.column_stack([0.1 * t, 0.3 * t**2, 0.2 + 0.3 * t**2])
    seen = truth + rng.normal(0, 2e-5, truth.shape)
    key = np.arange(len(t)) % 12 == 0
    moving = t > ms.HEADING_MOVING_AFTER
    seen[moving & ~key, 2] += math.radians(0.01)
    key_h = np.where(key[:, None], seen, np.nan)
    out, offsets = ms.keyframe_footing(t, seen, key_h, 0.0)
    assert offsets[1] is not None and math.degrees(offsets[1].value) == pytest.approx(0.01, abs=1e-3)
    assert abs(math.degrees(offsets[0].value)) < 1e-3
    rel_err = np.diff(out, axis=1)[moving, 1] - np.diff(truth, axis=1)[moving, 1]
    assert abs(math.degrees(np.mean(rel_err))) < 1e-3
    assert np.array_equal(out[key], seen[key]) and np.array_equal(out[t < 0], seen[t < 0])
    sparse = np.where((np.arange(len(t)) % 250 == 0)[:, None], seen, np.nan)
    out, offsets = ms.keyframe_footing(t, seen, sparse, 0.0)
    assert offsets == [None, None] and np.array_equal(out, seen)


def _wave(t, amplitude_m, seed, hz=(6.0, 9.0)):
    """A slow error (F,) m: two sinusoids of ``hz`` at random phases, rms ``amplitude_m``."""
    ph = np.random.default_rng(seed).uniform(0, 2 * math.pi, 2)
    return amplitude_m * (np.sin(2 * math.pi * hz[0] * t + ph[0]) + np.sin(2 * math.pi * hz[1] * t + ph[1]))


def test_slow_wander_reads_the_slow_part_of_the_cross_rail_coordinate():
    """The base held on a rail that runs 0.6 deg off the table's z axis, with 40 um of white noise
    across it, over a 0.28 s push: a slow error is read as 0.6-1.0 of its rms, 0.79 on average
    over 20 phases (the line in z and the kernel take the rest; SLOW_FACTOR is calibrated on
    what it reads); white noise alone reads 1 um or less on average over ten draws (0.2-0.8 um
    on four sets; it leaves about 5.5 um through the smoothing, which is taken out); a stretch
    shorter than two smoothing kernels NaN."""
    t = np.arange(0.0, 0.3, 1e-3)
    z = 0.5 * 4.0 * t**2  # the push
    x = [0.01 * z + np.random.default_rng(s).normal(0, 40e-6, len(t)) for s in range(20)]
    ratio = np.array([ms.slow_wander(t, x[s] + _wave(t, 50e-6, s), z, 0.01, 0.29)
                      / np.std(_wave(t, 50e-6, s)[10:290]) for s in range(20)])
    assert 0.7 < ratio.mean() < 0.9 and ratio.min() > 0.55 and ratio.max() < 1.05
    assert np.mean([ms.slow_wander(t, xs, z, 0.01, 0.29) for xs in x[:10]]) < 1e-6
    assert math.isnan(ms.slow_wander(t, x[0], z, 0.01, 0.1))


def test_a_slow_error_across_the_rail_enters_the_velocity_budget(clip, am):
    """The same slow error along and across the rail on the base during the push (100 um rms at
    4 and 6 Hz, slow enough to move the velocity by more than the fit's noise shows): the
    velocity's budget holds SLOW_FACTOR times the wander over the half window, and u(v) covers
    the error it makes (it does not with SLOW_FACTOR 0); without it (white noise alone) the line
    adds at most a tenth to u(v) in quadrature (half the fit's noise)."""
    t, poses, sim, q0 = clip
    v_true = sim.characteristics.ejection_velocity
    plain = ms.analyse(t, _noisy(poses, 7), am, q0, push_clock=True)
    assert plain.extra["velocity_budget"]["slow"] < 0.5 * plain.extra["velocity_budget"]["fit"]
    wavy = _noisy(poses, 7)
    wave = np.where(t > 0.0, _wave(t, 100e-6, 8, (4.0, 6.0)), 0.0)
    wavy[:, 0, 0] += wave
    wavy[:, 0, 1] += wave
    m = ms.analyse(t, wavy, am, q0, push_clock=True)
    budget = m.extra["velocity_budget"]
    assert budget["slow"] == pytest.approx(ms.SLOW_FACTOR * m.extra["slow_wander"] / m.extra["velocity_window"])
    assert 0.3 * 100e-6 < m.extra["slow_wander"] < 1.05 * 100e-6  # 0.30-1.03 of the rms at 4 and 6 Hz
    assert abs(m.characteristics.ejection_velocity - v_true) < 2 * m.uncertainty["ejection_velocity"]


def test_a_joint_that_sticks_after_separation_is_fitted_as_a_kink(clip, am, monkeypatch):
    """Attitude 1's joint 2 sticks 31 ms after separation (the simulation's event), and the
    base's rail acceleration jumps there again. The noise-free poses: the tracker's knot sits
    within twice its stated uncertainty of the simulated instant, its model jump within 1 % of
    the simulated jump, and the velocity is right to 0.015 %; without the knot (stick_knots
    returning none) the cubic absorbs the kink: off by more than 0.025 %."""
    t, poses, sim, q0 = clip
    v_true = sim.characteristics.ejection_velocity
    stick = next(ts for ts, what in sim.events if what == "joint 2 sticks")
    h = 1e-6
    s = sim.sample(np.array([stick - 2 * h, stick - h, stick + h, stick + 2 * h]))
    sampled = (s.v[3, 1] - s.v[2, 1]) / h - (s.v[1, 1] - s.v[0, 1]) / h
    m = ms.analyse(t, poses, am, q0, push_clock=True)
    (knot,) = m.extra["stick_knots"]
    assert knot.joint == 2 and abs(knot.at - stick) < 2 * knot.at_unc
    assert knot.jump == pytest.approx(sampled, rel=0.01) and knot.jump_unc > 0
    assert abs(m.characteristics.ejection_velocity / v_true - 1) < 1.5e-4
    assert m.extra["velocity_budget"]["stick"] > 0
    monkeypatch.setattr(ms, "stick_knots", lambda *a, **k: ())
    plain = ms.analyse(t, poses, am, q0, push_clock=True)
    assert abs(plain.characteristics.ejection_velocity / v_true - 1) > 2.5e-4


def test_on_a_perfect_clip_the_travel_agrees_with_the_model_s_jump(clip, am, monkeypatch):
    """The noise-free poses at attitude 1: with the push's bend (push_bend) and joint 2's jerk
    stop (StickKnot.jerk) in the fit, the travel's own jump of the acceleration at separation
    (the fit without the model's prior) is the simulated jump to 0.02 m/s^2 (+0.017 over the
    velocity fit's +-0.13 s) and the tension rule stays silent, and the velocity is right to
    0.006 % (-0.004); without them the one-kink cubic reads it more than 0.015 % off (+0.021;
    the paper's attitudes -0.030 to +0.021 %, `pipeline bench tension` for the jump)."""
    t, poses, sim, q0 = clip
    h = 1e-6
    s = sim.sample(sim.separation_time + h * np.array([-2.0, -1.0, 1.0, 2.0]))
    sampled = (s.v[3, 1] - s.v[2, 1]) / h - (s.v[1, 1] - s.v[0, 1]) / h
    v_true = sim.characteristics.ejection_velocity
    m = ms.analyse(t, poses, am, q0, push_clock=True)
    assert m.extra["push_bend"] is not None and math.isfinite(m.extra["stick_knots"][0].jerk)
    assert abs(m.extra["separation_jump_samples"][0] - sampled) < 0.02
    assert m.extra["velocity_fit"].weight == 0.0
    assert abs(m.characteristics.ejection_velocity / v_true - 1) < 6e-5
    monkeypatch.setattr(ms, "push_bend", lambda *a, **k: None)
    knots = ms.stick_knots
    monkeypatch.setattr(ms, "stick_knots", lambda *a, **k: tuple(replace(x, jerk=math.nan) for x in knots(*a, **k)))
    plain = ms.analyse(t, poses, am, q0, push_clock=True)
    assert abs(plain.characteristics.ejection_velocity / v_true - 1) > 1.5e-4


def test_the_push_bend_needs_the_state_at_separation(clip, am):
    """push_bend from the simulation's own state at separation (attitude 1) is the cubic nearest
    the simulation's own rail acceleration over the window (the same Gauss-Legendre least
    squares over the sampled rate's differences): c4 and c5 (-0.527, +4.007) to 1e-5 of
    themselves (they agree to 1e-6), with priors of BEND_MODEL_REL of them; where that frame's state is not
    measured (NaN) there is no bend, rather than a guess."""
    t, poses, sim, q0 = clip
    groups = jt.groups_at(am, q0)
    s = sim.sample(t)
    floor = np.full(len(groups.joints), 1e-9)
    c4, u4, c5, u5 = ms.push_bend(am, groups, t, sim.separation_time, 0.1, s.q, s.v, floor, s.travel)
    x, w = np.polynomial.legendre.leggauss(8)
    tau = (x - 1.0) * 0.05
    h = 1e-6
    both = sim.sample(np.concatenate([sim.separation_time + tau - h, sim.separation_time + tau + h]))
    acc = (both.v[len(tau):, 1] - both.v[:len(tau), 1]) / (2 * h)
    a3, a2, _, _ = np.polyfit(tau, acc, 3, w=np.sqrt(w))
    assert c4 == pytest.approx(a2 / 12, rel=1e-5) and c5 == pytest.approx(a3 / 20, rel=1e-5)
    assert u4 == pytest.approx(ms.BEND_MODEL_REL * abs(c4)) and u5 == pytest.approx(ms.BEND_MODEL_REL * abs(c5))
    q = s.q.copy()
    q[int(np.argmin(np.abs(t - sim.separation_time)))] = np.nan
    assert ms.push_bend(am, groups, t, sim.separation_time, 0.1, q, s.v, floor, s.travel) is None


def _slow_error(t, sd_rad, seed, corr_s=0.003):
    """A tracker's slow heading error during the push: white noise under a Gaussian of
    ``corr_s`` (s), scaled to ``sd_rad`` rms (what H.264 does to two moving markers); before
    the push one draw of it, shared by every frame at rest."""
    rng = np.random.default_rng(seed)
    dt = float(t[1] - t[0])
    k = np.arange(-4 * corr_s, 4 * corr_s + dt / 2, dt)
    kernel = np.exp(-0.5 * (k / corr_s) ** 2)
    e = np.convolve(rng.normal(0, 1, len(t) + len(k) - 1), kernel, mode="valid")
    e *= sd_rad / e.std()
    return np.where(t < 0, rng.normal(0, sd_rad), e)


@pytest.mark.slow  # 40 analyses (4 s): the fast suite keeps the creep test of the same reading
def test_a_joint_held_through_separation_is_read_off_a_line(clip, am, monkeypatch):
    """Joint 6, held throughout at attitude 1, under a slow heading error of 0.03 deg rms on
    its last link (correlated over 3 ms, an error of the size H.264 leaves on two moving
    markers), 20 draws: joints 2 and 4, which slip, are never found held through separation;
    joint 6 is in 16 draws or more (18 here), and there its change read off the straight line
    over the held stretch is within 2u of the simulation's in every draw, with less than 0.4 of
    the rms error of the local fit at separation (held_change returning none: 7 and 25 mdeg)."""
    t, poses, sim, q0 = clip
    truth = sim.characteristics.joint_change_at_separation[6]

    def errors():
        out = []
        for seed in range(20):
            bad = _noisy(poses, 100 + seed)
            bad[:, -1, 2] += _slow_error(t, math.radians(0.03), seed)
            m = ms.analyse(t, bad, am, q0, push_clock=True)
            assert set(m.extra["held_through"]) <= {6}  # joints 2 and 4 slip
            out.append((m.characteristics.joint_change_at_separation[6] - truth,
                        m.uncertainty["joint_change_at_separation"][6], 6 in m.extra["held_through"]))
        return np.array(out)

    line = errors()
    monkeypatch.setattr(ms, "held_change", lambda *a, **k: None)
    local = errors()
    held = line[:, 2] > 0
    assert held.sum() >= 16 and not local[:, 2].any()
    assert np.all(np.abs(line[held, 0]) < 2 * line[held, 1])
    assert np.sqrt(np.mean(line[held, 0] ** 2)) < 0.4 * np.sqrt(np.mean(local[held, 0] ** 2))


def test_a_creep_within_the_held_span_is_held_in_the_line_s_uncertainty(clip, am):
    """Joint 6 creeping by 0.04 deg from 0.20 to 0.25 s, then held again: within the held span,
    so the joint is found held through separation, and the straight line over the whole stretch
    reads the creep short (by 11 mdeg here); its uncertainty (the change with the stretch ended
    just after separation, the residuals' slow part) holds that: the change is off the
    simulation's by the creep (its sign as the joint's axis points) to within 2u."""
    t, poses, sim, q0 = clip
    bad = _noisy(poses, 7)
    bad[:, -1, 2] += math.radians(0.04) * np.clip((t - 0.20) / 0.05, 0.0, 1.0)
    m = ms.analyse(t, bad, am, q0, push_clock=True)
    read = abs(m.characteristics.joint_change_at_separation[6] - sim.characteristics.joint_change_at_separation[6])
    assert 6 in m.extra["held_through"]
    assert math.radians(0.005) < abs(read - math.radians(0.04)) < 2 * m.uncertainty["joint_change_at_separation"][6]


def test_the_held_reading_weighs_in_by_how_long_the_joint_is_seen_held():
    """A joint's change (rad) held at zero under white noise until it slips at ``t_slip``: the
    straight line's weight against the local fit grows from 0 (held until separation) to 1
    (held through separation plus the half window), so moving where the joint leaves the held
    span by a few ms moves the weight by a few hundredths, not from the local fit to the line."""
    t = np.arange(-0.03, 0.6, 0.001)
    rng = np.random.default_rng(4)
    t0, t_sep, half = 0.0, 0.27, 0.05

    def change(t_slip):
        c = rng.normal(0, math.radians(0.005), len(t))
        return c + np.where(t > t_slip, math.radians(2.0) * (t - t_slip), 0.0)

    slips = (0.24, 0.25, 0.26, 0.27, 0.28, 0.29, 0.40)
    got = [ms.held_change(t, change(t_slip), t0, t_sep, half) for t_slip in slips]
    assert got[0] is None  # it leaves the held span before separation
    w = np.array([g[3] for g in got[1:]])
    assert np.all(np.diff(w) > 0) and 0.0 < w[0] and w[-1] == 1.0
    assert np.max(np.diff(w[:-1])) < 0.25  # 10 ms later: a fifth of the weight more (5 ms: 0 or 1 before)


def test_a_held_joint_s_span_follows_the_tracker_s_slow_error_on_it():
    """A joint's change (rad) held at zero under a slow error of 0.06 deg (a 150 ms wave, as
    pixel locking on a far link's small markers leaves it) and white noise: smoothed, it leaves
    the fixed held span before separation, so held_change reads nothing; with the span widened
    to HELD_SPAN_SLOW times its readings' scatter it is held through separation, and the line's
    change is within 2u of zero. A joint that slips (2 deg/s from 0.1 s) still is not held, and
    a small scatter leaves the fixed span as it was."""
    t = np.arange(-0.03, 0.6, 0.001)
    rng = np.random.default_rng(5)
    t0, t_sep, half = 0.0, 0.27, 0.05
    wave = math.radians(0.06) * np.sin(2 * np.pi * t / 0.15 + 0.5)
    change = np.where(t > 0, wave, 0.0) + rng.normal(0, math.radians(0.01), len(t))
    scatter = ev.held_scatter(t, change, 0.0, 0.015, 0.6, half)
    assert ms.HELD_SPAN < ms.held_span(scatter) == pytest.approx(ms.HELD_SPAN_SLOW * scatter)
    assert ms.held_change(t, change, t0, t_sep, half) is None
    value, unc, t_end, weight = ms.held_change(t, change, t0, t_sep, half, span=ms.held_span(scatter))
    assert abs(value) < 2 * unc and weight == 1.0 and t_end > t_sep + half
    slip = change + np.where(t > 0.1, math.radians(2.0) * (t - 0.1), 0.0)
    assert ms.held_change(t, slip, t0, t_sep, half, span=ms.held_span(scatter)) is None
    assert ms.held_span(0.1 * ms.HELD_SPAN) == ms.HELD_SPAN
