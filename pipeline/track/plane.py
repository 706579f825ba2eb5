"""From image pixels to the marker plane: undistortion, the per-frame homography fixed by the
reference markers, and where the corners of every marker lie in its own frame.

Marker-plane coordinates are world (x, z) in metres (the plane sits at the layout's height,
parallel to the table). Re-fitting the homography in every frame from the fixed reference
markers means camera shake does not become motion.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.rig import Camera

def rot(phi: float) -> np.ndarray:
    """The (2, 2) matrix of a turn by ``phi`` (rad) about +y acting on (x, z) (rig.py)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, s], [-s, c]])


def undistort(px: np.ndarray, camera: Camera) -> np.ndarray:
    """Ideal pinhole pixel coordinates (N, 2) of distorted image points ``px`` (N, 2)."""
    pts = np.ascontiguousarray(px, dtype=np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, camera.K, camera.dist, P=camera.K)
    return out.reshape(-1, 2)


def fit_homography(img: np.ndarray, plane: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares homography (3, 3) mapping image points (N, 2) px to plane points (N, 2) m,
    N >= 4, and its rms residual in the plane (m)."""
    H, _ = cv2.findHomography(img.reshape(-1, 1, 2), plane.reshape(-1, 1, 2), 0)
    if H is None:
        return np.full((3, 3), np.nan), math.nan
    res = apply(H, img) - plane
    dof = max(2 * len(img) - 8, 1)
    return H, float(np.sqrt(np.sum(res**2) / dof))


def apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 2) mapped through homography ``H`` (3, 3)."""
    p = np.asarray(pts, float)
    h = p @ H[:, :2].T + H[:, 2]
    return h[:, :2] / h[:, 2:3]
