"""The vectorised effective masses equal pinocchio's CRBA, configuration by configuration.

Throughput is measured by ``pipeline bench model`` (no timing asserted here)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from pipeline.model import dynamics as dy
from pipeline.model.flight import load_flight


def crba_blocks(am, q_joints):
    q = dy.configuration(q_joints)
    M = pin.crba(am.model, am.model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    return M[dy.IZ, dy.IZ], M[dy.IZ, dy.N_BASE:], M[dy.N_BASE:, dy.N_BASE:]


def schur(am, q_joints, free):
    mzz, h, H = crba_blocks(am, q_joints)
    idx = [j - 1 for j in sorted(free)]
    if not idx:
        return mzz
    return mzz - h[idx] @ np.linalg.solve(H[np.ix_(idx, idx)], h[idx])


@pytest.fixture(scope="module")
def flight_am():
    return dy.build(load_flight().space)


@pytest.fixture(scope="module")
def configs(arm):
    rng = np.random.default_rng(7)
    lo = np.array([j.lower for j in arm.joints])
    hi = np.array([j.upper for j in arm.joints])
    return rng.uniform(lo, hi, (300, arm.n_joints))


def test_blocks_equal_crba(am, configs):
    mzz, h, H = dy.rail_inertia_batch(am, configs[:40])
    for k, q in enumerate(configs[:40]):
        m_ref, h_ref, H_ref = crba_blocks(am, q)
        assert mzz[k] == pytest.approx(m_ref, rel=1e-14)
        np.testing.assert_allclose(h[k], h_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(H[k], H_ref, rtol=0, atol=1e-11)
        np.testing.assert_array_equal(H[k], H[k].T)


@pytest.mark.parametrize("free", [(2, 4, 6), (1, 2, 3, 4, 5, 6, 7), (2, 6), (4,), ()])
def test_effective_masses_equal_schur_complement(am, configs, free):
    got = dy.effective_masses(am, configs, free)
    ref = np.array([schur(am, q, free) for q in configs])
    np.testing.assert_allclose(got, ref, rtol=1e-12)


def test_flight_arm_and_block_boundaries(flight_am, arm):
    """A batch longer than one vectorised block, on the flight arm (other masses)."""
    n = 4096 + 37
    Q = np.random.default_rng(3).uniform(-math.pi, math.pi, (n, arm.n_joints))
    got = dy.effective_masses(flight_am, Q, range(1, 8))
    pick = [0, 4095, 4096, n - 1]
    np.testing.assert_allclose(got[pick], [schur(flight_am, Q[k], range(1, 8)) for k in pick], rtol=1e-12)


def test_single_and_named_unchanged(am, attitudes):
    """effective_mass and the named sets give the CRBA values of the five attitudes."""
    for att in attitudes.values():
        named = dy.named_effective_masses(am, att.q)
        for name, free in am.arm.joint_sets.items():
            assert named[name] == pytest.approx(schur(am, att.q, free), rel=1e-12)


def test_rail_response_against_free_flyer_momentum(arm, configs):
    """The vectorised frictionless rail response: joint rates -H^-1 h per m/s, and the
    whole-arm momentum of that motion from pinocchio's free-flyer model (ccrba)."""
    from pipeline.model import space

    flight = load_flight()
    am = dy.build(flight.space)
    sm = space.build_space(flight.space)
    Q = configs[:12]
    resp = dy.rail_response_batch(am, Q, range(1, 8))
    for k, q in enumerate(Q):
        _, h, H = crba_blocks(am, q)
        rate = -np.linalg.solve(H, h)
        np.testing.assert_allclose(resp.joint_rate[k], rate, rtol=1e-9, atol=1e-12)
        v = np.zeros(sm.nv)
        v[space.VZ] = 1.0
        v[6:] = rate
        w = space.whole(sm, sm.configuration(q), v)
        np.testing.assert_allclose(resp.com_velocity[k], w.com_velocity, atol=1e-12)
        np.testing.assert_allclose(resp.spin[k], w.spin, rtol=1e-9, atol=1e-12)
        assert resp.effective_mass[k] == pytest.approx(schur(am, q, range(1, 8)), rel=1e-12)
    # a locked joint does not move
    part = dy.rail_response_batch(am, Q, (2, 4, 6))
    np.testing.assert_array_equal(part.joint_rate[:, [0, 2, 4, 6]], 0.0)
