"""pipeline.common.lsq against scipy.optimize on the same problems (scipy is only imported
here, in the test)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from pipeline.common.lsq import least_squares, parabolic_minimum


def _decay():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 4, 80)
    y = 2.5 * np.exp(-1.3 * t) + 0.4 + rng.normal(0, 0.01, len(t))
    return lambda p: p[0] * np.exp(-p[1] * t) + p[2] - y, [1.0, 0.5, 0.0]


def _rosenbrock():
    return lambda p: np.array([10 * (p[1] - p[0] ** 2), 1 - p[0]]), [-1.2, 1.0]


def _kinked():
    # the push-start shape: a kink at an unknown instant (the track stage's motion_start)
    rng = np.random.default_rng(1)
    t = np.arange(0, 0.12, 0.001)
    tau = np.maximum(t - 0.031, 0)
    y = 0.002 + 0.06 * (1 - np.cos(5.8 * tau)) + rng.normal(0, 2e-5, len(t))
    def r(p):
        u = np.maximum(t - p[0], 0)
        return p[1] + 0.06 * (1 - np.cos(p[2] * u)) - y
    return r, [0.025, 0.0, 5.0]


@pytest.mark.parametrize("problem", [_decay, _rosenbrock, _kinked])
def test_same_minimum_as_scipy(problem):
    resid, p0 = problem()
    ours = least_squares(resid, p0)
    ref = optimize.least_squares(resid, p0, method="lm", xtol=1e-14, ftol=1e-14)
    assert ours.success
    assert np.sum(ours.fun**2) <= np.sum(ref.fun**2) * (1 + 1e-9) + 1e-24
    assert np.allclose(ours.x, ref.x, rtol=1e-6, atol=1e-9)
    assert np.allclose(ours.jac, ref.jac, rtol=1e-4, atol=1e-6)


def test_analytic_jacobian_is_used():
    resid, p0 = _decay()
    calls = []

    def jac(p):
        calls.append(1)
        t = np.linspace(0, 4, 80)
        return np.column_stack([np.exp(-p[1] * t), -p[0] * t * np.exp(-p[1] * t), np.ones_like(t)])

    ours = least_squares(resid, p0, jac=jac)
    assert calls and ours.success
    assert np.allclose(ours.x, least_squares(resid, p0).x, rtol=1e-7)


def test_parabolic_minimum():
    x = np.linspace(0, 1, 11)
    assert parabolic_minimum(x, (x - 0.437) ** 2) == pytest.approx(0.437, abs=1e-12)
    ref = optimize.minimize_scalar(lambda u: np.cosh(u - 0.3), bounds=(0, 1), method="bounded").x
    assert parabolic_minimum(x, np.cosh(x - 0.3)) == pytest.approx(ref, abs=2e-3)
    assert parabolic_minimum(x, x) == 0.0  # the minimum at the grid's end
