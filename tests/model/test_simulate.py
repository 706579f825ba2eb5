"""Physics checks of the multibody ejection simulation (pipeline.model.simulate).

Every check is an identity of mechanics (energy, momentum, a rigid mass on a spring, the
stick/slip law) or a consistency check of the sampled motion; none compares with a stored
output. Tolerances are stated in each test.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import trapezoid

from pipeline.errors import PipelineError
from pipeline.model import dynamics
from pipeline.model.data import Friction, load_manipulator
from pipeline.model.simulate import FLIGHT, RAIL, simulate

PLANAR3 = Path(__file__).parents[1] / "data" / "planar3.toml"
NAMES = [f"attitude{i}" for i in range(1, 6)]
T_MAX = 10.0  # s; attitudes 1 and 2 settle just after 5 s


@pytest.fixture(scope="module")
def am_free(arm):
    return dynamics.build(arm.without_friction())


@pytest.fixture(scope="module")
def sims(am, attitudes):
    """The five paper attitudes with the file's friction."""
    return {n: simulate(am, attitudes[n].q, t_max=T_MAX) for n in NAMES}


@pytest.fixture(scope="module")
def sims_free(am_free, attitudes):
    """The five paper attitudes without friction (short flight: nothing ever sticks)."""
    return {n: simulate(am_free, attitudes[n].q, t_max=1.0) for n in NAMES}


def _energy(am, s, k):
    """Kinetic + spring energy (J) at every sample: T + (1/2) k (l - s)^2, k = springs k."""
    l = am.arm.esd.compression
    return np.array([dynamics.kinetic_energy(am, q, v) for q, v in zip(s.q, s.v)]) \
        + 0.5 * k * np.maximum(l - s.travel, 0.0) ** 2


def _momenta(am, s):
    cs = [dynamics.centroidal(am, q, v) for q, v in zip(s.q, s.v)]
    return (np.array([c.com_velocity for c in cs]), np.array([c.angular_momentum for c in cs]),
            np.array([c.inertia for c in cs]))


# --------------------------------------------------------------------------------------------
# frictionless identities


@pytest.mark.parametrize("name", NAMES)
def test_frictionless_energy_conserved_on_rail(am_free, sims_free, name):
    """Rail phase without friction: T + (1/2)(2k)(l - s)^2 = (1/2)(2k) l^2 to 1e-6 relative."""
    sim = sims_free[name]
    k = am_free.arm.esd.rail_stiffness
    e0 = 0.5 * k * am_free.arm.esd.compression ** 2
    t_r = sim.characteristics.ejection_time
    s = sim.sample(np.linspace(0.0, t_r, 201))
    e = _energy(am_free, s, k)
    assert np.max(np.abs(e - e0)) <= 1e-6 * e0
    # every plane joint moved (no friction holds anything), the rail held x and yaw exactly
    assert not sim.segments[0].mode.stuck
    assert np.all(s.q[:, dynamics.IX] == 0.0) and np.all(s.q[:, dynamics.IYAW] == 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_frictionless_momentum_conserved_in_flight(am_free, sims_free, name):
    """Free flight: centre-of-mass velocity and angular momentum about it constant to 1e-6
    relative; energy stays (1/2)(2k) l^2 to 1e-6 relative."""
    sim = sims_free[name]
    t_r = sim.characteristics.ejection_time
    s = sim.sample(np.linspace(t_r, sim.t_end, 201))
    vc, L, _ = _momenta(am_free, s)
    assert np.max(np.linalg.norm(vc - vc[0], axis=1)) <= 1e-6 * np.linalg.norm(vc[0])
    assert abs(L[0]) > 1e-3  # a real rotation, so the relative check means something
    assert np.max(np.abs(L - L[0])) <= 1e-6 * abs(L[0])
    k = am_free.arm.esd.rail_stiffness
    e0 = 0.5 * k * am_free.arm.esd.compression ** 2
    assert np.max(np.abs(_energy(am_free, s, k) - e0)) <= 1e-6 * e0
    # the joints keep moving relative to each other (nothing sticks without friction)
    assert sim.characteristics.stable_time is None


def test_frictionless_linear_momentum_is_the_spring_impulse(am_free, sims_free):
    """Total mass times centre-of-mass velocity along the rail = integral of F dt over the
    stroke (trapezoid on 4001 samples, 1e-6 relative)."""
    for sim in sims_free.values():
        t_r = sim.characteristics.ejection_time
        t = np.linspace(0.0, t_r, 4001)
        s = sim.sample(t)
        impulse = trapezoid(s.force, t)
        c = dynamics.centroidal(am_free, s.q[-1], s.v[-1])
        p = am_free.arm.total_mass * c.com_velocity
        assert abs(p[1] - impulse) <= 1e-6 * impulse  # (x momentum comes from the rail reaction)


# --------------------------------------------------------------------------------------------
# all joints locked: a rigid mass on the spring pair


@pytest.mark.parametrize("name", NAMES)
def test_locked_arm_is_a_mass_on_a_spring(arm, attitudes, name):
    """Static friction too large to break: t_r = pi/2 sqrt(M/(2k)), v = l sqrt(2k/M) (1e-6
    relative), stable at separation, no joint change, no rotation."""
    locked = dataclasses.replace(arm, friction=Friction(1e9, 0.0, 0.0, 0.0))
    am = dynamics.build(locked)
    sim = simulate(am, attitudes[name].q)
    c = sim.characteristics
    M, k, l = arm.total_mass, arm.esd.rail_stiffness, arm.esd.compression
    assert c.ejection_time == pytest.approx(math.pi / 2 * math.sqrt(M / k), rel=1e-6)
    assert c.ejection_velocity == pytest.approx(l * math.sqrt(k / M), rel=1e-6)
    assert c.stable_velocity == pytest.approx(l * math.sqrt(k / M), rel=1e-6)
    assert c.stable_time == c.ejection_time
    assert all(v == 0.0 for v in c.joint_change_at_separation.values())
    assert all(v == 0.0 for v in c.joint_change_at_stable.values())
    assert abs(c.angular_velocity) <= 1e-9


# --------------------------------------------------------------------------------------------
# with friction


def test_initial_stick_set_matches_dynamics(am, attitudes, sims):
    """The joints held at t = 0 are those of dynamics.stuck_at_start with F = 2k l."""
    arm = am.arm
    for n in NAMES:
        expected = dynamics.stuck_at_start(am, attitudes[n].q, arm.plane_joints,
                                           arm.esd.force(0.0), arm.friction.static)
        assert sims[n].segments[0].mode.stuck == frozenset(expected)
        assert sims[n].segments[0].mode.phase == RAIL


@pytest.mark.parametrize("name", NAMES)
def test_stable_reached_and_joints_stay_stuck(am, sims, name):
    """Within t_max every plane joint sticks; afterwards (sampled to t_s + 3 s) joints keep
    q(t_s) exactly and the arm turns at the reported rate: yaw rate = omega = L / I (1e-9
    relative), centre-of-mass speed = stable_velocity (1e-9 relative)."""
    sim = sims[name]
    c = sim.characteristics
    assert c.stable_time is not None and c.ejection_time < c.stable_time <= T_MAX
    s = sim.sample(np.linspace(c.stable_time, c.stable_time + 3.0, 301))
    joints = slice(dynamics.N_BASE, None)
    assert np.all(s.q[:, joints] == s.q[0, joints])
    assert np.all(s.v[:, joints] == 0.0)
    for j, dq in c.joint_change_at_stable.items():
        assert s.q[0, am.joint_index(j)] - sim.q0[j - 1] == pytest.approx(dq, abs=1e-12)
    vc, L, inertia = _momenta(am, s)
    assert np.allclose(s.v[:, dynamics.IYAW], c.angular_velocity, rtol=1e-9, atol=0)
    assert np.allclose(L / inertia, c.angular_velocity, rtol=1e-9, atol=0)
    assert np.allclose(np.linalg.norm(vc, axis=1), c.stable_velocity, rtol=1e-9, atol=0)


@pytest.mark.parametrize("name", NAMES)
def test_friction_only_dissipates_and_momentum_is_conserved(am, sims, name):
    """With friction: in flight the centre-of-mass velocity and the angular momentum stay
    constant (internal torques; 1e-6 relative), the kinetic energy never rises (1e-9 J slack),
    and it ends below the spring energy (1/2)(2k) l^2."""
    sim = sims[name]
    c = sim.characteristics
    s = sim.sample(np.linspace(c.ejection_time, c.stable_time + 0.5, 1001))
    vc, L, _ = _momenta(am, s)
    assert np.max(np.linalg.norm(vc - vc[0], axis=1)) <= 1e-6 * np.linalg.norm(vc[0])
    assert np.max(np.abs(L - L[0])) <= 1e-6 * abs(L[0])
    T = np.array([dynamics.kinetic_energy(am, q, v) for q, v in zip(s.q, s.v)])
    assert np.all(np.diff(T) <= 1e-9)
    k, l = am.arm.esd.rail_stiffness, am.arm.esd.compression
    assert T[-1] < T[0] <= 0.5 * k * l * l


@pytest.mark.parametrize("name", NAMES)
def test_sliding_joints_obey_the_friction_law(am, sims, name):
    """In every mode: stuck joints' holding torque is within static friction (checked at 21
    points per mode, 1e-9 relative slack), sliding joints move in their mode's direction."""
    from pipeline.model.simulate import _solve

    sim = sims[name]
    static = am.arm.friction.static
    data = am.model.createData()
    nv = am.nv
    for seg in sim.segments:
        for t in np.linspace(seg.t0, seg.t1, 21):
            y = seg.dense(t)
            _, hold = _solve(am, data, seg.mode, y[:nv], y[nv:])
            assert all(abs(h) <= static * (1 + 1e-9) for h in hold.values())
            for j, sgn in seg.mode.signs:
                assert sgn * y[nv + am.joint_index(j)] >= -1e-9
            for j in seg.mode.stuck:
                assert y[nv + am.joint_index(j)] == 0.0


# --------------------------------------------------------------------------------------------
# sampling


@pytest.mark.parametrize("name", ["attitude3", "attitude5"])
def test_sampled_velocity_is_derivative_of_position(sims, name):
    """Central differences (h = 1e-5 s) of sampled q equal sampled v to 1e-6 (m/s, rad/s),
    across the rail, the flight and the rigid continuation; times within 2h of an event
    (where the acceleration jumps) are skipped."""
    sim = sims[name]
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0.0, sim.t_end + 2.0, 400))
    events = np.array([te for te, _ in sim.events])
    h = 1e-5
    t = t[np.min(np.abs(t[:, None] - events[None, :]), axis=1) > 2 * h]
    fd = (sim.sample(t + h).q - sim.sample(t - h).q) / (2 * h)
    assert np.max(np.abs(fd - sim.sample(t).v)) <= 1e-6


def test_sample_consistent_with_events(am, sims):
    """Separation: travel = l (1e-9 m) and force 2k(l - s) > 0 just before, 0 at and after.
    A joint reported to stick at t has zero rate from t until its next slip. Times before 0 give
    the rest attitude; unsorted input gives the same rows; the end of the simulated span joins
    the rigid continuation continuously (1e-9); the base pose is bodies[:, 0]."""
    esd = am.arm.esd
    for sim in sims.values():
        t_r = sim.characteristics.ejection_time
        s = sim.sample(np.array([t_r - 1e-3, t_r, t_r + 1e-3]))
        assert s.travel[1] == pytest.approx(esd.compression, abs=1e-9)
        assert s.force[0] == pytest.approx(esd.rail_stiffness * (esd.compression - s.travel[0]))
        assert s.force[0] > 0 and s.force[1] == pytest.approx(0, abs=1e-6) and s.force[2] == 0
        texts = [txt for _, txt in sim.events]
        assert any(txt.startswith("separation") for txt in texts)
        for i, (te, txt) in enumerate(sim.events):
            if txt.endswith("sticks"):
                j = int(txt.split()[1])
                later = [t2 for t2, x in sim.events[i + 1:] if x.startswith(f"joint {j} ")]
                t_next = later[0] if later else sim.t_end + 1.0
                ts = np.linspace(te, t_next, 50)
                assert np.all(sim.sample(ts).v[:, am.joint_index(j)] == 0.0)
        rest = sim.sample(np.array([-1.0, 0.0]))
        assert np.all(rest.q[:, dynamics.N_BASE:] == sim.q0) and np.all(rest.v == 0.0)
        assert np.all(rest.q[:, :dynamics.N_BASE] == 0.0)
        t = np.array([2.0, -0.5, 0.1, sim.t_end + 1.0, t_r])
        order = np.argsort(t)
        a, b = sim.sample(t), sim.sample(t[order])
        assert np.array_equal(a.q[order], b.q) and np.array_equal(a.bodies[order], b.bodies)
        edge = sim.sample(np.array([sim.t_end, sim.t_end + 1e-12]))
        assert np.allclose(edge.q[0], edge.q[1], atol=1e-9, rtol=0)
        assert np.allclose(edge.v[0], edge.v[1], atol=1e-9, rtol=0)
        s = sim.sample(np.linspace(0.0, sim.t_end + 1.0, 57))
        assert np.allclose(s.bodies[:, 0, :2], s.q[:, [dynamics.IX, dynamics.IZ]], atol=1e-12)
        wrapped = np.angle(np.exp(1j * (s.bodies[:, 0, 2] - s.q[:, dynamics.IYAW])))
        assert np.allclose(wrapped, 0.0, atol=1e-12)


def test_characteristics_agree_with_samples(am, sims):
    """The characteristics are the sampled motion at t_r and t_s (1e-9)."""
    for sim in sims.values():
        c = sim.characteristics
        s = sim.sample(np.array([c.ejection_time, c.stable_time]))
        assert s.v[0, dynamics.IZ] == pytest.approx(c.ejection_velocity, rel=1e-9)
        for j in am.arm.plane_joints:
            i = am.joint_index(j)
            assert s.q[0, i] - sim.q0[j - 1] == pytest.approx(c.joint_change_at_separation[j], abs=1e-9)
            assert s.q[1, i] - sim.q0[j - 1] == pytest.approx(c.joint_change_at_stable[j], abs=1e-9)
        assert c.stable_time == pytest.approx(sim.t_end)
        assert [te for te, _ in sim.events] == sorted(te for te, _ in sim.events)


def test_non_planar_attitude_is_refused(am, attitudes):
    q = list(attitudes["attitude3"].q)
    q[0] = math.radians(30.0)  # joint 1 tilts joints 2, 4, 6 out of the vertical
    with pytest.raises(PipelineError, match="not planar"):
        simulate(am, q)


# --------------------------------------------------------------------------------------------
# a second, small arm


@pytest.fixture(scope="module")
def planar3():
    return load_manipulator(PLANAR3)


def test_planar3_runs_to_stable_with_conserved_momentum(planar3):
    """The 3R test arm: stable reached, flight momentum conserved (1e-6 relative)."""
    am3 = dynamics.build(planar3)
    q = np.radians([30.0, -45.0, 60.0])
    sim = simulate(am3, q, t_max=T_MAX)
    c = sim.characteristics
    assert c.stable_time is not None
    assert set(c.joint_change_at_separation) == {1, 2, 3}
    s = sim.sample(np.linspace(c.ejection_time, c.stable_time + 1.0, 301))
    vc, L, inertia = _momenta(am3, s)
    assert np.max(np.linalg.norm(vc - vc[0], axis=1)) <= 1e-6 * np.linalg.norm(vc[0])
    assert np.max(np.abs(L - L[0])) <= 1e-6 * max(abs(L[0]), 1e-12)
    assert L[-1] / inertia[-1] == pytest.approx(c.angular_velocity, rel=1e-9, abs=1e-12)


def test_planar3_frictionless_energy(planar3):
    """The 3R test arm without friction: energy conserved on the rail and in flight (1e-6)."""
    am3 = dynamics.build(planar3.without_friction())
    sim = simulate(am3, np.radians([30.0, -45.0, 60.0]), t_max=1.0)
    k = planar3.esd.rail_stiffness
    e0 = 0.5 * k * planar3.esd.compression ** 2
    s = sim.sample(np.linspace(0.0, 1.0, 301))
    assert np.max(np.abs(_energy(am3, s, k) - e0)) <= 1e-6 * e0
    assert sim.segments[-1].mode.phase == FLIGHT


def _rail_acceleration_jump(sim, at: float, h: float = 1e-6):
    """The simulation sampled at ``at`` -2h, -h, +h, +2h (s), and the jump there of the base's
    acceleration along the rail (m/s^2; one-sided differences of the sampled rate)."""
    s = sim.sample(np.array([at - 2 * h, at - h, at + h, at + 2 * h]))
    return s, (s.v[3, 1] - s.v[2, 1]) / h - (s.v[1, 1] - s.v[0, 1]) / h


@pytest.mark.parametrize("name", ["attitude1", "attitude4", "attitude5"])
def test_separation_jump_is_the_simulated_acceleration_jump(am, sims, name):
    """dynamics.separation_jump at the simulated state at separation equals the jump of the
    simulated base acceleration along the rail there (one-sided differences of the sampled
    rate, h = 1e-6 s), to 1e-3 m/s^2; it is not zero (the rail held x and yaw)."""
    sim = sims[name]
    s, sampled = _rail_acceleration_jump(sim, sim.separation_time)
    sliding = [j for j in am.arm.plane_joints if abs(s.v[1, am.joint_index(j)]) > 1e-9]
    model = dynamics.separation_jump(am, s.q[1], s.v[1], sliding)
    assert abs(model - sampled) < 1e-3
    assert abs(model) > 0.05


@pytest.mark.parametrize("name", ["attitude1", "attitude5"])
def test_stick_jump_is_the_simulated_acceleration_jump(am, sims, name):
    """dynamics.stick_jump at the simulated state where a joint sticks (in flight, within 0.1 s
    of separation) equals the jump of the simulated base acceleration along the rail there
    (one-sided differences of the sampled rate, h = 1e-6 s), to 1e-3 m/s^2 and not zero; with
    the joint's friction taken the wrong way it does not."""
    sim = sims[name]
    tr = sim.separation_time
    sticks = [(t, int(d.split()[1])) for t, d in sim.events if d.endswith("sticks") and tr < t < tr + 0.1]
    assert sticks, sim.events
    ts, joint = sticks[0]
    s, sampled = _rail_acceleration_jump(sim, ts)
    i = am.joint_index(joint)
    direction = s.v[0, i]  # the rate it had just before it stopped
    sliding = [j for j in am.arm.plane_joints if j != joint and abs(s.v[1, am.joint_index(j)]) > 1e-9]
    model = dynamics.stick_jump(am, s.q[1], s.v[1], sliding, joint, direction)
    assert abs(model - sampled) < 1e-3
    assert abs(model) > 0.05
    wrong = dynamics.stick_jump(am, s.q[1], s.v[1], sliding, joint, -direction)
    assert abs(wrong - sampled) > 0.05


def _rail_jerk_jump(sim, at: float, near: float = 1e-4, far: float = 2e-3) -> float:
    """The jump (m/s^3) of the simulated base's rail jerk at ``at`` (s): one-sided differences of
    the acceleration (itself a central difference of the sampled rate, 1e-6 s) between ``near``
    and ``far`` (s) either side."""
    def acc(x):
        s = sim.sample(np.array([x - 1e-6, x + 1e-6]))
        return (s.v[1, 1] - s.v[0, 1]) / 2e-6

    return (acc(at + far) - acc(at + near)) / (far - near) - (acc(at - near) - acc(at - far)) / (far - near)


@pytest.mark.parametrize("name", ["attitude1", "attitude5"])
def test_stick_jerk_is_the_simulated_jerk_jump(am, sims, name):
    """dynamics.stick_jerk at the simulated state where joint 2 sticks in flight equals the jump
    of the simulated base's rail jerk there (one-sided differences over 2 ms) to 1.5 % (it is
    1.0 %: the differences' own error), and is not small (-2.9, -3.2 m/s^3)."""
    sim = sims[name]
    tr = sim.separation_time
    ts, joint = next((t, int(d.split()[1])) for t, d in sim.events if d.endswith("sticks") and tr < t < tr + 0.1)
    s = sim.sample(np.array([ts - 1e-6, ts + 1e-6]))
    i = am.joint_index(joint)
    sliding = [j for j in am.arm.plane_joints if j != joint and abs(s.v[1, am.joint_index(j)]) > 1e-9]
    model = dynamics.stick_jerk(am, s.q[1], s.v[1], sliding, joint, s.v[0, i])
    sampled = _rail_jerk_jump(sim, ts)
    assert model == pytest.approx(sampled, rel=0.015)
    assert abs(model) > 1.0


@pytest.mark.parametrize("name", ["attitude1", "attitude4"])
def test_rail_push_is_the_simulated_push(am, sims, name):
    """dynamics.rail_push from the simulated state 1 ms before separation, integrated back over
    the last 0.1 s of the push (no joint sticks or slips there), gives the simulated base's
    rail acceleration to 1e-6 m/s^2 (it is 2e-8; the acceleration falls from about 1.6 to 0.2
    m/s^2 over that stretch)."""
    sim = sims[name]
    at = sim.separation_time - 1e-3
    s = sim.sample(np.array([at]))
    sliding = [j for j in am.arm.plane_joints if abs(s.v[0, am.joint_index(j)]) > 1e-9]
    rel = np.linspace(-0.099, 0.0, 12)
    model = dynamics.rail_push(am, s.q[0], s.v[0], sliding, float(s.travel[0]), rel)
    h = 1e-6
    both = sim.sample(np.concatenate([at + rel - h, at + rel + h]))
    simulated = (both.v[len(rel):, 1] - both.v[:len(rel), 1]) / (2 * h)
    assert np.max(np.abs(model - simulated)) < 1e-6
    assert simulated[0] - simulated[-1] > 0.5
