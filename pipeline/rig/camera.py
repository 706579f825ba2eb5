"""Camera file: pinhole intrinsics, OpenCV distortion and the camera's pose over the table."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.common import MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError

__all__ = ["Camera", "DEFAULT_CAMERA", "INTRINSICS", "UNDISTORT_CRITERIA", "load_camera", "require_pose", "write_camera"]

#: The calibrated parameters, in the order of :attr:`Camera.intrinsics_cov` and of the camera
#: file's ``[uncertainty] intrinsics_covariance``: the pinhole's (px) and the distortion's.
INTRINSICS = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3")

DEFAULT_CAMERA = PROJECT_ROOT / "markers" / "camera.toml"

#: OpenCV's ``undistortPoints`` inverts the distortion model by a fixed-point iteration, five
#: steps by default: enough for the rig camera's mild barrel (1e-6 px), not for a short lens. A
#: camera 4.6 m over the table with k1 = -0.22 came back up to 1.0 px off (0.04 px median) at the
#: default; here it iterates until the point reprojects within 1e-8 px (at most 100 steps; 2.5x
#: the default's time on the rig camera, 6 ms per 50 000 points).
UNDISTORT_CRITERIA = (3, 100, 1e-8)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, steps, eps (px)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with OpenCV distortion, posed over the table.

    ``K`` (3, 3) px; ``dist`` (5,) [k1, k2, p1, p2, k3]; ``size`` (width, height) px;
    ``rvec``, ``tvec`` map world (m) to camera: X_cam = R(rvec) X_world + tvec (both zero: the
    pose is not located yet, :attr:`located`). What the file states of its own uncertainty
    (None: nothing): ``intrinsics_cov`` (9, 9), the covariance of :data:`INTRINSICS` from the
    calibration (px^2, px, dimensionless products); ``centre_unc`` (3,) m, the standard
    uncertainty of the camera centre's world x, y, z from ``pipeline camera locate``.
    """

    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    rvec: np.ndarray
    tvec: np.ndarray
    source: str = ""
    intrinsics_cov: np.ndarray | None = None
    centre_unc: np.ndarray | None = None

    def with_intrinsics(self, p: np.ndarray) -> "Camera":
        """This camera with its :data:`INTRINSICS` set to ``p`` (9,), pose and the rest kept."""
        p = np.asarray(p, float)
        K = np.array([[p[0], 0.0, p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])
        return replace(self, K=K, dist=p[4:9].copy())

    def intrinsics_steps(self) -> list[np.ndarray]:
        """One standard deviation (9,) of :data:`INTRINSICS` along each independent direction of
        :attr:`intrinsics_cov` (its eigenvectors times the roots of their eigenvalues: together
        they make up the covariance, correlations included); none without one."""
        if self.intrinsics_cov is None:
            return []
        w, V = np.linalg.eigh(self.intrinsics_cov)
        return [V[:, k] * float(np.sqrt(w[k])) for k in range(len(w)) if w[k] > 0]

    def refit_pose(self, world: np.ndarray, img: np.ndarray) -> "Camera":
        """This camera with its pose refitted (Levenberg-Marquardt from its own) to world points
        ``world`` (N, 3) m seen at ``img`` (N, 2) px, its intrinsics held."""
        import cv2

        r, t = cv2.solvePnPRefineLM(np.asarray(world, np.float64).reshape(-1, 1, 3),
                                    np.asarray(img, np.float64).reshape(-1, 1, 2), self.K, self.dist,
                                    np.asarray(self.rvec, float).reshape(3, 1).copy(),
                                    np.asarray(self.tvec, float).reshape(3, 1).copy(),
                                    (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
        return replace(self, rvec=r.ravel(), tvec=t.ravel())

    @property
    def intrinsics(self) -> np.ndarray:
        """The :data:`INTRINSICS` (9,) of this camera."""
        K = self.K
        return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *np.asarray(self.dist, float)[:5]])

    def project(self, world_xyz: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points (N, 3) in metres, with distortion."""
        import cv2

        pts = np.asarray(world_xyz, float).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, self.rvec, self.tvec, self.K, self.dist)
        return px.reshape(-1, 2)

    def normalised(self, px: np.ndarray) -> np.ndarray:
        """Normalised image coordinates (N, 2) (undistorted x/z, y/z in the camera frame) of
        image points ``px`` (N, 2) px: the distortion model inverted to convergence."""
        import cv2

        pts = np.ascontiguousarray(px, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.K, self.dist, criteria=UNDISTORT_CRITERIA).reshape(-1, 2)

    @property
    def located(self) -> bool:
        """True if the file carries a pose (``pipeline camera locate`` was run)."""
        return bool(np.any(self.tvec) or np.any(self.rvec))

    @property
    def centre(self) -> np.ndarray:
        """The camera centre in the world (3,) m (meaningless unless :attr:`located`)."""
        import cv2

        R, _ = cv2.Rodrigues(np.asarray(self.rvec, float))
        return -R.T @ np.asarray(self.tvec, float)


def require_pose(camera: Camera, why: str = "the camera-model mapping") -> None:
    """InputError (one line, naming the file and the fix) if ``camera`` has no located pose."""
    if not camera.located:
        raise InputError(camera.source or None, "pose",
                         f"no camera pose, which {why} needs: run `pipeline camera locate VIDEO --layout FILE "
                         f"--camera {camera.source or 'FILE'}` on footage showing the reference markers")


def load_camera(path: str | Path = DEFAULT_CAMERA) -> Camera:
    """Read a camera file: ``[intrinsics]`` fx_px, fy_px, cx_px, cy_px, width_px, height_px;
    ``[distortion]`` k1, k2, p1, p2, k3 (OpenCV model, dimensionless); ``[pose]`` rvec_rad
    (3, Rodrigues world->camera) and tvec_mm (3); without ``[pose]`` (a camera calibrated but
    not located) both are zero and :attr:`Camera.located` is False. An optional
    ``[uncertainty]`` (1-sigma) holds ``intrinsics_covariance`` (9 x 9 over :data:`INTRINSICS`,
    written by ``pipeline camera calibrate``) and ``centre_mm`` (3, the camera centre's world
    x, y, z, written by ``pipeline camera locate``)."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"intrinsics", "distortion"}, {"units", "note", "pose", "uncertainty"})
    it = top.sub("intrinsics")
    it.check_keys({"fx_px", "fy_px", "cx_px", "cy_px", "width_px", "height_px"})
    K = np.array([[it.number("fx_px", positive=True), 0.0, it.number("cx_px")],
                  [0.0, it.number("fy_px", positive=True), it.number("cy_px")], [0.0, 0.0, 1.0]])
    size = (int(it.number("width_px", positive=True)), int(it.number("height_px", positive=True)))
    # a focal length under a pixel, or one 1000 times the image, is no camera: the matrix is
    # (numerically) singular and every mapping through it meaningless
    for key in ("fx_px", "fy_px"):
        if not 1.0 <= it.number(key) <= 1000.0 * max(size):
            raise InputError(path, f"intrinsics.{key}", f"{it.number(key):g} px makes a singular camera matrix "
                             f"(expected 1 to {1000 * max(size)} px); recalibrate with pipeline camera calibrate")
    ds = top.sub("distortion")
    ds.check_keys({"k1", "k2", "p1", "p2", "k3"})
    dist = np.array([ds.number(k) for k in ("k1", "k2", "p1", "p2", "k3")])
    cov, centre_unc = _uncertainty(top) if "uncertainty" in top.data else (None, None)
    if "pose" not in top.data:
        return Camera(K, dist, size, np.zeros(3), np.zeros(3), str(path), cov, centre_unc)
    po = top.sub("pose")
    po.check_keys({"rvec_rad", "tvec_mm"})
    return Camera(K, dist, size, po.vector("rvec_rad", 3), po.vector("tvec_mm", 3) * MM, str(path), cov, centre_unc)


def _uncertainty(top: TomlTable) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ``[uncertainty]`` table: (intrinsics covariance (9, 9) or None, centre u (3,) m or None)."""
    un = top.sub("uncertainty")
    un.check_keys(set(), {"intrinsics_covariance", "centre_mm"})
    cov = centre = None
    if "intrinsics_covariance" in un.data:
        rows = un.data["intrinsics_covariance"]
        expected = (f"a symmetric positive semi-definite 9 x 9 matrix over {', '.join(INTRINSICS)} "
                    "(as pipeline camera calibrate writes it)")
        if not isinstance(rows, list) or len(rows) != 9:
            raise InputError(top.path, "uncertainty.intrinsics_covariance", f"expected {expected}")
        cov = np.array([TomlTable(top.path, f"uncertainty.intrinsics_covariance[{i}]", {"row": r}).vector("row", 9)
                        for i, r in enumerate(rows)])
        scale = np.sqrt(np.abs(np.diag(cov))) + 1e-300
        unit = cov / np.outer(scale, scale)  # the correlations: unit-free, so one tolerance for all
        if not np.allclose(unit, unit.T, atol=1e-9) or np.linalg.eigvalsh(0.5 * (unit + unit.T)).min() < -1e-9:
            raise InputError(top.path, "uncertainty.intrinsics_covariance", f"expected {expected}")
        cov = 0.5 * (cov + cov.T)
    if "centre_mm" in un.data:
        centre = un.vector("centre_mm", 3)
        if np.any(centre < 0):
            raise InputError(top.path, "uncertainty.centre_mm", f"expected three standard uncertainties >= 0 mm, "
                             f"got {centre.tolist()}")
        centre = centre * MM
    return cov, centre


def write_camera(camera: Camera, path: str | Path, note: str = "") -> None:
    """Write ``camera`` in the format :func:`load_camera` reads."""
    K, d = camera.K, camera.dist
    r, t = camera.rvec, camera.tvec / MM
    text = (f'units = "px; distortion dimensionless; rvec rad (Rodrigues, world->camera); tvec mm; '
            f'uncertainty 1-sigma (covariance in the parameters\' units, centre mm)"\n'
            f'note = "{note}"\n\n[intrinsics]\nfx_px = {float(K[0, 0])!r}\nfy_px = {float(K[1, 1])!r}\n'
            f'cx_px = {float(K[0, 2])!r}\ncy_px = {float(K[1, 2])!r}\nwidth_px = {camera.size[0]}\n'
            f'height_px = {camera.size[1]}\n\n[distortion]\n'
            + "".join(f"{k} = {float(v)!r}\n" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), d))
            + f"\n[pose]\nrvec_rad = [{', '.join(repr(float(v)) for v in r)}]\n"
            f"tvec_mm = [{', '.join(repr(float(v)) for v in t)}]\n")
    if camera.intrinsics_cov is not None or camera.centre_unc is not None:
        text += "\n[uncertainty]\n"
        if camera.intrinsics_cov is not None:
            text += "".join(["# 1-sigma covariance over ", ", ".join(INTRINSICS), " (their units' products)\n",
                             "intrinsics_covariance = [\n"]
                            + [f"  [{', '.join(repr(float(v)) for v in row)}],\n" for row in camera.intrinsics_cov]
                            + ["]\n"])
        if camera.centre_unc is not None:
            text += f"centre_mm = [{', '.join(repr(float(v) / MM) for v in camera.centre_unc)}]\n"
    Path(path).write_text(text)
