"""The semi-analytic theory (pipeline.model.theory): closed forms against numerical ODE
solutions, physics identities, and the paper's Table III ejection times as references."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import pipeline.model.dynamics as dy
from pipeline.model import theory as th
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator

PLANAR3 = Path(__file__).parents[1] / "data" / "planar3.toml"

#: Table III, theory column: ejection time (s) per attitude. References, not results.
TABLE_III_EJECTION_TIME = {"attitude1": 0.272, "attitude2": 0.225, "attitude3": 0.228,
                           "attitude4": 0.261, "attitude5": 0.359}


@pytest.fixture(scope="module")
def paper():
    arm = load_manipulator()
    return dy.build(arm), load_attitudes(DEFAULT_ATTITUDES, arm)


@pytest.fixture(scope="module")
def planar():
    return dy.build(load_manipulator(PLANAR3))


PLANAR_Q = np.radians([30.0, -60.0, 45.0])


def _locked(am: dy.ArmModel) -> dy.ArmModel:
    """The same arm with static friction so large that every joint stays stuck."""
    arm = am.arm
    return dy.build(replace(arm, friction=replace(arm.friction, static=1e9)))


# --------------------------------------------------------------------------------------------
# Eqs. 29/30 for one scalar mode


@pytest.mark.parametrize("beta, zeta, gamma, omega, dpsi, t0, t1, theta0, rate0", [
    (2.5, 3.0, 0.4, 6.1, 0.05, 0.06, 0.08, 0.1, -0.3),
    (0.3, -1.7, -0.2, 4.4, -0.02, 0.20, 0.22, -1.2, 0.8),
    (40.0, 5.0, 1.0, 5.8, 0.0, 0.0, 0.02, 0.0, 0.0),
    (0.0, 2.0, 0.5, 5.0, 0.1, 0.1, 0.3, 0.2, 0.1),      # no damping: the beta -> 0 limit
    (1e-4, 2.0, 0.5, 5.0, 0.1, 0.1, 0.3, 0.2, 0.1),     # nearly undamped
    (0.8, 0.0, 0.6, 0.0, 0.0, 0.3, 2.3, 0.5, 1.4),      # flight: no rail force
])
def test_mode_response_matches_numerical_solution(beta, zeta, gamma, omega, dpsi, t0, t1,
                                                  theta0, rate0):
    """Eqs. 29/30 against solve_ivp of theta'' + beta theta' = zeta cos(w t) - zeta dpsi - gamma
    (relative 1e-9)."""
    def rhs(t, y):
        return [y[1], zeta * math.cos(omega * t) - zeta * dpsi - gamma - beta * y[1]]

    sol = solve_ivp(rhs, (t0, t1), [theta0, rate0], method="DOP853", rtol=1e-13, atol=1e-15)
    theta, rate = th.mode_response(t1, t0, theta0, rate0, beta, zeta, gamma, omega, dpsi)
    scale_theta = max(abs(sol.y[0, -1]), abs(sol.y[0, -1] - theta0), 1e-3)
    scale_rate = max(abs(sol.y[1, -1]), 1e-3)
    assert abs(theta - sol.y[0, -1]) <= 1e-9 * scale_theta
    assert abs(rate - sol.y[1, -1]) <= 1e-9 * scale_rate


def test_modal_segment_solves_the_coupled_joint_equation(paper):
    """Reading 3: the modal closed form solves A th'' + B th' = -h F/M_zz - tau_c sgn with the
    full (non-diagonal) A, against solve_ivp (relative 1e-8)."""
    am, att = paper
    fr = am.arm.friction
    q = np.array(att["attitude1"].q)
    M = dy.mass_matrix(am, dy.configuration(q))
    system = th.rail_system(am, M, am.arm.plane_joints)
    assert abs(system.A[0, 1]) > 1e-3 * abs(system.A[0, 0])  # genuinely coupled
    K, l = am.arm.esd.rail_stiffness, am.arm.esd.compression
    omega, dpsi, t0, t1 = math.sqrt(K / system.m_eff), 0.03, 0.04, 0.06
    signs = np.array([-1.0, 1.0, -1.0])
    theta0, rate0 = q[[1, 3, 5]], np.array([-0.05, 0.02, -0.01])
    seg = th.rail_segment(system, fr.damping, fr.coulomb, signs, theta0, rate0, t0, omega, dpsi,
                          K * l)

    def rhs(t, y):
        n = len(theta0)
        force = K * l * (math.cos(omega * t) - dpsi)
        r = -system.h * force / system.mzz - fr.coulomb * signs - fr.damping * y[n:]
        return np.concatenate([y[n:], np.linalg.solve(system.A, r)])

    sol = solve_ivp(rhs, (t0, t1), np.concatenate([theta0, rate0]), method="DOP853",
                    rtol=1e-13, atol=1e-15)
    theta, rate = (a[0] for a in seg.at(t1))
    np.testing.assert_allclose(theta - theta0, sol.y[:3, -1] - theta0, rtol=1e-8, atol=1e-13)
    np.testing.assert_allclose(rate, sol.y[3:, -1], rtol=1e-8, atol=1e-12)


# --------------------------------------------------------------------------------------------
# identities of the whole method


@pytest.mark.parametrize("which", ["paper", "planar"])
def test_all_joints_locked_is_a_quarter_period(which, paper, planar):
    """All joints stuck: constant mass M, so the stepwise method is exact: t_r = pi/2 sqrt(M/2k),
    v = l sqrt(2k/M) (relative 1e-9); a translating rigid body has no angular velocity, and the
    energy reading (1/2)(2k) l^2 = (1/2) M v_s^2 gives v_s = v(t_r) (relative 1e-9)."""
    am = _locked(paper[0] if which == "paper" else planar)
    q = np.array(paper[1]["attitude1"].q) if which == "paper" else PLANAR_Q
    res = th.predict(am, q)
    c = res.characteristics
    M, K, l = am.arm.total_mass, am.arm.esd.rail_stiffness, am.arm.esd.compression
    assert c.ejection_time == pytest.approx(math.pi / 2 * math.sqrt(M / K), rel=1e-9)
    assert c.ejection_velocity == pytest.approx(l * math.sqrt(K / M), rel=1e-9)
    assert c.stable_velocity == pytest.approx(c.ejection_velocity, rel=1e-9)
    assert abs(c.angular_velocity) < 1e-9
    assert c.stable_time == pytest.approx(c.ejection_time, abs=1e-15)
    assert all(v == 0.0 for v in c.joint_change_at_separation.values())
    assert all(v == 0.0 for v in c.joint_change_at_stable.values())


@pytest.mark.parametrize("frictionless", [True, False])
def test_rail_step_conserves_generalized_momentum(paper, frictionless):
    """Reading 4: Eq. 37's velocity update with the joint closed form satisfies
    M_zz dv + h^T dth' = int F dt over a step, with and without friction (friction is internal)
    (relative 1e-9)."""
    am, att = paper
    fr = am.arm.friction
    if frictionless:
        fr = replace(fr, static=0.0, coulomb=0.0, damping=0.0)
    q = np.array(att["attitude3"].q)
    M = dy.mass_matrix(am, dy.configuration(q))
    system = th.rail_system(am, M, am.arm.plane_joints)
    K, l = am.arm.esd.rail_stiffness, am.arm.esd.compression
    omega, dpsi, t0, t1 = math.sqrt(K / system.m_eff), -0.02, 0.10, 0.12
    signs = np.array([-1.0, -1.0, 1.0])
    theta0, rate0 = q[[1, 3, 5]], np.array([-0.2, -0.3, 0.05])
    seg = th.rail_segment(system, fr.damping, fr.coulomb, signs, theta0, rate0, t0, omega, dpsi,
                          K * l)
    theta1, rate1 = (a[0] for a in seg.at(t1))
    impulse = th.rail_impulse(t0, t1, omega, dpsi, K, l)
    dv = th.rail_velocity_change(system, fr.damping, fr.coulomb, signs, impulse, t1 - t0,
                                 theta1 - theta0)
    momentum = system.mzz * dv + system.h @ (rate1 - rate0)
    assert momentum == pytest.approx(impulse, rel=1e-9)
    assert system.m_eff == pytest.approx(dy.effective_mass(am, q, am.arm.plane_joints), rel=1e-12)


def test_frictionless_prediction_keeps_momentum_step_by_step(paper):
    """Frictionless arm, every plane joint free: over each 0.02 s step the recorded base
    velocity and joint rates obey M_zz dv + h^T dth' = int F dt with the Eq. 20d force, omega_j
    from the effective mass at the step's attitude and dpsi keeping F continuous
    (relative 1e-9 of the total impulse)."""
    am, att = paper
    am = dy.build(am.arm.without_friction())
    res = th.predict(am, att["attitude2"].q)
    t_r = res.characteristics.ejection_time
    K, l = am.arm.esd.rail_stiffness, am.arm.esd.compression
    inside = res.t <= t_r + 1e-15
    t, v, joints, rates = res.t[inside], res.base_velocity[inside], res.joints[inside], res.joint_rates[inside]
    assert np.allclose(np.diff(t)[:-1], 0.02, rtol=0, atol=1e-12)  # no stick/slip events
    q = np.array(att["attitude2"].q)
    plane_pos = [j - 1 for j in am.arm.plane_joints]
    dpsi, omega_prev, total = 0.0, None, 0.0
    residuals = []
    for j in range(len(t) - 1):
        q[plane_pos] = joints[j]
        omega = math.sqrt(K / dy.effective_mass(am, q, am.arm.plane_joints))
        if omega_prev is not None:
            dpsi += math.cos(omega * t[j]) - math.cos(omega_prev * t[j])
        impulse = th.rail_impulse(t[j], t[j + 1], omega, dpsi, K, l)
        M = dy.mass_matrix(am, dy.configuration(q))
        h = M[dy.IZ, [am.joint_index(k) for k in am.arm.plane_joints]]
        residuals.append(M[dy.IZ, dy.IZ] * (v[j + 1] - v[j]) + h @ (rates[j + 1] - rates[j]) - impulse)
        total += impulse
        omega_prev = omega
    assert np.max(np.abs(residuals)) <= 1e-9 * total
    # the spring released in full: the last step ends at t_r
    assert t[-1] == pytest.approx(t_r, abs=1e-15)


def test_start_locks_the_joints_static_friction_holds(paper):
    """Reading 1: during the first step the joints stuck_at_start holds do not move; the others
    move in the direction of their frictionless first acceleration."""
    am, att = paper
    arm = am.arm
    for name, a in att.items():
        held = dy.stuck_at_start(am, a.q, arm.plane_joints, arm.esd.force(0.0), arm.friction.static)
        res = th.predict(am, a.q)
        free = [j for j in arm.plane_joints if j not in held]
        tau = np.zeros(am.nv)
        tau[dy.IZ] = arm.esd.force(0.0)
        acc, _ = dy.accelerations(dy.mass_matrix(am, dy.configuration(a.q)), np.zeros(am.nv), tau,
                                  dy.rail_dofs(am, free), [am.joint_index(j) for j in held])
        step1 = int(np.argmin(np.abs(res.t - 0.02)))
        for col, j in enumerate(arm.plane_joints):
            if j in held:
                assert res.joint_rates[step1, col] == 0.0, (name, j)
            else:
                assert np.sign(res.joint_rates[step1, col]) == np.sign(acc[1 + free.index(j)]), (name, j)


def test_stopped_joints_stay_stuck_and_stable_time_is_the_last_stop(paper):
    """Readings 1 and 5: once a joint has stopped in flight and friction holds it, its rate stays
    exactly zero; t_s is the instant the last joint stopped; the change at stable is
    q(t_s) - q(0)."""
    am, att = paper
    checked = 0
    for name, a in att.items():
        res = th.predict(am, a.q)
        c = res.characteristics
        if c.stable_time is None:
            assert np.any(res.joint_rates[-1] != 0.0), name
            continue
        after = res.t >= c.stable_time
        assert np.all(res.joint_rates[after] == 0.0), name
        before = (res.t < c.stable_time) & (res.t > c.ejection_time)
        assert np.any(res.joint_rates[before] != 0.0), name
        q0 = np.array(a.q)[[j - 1 for j in am.arm.plane_joints]]
        k = int(np.argmin(np.abs(res.t - c.stable_time)))
        for col, j in enumerate(am.arm.plane_joints):
            assert c.joint_change_at_stable[j] == pytest.approx(res.joints[k, col] - q0[col], abs=1e-15)
        checked += 1
    assert checked >= 3


def test_break_free_threshold_and_direction(planar):
    """Reading 1: a held joint breaks free only when its holding torque exceeds static friction,
    and then slides the way it accelerates once free, against Coulomb friction."""
    am = planar
    plane = am.arm.plane_joints
    M = dy.mass_matrix(am, dy.configuration(PLANAR_Q))
    force = am.arm.esd.force(0.0)
    held = np.zeros(len(plane), bool)
    zeros = np.zeros(len(plane))
    need = th._holding_torques(am, M, [dy.IZ], force, plane, held, zeros, zeros)
    worst = int(np.argmax(np.abs(need)))
    limit = float(np.abs(need[worst]))
    for static, released in ((limit * (1 + 1e-9), False), (limit * (1 - 1e-6), True)):
        fr = replace(am.arm.friction, static=static, coulomb=0.5 * limit)
        model = dy.build(replace(am.arm, friction=fr))
        sliding, signs = th.settle(model, M, [dy.IZ], force, plane, held, zeros, zeros)
        assert sliding[worst] == released
        if released:
            assert sliding.sum() == 1
            tau = np.zeros(am.nv)
            tau[dy.IZ] = force
            i = am.joint_index(plane[worst])
            tau[i] = -fr.coulomb * signs[worst]
            acc, _ = dy.accelerations(M, np.zeros(am.nv), tau, [dy.IZ, i],
                                      [am.joint_index(j) for j in plane if j != plane[worst]])
            assert signs[worst] != 0 and np.sign(acc[1]) == signs[worst]


def test_single_joint_flight_stop_time_is_eq_34(planar):
    """Reading 5: one joint sliding in flight stops at t_r + (1/beta) ln((th' beta + gamma)/gamma)
    (Eq. 34) with beta = B / A0, gamma = tau_c / A0 (relative 1e-9)."""
    am = planar
    fr = am.arm.friction
    M = dy.mass_matrix(am, dy.configuration(PLANAR_Q))
    system = th.flight_system(am, M, [2])
    md = th.modes(system.A, fr.damping)
    rate0, t_r = 0.7, 0.15
    seg = th.segment(t_r, md, [PLANAR_Q[1]], [rate0], [0.0], [fr.coulomb], 0.0, 0.0, 0.0)
    t_stop, k = th.first_stop(seg, t_r, t_r + 3.0, np.array([1.0]), 600)
    a0 = float(system.A[0, 0])
    beta, gamma = fr.damping / a0, fr.coulomb / a0
    assert k == 0
    assert t_stop == pytest.approx(t_r + math.log((rate0 * beta + gamma) / gamma) / beta, rel=1e-9)


def test_flight_base_velocity_keeps_momentum(paper):
    """Reading 5: in flight the base velocity change C dth' leaves the whole arm's linear
    momentum and its angular momentum about the centre of mass unchanged (pinocchio's ccrba,
    independent of the crba blocks used; absolute 1e-9), and predict's recorded base z velocity
    between stops follows it (absolute 1e-12 m/s)."""
    am, att = paper
    a = att["attitude1"]
    res = th.predict(am, a.q)
    c = res.characteristics
    q_r = np.array(a.q, float)
    plane = am.arm.plane_joints
    k_r = int(np.argmin(np.abs(res.t - c.ejection_time)))
    q_r[[j - 1 for j in plane]] = res.joints[k_r]
    M = dy.mass_matrix(am, dy.configuration(q_r))
    sliding = [j for col, j in enumerate(plane) if res.joint_rates[k_r, col] != 0.0]
    system = th.flight_system(am, M, sliding)
    du = np.linspace(0.1, 0.3, len(sliding))
    v = np.zeros(am.nv)
    v[:3] = system.C @ du
    v[[am.joint_index(j) for j in sliding]] = du
    cen = dy.centroidal(am, dy.configuration(q_r), v)
    assert np.max(np.abs(cen.com_velocity)) < 1e-9 and abs(cen.angular_momentum) < 1e-9
    # a sample inside the first flight stage, and the first stop that ends it
    cols = [plane.index(j) for j in sliding]
    stops = [k for k in range(k_r + 1, len(res.t)) if np.any(res.joint_rates[k, cols] == 0.0)]
    assert stops
    for k1 in (k_r + 1, stops[0]):
        dv = system.C[1] @ (res.joint_rates[k1, cols] - res.joint_rates[k_r, cols])
        assert res.base_velocity[k1] - res.base_velocity[k_r] == pytest.approx(dv, abs=1e-12)
        assert abs(dv) > 1e-6


def test_mirrored_attitude_mirrors_the_prediction(planar):
    """A planar arm symmetric about the rail line: negating every joint angle gives the same
    t_r and v(t_r) and opposite joint changes and angular velocity (relative 1e-9)."""
    arm = planar.arm
    sym = replace(arm, joints=(replace(arm.joints[0], a_prev=0.0),) + arm.joints[1:])
    am = dy.build(sym)
    q = np.radians([60.0, -30.0, -20.0])
    a, b = th.predict(am, q).characteristics, th.predict(am, -q).characteristics
    assert abs(a.angular_velocity) > 1e-3
    assert b.ejection_time == pytest.approx(a.ejection_time, rel=1e-9)
    assert b.ejection_velocity == pytest.approx(a.ejection_velocity, rel=1e-9)
    assert b.angular_velocity == pytest.approx(-a.angular_velocity, rel=1e-9)
    for j in arm.plane_joints:
        assert b.joint_change_at_separation[j] == pytest.approx(-a.joint_change_at_separation[j],
                                                                rel=1e-9, abs=1e-15)


def test_stable_velocity_energy_balance(paper):
    """Reading 7: (1/2) M v_s^2 + (1/2) I w_s^2 <= (1/2)(2k) l^2, with equality when friction
    is switched off (relative 1e-9); with friction the joints dissipate energy."""
    am, att = paper
    free_am = dy.build(am.arm.without_friction())
    q = att["attitude4"].q
    K, l, M = am.arm.esd.rail_stiffness, am.arm.esd.compression, am.arm.total_mass
    for model, lossless in ((free_am, True), (am, False)):
        res = th.predict(model, q)
        c = res.characteristics
        q_end = np.array(q, float)
        q_end[[j - 1 for j in am.arm.plane_joints]] = res.joints[-1]
        inertia = dy.centroidal(model, dy.configuration(q_end), np.zeros(model.nv)).inertia
        energy = 0.5 * M * c.stable_velocity**2 + 0.5 * inertia * c.angular_velocity**2
        if lossless:
            assert energy == pytest.approx(0.5 * K * l**2, rel=1e-9)
        else:
            assert energy < 0.99 * 0.5 * K * l**2


# --------------------------------------------------------------------------------------------
# the paper's references and the second arm


@pytest.mark.parametrize("name", sorted(TABLE_III_EJECTION_TIME))
def test_table_iii_ejection_times(paper, name):
    """Table III's theory ejection times follow from the five attitudes within 3 %."""
    am, att = paper
    t_r = th.predict(am, att[name].q).characteristics.ejection_time
    assert t_r == pytest.approx(TABLE_III_EJECTION_TIME[name], rel=0.03)


def test_planar3_prediction_runs(planar):
    """The 3-joint test arm: every output present and finite, keyed by its own plane joints."""
    res = th.predict(planar, PLANAR_Q)
    c = res.characteristics
    assert set(c.joint_change_at_separation) == {1, 2, 3}
    assert res.joints.shape == (len(res.t), 3)
    assert np.all(np.diff(res.t) >= 0)
    assert math.isfinite(c.ejection_velocity) and c.ejection_velocity > 0
    assert math.isfinite(c.angular_velocity) and math.isfinite(c.stable_velocity)
    M, K = planar.arm.total_mass, planar.arm.esd.rail_stiffness
    assert c.ejection_time < math.pi / 2 * math.sqrt(M / K)  # lighter than rigid: sooner
    assert any(abs(v) > 1e-4 for v in c.joint_change_at_separation.values())


def test_sample_interpolates_the_record(planar):
    """sample() reproduces recorded values at recorded times and interpolates between them."""
    res = th.predict(planar, PLANAR_Q)
    v, q = res.sample(res.t[[0, 3, 7]])
    np.testing.assert_allclose(v, res.base_velocity[[0, 3, 7]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(q, res.joints[[0, 3, 7]], rtol=0, atol=1e-15)
    mid = 0.5 * (res.t[1] + res.t[2])
    v_mid, _ = res.sample(mid)
    assert v_mid[0] == pytest.approx(0.5 * (res.base_velocity[1] + res.base_velocity[2]), rel=1e-12)


def test_prediction_is_fast(paper):
    """One attitude well under a second."""
    am, att = paper
    start = time.perf_counter()
    th.predict(am, att["attitude1"].q)
    assert time.perf_counter() - start < 1.0


def test_runaway_stick_slip_is_an_input_error(am, attitudes, monkeypatch):
    from pipeline.errors import PipelineError

    monkeypatch.setattr(th, "_MAX_EVENTS", 0)
    with pytest.raises(PipelineError, match="stick/slip chatter"):
        th.predict(am, attitudes["attitude1"].q)
    monkeypatch.setattr(th, "_MAX_STEPS", 2)
    with pytest.raises(PipelineError, match="did not release"):
        th.predict(am, attitudes["attitude5"].q)
