"""Which reference markers stand where something moves beside them.

A reference marker is trusted to stay put in the image but for the camera's shake. Its
fitted position also depends on what lies just outside its white quiet border: a blur (a
slight defocus, the lens) carries the surround into the fitted edges. A reference fixed
beside the arm (on the ESD bracket, say) has the base's dark edge next to it at rest and bare
table once the base has left: on a rendered rig with 0.7 px of defocus its fitted centre moves
by 0.04 px when the base goes, and the camera's shake estimate with it (0.1 mm on the table,
a quarter frame of separation instant).

The surround is watched directly: a band around each reference (from just outside its quiet
border to a marker's half-width further), sampled through the marker's own fitted corners in
frames spread over the clip (so the camera's shake does not count), is compared between
successive such frames after a gain and offset (lighting flicker, vignetting). A band that
changes by far more than the clip's typical change has had something move through it.

Array core: :func:`surround_change` (frames and corners in, a change per reference out);
:func:`changing` picks the references to leave out of the mapping.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.track.detect import _homographies

__all__ = ["BAND", "CHANGE_RATIO", "EVERY", "MIN_CHANGE_GREY", "band_points", "changing", "surround_change"]

#: The watched band in the marker's normalised square (black square at +-1, quiet border to
#: +-4/3): from just outside the border to half a marker further (Chebyshev radius).
BAND = (1.45, 2.0)
#: A reference's largest change counts as motion beside it above this many times the clip's
#: typical change between frames ...
CHANGE_RATIO = 6.0
#: ... and above this rms change (grey levels, 8-bit), whatever the noise.
MIN_CHANGE_GREY = 3.0


def band_points(n: int = 24) -> np.ndarray:
    """Sample points (P, 2) of the watched band (normalised square coordinates)."""
    u = (np.arange(n) + 0.5) / n * 2 * BAND[1] - BAND[1]
    X, Y = np.meshgrid(u, u)
    r = np.maximum(np.abs(X), np.abs(Y))
    keep = (r >= BAND[0]) & (r <= BAND[1])
    return np.column_stack([X[keep], Y[keep]])


def _sample(gray: np.ndarray, corners: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples (M, P) of ``gray`` at the band points ``pts`` (P, 2) mapped through the
    homography of each marker's corners (M, 4, 2) px; NaN where a point falls outside the
    image or the marker's corners are not all finite."""
    out = np.full((len(corners), len(pts)), np.nan)
    ok = np.all(np.isfinite(corners), axis=(1, 2))
    if not ok.any():
        return out
    H = _homographies(corners[ok])  # from the normalised square (the template fit's)
    p = np.column_stack([pts, np.ones(len(pts))]) @ H.transpose(0, 2, 1)  # (M, P, 3)
    uv = p[..., :2] / p[..., 2:]
    h, w = gray.shape
    x, y = uv[..., 0], uv[..., 1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    x0 = np.clip(np.floor(np.where(inside, x, 0)).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(np.where(inside, y, 0)).astype(int), 0, h - 2)
    fx, fy = np.where(inside, x - x0, 0), np.where(inside, y - y0, 0)
    g = [gray[y0 + dy, x0 + dx].astype(float) for dy in (0, 1) for dx in (0, 1)]  # not the whole frame
    val = (1 - fy) * ((1 - fx) * g[0] + fx * g[1]) + fy * ((1 - fx) * g[2] + fx * g[3])
    out[ok] = np.where(inside, val, np.nan)
    return out


def _change(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rms (grey levels) of ``b`` less its least-squares gain and offset fit to ``a``, per row
    of the (M, P) samples (points NaN in either left out; NaN below 16 points)."""
    ok = np.isfinite(a) & np.isfinite(b)
    n = ok.sum(axis=-1)
    a, b = np.where(ok, a, 0.0), np.where(ok, b, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(ok, a - (a.sum(-1) / n)[:, None], 0.0)
        y = np.where(ok, b - (b.sum(-1) / n)[:, None], 0.0)
        xx = (x * x).sum(-1)
        gain = np.where(xx > 0, (x * y).sum(-1) / np.where(xx > 0, xx, 1.0), 0.0)
        r = y - gain[:, None] * x
        rms = np.sqrt((r * r).sum(-1) / n)
    return np.where(n >= 16, rms, np.nan)


#: Frames (decoded) at least this far apart are compared (motion beside a fixed marker is slow).
EVERY = 10


def surround_change(frames: dict[int, np.ndarray], corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Change of each marker's surround over ``frames`` (decoded index -> (H, W) uint8; those
    at least :data:`EVERY` apart are used), for markers whose corners ``corners``
    (F, M, 4, 2) px were found: (K - 1, M) rms grey levels between successive frames (in
    index order; the noise), and (K - 1, M) against the first frame that shows the marker
    (what has moved since). NaN where not found."""
    pts = band_points()
    keys = []
    for k in sorted(frames):
        if not keys or k - keys[-1] >= EVERY:
            keys.append(k)
    M = corners.shape[1]
    step = np.full((max(len(keys) - 1, 0), M), np.nan)
    since = step.copy()
    first = np.full((M, len(pts)), np.nan)
    seen = np.zeros(M, bool)  # shown in an earlier frame (its first samples are in ``first``)
    prev, prev_found = first, seen.copy()
    for j, k in enumerate(keys):
        now = _sample(frames[k], corners[k], pts)
        found = np.all(np.isfinite(corners[k]), axis=(1, 2))
        if j:
            step[j - 1] = np.where(found & prev_found, _change(prev, now), np.nan)
            since[j - 1] = np.where(found & seen, _change(first, now), np.nan)
        first[found & ~seen] = now[found & ~seen]
        seen |= found
        prev, prev_found = now, found
    return step, since


def changing(step: np.ndarray, since: np.ndarray) -> tuple[np.ndarray, float]:
    """Which markers (M,) bool had something move beside them, from :func:`surround_change`:
    the largest change since the first frame above :data:`CHANGE_RATIO` times the median change
    between successive frames (over all the markers given: the noise, with the codec's) and
    above :data:`MIN_CHANGE_GREY`; and that median (grey levels)."""
    if not np.isfinite(step).any():
        return np.zeros(since.shape[1], bool), math.nan
    typical = float(np.nanmedian(step))
    worst = np.max(np.where(np.isfinite(since), since, -np.inf), axis=0)
    return (worst > CHANGE_RATIO * typical) & (worst > MIN_CHANGE_GREY), typical
