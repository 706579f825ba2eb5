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

__all__ = ["CameraPose", "NO_SHAKE_BELOW", "apply", "exp_batch", "fit_homography", "fit_shake", "fit_shake_batch",
           "fit_shake_points", "homography_jacobian", "normalised", "rot", "shake_evidence", "shaken", "table_points",
           "table_points_batch", "table_points_jacobian", "undistort"]


def rot(phi: float) -> np.ndarray:
    """The (2, 2) matrix of a turn by ``phi`` (rad) about +y acting on (x, z) (rig.py)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, s], [-s, c]])


def undistort(px: np.ndarray, camera: Camera) -> np.ndarray:
    """Ideal pinhole pixel coordinates (N, 2) of distorted image points ``px`` (N, 2)."""
    n = camera.normalised(px)
    return n @ camera.K[:2, :2].T + camera.K[:2, 2]


def normalised(px: np.ndarray, camera: Camera) -> np.ndarray:
    """Normalised image coordinates (N, 2) (undistorted x/z, y/z) of image points ``px`` (N, 2)
    (:meth:`pipeline.rig.Camera.normalised`: the distortion inverted to convergence)."""
    return camera.normalised(px)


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


#: Shakes smaller than this (rad) are fitted as no shake. The fit once composed its iterates
#: through cv2.Rodrigues, whose matrix -> vector conversion returns zero for any turn whose sine
#: is below 1e-5: a smaller shake came back as zero, with its residual and covariance at zero.
#: Kept so that the track results stay as they were: on a clip without shake (the sample) the
#: fitted shake is the reference corners' noise, 2-4e-6 rad, and zero is nearer the truth there;
#: 0.0 fits every shake (the sample's ejection velocity then moves by -0.016 %).
NO_SHAKE_BELOW = 1e-5

#: Gauss-Newton stops after a step this small (rad): the next would be ~1e-16 rad.
_SHAKE_STEP_TOL = 1e-10


def _exp(omega: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) of rotation vector ``omega`` (3,) rad (Rodrigues' formula,
    in the form exact for small turns; 3 x 3 work is cheaper in Python floats than in numpy)."""
    wx, wy, wz = float(omega[0]), float(omega[1]), float(omega[2])
    th2 = wx * wx + wy * wy + wz * wz
    if th2 == 0.0:
        return np.eye(3)
    th = math.sqrt(th2)
    a = math.sin(th) / th
    b = 2.0 * math.sin(0.5 * th) ** 2 / th2  # (1 - cos th) / th^2 without cancellation
    return np.array([[1 - b * (wy * wy + wz * wz), b * wx * wy - a * wz, b * wx * wz + a * wy],
                     [b * wx * wy + a * wz, 1 - b * (wx * wx + wz * wz), b * wy * wz - a * wx],
                     [b * wx * wz - a * wy, b * wy * wz + a * wx, 1 - b * (wx * wx + wy * wy)]])


def _log(S: np.ndarray) -> np.ndarray:
    """The rotation vector (3,) rad of a rotation matrix ``S`` (3, 3) turning by less than pi/2,
    exact for small turns (unlike cv2.Rodrigues, see :data:`NO_SHAKE_BELOW`)."""
    a = 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])  # sin(turn) * axis
    s = math.sqrt(float(a @ a))
    if s == 0.0:
        return a
    return a * (math.atan2(s, 0.5 * (S[0, 0] + S[1, 1] + S[2, 2] - 1.0)) / s)


def _projection(P: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (2N,) of the pinhole projections of camera-frame points ``P`` (N, 3) m against
    normalised image points ``obs`` (N, 2) (all x first, then all y), and their derivative
    (2N, 3) with respect to a small rotation ``delta`` of the points, P -> Exp(delta) P."""
    uv = P[:, :2] / P[:, 2:3]
    a, b = uv[:, 0], uv[:, 1]
    ab = a * b
    # d(x/z, y/z)/dP @ dP/d(delta), with dP/d(delta) = -[P]x (P -> P + delta x P)
    J = np.empty((2, len(P), 3))
    J[0, :, 0] = -ab
    J[0, :, 1] = 1.0 + a * a
    J[0, :, 2] = -b
    J[1, :, 0] = -1.0 - b * b
    J[1, :, 1] = ab
    J[1, :, 2] = a
    return (uv - obs).T.ravel(), J.reshape(-1, 3)


def fit_shake_points(P0: np.ndarray, obs: np.ndarray, iterations: int = 4
                     ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The shake rotation that best maps camera-frame points ``P0`` (N, 3) m (of the unshaken
    camera, N >= 3) to their normalised image points ``obs`` (N, 2): its matrix S (3, 3),
    X_cam = S P0, its rotation vector ``omega`` (3,) rad, the rms residual (normalised units,
    at the last point the Gauss-Newton evaluated) and the normal matrix J^T J (3, 3) there
    (the covariance of ``omega`` is rms^2 pinv(J^T J), rad^2)."""
    S = np.eye(3)
    r, J = _projection(P0, obs)
    for k in range(iterations):
        if k:
            r, J = _projection(P0 @ S.T, obs)
        JtJ = J.T @ J
        try:
            step = -np.linalg.solve(JtJ, J.T @ r)
        except np.linalg.LinAlgError:  # degenerate references: the least-norm step
            step = -np.linalg.lstsq(J, r, rcond=None)[0]
        if k == 0 and math.sqrt(float(step @ step)) < NO_SHAKE_BELOW:
            break  # no shake (see NO_SHAKE_BELOW); residual and normal matrix at zero
        S = _exp(step) @ S
        if np.max(np.abs(step)) < _SHAKE_STEP_TOL:
            break
    return S, _log(S), math.sqrt(float(r @ r) / max(len(r) - 3, 1)), JtJ


def exp_batch(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices (F, 3, 3) of rotation vectors (F, 3) rad (:func:`_exp` of each)."""
    w = np.asarray(omega, float)
    th2 = np.einsum("fi,fi->f", w, w)
    th = np.sqrt(th2)
    safe = np.where(th2 > 0, th, 1.0)
    a = np.where(th2 > 0, np.sin(th) / safe, 1.0)
    b = np.where(th2 > 0, 2.0 * np.sin(0.5 * th) ** 2 / np.where(th2 > 0, th2, 1.0), 0.5)
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _projection_batch(P: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_projection` of F frames at once: points (F, N, 3), observations (F, N, 2) ->
    residuals (F, 2N) and derivatives (F, 2N, 3)."""
    uv = P[..., :2] / P[..., 2:3]
    a, b = uv[..., 0], uv[..., 1]
    ab = a * b
    J = np.empty((len(P), 2, P.shape[1], 3))
    J[:, 0, :, 0], J[:, 0, :, 1], J[:, 0, :, 2] = -ab, 1.0 + a * a, -b
    J[:, 1, :, 0], J[:, 1, :, 1], J[:, 1, :, 2] = -1.0 - b * b, ab, a
    return (uv - obs).transpose(0, 2, 1).reshape(len(P), -1), J.reshape(len(P), -1, 3)


def fit_shake_batch(P0: np.ndarray, obs: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fit_shake_points` for F frames that see the same points ``P0`` (N, 3) m, with
    normalised observations ``obs`` (F, N, 2): the shake matrices (F, 3, 3), rotation vectors
    (F, 3) rad and rms residuals (F,) (normalised units), each frame stopped as the single
    fit stops it (no shake below :data:`NO_SHAKE_BELOW`; a step under the tolerance)."""
    F = len(obs)
    S = np.repeat(np.eye(3)[None], F, axis=0)
    rms = np.zeros(F)
    active = np.ones(F, bool)
    dof = max(2 * P0.shape[0] - 3, 1)
    for k in range(iterations):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        P = np.einsum("nj,fij->fni", P0, S[idx])
        r, J = _projection_batch(P, obs[idx])
        rms[idx] = np.sqrt(np.einsum("fi,fi->f", r, r) / dof)
        JtJ = np.einsum("fki,fkj->fij", J, J)
        g = np.einsum("fki,fk->fi", J, r)
        try:
            step = -np.linalg.solve(JtJ, g[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a degenerate frame among them: each on its own
            step = np.stack([-np.linalg.lstsq(Ji, ri, rcond=None)[0] for Ji, ri in zip(J, r)])
        if k == 0:
            still = np.sqrt(np.einsum("fi,fi->f", step, step)) < NO_SHAKE_BELOW
            active[idx[still]] = False
            idx, step = idx[~still], step[~still]
        S[idx] = exp_batch(step) @ S[idx]
        active[idx[np.max(np.abs(step), axis=1) < _SHAKE_STEP_TOL]] = False
    omega = np.stack([_log(Si) for Si in S]) if F else np.zeros((0, 3))
    return S, omega, rms


def shake_evidence(P0: np.ndarray, obs: np.ndarray, S: np.ndarray, omega: np.ndarray) -> float:
    """How far the fitted shake varies beyond what the references' own scatter explains: the
    mean over frames of (omega - its mean)^T C^-1 (omega - its mean) / 3, with C the covariance
    of omega (rad^2) that the reference markers' scatter about the fit implies. ``P0`` (4 K, 3)
    m: the K references' corners in the unshaken camera frame; ``obs`` (F, 4 K, 2) normalised;
    ``S`` (F, 3, 3), ``omega`` (F, 3): the per-frame fit (:func:`fit_shake_batch`).

    The scatter is taken marker by marker (the mean residual of each marker's four corners, its
    variation over the frames): a codec or a light moves a marker's corners together, so the
    corners are not independent. About 1 (0.1-3 seen on the benches) where the fit follows the
    references' noise alone; thousands under a real shake of a pixel. NaN where it cannot say
    (fewer than two references, or too few frames)."""
    F, N = obs.shape[:2]
    K = N // 4
    dof = 2 * K - 3
    if dof < 1 or F < 10:
        return math.nan
    r, J = _projection_batch(np.einsum("nj,fij->fni", P0, S), obs)
    rc = r.reshape(F, 2, K, 4).mean(axis=3).reshape(F, 2 * K)
    ok = np.all(np.isfinite(rc), axis=1) & np.all(np.isfinite(omega), axis=1)
    if ok.sum() < 10:
        return math.nan
    rc = rc[ok] - rc[ok].mean(axis=0)  # a reference's steady offset (its survey) is not scatter
    Jc = J[ok].reshape(-1, 2, K, 4, 3).mean(axis=(0, 3)).reshape(2 * K, 3)
    s2 = float(np.mean(np.einsum("fi,fi->f", rc, rc))) / dof
    info = Jc.T @ Jc / max(s2, 1e-300)
    d = omega[ok] - omega[ok].mean(axis=0)
    return float(np.mean(np.einsum("fi,ij,fj->f", d, info, d)) / 3.0)


def table_points_batch(pose: CameraPose, S: np.ndarray, norm: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """:func:`table_points` through the pose turned by each frame's shake ``S`` (F, 3, 3), for
    normalised points ``norm`` (F, N, 2) at ``heights`` (N,) m: world (x, z) (F, N, 2) m. The
    turn is about the camera centre, which stays where it is."""
    C = pose.centre
    R = S @ pose.R  # (F, 3, 3)
    d = np.einsum("fni,fij->fnj", norm, R[:, :2]) + R[:, 2][:, None, :]
    s = (np.asarray(heights, float)[None, :] - C[1]) / d[..., 1]
    return C[::2] + s[..., None] * d[..., ::2]


def fit_shake(pose: CameraPose, world: np.ndarray, obs: np.ndarray, iterations: int = 4
              ) -> tuple[np.ndarray, float, np.ndarray]:
    """The shake rotation ``omega`` (3,) rad that best maps world points (N, 3) m to their
    normalised image points ``obs`` (N, 2), the rms residual (px) and the covariance of
    ``omega`` (3, 3) rad^2 from that residual (Gauss-Newton; the rotation is small)."""
    _, omega, rms, JtJ = fit_shake_points(world @ pose.R.T + pose.t, obs, iterations)
    return omega, rms * pose.f, rms**2 * np.linalg.pinv(JtJ)


def table_points(pose: CameraPose, norm: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """World (x, z) (N, 2) m where the viewing rays of normalised image points ``norm`` (N, 2)
    meet the horizontal planes at ``heights`` (N,) (world y, m)."""
    C = pose.centre
    d = norm @ pose.R[:2] + pose.R[2]  # R^T [x, y, 1], world directions (N, 3)
    s = (np.asarray(heights, float) - C[1]) / d[:, 1]
    return C[::2] + s[:, None] * d[:, ::2]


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
