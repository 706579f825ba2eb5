"""The flight arm and the space state: identities, conservation laws, the plane limit.

Tolerances: the plane limit (supports kept, joints 1, 3, 5, 7 locked, base held on the table
after separation) agrees with :mod:`pipeline.model.simulate` to ~1e-8 (both integrate at
rtol 1e-10); momentum and energy are conserved to the integrator's tolerance; the theory
differs from the simulation at separation by up to 1.8 % in time and 4.6 % in velocity on the
flight arm (printed by ``pipeline bench model``; velocity terms the theory neglects).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError, PipelineError
from pipeline.model import dynamics as dy
from pipeline.model import simulate, space
from pipeline.model.data import Attitude
from pipeline.model.flight import DEFAULT_FLIGHT, load_flight, point_inertia

DEG = math.pi / 180
NON_PLANAR = np.array([30.0, -40.0, 20.0, -90.0, 10.0, 30.0, 45.0]) * DEG


@pytest.fixture(scope="module")
def flight():
    return load_flight()


@pytest.fixture(scope="module")
def sm(flight):
    return space.build_space(flight.space)


@pytest.fixture(scope="module")
def sm_plane(flight):
    return space.build_space(flight.plane)


@pytest.fixture(scope="module")
def sim1(sm, attitudes):
    return space.simulate_space(sm, attitudes["attitude1"].q)


@pytest.fixture(scope="module")
def sim_np(sm):
    return space.simulate_space(sm, NON_PLANAR)


# ------------------------------------------------------------------ the flight arm as data


def test_plane_arm_is_the_arm_file(flight, arm):
    assert [b.mass for b in flight.plane.bodies] == [b.mass for b in arm.bodies]
    assert flight.space.total_mass == pytest.approx(arm.total_mass - flight.support_mass, rel=1e-12)


def test_supports_add_back_to_table_ii(flight):
    """Flight body + its supports = the Table II body: mass, first moment, inertia about the
    body origin."""
    for b, (with_s, without) in enumerate(zip(flight.plane.bodies, flight.space.bodies)):
        on = [s for s in flight.supports if s.body == b]
        mass = without.mass + sum(s.mass for s in on)
        first = without.mass * without.centroid + sum(s.mass * s.position for s in on)
        inertia = without.inertia + point_inertia(without.mass, without.centroid) + sum(
            s.inertia + point_inertia(s.mass, s.position) for s in on)
        assert mass == pytest.approx(with_s.mass, rel=1e-12)
        np.testing.assert_allclose(first, with_s.mass * with_s.centroid, atol=1e-12)
        np.testing.assert_allclose(inertia, with_s.inertia + point_inertia(with_s.mass, with_s.centroid), atol=1e-10)


def _flight_file(tmp_path: Path, supports: str) -> Path:
    arm = DEFAULT_FLIGHT.parent / "manipulator.toml"
    path = tmp_path / "flight.toml"
    path.write_text(f'arm = "{arm}"\n' + supports)
    return path


def test_flight_file_without_supports_is_one_line(tmp_path):
    with pytest.raises(InputError) as e:
        load_flight(_flight_file(tmp_path, ""))
    assert e.value.field == "support" and "plane state needs them" in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text, field, words", [
    ('[[support]]\nname = "s"\nbody = "link9"\nmass_kg = 1.0\nposition_mm = [0, 0, 0]\n',
     "support[0].body", "unknown body"),
    ('[[support]]\nname = "s"\nbody = "link4"\nmass_kg = 4.27\nposition_mm = [0, 0, 0]\n',
     "support", "must remain"),
    ('[[support]]\nname = "s"\nbody = "link4"\nmass_kg = 3.0\nposition_mm = [0, 0, 0]\n',
     "support", "not positive definite"),
    ('[[support]]\nname = "s"\nbody = "link4"\nmass = 1.0\nposition_mm = [0, 0, 0]\n',
     "support[0].mass", "unknown key"),
])
def test_bad_flight_files(tmp_path, text, field, words):
    with pytest.raises(InputError) as e:
        load_flight(_flight_file(tmp_path, text))
    assert e.value.field == field and words in str(e.value)


def test_space_effective_mass_below_plane(flight, attitudes):
    """Taking the supports out lowers every attitude's mass (all joints free)."""
    am_s, am_p = dy.build(flight.space), dy.build(flight.plane)
    for att in attitudes.values():
        assert dy.effective_mass(am_s, att.q, space.ALL_FREE) < dy.effective_mass(am_p, att.q, space.ALL_FREE)


# ------------------------------------------------------------------ the free-floating model


def test_free_flyer_rail_block_is_the_planar_one(sm, flight):
    """At rest in the base frame the [z, joints] block (Eq. 13) is the planar model's."""
    M = space.mass_matrix(sm, sm.configuration(NON_PLANAR))
    P = dy.mass_matrix(dy.build(flight.space), dy.configuration(NON_PLANAR))
    idx_s = [space.VZ] + [sm.joint_index(j) for j in range(1, 8)]
    idx_p = [dy.IZ] + [dy.N_BASE + j - 1 for j in range(1, 8)]
    np.testing.assert_allclose(M[np.ix_(idx_s, idx_s)], P[np.ix_(idx_p, idx_p)], atol=1e-10)
    assert M[0, 0] == pytest.approx(flight.space.total_mass)


def test_base_law_conserves_momentum(sm):
    """Theory's flight law dv_base = -H_bb^-1 H_bj dth' leaves the momentum (all six
    components, the base rows of M v) unchanged."""
    M = space.mass_matrix(sm, sm.configuration(NON_PLANAR))
    r = np.random.default_rng(2).normal(size=7)
    v = np.concatenate([-np.linalg.solve(M[:6, :6], M[:6, 6:] @ r), r])
    np.testing.assert_allclose((M @ v)[:6], 0.0, atol=1e-12)


def test_accelerations_match_finite_differences(sm, sim_np):
    """The integrated rates follow the model's accelerations: central differences of the
    dense output against solve() in the flight mode."""
    seg = sim_np.segments[-1]
    t = 0.5 * (seg.t0 + seg.t1)
    h = 1e-5
    _, v1, _ = sim_np.sample([t - h, t + h])
    q, v, _ = sim_np.sample([t])
    fd = (v1[1] - v1[0]) / (2 * h)
    # the base and joint accelerations in flight from pinocchio's ABA with friction torques
    mode = seg.mode
    tau = np.zeros(sm.nv)
    fr = sm.arm.friction
    for j, s in mode.signs:
        i = sm.joint_index(j)
        tau[i] = -(fr.coulomb * s + fr.damping * v[0, i])
    import pinocchio as pin
    held = [sm.joint_index(j) for j in range(1, 8) if j not in dict(mode.signs)]
    M = space.mass_matrix(sm, q[0])
    nle = pin.nonLinearEffects(sm.model, sm.model.createData(), q[0], v[0])
    moving = [i for i in range(sm.nv) if i not in held]
    a, _ = dy.accelerations(M, nle, tau, moving, held)
    np.testing.assert_allclose(fd[moving], a, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ conservation laws


@pytest.mark.parametrize("which", ["sim1", "sim_np"])
def test_momentum_conserved_after_separation(which, request, sm):
    sim = request.getfixturevalue(which)
    times = np.linspace(sim.separation_time, sim.t_end, 9)
    q, v, _ = sim.sample(times)
    data = sm.model.createData()
    wh = [space.whole(sm, qi, vi, data) for qi, vi in zip(q, v)]
    P = np.array([w.com_velocity for w in wh])
    L = np.array([w.angular_momentum for w in wh])
    np.testing.assert_allclose(P, np.tile(P[0], (len(P), 1)), rtol=0, atol=1e-9 * np.linalg.norm(P[0]))
    np.testing.assert_allclose(L, np.tile(L[0], (len(L), 1)), rtol=0, atol=1e-9 * np.linalg.norm(L[0]))
    np.testing.assert_allclose(sim.characteristics.com_velocity, P[0], rtol=1e-9)


@pytest.mark.parametrize("which", ["sim1", "sim_np"])
def test_energy_balance_with_friction_work(which, request):
    """Kinetic + spring + friction work = the springs' (1/2) K l^2, at every instant."""
    sim = request.getfixturevalue(which)
    esd = sim.sm.arm.esd
    times = np.linspace(0.0, sim.t_end, 41)
    kin, spring, work = sim.energy(times)
    stored = 0.5 * esd.rail_stiffness * esd.compression ** 2
    np.testing.assert_allclose(kin + spring + work, stored, rtol=1e-8)
    assert work[-1] > 0 and np.all(np.diff(work) >= -1e-12)


def test_stable_state_is_rigid(sim1):
    """At t_s every joint rate is zero and the spin is the base's angular velocity."""
    ch = sim1.characteristics
    _, v, _ = sim1.sample([sim1.t_end])
    assert ch.stable_time == pytest.approx(sim1.t_end)
    np.testing.assert_allclose(v[0, 6:], 0.0, atol=1e-12)
    np.testing.assert_allclose(ch.spin, ch.base_angular_velocity_stable, rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------ the plane limit


def test_plane_limit_reproduces_the_plane_simulation(sm_plane, am, attitudes):
    """Supports kept, joints 1, 3, 5, 7 locked, base on the table after separation: the
    free-flyer simulation is the plane simulation."""
    for name in ("attitude1", "attitude4"):
        q = attitudes[name].q
        s = space.simulate_space(sm_plane, q, free=(2, 4, 6), flight_base=space.TABLE).characteristics
        p = simulate.simulate(am, q).characteristics
        assert s.ejection_time == pytest.approx(p.ejection_time, rel=1e-9)
        assert s.ejection_velocity == pytest.approx(p.ejection_velocity, rel=1e-8)
        assert s.stable_time == pytest.approx(p.stable_time, rel=1e-8)
        for j in (2, 4, 6):
            assert s.joint_change_at_separation[j] == pytest.approx(p.joint_change_at_separation[j], abs=1e-9)
            assert s.joint_change_at_stable[j] == pytest.approx(p.joint_change_at_stable[j], abs=1e-8)
        assert s.spin[1] == pytest.approx(p.angular_velocity, rel=1e-7)
        np.testing.assert_allclose(s.spin[[0, 2]], 0.0, atol=1e-12)
        assert np.linalg.norm(s.com_velocity) == pytest.approx(p.stable_velocity, rel=1e-8)


def test_plane_limit_free_flight_differs_only_out_of_plane(sm_plane, am, attitudes):
    """With the base free after separation only the products of inertia lift the arm off the
    plane: the rail phase is the same, the spin about +y within 1 %."""
    q = attitudes["attitude1"].q
    s = space.simulate_space(sm_plane, q, free=(2, 4, 6)).characteristics
    p = simulate.simulate(am, q).characteristics
    assert s.ejection_velocity == pytest.approx(p.ejection_velocity, rel=1e-9)
    assert s.spin[1] == pytest.approx(p.angular_velocity, rel=0.01)


# ------------------------------------------------------------------ theory against simulation


def test_theory_against_simulation(sm, attitudes, sim1):
    th = space.space_theory(sm, attitudes["attitude1"].q).characteristics
    si = sim1.characteristics
    assert th.ejection_time == pytest.approx(si.ejection_time, rel=0.025)
    assert th.ejection_velocity == pytest.approx(si.ejection_velocity, rel=0.06)
    assert set(th.joint_change_at_separation) == set(range(1, 8))
    for j in range(1, 8):
        assert th.joint_change_at_separation[j] == pytest.approx(si.joint_change_at_separation[j], abs=0.2 * DEG)
    assert th.com_velocity == pytest.approx(si.com_velocity, rel=0.1, abs=0.02)
    assert th.stable_time is not None and th.stable_time > th.ejection_time


def test_theory_momentum_identity(sm, attitudes):
    """The theory's flight law keeps the momentum of its state at t_r (frozen configuration):
    the base rows of M(q_r) v are the same at t_r and at t_s (joints stopped), and the
    linear part over the total mass is the centre-of-mass velocity."""
    q0 = attitudes["attitude3"].q
    ch = space.space_theory(sm, q0).characteristics
    q_r = sm.configuration([q0[j - 1] + ch.joint_change_at_separation[j] for j in range(1, 8)])
    M = space.mass_matrix(sm, q_r)
    v_s = np.zeros(sm.nv)
    v_s[:3], v_s[3:6] = ch.base_velocity_stable, ch.base_angular_velocity_stable
    np.testing.assert_allclose((M @ v_s)[:3] / M[0, 0], ch.com_velocity, rtol=1e-9, atol=1e-12)
    assert ch.base_velocity_stable[2] < ch.ejection_velocity  # the joints took momentum along


# ------------------------------------------------------------------ any attitude, contract


def test_non_planar_attitude_is_accepted(sm, sim_np):
    ch = sim_np.characteristics
    assert ch.ejection_time > 0 and ch.stable_time is not None
    assert np.all(np.isfinite(ch.spin)) and np.linalg.norm(ch.spin) > 0


def test_prediction_json_contract(sm, flight):
    pred = space.predict_space(sm, Attitude(None, tuple(NON_PLANAR)), support_mass=flight.support_mass)
    d = pred.to_json()
    assert d["state"] == "space" and len(d["joints_deg"]) == 7
    for part in ("theory", "simulation"):
        c = d[part]
        assert set(c) == {"ejection_time_s", "ejection_velocity_mm_s", "base_velocity_mm_s",
                          "joint_change_at_separation_deg", "stable_time_s", "joint_change_at_stable_deg",
                          "base_velocity_stable_mm_s", "base_angular_velocity_stable_deg_s", "spin_deg_s",
                          "spin_magnitude_deg_s", "com_velocity_mm_s"}
        assert len(c["base_velocity_mm_s"]) == 3 and len(c["joint_change_at_separation_deg"]) == 7
    assert d["effective_mass_kg"]["space"] == pytest.approx(
        dy.effective_mass(dy.build(flight.space), NON_PLANAR, range(1, 8)))


def test_bad_arguments(sm):
    with pytest.raises(PipelineError, match="flight_base"):
        space.simulate_space(sm, NON_PLANAR, flight_base="orbit")
    with pytest.raises(PipelineError, match="7 joint angles"):
        space.simulate_space(sm, NON_PLANAR[:3])
    with pytest.raises(PipelineError, match="free joints"):
        space.simulate_space(sm, NON_PLANAR, free=(0, 2))
    with pytest.raises(InputError, match="outside"):
        space.predict_space(sm, Attitude(None, tuple(NON_PLANAR * 0 + 3.5)))


@pytest.mark.slow
def test_every_attitude_conserves_and_agrees(sm, attitudes, arm):
    """The five attitudes and five random ones (as `space.bench` prints): energy balance,
    momentum after separation, and theory within 3 % (t_r) and 6 % (velocity) of the
    simulation (bench: worst 2.1 % and 4.5 %)."""
    rng = np.random.default_rng(11)
    lo = np.array([j.lower for j in arm.joints])
    hi = np.array([j.upper for j in arm.joints])
    cases = [a.q for a in attitudes.values()] + [tuple(rng.uniform(lo, hi)) for _ in range(5)]
    stored = 0.5 * sm.arm.esd.rail_stiffness * sm.arm.esd.compression ** 2
    for q in cases:
        sim = space.simulate_space(sm, q)
        kin, spring, work = sim.energy(np.linspace(0, sim.t_end, 11))
        np.testing.assert_allclose(kin + spring + work, stored, rtol=1e-8)
        qs, vs, _ = sim.sample([sim.separation_time, sim.t_end])
        w0, w1 = (space.whole(sm, a, b) for a, b in zip(qs, vs))
        np.testing.assert_allclose(w1.angular_momentum, w0.angular_momentum, atol=1e-8 * np.linalg.norm(w0.angular_momentum))
        th = space.space_theory(sm, q).characteristics
        si = sim.characteristics
        assert th.ejection_time == pytest.approx(si.ejection_time, rel=0.03)
        assert th.ejection_velocity == pytest.approx(si.ejection_velocity, rel=0.06)


def test_theory_plane_limit_at_separation(sm_plane, am, attitudes):
    """With the supports kept and joints 2, 4, 6 free the space theory's push is the plane
    theory's (same Eqs. 20-37), to rounding."""
    from pipeline.model import theory

    q = attitudes["attitude2"].q
    s = space.space_theory(sm_plane, q, free=(2, 4, 6)).characteristics
    p = theory.predict(am, q).characteristics
    assert s.ejection_time == pytest.approx(p.ejection_time, rel=1e-12)
    assert s.ejection_velocity == pytest.approx(p.ejection_velocity, rel=1e-12)
    for j in (2, 4, 6):
        assert s.joint_change_at_separation[j] == pytest.approx(p.joint_change_at_separation[j], abs=1e-12)
