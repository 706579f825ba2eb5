"""Small nonlinear least squares (Levenberg-Marquardt) and a bounded 1-D minimum, in numpy.

scipy.optimize solves both, but importing it costs the track command about 0.25 s of start-up
(a quarter of a run on the sample; the issue's target counts start-up), for three fits of at
most a dozen parameters each. These two routines do what those fits need and no more; the
tests check them against scipy.optimize on the same problems.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Solution", "least_squares", "parabolic_minimum"]


@dataclass(frozen=True)
class Solution:
    """``x`` (k,) the parameters at the minimum, ``fun`` (m,) the residuals there, ``jac``
    (m, k) their Jacobian there, ``nfev`` residual evaluations, ``success``: converged."""

    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray
    nfev: int
    success: bool


def _jacobian(resid: Callable, p: np.ndarray, r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Forward-difference Jacobian (m, k) of ``resid`` at ``p`` (residuals ``r`` there)."""
    J = np.empty((len(r), len(p)))
    for i in range(len(p)):
        h = math.sqrt(np.finfo(float).eps) * max(abs(p[i]), scale[i])
        q = p.copy()
        q[i] += h
        J[:, i] = (resid(q) - r) / h
    return J


def least_squares(resid: Callable[[np.ndarray], np.ndarray], p0, jac: Callable | None = None, x_scale=None,
                  max_iter: int = 200, ftol: float = 1e-12, xtol: float = 1e-12) -> Solution:
    """Minimise sum(resid(p)**2) from ``p0`` (k,) by Levenberg-Marquardt (damping adapted as
    in Nielsen's rule, scaled by the diagonal of J^T J). ``jac(p)`` (m, k) the Jacobian, or
    None for forward differences; ``x_scale`` (k,) the parameters' typical sizes (for the
    difference steps). Stops when a step changes the cost by less than ``ftol`` (relative) or
    the parameters by less than ``xtol`` (relative to x_scale)."""
    p = np.asarray(p0, float).copy()
    scale = np.ones(len(p)) if x_scale is None else np.asarray(x_scale, float)
    r = resid(p)
    nfev = 1

    def jacobian(p, r):
        nonlocal nfev
        if jac is not None:
            return np.asarray(jac(p), float)
        nfev += len(p)
        return _jacobian(resid, p, r, scale)

    J = jacobian(p, r)
    cost = float(r @ r)
    lam, nu = 1e-3, 2.0
    success = False
    for _ in range(max_iter):
        A = J.T @ J
        g = J.T @ r
        d = np.maximum(np.diag(A), 1e-300)
        try:
            step = -np.linalg.solve(A + lam * np.diag(d), g)
        except np.linalg.LinAlgError:
            lam *= nu
            nu *= 2
            continue
        q = p + step
        rq = resid(q)
        nfev += 1
        new = float(rq @ rq)
        predicted = float(step @ (lam * d * step - g))  # the linear model's decrease (positive)
        if new < cost:
            rho = (cost - new) / max(predicted, 1e-300)
            converged = (cost - new) <= ftol * cost or np.all(np.abs(step) <= xtol * np.maximum(np.abs(p), scale))
            p, r, cost = q, rq, new
            J = jacobian(p, r)
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if converged:
                success = True
                break
        else:
            if np.all(np.abs(step) <= xtol * np.maximum(np.abs(p), scale)):
                success = True
                break
            lam *= nu
            nu *= 2.0
    return Solution(p, r, J, nfev, success)


def parabolic_minimum(x: np.ndarray, y: np.ndarray) -> float:
    """The minimum of a function sampled on an even grid ``x`` (n,) with values ``y`` (n,):
    the vertex of the parabola through the lowest sample and its two neighbours (the lowest
    sample itself at the grid's ends or where the three do not curve upwards)."""
    k = int(np.argmin(y))
    if k == 0 or k == len(y) - 1:
        return float(x[k])
    y0, y1, y2 = y[k - 1], y[k], y[k + 1]
    curve = y0 - 2 * y1 + y2
    if not curve > 0:
        return float(x[k])
    h = x[k + 1] - x[k]
    return float(x[k] + 0.5 * h * (y0 - y2) / curve)
