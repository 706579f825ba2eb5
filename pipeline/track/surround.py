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

import cv2
import numpy as np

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


_SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], np.float32)


def _sample(gray: np.ndarray, corners: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples (P,) of ``gray`` at the band points ``pts`` (P, 2) mapped through the
    homography of the marker's corners (4, 2) px; NaN where a point falls outside the image."""
    H = cv2.getPerspectiveTransform(_SQUARE, np.asarray(corners, np.float32))
    uv = cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
    h, w = gray.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    if not inside.any():
        return np.full(len(pts), np.nan)
    # only the marker's neighbourhood is converted and sampled (a whole frame costs 100 times more)
    x0, y0 = (max(int(np.floor(uv[inside, k].min())) - 1, 0) for k in (0, 1))
    x1, y1 = min(int(np.ceil(uv[inside, 0].max())) + 2, w), min(int(np.ceil(uv[inside, 1].max())) + 2, h)
    crop = gray[y0:y1, x0:x1].astype(np.float32)
    out = cv2.remap(crop, (uv[:, 0] - x0).astype(np.float32).reshape(-1, 1),
                    (uv[:, 1] - y0).astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).ravel()
    return np.where(inside, out, np.nan)


def _change(a: np.ndarray, b: np.ndarray) -> float:
    """Rms (grey levels) of ``b`` less its least-squares gain and offset fit to ``a``."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 16:
        return math.nan
    x, y = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    xx = float(x @ x)
    gain = float(x @ y) / xx if xx > 0 else 0.0
    r = y - gain * x
    return math.sqrt(float(r @ r) / len(r))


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
    step = np.full((max(len(keys) - 1, 0), corners.shape[1]), np.nan)
    since = step.copy()
    first, prev = {}, {}
    for j, k in enumerate(keys):
        now = {}
        for m in range(corners.shape[1]):
            c = corners[k, m]
            if np.all(np.isfinite(c)):
                now[m] = _sample(frames[k], c, pts)
                if j and m in prev:
                    step[j - 1, m] = _change(prev[m], now[m])
                if m in first:
                    since[j - 1, m] = _change(first[m], now[m])
                else:
                    first[m] = now[m]
        prev = now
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
