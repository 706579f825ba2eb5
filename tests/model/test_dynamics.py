"""Physics checks of the pinocchio model against independent identities."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from pathlib import Path

from pipeline.model.data import load_manipulator

from pipeline.model import dynamics as dy


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def paper_inertia_matrix(arm, base, q):
    """Eqs. 5-7 / 13 written out independently of pinocchio: H = sum over bodies of
    m_i J_vi^T J_vi + J_wi^T I_i J_wi for the coordinates [x, z, yaw, q_1..q_n]."""
    x, z, yaw = base
    R = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    p = np.array([x, 0.0, z])
    n = arm.n_joints
    frames = [(R, p)]
    axes, origins = [], []
    for j in arm.joints:
        Rj = frames[-1][0] @ _rot_x(j.alpha_prev)
        pj = frames[-1][1] + frames[-1][0] @ np.array([j.a_prev, 0, 0])
        Rj = Rj @ _rot_z(j.offset + q[len(axes)])
        pj = pj + Rj @ np.array([0, 0, j.d])
        axes.append(Rj[:, 2])
        origins.append(pj)
        frames.append((Rj, pj))
    H = np.zeros((3 + n, 3 + n))
    for i, (body, (Ri, pi)) in enumerate(zip(arm.bodies, frames)):
        r = pi + Ri @ body.centroid
        Jv = np.zeros((3, 3 + n))
        Jw = np.zeros((3, 3 + n))
        Jv[:, 0] = [1, 0, 0]
        Jv[:, 1] = [0, 0, 1]
        Jw[:, 2] = [0, 1, 0]
        Jv[:, 2] = np.cross([0, 1, 0], r - p)
        for k in range(i):
            Jw[:, 3 + k] = axes[k]
            Jv[:, 3 + k] = np.cross(axes[k], r - origins[k])
        Iw = Ri @ body.inertia @ Ri.T
        H += body.mass * Jv.T @ Jv + Jw.T @ Iw @ Jw
    return H


PLANAR3 = Path(__file__).parents[1] / "data" / "planar3.toml"


@pytest.fixture(params=["paper", "planar3"])
def any_arm(request, arm, am):
    if request.param == "paper":
        return arm, am
    small = load_manipulator(PLANAR3)
    return small, dy.build(small)


def test_mass_matrix_matches_paper_equations(any_arm):
    arm, am = any_arm
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, arm.n_joints)
        base = rng.uniform(-1, 1, 3)
        M = dy.mass_matrix(am, dy.configuration(q, base))
        H = paper_inertia_matrix(arm, base, q)
        assert np.allclose(M, H, rtol=0, atol=1e-9 * np.abs(H).max())


def test_all_locked_is_total_mass(arm, am, attitudes):
    for att in attitudes.values():
        assert dy.effective_mass(am, att.q, []) == pytest.approx(arm.total_mass, rel=1e-12)


def test_freeing_joints_never_raises_effective_mass(any_arm):
    arm, am = any_arm
    rng = np.random.default_rng(2)
    Q = rng.uniform(-math.pi, math.pi, (200, arm.n_joints))
    order = list(range(arm.n_joints, 0, -1))
    nested = [sorted(order[:k]) for k in range(arm.n_joints + 1)]
    masses = [dy.effective_masses(am, Q, s) for s in nested]
    assert np.allclose(masses[0], arm.total_mass, rtol=1e-12)
    for fewer, more in zip(masses, masses[1:]):
        assert np.all(more <= fewer + 1e-9)
    assert np.all(masses[-1] > 0)


def test_planar_test_arm_is_planar_and_nothing_assumes_seven_joints():
    small = load_manipulator(PLANAR3)
    am = dy.build(small)
    assert small.n_joints == 3 and small.rigid_groups() == ((0,), (1,), (2,), (3,))
    assert dy.is_planar(am, [0.3, -0.5, 0.2])
    assert set(dy.named_effective_masses(am, [0.3, -0.5, 0.2])) == {"space", "plane", "joint4_locked", "joint4_only"}


def test_effective_mass_is_kinetic_energy_identity(arm, am, attitudes):
    """With joints free and the rail pushed, the arm's kinetic energy for base speed v and the
    joint rates that make the free joints' generalized momenta zero is (1/2) m_eff v^2."""
    q = attitudes["attitude1"].q
    free = arm.plane_joints
    M = dy.mass_matrix(am, dy.configuration(q))
    idx = [am.joint_index(j) for j in free]
    v = np.zeros(am.nv)
    v[dy.IZ] = 0.5
    v[idx] = -np.linalg.solve(M[np.ix_(idx, idx)], M[idx, dy.IZ] * 0.5)
    energy = dy.kinetic_energy(am, dy.configuration(q), v)
    assert energy == pytest.approx(0.5 * dy.effective_mass(am, q, free) * 0.25, rel=1e-12)


def test_batched_equals_single(arm, am, attitudes):
    Q = np.array([a.q for a in attitudes.values()])
    batch = dy.effective_masses(am, Q, arm.plane_joints)
    single = [dy.effective_mass(am, q, arm.plane_joints) for q in Q]
    assert np.allclose(batch, single, rtol=1e-14)


def test_attitudes_reproduce_table_iii_masses(am, attitudes):
    for att in attitudes.values():
        masses = dy.named_effective_masses(am, att.q)
        assert masses["plane"] == pytest.approx(att.targets["plane_kg"], rel=0.005)
        assert masses["joint4_locked"] == pytest.approx(att.targets["joint4_locked_kg"], rel=0.01)
        assert dy.is_planar(am, att.q)


def test_static_friction_holds_small_torques(arm, am, attitudes):
    """A joint is held iff its holding torque is at most the static limit: with a huge limit
    every joint is held, with none every joint slides."""
    q = attitudes["attitude1"].q
    force = arm.esd.force(0.0)
    assert dy.stuck_at_start(am, q, arm.plane_joints, force, 1e9) == arm.plane_joints
    assert dy.stuck_at_start(am, q, arm.plane_joints, force, 0.0) == ()


def test_centroidal_momentum_equals_sum_over_bodies(arm, am, attitudes):
    rng = np.random.default_rng(3)
    q = dy.configuration(attitudes["attitude3"].q, (0.1, 0.05, 0.2))
    v = np.zeros(am.nv)
    v[:3] = rng.normal(size=3)
    v[[am.joint_index(j) for j in arm.plane_joints]] = rng.normal(size=3)
    c = dy.centroidal(am, q, v)
    # finite differences of the centre of mass give its velocity
    eps = 1e-7
    data = am.model.createData()
    com = lambda qq: pin.centerOfMass(am.model, data, qq).copy()
    dcom = (com(pin.integrate(am.model, q, v * eps)) - com(pin.integrate(am.model, q, -v * eps))) / (2 * eps)
    assert np.allclose(c.com_velocity, dcom[[0, 2]], atol=1e-6)
    # kinetic energy splits into translation of the centre of mass and the rest (Koenig)
    assert dy.kinetic_energy(am, q, v) >= 0.5 * arm.total_mass * c.com_velocity @ c.com_velocity


def test_urdf_export_gives_the_same_dynamics(arm, am):
    urdf = dy.to_urdf(arm)
    fixed = pin.buildModelFromXML(urdf)
    fixed.gravity = pin.Motion.Zero()
    rng = np.random.default_rng(4)
    q = rng.uniform(-1, 1, arm.n_joints)
    Mf = pin.crba(fixed, fixed.createData(), q)
    Mf = np.triu(Mf) + np.triu(Mf, 1).T
    M = dy.mass_matrix(am, dy.configuration(q))[3:, 3:]
    assert np.allclose(Mf, M, atol=1e-9)


def test_friction_locks_the_joints_held_at_the_start(arm, am, attitudes):
    from dataclasses import replace

    q = attitudes["attitude1"].q
    free = dy.named_effective_masses(am, q)
    held = dy.stuck_at_start(am, q, arm.plane_joints, arm.esd.force(0.0), arm.friction.static)
    with_friction = dy.named_effective_masses(am, q, friction=True)
    plane_left = [j for j in arm.plane_joints if j not in held]
    assert held and with_friction["plane"] == pytest.approx(dy.effective_mass(am, q, plane_left), rel=1e-12)
    assert with_friction["plane"] > free["plane"]
    sticky = dy.build(replace(arm, friction=replace(arm.friction, static=1e9)))
    assert all(m == pytest.approx(arm.total_mass) for m in dy.named_effective_masses(sticky, q, friction=True).values())
    slippery = dy.build(replace(arm, friction=replace(arm.friction, static=0.0, coulomb=0.0)))
    assert dy.named_effective_masses(slippery, q, friction=True) == pytest.approx(free, rel=1e-12)
