"""The template fit under blur: a symmetric blur (defocus) of a marker moves no fitted centre.

Markers are drawn here, independently of the render stage: the printed pattern (bits, black
border, one white quiet cell) on a grey surround, warped into the frame by a known homography
on a grid 8 times finer per axis and box-averaged (pixel coverage), then blurred by a Gaussian.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.track import detect as dt

DICTIONARY = "DICT_4X4_50"
SS = 8  # supersampling per axis
PPC = 32  # source pixels per bit cell


def _draw(marker_id: int, corners: np.ndarray, size=(120, 120), ink=22.0, paper=238.0,
          surround=(196.0, 60.0)) -> np.ndarray:
    """Frame (H, W) float32 grey with marker ``marker_id`` whose black square has image
    corners ``corners`` (4, 2) px (pixel-centre convention) on a surround of two greys split
    along the marker's bisector (a marker at a link's edge: link on one side, table on the
    other), so that a blur brings a different grey into each side of the quiet border."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY))
    cells = d.markerSize + 2
    bits = cv2.aruco.generateImageMarker(d, marker_id, cells, borderBits=1)
    grid = np.pad(bits, 1, constant_values=255).astype(np.float32) / 255.0
    src = cv2.resize(ink + grid * (paper - ink), None, fx=PPC, fy=PPC, interpolation=cv2.INTER_NEAREST)
    # source pixel edges: the black square spans [PPC, PPC * (cells + 1)] in edge coordinates
    sq = np.array([[PPC, PPC], [PPC * (cells + 1), PPC], [PPC * (cells + 1)] * 2, [PPC, PPC * (cells + 1)]], np.float32)
    fine = (corners + 0.5) * SS  # image pixel-centre px -> fine edge coordinates
    H = cv2.getPerspectiveTransform(sq - 0.5, (fine - 0.5).astype(np.float32))  # centre to centre
    W, Hh = size
    big = cv2.warpPerspective(src, H, (W * SS, Hh * SS), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    yy, xx = np.mgrid[0:Hh * SS, 0:W * SS]
    a, b = fine[0] - fine.mean(axis=0), fine[1] - fine.mean(axis=0)  # towards corners 0 and 1
    side = (xx - fine.mean(axis=0)[0]) * (a + b)[0] + (yy - fine.mean(axis=0)[1]) * (a + b)[1] > 0
    big = np.where(big < 0, np.where(side, surround[0], surround[1]), big).astype(np.float32)
    return cv2.resize(big, size, interpolation=cv2.INTER_AREA)


def _corners(centre, side: float, angle: float) -> np.ndarray:
    """Black-square corners (4, 2) px, ArUco order, of a square of ``side`` px at ``centre``
    turned by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
    return np.asarray(centre, float) + sq @ np.array([[c, s], [-s, c]])


TILE = 120  # px, one marker per tile


def _frame(cases) -> tuple[np.ndarray, np.ndarray]:
    """One frame (TILE, TILE * n) float32 with a marker per case (id, centre in its tile (px),
    angle (rad)) side by side, and the true corners (n, 4, 2) px in the frame."""
    tiles, truth = [], []
    for k, (mid, centre, angle) in enumerate(cases):
        c = _corners(centre, 27.4, angle)
        tiles.append(_draw(mid, c, (TILE, TILE)))
        truth.append(c + (k * TILE, 0))
    return np.hstack(tiles), np.stack(truth)


def _fitted_centres(img: np.ndarray, ids, truth: np.ndarray) -> np.ndarray:
    """Centres (n, 2) px of markers ``ids`` fitted together (one stack, as the tracker does)
    from their true corners (n, 4, 2) px moved by 0.05 px."""
    st = dt.stack([dt.pattern(DICTIONARY, m) for m in ids])
    out, rho = dt.fit_batch(img, truth + 0.05, st, iterations=8)
    assert np.all(rho > 0.9)
    return out.mean(axis=1)


CASES = [(mid, (60.0 + fx, 60.0 + fy), ang) for mid, fx, fy, ang in
         ((3, 0.0, 0.0, 0.3), (12, 0.31, 0.77, 1.1), (21, 0.5, 0.25, 2.0), (30, 0.13, 0.62, 0.7),
          (40, 0.9, 0.4, 0.05), (41, 0.45, 0.05, 2.6))]


@pytest.mark.parametrize("sigma", [0.7, 1.0])
def test_defocus_moves_no_centre(sigma):
    """A Gaussian defocus of ``sigma`` px moves no fitted marker centre by 0.006 px or more
    (27 px markers, 3.4 px cells, as on the rig's camera). When each pattern was thinned to
    its own samples and the stack padded them by repeating their first samples (one side of
    the quiet border counted twice), 0.7 px moved some centres by up to 0.02 px."""
    img, truth = _frame(CASES)
    ids = [c[0] for c in CASES]
    sharp = _fitted_centres(img, ids, truth)
    blurred = _fitted_centres(cv2.GaussianBlur(img, (0, 0), sigma), ids, truth)
    shifts = np.hypot(*(blurred - sharp).T)
    assert shifts.max() < 0.006, np.round(shifts, 4)


def test_sharp_centres_on_truth():
    """Unblurred, every fitted centre is on the drawn one to < 0.01 px."""
    img, truth = _frame(CASES)
    err = _fitted_centres(img, [c[0] for c in CASES], truth) - truth.mean(axis=1)
    assert np.hypot(*err.T).max() < 0.01, err
