"""Camera calibration from a ChArUco board clip, and the camera's pose over the table.

Two steps, each writing the camera file (``markers/<camera>.toml``, see pipeline.rig):

1. :func:`calibrate_camera` - intrinsics and distortion from a clip (video or image folder) of
   the board of ``markers/<board>.toml`` moved through the view. Every frame (or every k-th of
   a long video) is searched with OpenCV's CharucoDetector; the corners are re-refined with a
   window sized to the squares (a window reaching into the markers beside a corner pulls it
   off by ~0.1 px). Views are then chosen, not all taken: the blurred ones go (variance of the
   Laplacian, normalised by contrast and square size, below ``SHARP_FRACTION`` of the sharp
   views'), and of the rest a greedy farthest-point pick over (image position, apparent size,
   tilt direction and amount) keeps up to ``max_views``. ``cv2.calibrateCameraExtended`` gives
   the RMS and per-view reprojection errors; views far above the median are dropped (noted)
   and the camera re-fitted. The pose in the file is left unset (zeros) with a note.
2. :func:`locate_camera` - the world pose from the fixed reference markers of a test clip:
   their corners (template-fitted), averaged over the first frames (the scene is at rest), against their world
   corners in the marker plane (layout), by planar PnP (IPPE, both solutions tried) refined by
   Levenberg-Marquardt; the solution must put the camera above the plane (+y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from pipeline.rig import Board, load_board
from pipeline.errors import PipelineError
from pipeline.rig import Camera, Layout, load_camera, load_layout, write_camera

__all__ = ["CALIB_CRITERIA", "FIT_LIMIT_PX", "LOCATE_FLOOR_PX", "LOCATE_FRAMES", "LOCATE_NOISE_PX",
           "LOCATE_OUTLIER_FACTOR", "MAX_FRAMES", "MAX_VIEWS", "MIN_CORNERS", "MIN_VIEWS",
           "OUTLIER_FACTOR", "OUTLIER_FLOOR_PX", "SHARP_FRACTION", "SUBPIX_CRITERIA", "SYSTEMATIC_LIMIT",
           "WEAK_CENTRE_MM",
           "BoardView", "CalibrationReport", "Location", "calibrate_camera", "centre_uncertainty",
           "charuco_detector", "consistent_pose", "detect_markers", "find_board", "fit_camera",
           "locate", "locate_camera", "reference_world_corners", "refine_corners", "select_views",
           "sharpness", "solve_pose", "view_feature"]

MIN_CORNERS = 12          # a view needs this many ChArUco corners, not all on one row/column
MIN_VIEWS = 8             # fewer usable views than this: refuse to calibrate
MAX_VIEWS = 32            # views kept for the fit (coverage beats numbers past ~30)
MAX_FRAMES = 400          # a longer video is read every k-th frame
SHARP_FRACTION = 0.4      # blurred: normalised sharpness below this fraction of the 90th percentile
OUTLIER_FACTOR = 3.0      # a view is dropped above this many times the median per-view RMS ...
OUTLIER_FLOOR_PX = 0.3    # ... and above this (px)
#: A calibration whose views fit the camera model to more than this RMS (px) is refused: no
#: one lens explains them (sharp board corners fit to 0.04-0.07 px on rendered clips, 0.1-0.3
#: on real ones).
FIT_LIMIT_PX = 1.0
#: ... and so is one whose neighbouring corners' residuals are this alike (neighbour_correlation)
#: at an RMS over SYSTEMATIC_FLOOR_PX: a model error, not the corners' noise (rendered board clips
#: -0.08 to -0.10; two cameras' views in one folder 0.65 at 0.48 px). Over SYSTEMATIC_NOTE the
#: report says the covariance understates the error.
SYSTEMATIC_LIMIT = 0.5
SYSTEMATIC_FLOOR_PX = 0.1
SYSTEMATIC_NOTE = 0.25
LOCATE_FRAMES = 10        # frames at each end of the clip a pose is taken from
#: A reference marker is left out of the pose if its corners sit further off the pose of the
#: others than this many times their own RMS, and further than LOCATE_FLOOR_PX: a reference
#: whose white border something covers (an air pad of the base at rest beside the ESD
#: bracket's references) has its template fit pulled by up to 0.9 px, and with them in, the pose
#: put the arm's markers 2.2 mm off (bench geometry's sparse rig at rest; 1.4 mm without them,
#: from the two far references alone, 0.2 mm through the render's own pose).
LOCATE_OUTLIER_FACTOR = 3.0
LOCATE_FLOOR_PX = 0.1
#: The corners' error taken for the pose's uncertainty at least (px): their steady biases.
LOCATE_NOISE_PX = 0.02
#: A camera centre held no better than this (mm, any axis) is remarked on.
WEAK_CENTRE_MM = 2.0
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-5)
CALIB_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass(frozen=True)
class BoardView:
    """The board found in one frame: ``label`` (file name or "frame N"), ChArUco ``ids`` (N,),
    ``corners`` (N, 2) px, ``sharpness`` (normalised, dimensionless), ``feature`` (5,) for
    coverage (centre x/W, y/H, size, tilt x, tilt y; see :func:`view_feature`)."""

    label: str
    ids: np.ndarray
    corners: np.ndarray
    sharpness: float
    feature: np.ndarray


@dataclass(frozen=True)
class CalibrationReport:
    """What calibration found: the ``camera`` written to ``out``, the RMS reprojection error
    (px) of the views used, per-view RMS (label, px), views dropped as outliers (label, px),
    frames read, frames with the board found, frames dropped as blurred, and notes; the
    parameters' covariance is the camera's (:attr:`Camera.intrinsics_cov`, written to the file)."""

    camera: Camera
    out: str
    rms_px: float
    per_view_px: tuple[tuple[str, float], ...]
    dropped_px: tuple[tuple[str, float], ...]
    frames_read: int
    frames_with_board: int
    blurred: int
    notes: tuple[str, ...] = ()
    alike: float = math.nan  # neighbouring corners' residual correlation (neighbour_correlation)

    @property
    def sigma(self) -> np.ndarray:
        """1-sigma (9,) of fx, fy, cx, cy (px), k1, k2, p1, p2, k3."""
        return np.sqrt(np.diag(self.camera.intrinsics_cov))

    def lines(self) -> list[str]:
        """A short human-readable summary, one item a line."""
        K, d = self.camera.K, self.camera.dist
        s = self.sigma
        out = [f"wrote {self.out}",
               f"frames read {self.frames_read}, board found in {self.frames_with_board}, "
               f"{self.blurred} too blurred, {len(self.per_view_px)} views used",
               f"fx {K[0, 0]:.2f} +- {s[0]:.2f} px, fy {K[1, 1]:.2f} +- {s[1]:.2f} px, "
               f"cx {K[0, 2]:.2f} +- {s[2]:.2f} px, cy {K[1, 2]:.2f} +- {s[3]:.2f} px",
               "distortion k1 k2 p1 p2 k3 = " + " ".join(f"{v:+.5f} +- {u:.5f}" for v, u in zip(d, s[4:])),
               f"RMS reprojection error {self.rms_px:.3f} px; neighbouring corners' residuals alike by "
               f"{self.alike:+.2f} (about 0 for the corners' own noise)",
               "per view (px): " + ", ".join(f"{label} {e:.3f}" for label, e in self.per_view_px)]
        if self.dropped_px:
            out.append("dropped as outliers (px): " + ", ".join(f"{label} {e:.3f}" for label, e in self.dropped_px))
        out += list(self.notes)
        return out


# --------------------------------------------------------------------------------------------
# finding the board


def charuco_detector(board: Board) -> cv2.aruco.CharucoDetector:
    """OpenCV's ChArUco detector for ``board``."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    cp = cv2.aruco.CharucoParameters()
    cp.tryRefineMarkers = True
    return cv2.aruco.CharucoDetector(board.cv(), cp, params)


def refine_corners(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """ChArUco corners (N, 2) px re-refined with ``cv2.cornerSubPix`` in a window that stays
    inside the corner's black squares: half-size 0.7 x (square - marker)/(2 square) of the
    nearest neighbour's distance (the shortest foreshortened square side), 2..8 px."""
    from scipy.spatial import cKDTree

    if len(corners) < 2:
        return corners
    nn = cKDTree(corners).query(corners, k=2)[0][:, 1]
    frac = 0.7 * (board.square - board.marker) / (2 * board.square)
    out = np.array(corners, float)
    for k, (c, n) in enumerate(zip(corners, nn)):
        w = int(np.clip(frac * n, 2, 8))
        p = cv2.cornerSubPix(gray, c.astype(np.float32).reshape(1, 1, 2), (w, w), (-1, -1), SUBPIX_CRITERIA)
        p = p.reshape(2)
        if np.all(np.isfinite(p)) and np.max(np.abs(p - c)) < 0.5 * w:
            out[k] = p
    return out


def sharpness(gray: np.ndarray, corners: np.ndarray) -> float:
    """Variance of the Laplacian over the board's bounding box in ``gray`` (H, W) uint8, divided
    by the squared contrast (5-95 % grey range) and multiplied by the median corner spacing (px):
    an edge's Laplacian energy per area falls with blur and with the edges' density, so this
    compares frames whatever the board's size in the image. Dimensionless."""
    from scipy.spatial import cKDTree

    x0, y0 = np.floor(corners.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 1
    crop = gray[max(y0, 0):y1, max(x0, 0):x1]
    if crop.size < 16:
        return 0.0
    lo, hi = np.percentile(crop, [5, 95])
    contrast = max(float(hi - lo), 1.0)
    lap = cv2.Laplacian(crop, cv2.CV_64F)
    spacing = float(np.median(cKDTree(corners).query(corners, k=2)[0][:, 1]))
    return float(lap.var() / contrast**2 * spacing)


def view_feature(corners: np.ndarray, board_xy: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Coverage feature (5,) of a view: board centre (x/W, y/H), apparent size (sqrt of the
    corners' bounding-box area over the image area), and the tilt vector W * grad(w)/w at the
    centre, where w(x, y) is the homography's image->board scale (about tan(tilt) * W / f).

    ``corners`` (N, 2) px, ``board_xy`` (N, 2) m their board coordinates, ``size`` (W, H) px."""
    W, H = size
    Hm, _ = cv2.findHomography(board_xy.reshape(-1, 1, 2), corners.reshape(-1, 1, 2), 0)
    c = corners.mean(axis=0)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    extent = math.sqrt(float(np.prod(hi - lo)) / (W * H))
    tilt = np.zeros(2)
    if Hm is not None:
        line = np.linalg.inv(Hm)[2]
        w0 = line @ [c[0], c[1], 1.0]
        if abs(w0) > 1e-12:
            tilt = line[:2] / w0 * W
    return np.array([c[0] / W, c[1] / H, extent, tilt[0], tilt[1]])


def find_board(gray: np.ndarray, board: Board, det: cv2.aruco.CharucoDetector, label: str) -> BoardView | None:
    """The board in one grey frame (H, W) uint8, or None if fewer than MIN_CORNERS corners
    (or all on one row or column) are found."""
    cc, ci, _, _ = det.detectBoard(gray)
    if ci is None or len(ci) < MIN_CORNERS:
        return None
    ids = ci.ravel().astype(int)
    nx = board.squares[0] - 1
    if len(set(ids % nx)) < 2 or len(set(ids // nx)) < 2:
        return None
    corners = refine_corners(gray, cc.reshape(-1, 2).astype(float), board)
    xy = board.corners()[ids, :2]
    size = (gray.shape[1], gray.shape[0])
    return BoardView(label, ids, corners, sharpness(gray, corners), view_feature(corners, xy, size))


def _labelled_frames(source: Path, progress: bool):
    """(label, grey frame) pairs of ``source`` (video or image folder), every k-th frame of a
    video longer than MAX_FRAMES; and the step k."""
    from tqdm import tqdm

    from pipeline.track.frames import FolderFrames, open_frames

    src = open_frames(source)
    if isinstance(src, FolderFrames):
        files = src.files()
        labels = [f.name for f in files]
        step = 1
    else:
        _, n = src.claimed()
        step = max(1, math.ceil(n / MAX_FRAMES)) if n else 1
        labels = None

    def gen():
        for i, img in enumerate(tqdm(src, desc="board frames", unit="frame", disable=not progress, leave=False)):
            if i % step == 0:
                yield (labels[i] if labels else f"frame {i}"), img

    return gen(), step


def _diagnose(source: Path, board: Board, first: np.ndarray | None, n: int) -> str:
    """Why no frame gave the board: markers of the board's dictionary seen or not."""
    where = f"no ChArUco board ({board.dictionary}, {board.squares[0]}x{board.squares[1]} squares) found in {n} frames"
    if first is None:
        return f"{where}; is it a board clip?"
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    _, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(first)
    n_markers = board.squares[0] * board.squares[1] // 2
    found = 0 if ids is None else int(np.sum(ids.ravel() < n_markers))
    if found < 4:  # a wrong dictionary still gives the odd false marker
        return (f"{where}: {found} {board.dictionary} board markers in the first frame; check the board "
                f"file's dictionary ({board.source}) against the printed board")
    return (f"{where}: {found} {board.dictionary} board markers are seen but no corners; check squares_x, "
            f"squares_y and marker_mm in {board.source} against the printed board")


# --------------------------------------------------------------------------------------------
# choosing views


def select_views(views: list[BoardView], max_views: int = MAX_VIEWS) -> tuple[list[BoardView], int]:
    """The sharp views, thinned to ``max_views`` by greedy farthest-point sampling of their
    coverage features (starting from the sharpest); and how many were dropped as blurred."""
    s = np.array([v.sharpness for v in views])
    sharp = [v for v in views if v.sharpness >= SHARP_FRACTION * np.percentile(s, 90)]
    blurred = len(views) - len(sharp)
    if len(sharp) <= max_views:
        return sharp, blurred
    F = np.array([v.feature for v in sharp])
    F = F / np.maximum(F.std(axis=0), 1e-9)
    chosen = [int(np.argmax([v.sharpness for v in sharp]))]
    dist = np.linalg.norm(F - F[chosen[0]], axis=1)
    while len(chosen) < max_views:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(F - F[k], axis=1))
    return [sharp[k] for k in sorted(chosen)], blurred


def fit_camera(views: list[BoardView], board: Board, size: tuple[int, int]):
    """``cv2.calibrateCameraExtended`` on ``views``: (rms px, K (3, 3), dist (5,), per-view
    RMS (V,) px, covariance (9, 9) of :data:`pipeline.rig.camera.INTRINSICS`, the residuals'
    correlation between neighbouring corners (:func:`neighbour_correlation`)).

    Fitted from two starts, and the better kept: OpenCV's own (the pinhole from the views'
    homographies, no distortion) and the fit with k3 held at zero. From the first, a strongly
    distorted lens can end in a wrong minimum: the geometry bench's short lens (k1 = -0.22) from
    rendered board clips came out at fx 923 and 3655 px (true 650), RMS 1.2 and 3.7 px, in 2 of
    10 clips, where the second start gave 0.077 px and the true camera."""
    obj = board.corners()
    objs = [obj[v.ids].astype(np.float64).reshape(-1, 1, 3) for v in views]
    imgs = [v.corners.astype(np.float64).reshape(-1, 1, 2) for v in views]
    o32, i32 = [o.astype(np.float32) for o in objs], [i.astype(np.float32) for i in imgs]
    fits = [cv2.calibrateCameraExtended(o32, i32, size, None, None, flags=0, criteria=CALIB_CRITERIA)]
    _, K3, d3, *_ = cv2.calibrateCamera(o32, i32, size, None, None, flags=cv2.CALIB_FIX_K3, criteria=CALIB_CRITERIA)
    fits.append(cv2.calibrateCameraExtended(o32, i32, size, K3, d3, flags=cv2.CALIB_USE_INTRINSIC_GUESS,
                                            criteria=CALIB_CRITERIA))
    rms, K, dist, rvecs, tvecs, _, _, per_view = min(fits, key=lambda f: f[0])
    dist = dist.ravel()[:5]
    return (float(rms), K, dist, per_view.ravel(), intrinsics_covariance(objs, imgs, rvecs, tvecs, K, dist),
            neighbour_correlation(objs, imgs, rvecs, tvecs, K, dist, board.square))


def neighbour_correlation(objs, imgs, rvecs, tvecs, K: np.ndarray, dist: np.ndarray, square: float) -> float:
    """How alike the reprojection residuals of neighbouring board corners are (``square`` m
    apart on the board): sum of r_a . r_b over the neighbouring pairs of every view over the sum
    of (|r_a|^2 + |r_b|^2) / 2 (dimensionless; board points ``objs`` (V of (N, 1, 3)) m, image
    points ``imgs`` (V of (N, 1, 2)) px, the views' poses). About 0 where the residuals are the
    corners' own noise (-0.08 to -0.10 on rendered board clips: the fitted poses take a little);
    near 1 where the model is wrong in a way that varies slowly over the view (0.65 for two
    cameras' views in one folder), and then the stated covariance, which takes the residuals to
    be independent, understates the calibration's error. NaN without neighbours."""
    num = den = 0.0
    for o, i, r, t in zip(objs, imgs, rvecs, tvecs):
        res = (i - cv2.projectPoints(o, r, t, K, dist)[0]).reshape(-1, 2)
        P = o.reshape(-1, 3)
        a, b = np.nonzero(np.triu(np.abs(np.linalg.norm(P[:, None] - P[None], axis=2) - square) < 1e-6 * square))
        num += float(np.sum(res[a] * res[b]))
        den += float(0.5 * np.sum(res[a] ** 2 + res[b] ** 2))
    return num / den if den > 0 else math.nan


def intrinsics_covariance(objs, imgs, rvecs, tvecs, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Covariance (9, 9) of the calibrated fx, fy, cx, cy (px), k1, k2, p1, p2, k3 with every
    view's pose (``rvecs``, ``tvecs``) marginalised out: the fit's normal matrix reduced by
    each view's Schur complement, times the residual variance (sum of squares over the
    observations less the parameters). Board points ``objs`` (V of (N, 1, 3)) m, their image
    points ``imgs`` (V of (N, 1, 2)) px. Its diagonal is OpenCV's ``stdDeviationsIntrinsics``
    squared (the same to 1e-5 on the test board clip); OpenCV gives no correlations, and k1, k2
    and k3 are correlated by up to 0.97: without them a lens's uncertainty is overstated."""
    info = np.zeros((9, 9))
    ss, n = 0.0, 0
    for o, i, r, t in zip(objs, imgs, rvecs, tvecs):
        p, J = cv2.projectPoints(o, r, t, K, dist)
        res = (p - i).ravel()
        ss, n = ss + float(res @ res), n + len(res)
        Je, Ji = J[:, :6], J[:, 6:15]  # the view's rvec, tvec; then fx, fy, cx, cy, k1, k2, p1, p2, k3
        info += Ji.T @ Ji - Ji.T @ Je @ np.linalg.solve(Je.T @ Je, Je.T @ Ji)
    s2 = ss / max(n - 9 - 6 * len(objs), 1)
    return s2 * np.linalg.pinv(info)


def calibrate_camera(source: str | Path, board_path: str | Path, out_path: str | Path, *,
                     progress: bool = True, max_views: int = MAX_VIEWS) -> CalibrationReport:
    """Calibrate the camera from the board clip ``source`` (video file or image folder) of the
    board described in ``board_path``; write the camera file ``out_path`` (pose left unset)."""
    source, out_path = Path(source), Path(out_path)
    board = load_board(board_path)
    det = charuco_detector(board)
    frames, step = _labelled_frames(source, progress)
    views: list[BoardView] = []
    n_read, size, first = 0, None, None
    for label, img in frames:
        n_read += 1
        if size is None:
            size, first = (img.shape[1], img.shape[0]), img
        elif (img.shape[1], img.shape[0]) != size:
            raise PipelineError(f"{source}: {label} is {img.shape[1]}x{img.shape[0]} px, the first frame "
                                f"{size[0]}x{size[1]}; calibrate from frames of one size")
        v = find_board(img, board, det, label)
        if v is not None:
            views.append(v)
    if not views:
        raise PipelineError(f"{source}: {_diagnose(source, board, first, n_read)}")
    chosen, blurred = select_views(views, max_views)
    notes = []
    if step > 1:
        notes.append(f"note: read every {step}th frame of the video")
    if len(chosen) < MIN_VIEWS:
        raise PipelineError(f"{source}: only {len(chosen)} usable board views (need >= {MIN_VIEWS}; "
                            f"{len(views)} with the board, {blurred} too blurred): film the board at more "
                            f"positions and tilts over the whole view, sharp and well lit")
    dropped: list[tuple[str, float]] = []
    for _ in range(3):
        rms, K, dist, per_view, cov, alike = fit_camera(chosen, board, size)
        limit = max(OUTLIER_FACTOR * float(np.median(per_view)), OUTLIER_FLOOR_PX)
        bad = [k for k, e in enumerate(per_view) if e > limit]
        if not bad or len(chosen) - len(bad) < MIN_VIEWS:
            break
        dropped += [(chosen[k].label, float(per_view[k])) for k in bad]
        notes.append(f"note: dropped {len(bad)} view(s) above {limit:.3f} px "
                     f"({OUTLIER_FACTOR:g} x median, at least {OUTLIER_FLOOR_PX} px) and re-fitted")
        chosen = [v for k, v in enumerate(chosen) if k not in bad]
    else:
        rms, K, dist, per_view, cov, alike = fit_camera(chosen, board, size)
    if rms > FIT_LIMIT_PX or (rms > SYSTEMATIC_FLOOR_PX and alike > SYSTEMATIC_LIMIT):
        raise PipelineError(f"{source}: the camera model fits the board views to {rms:.2f} px RMS only, neighbouring "
                            f"corners' residuals alike by {alike:.2f} (the corners' own noise: about 0; refused above "
                            f"{SYSTEMATIC_LIMIT:g} at over {SYSTEMATIC_FLOOR_PX:g} px, or above {FIT_LIMIT_PX:g} px): "
                            "frames from more than one camera or lens setting, a board file unlike the print, or a "
                            "lens beyond the model (k1, k2, p1, p2, k3)")
    if alike > SYSTEMATIC_NOTE:
        notes.append(f"note: neighbouring corners' residuals are alike by {alike:.2f} (about 0 for the corners' own "
                     "noise): part of the residual is the lens model's, and the stated covariance understates the "
                     "calibration's error")
    notes.append("note: pose not located yet; run `pipeline camera locate` on a test clip")
    camera = Camera(K, dist, size, np.zeros(3), np.zeros(3), str(out_path), intrinsics_cov=cov)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_camera(camera, out_path, note=f"calibrated from {source.name} ({len(chosen)} views, RMS {rms:.3f} px, "
                                        f"board {Path(board_path).name}); pose not located yet")
    return CalibrationReport(camera, str(out_path), rms, tuple((v.label, float(e)) for v, e in zip(chosen, per_view)),
                             tuple(dropped), n_read, len(views), blurred, tuple(notes), alike)


# --------------------------------------------------------------------------------------------
# the pose over the table


@dataclass(frozen=True)
class Location:
    """The camera's world pose from the reference markers: the ``camera`` (intrinsics from the
    camera file, pose found), reprojection RMS of the reference corners used (px), the reference
    ids used, frames averaged, the references left out ((id, RMS px off the pose), ...), the
    camera centre's standard uncertainty (m) and which end of the clip the frames are from."""

    camera: Camera
    rms_px: float
    ids: tuple[int, ...]
    frames: int
    left_out: tuple[tuple[int, float], ...] = ()
    centre_unc: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # m, world x, y, z
    stretch: str = "start"  # of the clip the frames come from: "start" or "end"
    #: m, world x, y, z: what the camera file's intrinsics covariance adds to the centre's
    #: uncertainty (the pose found again through intrinsics moved along each of its directions;
    #: None: the file states none). Not written to the file's centre_mm: the track stage moves
    #: the intrinsics and locates again itself (pipeline.track.camera_error).
    centre_unc_intrinsics: tuple[float, float, float] | None = None

    def summary(self) -> str:
        C = -cv2.Rodrigues(self.camera.rvec)[0].T @ self.camera.tvec
        u = np.asarray(self.centre_unc) * 1e3
        text = (f"camera pose from reference markers {', '.join(map(str, self.ids))} over {self.frames} frames "
                f"at the clip's {self.stretch}: "
                f"RMS {self.rms_px:.3f} px; camera centre at world x {C[0]:.3f} m, y {C[1]:.3f} m, z {C[2]:.3f} m "
                f"(+- {u[0]:.1f}, {u[1]:.1f}, {u[2]:.1f} mm from the references")
        ui = None if self.centre_unc_intrinsics is None else np.asarray(self.centre_unc_intrinsics) * 1e3
        text += ("; the camera file states no uncertainty of its intrinsics)" if ui is None else
                 f"; +- {ui[0]:.1f}, {ui[1]:.1f}, {ui[2]:.1f} mm more from the intrinsics' stated uncertainty, "
                 "mostly the height traded against the focal length, which leaves the table's scale: the track stage's "
                 "camera_file finding says what it does at the arm)")
        if self.rms_px > LOCATE_FLOOR_PX:
            text += (f"; the references fit one pose to {self.rms_px:.2f} px only (their template fits reach "
                     "0.03 px): the camera file's distortion or the layout's reference positions are off")
        if np.nanmax(u, initial=0.0) > WEAK_CENTRE_MM:
            text += (f"; the references hold the camera centre to {np.nanmax(u):.0f} mm only: positions away from "
                     "them may be off by millimetres (add references spread over the view)")
        if self.left_out:
            text += ("; left out (corners off the others' pose, their border covered or the layout's position "
                     "wrong?): " + ", ".join(f"{i} ({e:.2f} px)" for i, e in self.left_out))
        return text


def reference_world_corners(layout: Layout) -> dict[int, np.ndarray]:
    """World corners (4, 3) m of every reference marker at its own height, in ArUco corner order."""
    out = {}
    for r in layout.references:
        xz = layout.corners_of(r)
        out[r.id] = np.column_stack([xz[:, 0], np.full(4, layout.height_of(r)), xz[:, 1]])
    return out


def detect_markers(gray: np.ndarray, det: cv2.aruco.ArucoDetector, templates=None) -> dict[int, np.ndarray]:
    """id -> corners (4, 2) px of every marker found in ``gray`` (H, W) uint8; with
    ``templates`` (pipeline.track.detect.Templates) each is refined by the track stage's
    template (ECC) fit, ~0.03 px against ~0.4 px for sub-pixel refinement alone on 27 px
    markers (measured on the rendered test clip); a failed fit keeps the detector's corners.
    Detection is the track stage's (the frame widened by its edge first, so that a marker by
    the frame's edge is found: a reference 10 px from the top of a 6 deg tilted view was missed,
    and the pose of the other three put the sparse rig's arm 20 mm off)."""
    from pipeline.track.detect import detect, refine_ecc

    out = detect(gray, det)
    if templates is not None:
        for mid, c in out.items():
            r = refine_ecc(gray, c, templates.get(mid, c))
            if r is not None:
                out[mid] = r
    return out


def solve_pose(world: np.ndarray, img: np.ndarray, K: np.ndarray, dist: np.ndarray,
               plane_height: float) -> tuple[np.ndarray, np.ndarray, float]:
    """World->camera pose (rvec (3,), tvec (3,)) of world points (N, 3) m, highest at
    ``plane_height``, seen at ``img`` (N, 2) px: for coplanar points IPPE's two solutions, for
    points at several heights SQPnP's, each refined (LM); the one with the camera above the
    points and the smaller error; and its RMS (px)."""
    obj = world.reshape(-1, 1, 3).astype(np.float64)
    pts = img.reshape(-1, 1, 2).astype(np.float64)
    coplanar = float(np.ptp(world[:, 1])) < 1e-9
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, pts, K, dist,
                                             flags=cv2.SOLVEPNP_IPPE if coplanar else cv2.SOLVEPNP_SQPNP)
    best = None
    for r, t in zip(rvecs, tvecs):
        r, t = cv2.solvePnPRefineLM(obj, pts, K, dist, r.copy(), t.copy(),
                                    (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        R = cv2.Rodrigues(r)[0]
        centre = -R.T @ t.ravel()
        proj, _ = cv2.projectPoints(obj, r, t, K, dist)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        if centre[1] > plane_height and (best is None or rms < best[2]):
            best = (r.ravel(), t.ravel(), rms)
    if best is None:
        raise PipelineError("no camera pose above the marker plane fits the reference markers; "
                            "check the references' world_mm (x, z) and angle_deg in the layout")
    return best


def locate(video: str | Path, layout_path: str | Path, camera_path: str | Path,
           n_frames: int = LOCATE_FRAMES) -> Location:
    """The camera's world pose from the reference markers of ``video``: from its first
    ``n_frames`` frames and from its last (the references that agree, the pose of each frame
    averaged: :func:`_located`), whichever holds
    the camera centre better by the geometry of the references it keeps (the largest per-axis
    uncertainty at one corner noise, LOCATE_NOISE_PX). Both ends, because what
    stands beside a reference at rest can pull its corners (an air pad of the base over the
    border of the ESD bracket's references: left out at rest, they fit at the end, when the
    arm has left), and what the arm covers at the end is uncovered at rest."""
    from collections import deque

    from pipeline.track.detect import Templates, detector
    from pipeline.track.frames import open_frames

    video = Path(video)
    layout = load_layout(layout_path)
    camera = load_camera(camera_path)
    det = detector(layout.dictionary, "subpix")
    templates = Templates(layout.dictionary)
    world = reference_world_corners(layout)
    first: list[np.ndarray] = []
    last: deque = deque(maxlen=n_frames)
    frames = 0
    for img in open_frames(video):
        if (img.shape[1], img.shape[0]) != tuple(camera.size):
            raise PipelineError(f"{video}: frames are {img.shape[1]}x{img.shape[0]} px but {camera_path} was "
                                f"calibrated at {camera.size[0]}x{camera.size[1]}; calibrate this camera mode")
        frames += 1
        (first if len(first) < n_frames else last).append(img)
    candidates = []
    for where, stretch in (("start", first), ("end", list(last))):
        per_frame = [{m: c for m, c in detect_markers(img, det, templates).items() if m in world} for img in stretch]
        if any(per_frame):
            candidates.append(replace(_located(camera, world, per_frame), stretch=where))
    if not candidates:
        ids = ", ".join(str(i) for i in sorted(world))
        raise PipelineError(f"{video}: no reference marker (ids {ids} of {layout_path}, {layout.dictionary}) seen "
                            f"in the first or last {min(frames, n_frames)} frames; check the layout's dictionary and "
                            f"reference ids, and that the references are in view")
    # judged by the references' geometry alone (one corner noise for both stretches), so that
    # the stretch with more references, or better spread, wins over a hundredth of a pixel
    def strength(loc: Location) -> float:
        used = np.concatenate([world[i] for i in loc.ids])
        return max(centre_uncertainty(loc.camera, used, LOCATE_NOISE_PX))

    return min(candidates, key=strength)


def _located(camera: Camera, world: dict[int, np.ndarray], per_frame: list[dict[int, np.ndarray]]) -> Location:
    """The :class:`Location` of the references' corners seen in a stretch of frames
    (``per_frame``: id -> (4, 2) px in each frame). Which references agree is judged on their
    median corners (:func:`consistent_pose`); the pose is then fitted in every frame that sees
    them all and averaged: the camera centre, and the turns projected back onto a rotation.
    A camera that shakes turns about its centre, so each frame's centre is the camera's, where
    medians taken corner by corner mix different frames' turns across the references (the
    sparse rig's last frames, shaken by 1.5 px: the centre 7.0 mm off at a stated 2.1)."""
    seen: dict[int, list[np.ndarray]] = {}
    for corners in per_frame:
        for m, c in corners.items():
            seen.setdefault(m, []).append(c)
    img = {i: np.median(np.stack(c), axis=0) for i, c in seen.items()}
    ids, (rvec, tvec, rms), left_out = consistent_pose({i: world[i] for i in img}, img, camera)
    obj = np.concatenate([world[i] for i in ids])
    centres, turns, residuals = [], [], []
    for corners in per_frame:
        if all(i in corners for i in ids):
            px = np.concatenate([corners[i] for i in ids])
            r, t, _ = solve_pose(obj, px, camera.K, camera.dist, float(obj[:, 1].max()))
            R = cv2.Rodrigues(r)[0]
            centres.append(-R.T @ t)
            turns.append(R)
            residuals.append(px - cv2.projectPoints(obj, r, t, camera.K, camera.dist)[0].reshape(-1, 2))
    u = np.array(centre_uncertainty(replace(camera, rvec=rvec, tvec=tvec), obj, rms))
    if centres:
        U, _, Vt = np.linalg.svd(np.mean(turns, axis=0))
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        rvec, tvec = cv2.Rodrigues(R)[0].ravel(), -R @ np.mean(centres, axis=0)
        rms = float(np.sqrt(np.mean(np.sum(np.square(residuals), axis=2))))
        # the centre's uncertainty: the corners' steady error (each corner's mean residual over
        # the frames) through the fit's geometry, and the frames' scatter of the centre over
        # their number
        steady = float(np.sqrt(np.mean(np.sum(np.mean(residuals, axis=0) ** 2, axis=1))))
        u = np.array(centre_uncertainty(replace(camera, rvec=rvec, tvec=tvec), obj, steady))
        if len(centres) > 1:
            u = np.hypot(u, np.std(centres, axis=0, ddof=1) / math.sqrt(len(centres)))
    # the centre's uncertainty goes into the camera file, which the track stage carries to the arm
    located = replace(camera, rvec=rvec, tvec=tvec, centre_unc=np.asarray(u, float))
    return Location(located, rms, ids, len(per_frame), left_out, tuple(float(v) for v in u),
                    centre_unc_intrinsics=centre_from_intrinsics(located, obj, np.concatenate([img[i] for i in ids])))


def centre_from_intrinsics(camera: Camera, world: np.ndarray, img: np.ndarray) -> tuple[float, float, float] | None:
    """Standard uncertainty (m) of the camera centre's world x, y, z that ``camera``'s stated
    intrinsics covariance makes in a pose fitted to world points ``world`` (N, 3) m seen at
    ``img`` (N, 2) px: the pose fitted again (LM from ``camera``'s) through the intrinsics moved
    one standard deviation either way along each of the covariance's directions, the centre's
    half differences root-sum-squared. None if the file states no covariance."""
    steps = camera.intrinsics_steps()
    if not steps:
        return None

    def centre(p: np.ndarray) -> np.ndarray:
        return camera.with_intrinsics(camera.intrinsics + p).refit_pose(world, img).centre

    d = np.array([0.5 * (centre(p) - centre(-p)) for p in steps])
    return tuple(float(v) for v in np.sqrt(np.sum(d**2, axis=0)))


def centre_uncertainty(camera: Camera, world: np.ndarray, rms_px: float) -> tuple[float, float, float]:
    """Standard uncertainty (m) of the camera centre's world x, y, z from a pose fitted to the
    world points ``world`` (N, 3) m with reprojection RMS ``rms_px`` (floored at
    LOCATE_NOISE_PX): the fit's covariance rms^2 (J^T J)^-1 carried to C = -R^T t.

    The template fit's steady biases (0.02-0.06 px a corner) act like this noise: on the
    geometry bench's sparse rig (two references left), 6.2, 1.7, 8.8 mm against 3.8, 1.2,
    6.7 mm off the render's camera; the committed rig's six, 0.3 mm against 0.1 mm."""
    _, J = cv2.projectPoints(world.reshape(-1, 1, 3), camera.rvec, camera.tvec, camera.K, camera.dist)
    J = J[:, :6]
    cov = max(rms_px, LOCATE_NOISE_PX) ** 2 * np.linalg.pinv(J.T @ J)
    p0 = np.concatenate([camera.rvec, camera.tvec]).astype(float)

    def centre(p):
        return -cv2.Rodrigues(p[:3])[0].T @ p[3:]

    Jc = np.empty((3, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-7
        Jc[:, k] = (centre(p0 + d) - centre(p0 - d)) / 2e-7
    return tuple(float(v) for v in np.sqrt(np.diag(Jc @ cov @ Jc.T)))


def consistent_pose(world: dict[int, np.ndarray], img: dict[int, np.ndarray], camera: Camera):
    """The pose (:func:`solve_pose`) of the reference markers that agree with each other:
    ``world`` id -> corners (4, 3) m, ``img`` id -> corners (4, 2) px. While three or more
    remain, the marker with the largest RMS about the pose of all is left out if that RMS
    exceeds LOCATE_OUTLIER_FACTOR times the median of the others' and LOCATE_FLOOR_PX, and the
    pose is fitted again. Returns (ids used, (rvec, tvec, RMS px), ((id, RMS px off the final
    pose), ...) left out)."""

    def pose(ids):
        obj = np.concatenate([world[i] for i in ids])
        return solve_pose(obj, np.concatenate([img[i] for i in ids]), camera.K, camera.dist,
                          float(obj[:, 1].max()))

    def off(r, t, i) -> float:
        proj = cv2.projectPoints(world[i], r, t, camera.K, camera.dist)[0].reshape(-1, 2)
        return float(np.sqrt(np.mean(np.sum((proj - img[i]) ** 2, axis=1))))

    # a marker whose corners are pulled (its border covered) has a shape no pose can fit, so it
    # stands out about the pose of all; judged against the pose of the others instead, a far
    # good marker stands out more (the others' pose extrapolated to it)
    ids = sorted(img)
    while len(ids) >= 3:
        r, t, _ = pose(ids)
        e = {i: off(r, t, i) for i in ids}
        worst = max(e, key=e.get)
        rest = float(np.median([e[i] for i in ids if i != worst]))
        if e[worst] <= max(LOCATE_OUTLIER_FACTOR * rest, LOCATE_FLOOR_PX):
            break
        ids.remove(worst)
    best = pose(ids)
    left_out = tuple((i, off(best[0], best[1], i)) for i in sorted(set(img) - set(ids)))
    return tuple(ids), best, left_out


def locate_camera(video: str | Path, layout_path: str | Path, camera_path: str | Path,
                  out_path: str | Path | None = None) -> Location:
    """Locate the camera over the table from ``video``'s reference markers (:func:`locate`)
    and write the camera file ``out_path`` (default: ``camera_path``, updated in place).
    Returns the location, its camera naming the file written."""
    loc = locate(video, layout_path, camera_path)
    out = Path(out_path) if out_path is not None else Path(camera_path)
    old = _note(camera_path)
    write_camera(loc.camera, out, note=(old + "; " if old else "") +
                 f"pose from {Path(video).name}: references {', '.join(map(str, loc.ids))}, RMS {loc.rms_px:.3f} px")
    return replace(loc, camera=replace(loc.camera, source=str(out)))


def _note(path: str | Path) -> str:
    """The note of a camera file, without an earlier pose remark."""
    import tomllib

    try:
        note = str(tomllib.loads(Path(path).read_text()).get("note", ""))
    except (OSError, tomllib.TOMLDecodeError):
        return ""
    note = note.split("; pose from ")[0]
    return note.replace("; pose not located yet", "").replace('"', "'")
