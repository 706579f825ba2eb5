"""From image pixels to the table: the two mappings of the track stage.

Camera model (a calibrated and located camera). The camera file gives the intrinsics ``K``,
the OpenCV distortion and the pose (world -> camera ``R``, ``t``). Per frame only a small
rotation of the camera about its centre is estimated (shake: the rotation vector ``omega``
(3,) rad in the camera frame, X_cam = Exp(omega) (R X_world + t)), from the reference markers'
corners with the calibrated model held. A marker corner is then the point where its viewing
ray meets the horizontal plane at the marker's own height (world y): no plane is assumed
beyond each marker's own, and the references need not surround the arm.

Homography (an uncalibrated camera, or asked for). Undistorted pixels are mapped to world
(x, z) by the homography fitted in every frame to the reference corners; every marker is taken
to lie in the references' plane (the one-plane model), and the mapping is extrapolated
wherever the references do not surround the arm.

Frames: world as in :mod:`pipeline.rig.layout` (y up, table x-z); "normalised" image
coordinates are undistorted pinhole coordinates (x/z, y/z) in the camera frame (dimensionless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.rig import Camera

__all__ = ["CameraPose", "apply", "fit_homography", "fit_shake", "homography_jacobian", "normalised",
           "rot", "shaken", "table_points", "table_points_jacobian", "undistort"]


def rot(phi: float) -> np.ndarray:
    """The (2, 2) matrix of a turn by ``phi`` (rad) about +y acting on (x, z) (rig.py)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, s], [-s, c]])


def undistort(px: np.ndarray, camera: Camera) -> np.ndarray:
    """Ideal pinhole pixel coordinates (N, 2) of distorted image points ``px`` (N, 2)."""
    pts = np.ascontiguousarray(px, dtype=np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, camera.K, camera.dist, P=camera.K)
    return out.reshape(-1, 2)


def normalised(px: np.ndarray, camera: Camera) -> np.ndarray:
    """Normalised image coordinates (N, 2) (undistorted x/z, y/z) of image points ``px`` (N, 2)."""
    pts = np.ascontiguousarray(px, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, camera.K, camera.dist).reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# homography (one plane)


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


def homography_jacobian(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Derivative (N, 2, 8) of the mapped points ``apply(H, pts)`` (N, 2) with respect to the
    first eight entries of ``H`` (row-major, H[2, 2] held)."""
    p = np.asarray(pts, float)
    h = p @ H[:, :2].T + H[:, 2]
    w = h[:, 2]
    out = np.zeros((len(p), 2, 8))
    for r in range(2):
        out[:, r, 3 * r] = p[:, 0] / w
        out[:, r, 3 * r + 1] = p[:, 1] / w
        out[:, r, 3 * r + 2] = 1.0 / w
        out[:, r, 6] = -h[:, r] * p[:, 0] / w**2
        out[:, r, 7] = -h[:, r] * p[:, 1] / w**2
    return out


# --------------------------------------------------------------------------------------------
# camera model


@dataclass(frozen=True)
class CameraPose:
    """A located camera's pose: ``R`` (3, 3) and ``t`` (3,) m map world to camera,
    X_cam = R X_world + t; ``f`` (px) the focal length that turns normalised units into pixels."""

    R: np.ndarray
    t: np.ndarray
    f: float

    @classmethod
    def of(cls, camera: Camera) -> "CameraPose":
        R, _ = cv2.Rodrigues(np.asarray(camera.rvec, float))
        return cls(R, np.asarray(camera.tvec, float), float(math.sqrt(camera.K[0, 0] * camera.K[1, 1])))

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the world (3,) m."""
        return -self.R.T @ self.t


def _rodrigues(omega: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(omega, float).reshape(3, 1))[0]


def shaken(pose: CameraPose, omega: np.ndarray) -> CameraPose:
    """``pose`` turned by the shake rotation ``omega`` (3,) rad about the camera centre."""
    S = _rodrigues(omega)
    return CameraPose(S @ pose.R, S @ pose.t, pose.f)


def fit_shake(pose: CameraPose, world: np.ndarray, obs: np.ndarray, iterations: int = 4
              ) -> tuple[np.ndarray, float, np.ndarray]:
    """The shake rotation ``omega`` (3,) rad that best maps world points (N, 3) m to their
    normalised image points ``obs`` (N, 2), the rms residual (px) and the covariance of
    ``omega`` (3, 3) rad^2 from that residual (Gauss-Newton; the rotation is small)."""
    omega = np.zeros(3)
    P0 = world @ pose.R.T + pose.t
    J = np.zeros((2 * len(world), 3))
    r = np.zeros(2 * len(world))
    for _ in range(iterations):
        P = P0 @ _rodrigues(omega).T
        x, y, z = P[:, 0], P[:, 1], P[:, 2]
        r = np.column_stack([x / z - obs[:, 0], y / z - obs[:, 1]]).ravel()
        # d(proj)/dP @ dP/d(delta) with P -> Exp(delta) P ~ P + delta x P, dP/d(delta) = -[P]x
        du = np.column_stack([-x * y / z**2, 1 + x**2 / z**2, -y / z])
        dv = np.column_stack([-(1 + y**2 / z**2), x * y / z**2, x / z])
        J = np.stack([du, dv], axis=1).reshape(-1, 3)
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        omega = cv2.Rodrigues(_rodrigues(step) @ _rodrigues(omega))[0].ravel()
        if np.max(np.abs(step)) < 1e-12:
            break
    dof = max(len(r) - 3, 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    return omega, float(math.sqrt(s2)) * pose.f, cov


def table_points(pose: CameraPose, norm: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """World (x, z) (N, 2) m where the viewing rays of normalised image points ``norm`` (N, 2)
    meet the horizontal planes at ``heights`` (N,) (world y, m)."""
    C = pose.centre
    d = np.column_stack([norm, np.ones(len(norm))]) @ pose.R  # R^T [x, y, 1], world directions
    s = (np.asarray(heights, float) - C[1]) / d[:, 1]
    return np.column_stack([C[0] + s * d[:, 0], C[2] + s * d[:, 2]])


def table_points_jacobian(pose: CameraPose, norm: np.ndarray, heights: np.ndarray,
                          step: float = 1e-6) -> np.ndarray:
    """Derivative (N, 2, 3) of :func:`table_points` with respect to the shake rotation (m/rad)."""
    base = table_points(pose, norm, heights)
    out = np.zeros((len(norm), 2, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = step
        out[:, :, k] = (table_points(shaken(pose, e), norm, heights) - base) / step
    return out
