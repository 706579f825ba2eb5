"""Marker corners in an image: OpenCV's ArUco detector, then a template (ECC) fit.

Corners are (4, 2) float pixel coordinates (pixel centres at integers, OpenCV's convention)
in the marker's own order: top-left, top-right, bottom-right, bottom-left of the printed
pattern. The detector finds and identifies markers; ``refine_ecc`` moves the four corners
to the homography that best maps the known pattern onto the image (cv2.findTransformECC,
MOTION_HOMOGRAPHY), which is an order of magnitude more precise than corner refinement alone
(see ``bench_corners``). Searching windows predicted from the previous frames keeps the cost
per frame small; a marker missing from its window is looked for over the whole frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["ECC_CRITERIA", "Finder", "MAX_SAMPLE_SPACING_PX", "MIN_CORRELATION", "MIN_SAMPLES_PER_CELL", "Pattern",
           "Stack", "Template", "Templates", "corner_weight", "detect", "detector", "fit_batch", "pattern", "refine_ecc",
           "samples_per_cell", "stack", "window"]

Corners = dict[int, np.ndarray]  # marker id -> (4, 2) px


def detector(dictionary: str, refine: str = "contour") -> cv2.aruco.ArucoDetector:
    """An ArUco detector for ``dictionary`` (e.g. "DICT_4X4_50") with corner refinement
    ``refine``: "none", "subpix" (tuned window) or "contour"."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = {"none": cv2.aruco.CORNER_REFINE_NONE,
                                     "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
                                     "contour": cv2.aruco.CORNER_REFINE_CONTOUR}[refine]
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.005
    params.minMarkerPerimeterRate = 0.01
    params.adaptiveThreshWinSizeMin = 5
    params.adaptiveThreshWinSizeMax = 25
    params.adaptiveThreshWinSizeStep = 10
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.ArucoDetector(d, params)


#: The image is widened by this many px (its edge rows and columns repeated) before the
#: detector sees it: ArUco's detector misses a marker whose black square lies 6-16 px from the
#: image edge (27 px markers on synthetic frames; a reference 10 px from the top of a 6 deg
#: tilted view was never found, and the mapping fell back on the bracket's references).
EDGE_PAD = 24


def detect(gray: np.ndarray, det: cv2.aruco.ArucoDetector, offset=(0, 0)) -> Corners:
    """Every marker the detector finds in ``gray`` (H, W) uint8: id -> (4, 2) px, shifted by
    ``offset`` (x, y) px (the window's top-left corner in the frame)."""
    padded = cv2.copyMakeBorder(gray, EDGE_PAD, EDGE_PAD, EDGE_PAD, EDGE_PAD, cv2.BORDER_REPLICATE)
    corners, ids, _ = det.detectMarkers(padded)
    if ids is None:
        return {}
    off = np.asarray(offset, float) - EDGE_PAD
    return {int(i): c.reshape(4, 2).astype(float) + off for i, c in zip(ids.ravel(), corners)}


def window(corners: np.ndarray, shape: tuple[int, int], grow: float) -> tuple[int, int, int, int]:
    """Search window (x0, y0, x1, y1) px around ``corners`` (4, 2), grown on every side by
    ``grow`` times the marker's size, clipped to the image ``shape`` (H, W)."""
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    pad = grow * float(np.max(hi - lo)) + 4
    x0, y0 = np.floor(lo - pad).astype(int)
    x1, y1 = np.ceil(hi + pad).astype(int) + 1
    return max(x0, 0), max(y0, 0), min(x1, shape[1]), min(y1, shape[0])


# --------------------------------------------------------------------------------------------
# template (ECC) refinement


@dataclass(frozen=True)
class Template:
    """The printed pattern of one marker as a float32 image with a white margin, and where its
    four corners lie in that image (px, pixel-centre convention)."""

    image: np.ndarray
    corners: np.ndarray


@dataclass
class Templates:
    """Templates of one dictionary, made on demand at ``px_per_cell`` pixels per bit cell."""

    dictionary: str
    px_per_cell: int = 4
    # into the printed one-cell quiet border, not up to its edge (whose surround is unknown):
    # 0.75 cell fits best on synthetic frames (bench_corners: 0.01 px; 0.5 cell 0.04, 1 cell 0.05)
    margin_cells: float = 0.75
    _cache: dict = field(default_factory=dict)

    def get(self, marker_id: int, corners: np.ndarray | None = None) -> Template:
        """The template of ``marker_id``; with ``corners`` (4, 2) px where it is seen, at least
        as fine as :func:`samples_per_cell` asks there."""
        ppc = self.px_per_cell if corners is None else max(self.px_per_cell, samples_per_cell(corners, self.dictionary))
        key = (marker_id, ppc)
        if key not in self._cache:
            d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
            cells = d.markerSize + 2
            side = cells * ppc
            img = cv2.aruco.generateImageMarker(d, marker_id, side, borderBits=1)
            m = int(round(self.margin_cells * ppc))
            img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
            c = np.array([[0, 0], [side, 0], [side, side], [0, side]], float) + m - 0.5
            self._cache[key] = Template(img.astype(np.float32), c)
        return self._cache[key]


#: The template's samples lie at most this far apart in the image (px), at least
#: :data:`MIN_SAMPLES_PER_CELL` to a bit cell (:func:`samples_per_cell`).
MAX_SAMPLE_SPACING_PX = 1.3
MIN_SAMPLES_PER_CELL = 4


def samples_per_cell(corners: np.ndarray, dictionary: str) -> int:
    """Template samples per bit cell for a marker seen at ``corners`` (4, 2) px: enough that
    they lie at most :data:`MAX_SAMPLE_SPACING_PX` apart in the image, and at least
    :data:`MIN_SAMPLES_PER_CELL`. A template sampled coarser than the image reads a
    large marker's edges between its samples: on the render stage's frames a reference printed
    at 300 mm (7.2 px a cell on the rig camera) came out 0.13-0.15 px off at its centre with 4
    samples a cell, 0.02-0.035 px with 6 (tests/track/test_detect_size.py); the HD bench
    camera's markers (5.3 px a cell) fit with 5 to 0.046 px at the worst corner, 0.16 with 4.
    The rig's markers (4.6-4.9 px a cell) keep 4, which fits them better than 5-8 (0.028 px
    median corner error against 0.041-0.047 on the heights rig's frame at rest)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    side_px = float(np.mean(np.hypot(*(np.roll(corners, -1, axis=0) - corners).T)))
    if not math.isfinite(side_px):
        return MIN_SAMPLES_PER_CELL
    return max(MIN_SAMPLES_PER_CELL, int(math.ceil(side_px / (d.markerSize + 2) / MAX_SAMPLE_SPACING_PX - 1e-9)))


ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-4)
MIN_CORRELATION = 0.85  # below it the pattern is not (wholly) there: occluded or lost


def refine_ecc(gray: np.ndarray, corners: np.ndarray, template: Template,
               max_move: float = 2.0) -> np.ndarray | None:
    """Corners (4, 2) px of the homography that best maps ``template`` onto ``gray`` near the
    first guess ``corners`` (4, 2) px; None if the fit fails, moves a corner by more than
    ``max_move`` px, leaves the image, or matches the pattern worse than MIN_CORRELATION."""
    h, w = gray.shape
    if corners.min() < 2 or corners[:, 0].max() > w - 3 or corners[:, 1].max() > h - 3:
        return None
    x0, y0, x1, y1 = window(corners, gray.shape, 0.35)
    crop = gray[y0:y1, x0:x1].astype(np.float32)
    guess = (corners - (x0, y0)).astype(np.float32)
    H = cv2.getPerspectiveTransform(template.corners.astype(np.float32), guess).astype(np.float32)
    try:
        rho, H = cv2.findTransformECC(template.image, crop, H, cv2.MOTION_HOMOGRAPHY, ECC_CRITERIA, None, 1)
    except cv2.error:
        return None
    out = cv2.perspectiveTransform(template.corners.reshape(-1, 1, 2), H.astype(float)).reshape(4, 2) + (x0, y0)
    if not (rho >= MIN_CORRELATION and np.all(np.isfinite(out)) and np.max(np.abs(out - corners)) <= max_move):
        return None
    return out


# --------------------------------------------------------------------------------------------
# per-frame search


# --------------------------------------------------------------------------------------------
# batched template fit (the tracking hot path)

_SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


@dataclass(frozen=True)
class Pattern:
    """A marker's template prepared for the inverse-compositional fit: sample points ``xy``
    (P, 2) in the marker's normalised square (black square corners at (+-1, +-1), ArUco order
    as :data:`_SQUARE`), the smoothed pattern there ``values`` (P,) (zero mean, unit norm),
    and its steepest-descent images ``sd`` (P, 8) (gradient times the warp Jacobian at the
    identity, for the 8 homography parameters)."""

    values: np.ndarray
    xy: np.ndarray
    sd: np.ndarray


@lru_cache(maxsize=256)
def pattern(dictionary: str, marker_id: int, samples_per_cell: int = 4, margin_cells: float = 0.75,
            smooth_cells: float = 0.1) -> Pattern:
    """Template of marker ``marker_id``: its printed pattern (bits, black border, and
    ``margin_cells`` of the white quiet border) smoothed by a Gaussian of ``smooth_cells``
    (cells), sampled ``samples_per_cell`` times per cell and axis (made once per process: the
    tracking loop and :func:`corner_weight` read the same; treat its arrays as read-only)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    fine = 32  # fine pixels per cell
    img = cv2.aruco.generateImageMarker(d, marker_id, cells * fine, borderBits=1).astype(np.float32) / 255.0
    pad = fine * 2
    img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=1.0)
    img = cv2.GaussianBlur(img, (0, 0), smooth_cells * fine)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    s = samples_per_cell
    n_margin = int(round(margin_cells * s))
    k = np.arange(-n_margin, cells * s + n_margin) + 0.5  # sample centres, in samples from the edge
    u = k / (cells * s) * 2.0 - 1.0  # normalised coordinate
    X, Y = np.meshgrid(u, u)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    # normalised -> fine pixel centre coordinates
    to_fine = lambda c: (c + 1.0) / 2.0 * cells * fine + pad - 0.5
    mx = to_fine(xy[:, 0]).astype(np.float32).reshape(-1, 1)
    my = to_fine(xy[:, 1]).astype(np.float32).reshape(-1, 1)
    T = cv2.remap(img, mx, my, cv2.INTER_LINEAR).ravel().astype(float)
    per = cells * fine / 2.0  # fine pixels per normalised unit
    Tx = cv2.remap(gx, mx, my, cv2.INTER_LINEAR).ravel().astype(float) * per
    Ty = cv2.remap(gy, mx, my, cv2.INTER_LINEAR).ravel().astype(float) * per
    mean, norm = T.mean(), np.linalg.norm(T - T.mean())
    T, Tx, Ty = (T - mean) / norm, Tx / norm, Ty / norm
    # keep the samples that carry position (pattern gradient) and a quarter of the flat ones
    # (they only fix gain and offset): about half the samples, the same information
    grad = np.hypot(Tx, Ty)
    keep = (grad > 0.02 * grad.max()) | (np.arange(len(T)) % 4 == 0)
    T, Tx, Ty, xy = T[keep], Tx[keep], Ty[keep], xy[keep]
    x, y = xy[:, 0], xy[:, 1]
    r = Tx * x + Ty * y
    sd = np.column_stack([Tx * x, Tx * y, Tx, Ty * x, Ty * y, Ty, -r * x, -r * y])
    for a in (T, xy, sd):
        a.setflags(write=False)  # shared by every caller (lru_cache)
    return Pattern(T, xy, sd)


#: The fixed part of the 8 x 8 systems of :func:`_homographies` (rows: the four corners' u
#: equations, then their v equations; columns: h00 h01 h02 h10 h11 h12 h20 h21)
_SQUARE_SYSTEM = np.zeros((8, 8))
_SQUARE_SYSTEM[0:4, 0], _SQUARE_SYSTEM[0:4, 1], _SQUARE_SYSTEM[0:4, 2] = _SQUARE[:, 0], _SQUARE[:, 1], 1.0
_SQUARE_SYSTEM[4:8, 3], _SQUARE_SYSTEM[4:8, 4], _SQUARE_SYSTEM[4:8, 5] = _SQUARE[:, 0], _SQUARE[:, 1], 1.0


def _homographies(corners: np.ndarray) -> np.ndarray:
    """Homographies (M, 3, 3) (H[2, 2] = 1) from the normalised square to image corners
    (M, 4, 2), all at once (the 8 x 8 linear systems of the four correspondences)."""
    M = len(corners)
    A = np.repeat(_SQUARE_SYSTEM[None], M, axis=0)
    A[:, 0:4, 6:8] = -corners[..., 0:1] * _SQUARE  # -u x, -u y
    A[:, 4:8, 6:8] = -corners[..., 1:2] * _SQUARE  # -v x, -v y
    H = np.ones((M, 9))
    H[:, :8] = np.linalg.solve(A, corners.transpose(0, 2, 1).reshape(M, 8, 1))[..., 0]  # rhs: u0..u3, v0..v3
    return H.reshape(M, 3, 3)


def _warp(H: np.ndarray, x: np.ndarray, y: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates (u, v), each (M, P), of template points (x, y) (M, P) under
    homographies H (M, 3, 3); or of homogeneous points ``x`` (M, 3, P) with ``y`` None."""
    X = x if y is None else np.stack([x, y, np.ones_like(x)], axis=1)  # (M, 3, P)
    w = np.matmul(H.astype(X.dtype), X)
    uv = w[:, :2] / w[:, 2:3]
    return uv[:, 0], uv[:, 1]


#: Interpolation of the image at the template's sample points. Bilinear interpolation of a
#: sharp (barely blurred) image is smoother at half-pixel offsets than at whole ones, which pulls
#: the fitted position towards whole pixels (pixel locking, a periodic error of ~0.02-0.05 px
#: as a marker moves by one pixel); bicubic (Keys) interpolation follows the sampled image far
#: more closely. On an uncompressed rendered clip (attitude5, PNG frames) the moving markers'
#: centre error fell from 0.012 px rms (max 0.050) to 0.005 px (max 0.028), for ~8 % more time.
_INTERP = cv2.INTER_CUBIC


def _sample(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bicubic samples (M, P) of ``img`` at image coordinates (u, v) (M, P), float32."""
    return cv2.remap(img, u.astype(np.float32, copy=False), v.astype(np.float32, copy=False), _INTERP,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float32)


@dataclass(frozen=True)
class Stack:
    """Templates of M markers stacked for :func:`fit_batch`, with the fixed blocks of the
    normal equations: T (M, P), x, y (M, P), Jt (M, 10, P) = [sd, T, w] transposed, S_ss
    (M, 8, 8), S_sT and S_s1 (M, 8); w (M, P): 1 for a pattern's samples, 0 for the padding
    that brings patterns of different lengths to P (it weighs nothing in the fit)."""

    T: np.ndarray
    x: np.ndarray
    y: np.ndarray
    Jt: np.ndarray
    S_ss: np.ndarray
    S_sT: np.ndarray
    S_s1: np.ndarray
    X: np.ndarray  # (M, 3, P): homogeneous sample points [x, y, 1]
    w: np.ndarray  # (M, P): sample weights, 1 or 0 (padding)

    def take(self, rows) -> "Stack":
        return Stack(*(a[rows] for a in (self.T, self.x, self.y, self.Jt, self.S_ss, self.S_sT, self.S_s1, self.X,
                                         self.w)))


def stack(patterns: list[Pattern]) -> Stack:
    """Stack patterns for :func:`fit_batch`.

    Patterns keep different numbers of samples; each is padded to the longest with samples of
    weight zero (at its first sample's place, with no pattern value or gradient). Padding by
    repeating a pattern's first samples instead counted the top rows of its quiet border twice,
    where a blur brings in the marker's unknown surround: 0.7 px of defocus then moved marker
    centres by up to 0.02 px (tests/track/test_detect_blur.py)."""
    P = max(len(p.values) for p in patterns)
    w = np.stack([np.arange(P) < len(p.values) for p in patterns]).astype(np.float32)
    take = [np.where(np.arange(P) < len(p.values), np.arange(P), 0) for p in patterns]
    T = np.stack([p.values[k] for p, k in zip(patterns, take)]) * w
    sd = np.stack([p.sd[k] for p, k in zip(patterns, take)]) * w[..., None]
    n = w.sum(axis=1, keepdims=True)
    T -= w * (T.sum(axis=1, keepdims=True) / n)  # zero mean, unit norm over each pattern's samples
    norm = np.linalg.norm(T, axis=1, keepdims=True)
    T, sd = (T / norm).astype(np.float32), (sd / norm[..., None]).astype(np.float32)
    xy = np.stack([p.xy[k] for p, k in zip(patterns, take)]).astype(np.float32)
    Jt = np.ascontiguousarray(np.concatenate([sd, T[..., None], w[..., None]], axis=2).transpose(0, 2, 1))
    S_ss = np.einsum("mpi,mpj->mij", sd, sd)
    X = np.ascontiguousarray(np.concatenate([xy, np.ones_like(xy[..., :1])], axis=2).transpose(0, 2, 1))
    return Stack(T, np.ascontiguousarray(xy[..., 0]), np.ascontiguousarray(xy[..., 1]), Jt, S_ss,
                 np.einsum("mpi,mp->mi", sd, T), sd.sum(axis=1), X, w)


#: The normalised square's corners, homogeneous (3, 4)
_SQH = np.vstack([_SQUARE.T, np.ones(4)])


#: :func:`_normal_inverse` of the stacks seen last, by identity: the tracking loop fits the
#: same few stacks (Finder keeps them) frame after frame. Holding the stack keeps its id unique.
_NORMAL_INVERSES: dict[int, tuple[Stack, np.ndarray]] = {}


def _normal_matrices(st: Stack) -> np.ndarray:
    """The normal matrices (M, 10, 10) of :func:`fit_batch` at unit gain: the blocks
    [[S_ss, S_sT, S_s1], [S_sT, T.T, sum T], [S_s1, sum T, n]] of the stack (the gain g scales
    the first eight rows and columns, which :func:`fit_batch` takes out of the step)."""
    M = len(st.T)
    A = np.empty((M, 10, 10))
    A[:, :8, :8] = st.S_ss
    A[:, :8, 8] = A[:, 8, :8] = st.S_sT
    A[:, :8, 9] = A[:, 9, :8] = st.S_s1
    A[:, 8, 8] = np.einsum("mp,mp->m", st.T, st.T)
    A[:, 8, 9] = A[:, 9, 8] = st.T.sum(axis=1)
    A[:, 9, 9] = st.w.sum(axis=1)
    return A


def _normal_inverse(st: Stack) -> np.ndarray:
    """Inverses (M, 10, 10) of :func:`_normal_matrices`, kept for the stacks seen last."""
    hit = _NORMAL_INVERSES.get(id(st))
    if hit is not None and hit[0] is st:
        return hit[1]
    inv = np.linalg.inv(_normal_matrices(st))
    if len(_NORMAL_INVERSES) >= 16:
        _NORMAL_INVERSES.clear()
    _NORMAL_INVERSES[id(st)] = (st, inv)
    return inv


def fit_batch(img: np.ndarray, corners: np.ndarray, st: Stack, iterations: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Refine the corners (M, 4, 2) px of M markers at once by inverse-compositional
    Gauss-Newton: the homography of each marker's template (``st``, see :func:`stack`) onto
    the grey image ``img`` (H, W), with a gain and offset per marker. From a prediction a
    tenth of a pixel off, two iterations reach the noise floor (~0.003 px; bench_corners).
    Returns the corners (M, 4, 2) and each marker's correlation with its pattern (M,) at the last
    position sampled
    (1 = perfect; low: occluded or lost).

    Per-sample work (P samples per marker) is float32, the 10-parameter systems float64. The
    normal matrix is the stack's at unit gain scaled by the gain g (rows and columns of the
    eight warp parameters), so it is inverted once per call, not solved once per iteration."""
    M, P = st.T.shape
    if M == 0:
        return corners, np.zeros(0)
    H = _homographies(corners)
    T, wt = st.T, st.w
    n = wt.sum(axis=1)
    A_inv = _normal_inverse(st)
    I = _sample(img, *_warp(H, st.X))
    o = np.einsum("mp,mp->m", I, wt) / n
    g = np.einsum("mp,mp->m", I, T)  # T has zero mean
    D = np.zeros((M, 9))  # the update's homography, row-major
    D[:, 8] = 1.0
    for it in range(iterations):
        if it:
            I = _sample(img, *_warp(H, st.X))
        r = T * g.astype(np.float32)[:, None]
        r += o.astype(np.float32)[:, None]
        r -= I
        b = np.matmul(st.Jt, r[..., None])  # (M, 10, 1) float32: J^T r at unit gain
        step = -np.matmul(A_inv, b)[..., 0]  # (M, 10), the warp part still divided by g
        step[:, :8] /= g[:, None]
        D[:, :8] = step[:, :8]
        D[:, 0] += 1.0
        D[:, 4] += 1.0
        H = np.matmul(H, np.linalg.inv(D.reshape(M, 3, 3)))
        g = g + step[:, 8]
        o = o + step[:, 9]
    # the correlation at the last sampled position, a few thousandths of a pixel from the final
    # one: as good a test of the pattern being there, without sampling the image once more
    Ic = (I - (np.einsum("mp,mp->m", I, wt) / n)[:, None]) * wt
    rho = np.einsum("mp,mp->m", Ic, T) / np.maximum(np.sqrt(np.einsum("mp,mp->m", Ic, Ic)), 1e-12)
    w = np.matmul(H, _SQH)  # (M, 3, 4)
    return (w[:, :2] / w[:, 2:]).transpose(0, 2, 1), rho


@lru_cache(maxsize=None)
def corner_weight(dictionary: str, marker_id: int) -> float:
    """The share (dimensionless, ~0.5) of a marker's corner offsets from its centre with which
    its four fitted corners should enter a rigid fit of corners, so that the marker's own turn
    weighs as much as the template fit determines it, no more.

    A rigid fit of corners takes them as independent points of equal error, which makes a
    marker's turn as well known as its place is over the corners' radius r. The template fit's
    corners are not independent (one homography), and its turn is known worse than that:
    from the fit's covariance at the identity (the inverse normal matrix, noise-limited), the
    share is sigma_centre / (sigma_turn r) = 0.49-0.56 over DICT_4X4_50's patterns; the same
    from the scatter of fits to noisy drawn markers, and the pixel locking of a marker moved in
    steps (turn 200-370 urad rms against 3 mpx for its centre at 27 px across) needs about as
    much. Shrinking the offsets (layout and measured alike) by the share multiplies the turn's
    weight by its square and leaves the centre's alone."""
    A = np.linalg.inv(_normal_matrices(stack([pattern(dictionary, marker_id)]))[0])[:8, :8]
    x, y = _SQUARE.T
    # corner displacements (u0, v0, u1, v1, ...) under the 8 parameters of an update at the
    # identity (columns as fit_batch's D: h00 h01 h02 h10 h11 h12 h20 h21)
    J = np.zeros((8, 8))
    J[0::2, 0], J[0::2, 1], J[0::2, 2], J[0::2, 6], J[0::2, 7] = x, y, 1.0, -x * x, -x * y
    J[1::2, 3], J[1::2, 4], J[1::2, 5], J[1::2, 6], J[1::2, 7] = x, y, 1.0, -x * y, -y * y
    C = J @ A @ J.T
    centre = np.zeros((2, 8))
    centre[0, 0::2] = centre[1, 1::2] = 0.25
    turn = np.zeros(8)  # mean over the corners of (r x e) / |r|^2, |r|^2 = 2
    turn[0::2], turn[1::2] = -y / 8, x / 8
    var_centre = np.trace(centre @ C @ centre.T) / 2  # per axis
    return float(np.sqrt(var_centre / (turn @ C @ turn)) / np.sqrt(2.0))


@dataclass
class Finder:
    """Finds the expected markers in successive frames.

    ``find(gray, predicted)``: markers with a prediction (id -> (4, 2) px, from the previous
    frames) are fitted together by :func:`fit_batch` straight from it; one that fails (low
    correlation: occluded, or lost) is looked for by the detector in a window around its
    prediction. The whole frame is searched in the first frame, every ``full_every`` frames
    while a marker seen before is lost (so it is re-acquired soon), and every ``idle_every``
    frames otherwise (markers of the layout not in view yet). Detections are refined by the
    same template fit (or kept as they are with ``templates`` False). ``find_rows`` is the
    same on arrays: one row per expected id in sorted order (:attr:`order`), NaN where none.
    """

    det: cv2.aruco.ArucoDetector
    dictionary: str
    expected: frozenset[int]
    templates: bool = True
    grow: float = 0.6
    full_every: int = 8
    idle_every: int = 100
    max_move: float = 2.0
    _since_full: int = 10**9
    _seen: np.ndarray | None = None  # (M,) bool over ``order``
    _patterns: dict = field(default_factory=dict)
    _stacks: dict = field(default_factory=dict)
    _samples: dict = field(default_factory=dict)  # id -> template samples per cell, set when first detected

    def __post_init__(self):
        self.order = tuple(sorted(self.expected))
        self.index = {m: i for i, m in enumerate(self.order)}
        self._seen = np.zeros(len(self.order), bool)

    def prepare(self) -> None:
        """Make the templates of every expected marker now (else on first use)."""
        for i in self.order:
            self._pattern(i)

    def _pattern(self, i: int) -> Pattern:
        key = (i, self._samples.get(i, MIN_SAMPLES_PER_CELL))
        if key not in self._patterns:
            self._patterns[key] = pattern(self.dictionary, i, key[1])
        return self._patterns[key]

    def _sized(self, mid: int, corners: np.ndarray) -> None:
        """Take the template's sampling of marker ``mid`` from where it is first detected
        (:func:`samples_per_cell`): a marker keeps its size in the image over a clip."""
        if mid not in self._samples:
            self._samples[mid] = samples_per_cell(corners, self.dictionary)

    def _stack(self, ids: tuple[int, ...]) -> Stack:
        key = tuple((i, self._samples.get(i, MIN_SAMPLES_PER_CELL)) for i in ids)
        if key not in self._stacks:
            if len(self._stacks) > 64:
                self._stacks.clear()
            self._stacks[key] = stack([self._pattern(i) for i in ids])
        return self._stacks[key]

    def _fit_rows(self, gray: np.ndarray, rows: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Template fit of the markers ``rows`` (K,) (sorted, into :attr:`order`) from their
        guesses ``C`` (K, 4, 2): (the rows fitted, their corners (k, 4, 2))."""
        h, w = gray.shape
        inside = (C.min(axis=(1, 2)) >= 3) & (C[:, :, 0].max(axis=1) <= w - 4) & (C[:, :, 1].max(axis=1) <= h - 4)
        if not inside.all():
            rows, C = rows[inside], C[inside]
        if not len(rows):
            return rows, C
        out, rho = fit_batch(gray, C, self._stack(tuple(self.order[r] for r in rows)))
        moved = np.max(np.abs(out - C), axis=(1, 2))
        ok = (rho >= MIN_CORRELATION) & (moved <= self.max_move) & np.all(np.isfinite(out), axis=(1, 2))
        return (rows, out) if ok.all() else (rows[ok], out[ok])

    def _fit(self, gray: np.ndarray, guesses: Corners) -> Corners:
        rows = np.array(sorted(self.index[i] for i in guesses), int)
        if not len(rows):
            return {}
        rows, out = self._fit_rows(gray, rows, np.stack([guesses[self.order[r]] for r in rows]))
        return {self.order[r]: c for r, c in zip(rows, out)}

    def find(self, gray: np.ndarray, predicted: Corners) -> tuple[Corners, set[int]]:
        """(corners of the expected markers found, unexpected ids seen) in frame ``gray``;
        ``predicted``: expected ids only."""
        pred = np.full((len(self.order), 4, 2), np.nan)
        for m, c in predicted.items():
            pred[self.index[m]] = c
        rows, unknown = self.find_rows(gray, pred)
        return {m: rows[i] for i, m in enumerate(self.order) if np.isfinite(rows[i, 0, 0])}, unknown

    def find_rows(self, gray: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, set[int]]:
        """:meth:`find` on arrays: predictions (M, 4, 2) px for :attr:`order` (NaN rows:
        none) -> (corners found (M, 4, 2), NaN where not; unexpected ids seen)."""
        unknown: set[int] = set()
        found = np.full_like(pred, np.nan)
        have = np.isfinite(pred).all(axis=(1, 2))
        ok = np.zeros(len(pred), bool)
        predicted = np.flatnonzero(have)
        if self.templates and len(predicted):
            rows, out = self._fit_rows(gray, predicted, pred[predicted])
            found[rows] = out
            ok[rows] = True
        fresh: dict[int, np.ndarray] = {}  # row -> detected corners
        for r in predicted[~ok[predicted]]:
            mid = self.order[r]
            x0, y0, x1, y1 = window(pred[r], gray.shape, self.grow)
            got = detect(gray[y0:y1, x0:x1], self.det, (x0, y0))
            if mid in got:
                fresh[r] = got[mid]
                self._sized(mid, got[mid])
        self._since_full += 1
        lost = self._seen & ~ok
        if fresh:
            lost[list(fresh)] = False
        if self._since_full >= (self.full_every if lost.any() else self.idle_every):
            self._since_full = 0
            for mid, c in detect(gray, self.det).items():
                r = self.index.get(mid)
                if r is not None:
                    self._sized(mid, c)
                    if not ok[r]:
                        fresh.setdefault(r, c)
                else:
                    unknown.add(mid)
        if fresh:
            rows = np.array(sorted(fresh), int)
            C = np.stack([fresh[r] for r in rows])
            if self.templates:
                rows, C = self._fit_rows(gray, rows, C)
            found[rows] = C
            ok[rows] = True
        self._seen |= ok
        return found, unknown
