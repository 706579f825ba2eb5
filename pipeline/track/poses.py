"""Planar poses of rigid groups from marker corners, and gap filling.

A pose is (X, Z, phi): the group's planar-frame origin in the world (m) and its heading (rad),
so that a planar point (u, w) sits at [X, Z] + rot(phi) @ [u, w] (rig.planar_to_world).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.track.plane import rot

__all__ = ["fill_gaps", "fit_rigid", "fit_rigid_batch", "unwrap_headings"]


def fit_rigid(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares 2D rigid fit Q ~ [X, Z] + rot(phi) @ P of planar points P (N, 2) to
    world points Q (N, 2) (m), N >= 2.

    Returns pose (3,) (m, m, rad), rms residual per coordinate (m; NaN for N = 2, nothing left
    to judge), and the pose covariance (3, 3) from the residual (m^2, rad^2).
    """
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    p, q = P - pc, Q - qc
    # rot(phi) = [[c, s], [-s, c]]: q ~ rot(phi) p  maximises c*(p.q) + s*(p x q)-like terms
    c = np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])
    s = np.sum(p[:, 1] * q[:, 0] - p[:, 0] * q[:, 1])
    phi = math.atan2(s, c)
    R = rot(phi)
    t = qc - R @ pc
    res = Q - (P @ R.T + t)
    n = len(P)
    dof = 2 * n - 3
    sigma2 = float(np.sum(res**2) / dof) if dof > 0 else math.nan
    # covariance: phi from the spread about the centroid; the centroid from n points; the
    # origin t = qc - R pc moves with phi by the lever arm pc.
    spread = float(np.sum(p**2))
    var_phi = sigma2 / spread
    lever = R @ pc
    dt_dphi = np.array([lever[1], -lever[0]])  # d(R pc)/dphi = [[-s, c], [-c, -s]] pc
    cov = np.zeros((3, 3))
    cov[:2, :2] = np.eye(2) * sigma2 / n + np.outer(dt_dphi, dt_dphi) * var_phi
    cov[:2, 2] = cov[2, :2] = -dt_dphi * var_phi
    cov[2, 2] = var_phi
    return np.array([t[0], t[1], phi]), math.sqrt(sigma2) if dof > 0 else math.nan, cov


def fit_rigid_batch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fit_rigid` for F frames at once with the same planar points P (N, 2) and world
    points Q (F, N, 2): poses (F, 3) and rms residuals (F,) (m; NaN for N = 2)."""
    pc = P.mean(axis=0)
    qc = Q.mean(axis=1)
    p = P - pc
    q = Q - qc[:, None, :]
    c = np.einsum("n,fn->f", p[:, 0], q[..., 0]) + np.einsum("n,fn->f", p[:, 1], q[..., 1])
    s = np.einsum("n,fn->f", p[:, 1], q[..., 0]) - np.einsum("n,fn->f", p[:, 0], q[..., 1])
    phi = np.arctan2(s, c)
    co, si = np.cos(phi), np.sin(phi)
    # rot(phi) @ pc = [c*u + s*w, -s*u + c*w]
    t = qc - np.column_stack([co * pc[0] + si * pc[1], -si * pc[0] + co * pc[1]])
    fitted = np.stack([t[:, 0, None] + co[:, None] * P[:, 0] + si[:, None] * P[:, 1],
                       t[:, 1, None] - si[:, None] * P[:, 0] + co[:, None] * P[:, 1]], axis=-1)
    dof = 2 * len(P) - 3
    rms = np.sqrt(np.sum((Q - fitted) ** 2, axis=(1, 2)) / dof) if dof > 0 else np.full(len(Q), np.nan)
    return np.column_stack([t, phi]), rms


def unwrap_headings(phi: np.ndarray) -> np.ndarray:
    """Headings (F,) rad made continuous over frames (NaNs kept where they are)."""
    out = np.array(phi, float)
    ok = np.isfinite(out)
    out[ok] = np.unwrap(out[ok])
    return out


def fill_gaps(values: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Fill runs of NaN frames in ``values`` (F, K) no longer than ``max_gap`` frames by cubic
    interpolation through the frames around them (linear where too few neighbours).

    Returns (filled values, filled flag (F,) bool, long gaps as [(first, last)] frame indices,
    left NaN). Runs touching either end of the clip are never filled.
    """
    values = np.array(values, float)
    bad = ~np.all(np.isfinite(values), axis=1)
    filled = np.zeros(len(values), bool)
    long_gaps = []
    runs = _runs(bad)
    good = np.flatnonzero(~bad)
    for a, b in runs:
        if a == 0 or b == len(values) - 1 or b - a + 1 > max_gap:
            long_gaps.append((a, b))
            continue
        before = good[good < a][-3:]
        after = good[good > b][:3]
        idx = np.concatenate([before, after])
        deg = min(3, len(idx) - 1)
        t = np.arange(a, b + 1)
        for k in range(values.shape[1]):
            coef = np.polyfit(idx - a, values[idx, k], deg)
            values[a:b + 1, k] = np.polyval(coef, t - a)
        filled[a:b + 1] = True
    return values, filled, long_gaps


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of each run of True in ``mask`` (F,)."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))
