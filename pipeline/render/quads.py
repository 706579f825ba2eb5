"""Small synthetic frames for the track stage's own tests and corner benchmark: ArUco
patterns (with a white quiet border) warped onto a grey background at known corner positions,
supersampled, blurred and noisy. Not the render stage: no arm, no lighting, no video codec.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["draw_markers", "random_quads"]


def draw_markers(shape: tuple[int, int], quads: dict[int, np.ndarray], dictionary: str,
                 rng: np.random.Generator, *, blur: float = 0.8, noise: float = 1.5,
                 background: float = 128.0, ink: float = 22.0, paper: float = 238.0,
                 ss: int = 4) -> np.ndarray:
    """A grey frame (H, W) uint8 with marker ``id`` drawn so that its black square's corners
    (ArUco order) sit at ``quads[id]`` (4, 2) px (pixel centres at integers); quiet border one
    cell wide; ``ss`` x ``ss`` supersampling, Gaussian blur ``blur`` px and noise ``noise`` grey."""
    H, W = shape
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    cell_px = 16
    side = cells * cell_px
    frame = np.full((H, W), background, np.float32)
    for mid, quad in quads.items():
        pattern = _pattern(dictionary, mid, side, cell_px)
        pattern = ink + (paper - ink) * pattern
        src = np.array([[0, 0], [side, 0], [side, side], [0, side]], np.float32) + cell_px
        quad = np.asarray(quad, float)
        # quiet border corners in the image, to bound the drawing window
        Hq = cv2.getPerspectiveTransform(src, quad.astype(np.float32) + 0.5)  # pixel edges
        full = np.array([[0, 0], [side + 2 * cell_px, 0], [side + 2 * cell_px, side + 2 * cell_px],
                         [0, side + 2 * cell_px]], np.float32)
        outer = cv2.perspectiveTransform(full.reshape(-1, 1, 2), Hq).reshape(-1, 2)
        x0, y0 = np.maximum(np.floor(outer.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(outer.max(axis=0)).astype(int) + 2, [W, H])
        if x1 <= x0 or y1 <= y0:
            continue
        # the window at ss x: edge coordinates (x - x0) * ss
        # pattern pixel centres -> its edge coordinates -> image edges -> window edges at ss x
        # -> window pixel centres
        half = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
        S = (np.linalg.inv(half) @ np.diag([ss, ss, 1.0]) @ np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
             @ Hq @ half)
        size = ((x1 - x0) * ss, (y1 - y0) * ss)
        big = cv2.warpPerspective(pattern, S, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = cv2.warpPerspective(np.ones_like(pattern), S, size, flags=cv2.INTER_NEAREST, borderValue=0.0)
        big *= mask
        small = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        cover = cv2.resize(mask, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        roi = frame[y0:y1, x0:x1]
        frame[y0:y1, x0:x1] = roi * (1 - cover) + small
        if blur > 0:  # only the markers carry detail: blur their windows (grown by 3 sigma)
            b = int(math.ceil(3 * blur)) + 1
            wx0, wy0, wx1, wy1 = max(x0 - b, 0), max(y0 - b, 0), min(x1 + b, W), min(y1 + b, H)
            frame[wy0:wy1, wx0:wx1] = cv2.GaussianBlur(frame[wy0:wy1, wx0:wx1], (0, 0), blur)
    frame += noise * rng.standard_normal(frame.shape, dtype=np.float32)
    return np.clip(frame + 0.5, 0, 255).astype(np.uint8)


@lru_cache(maxsize=256)
def _pattern(dictionary: str, mid: int, side: int, cell_px: int) -> np.ndarray:
    """The marker's pattern (float32, 0 ink .. 1 paper) with a one-cell quiet border."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    pattern = cv2.aruco.generateImageMarker(d, mid, side, borderBits=1).astype(np.float32) / 255.0
    return cv2.copyMakeBorder(pattern, cell_px, cell_px, cell_px, cell_px, cv2.BORDER_CONSTANT, value=1.0)


def random_quads(rng: np.random.Generator, n: int, shape: tuple[int, int]) -> dict[int, np.ndarray]:
    """``n`` non-overlapping marker quads (4, 2) px in an image of ``shape`` (H, W): sides
    25-45 px, any rotation, corners jittered by 0.4 px (a slight perspective)."""
    quads, centres = {}, []
    while len(quads) < n:
        s, a = rng.uniform(25, 45), rng.uniform(0, 2 * math.pi)
        c = rng.uniform(40, [shape[1] - 40, shape[0] - 40])
        if any(np.hypot(*(c - d)) < 75 for d in centres):
            continue
        centres.append(c)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        quads[len(quads)] = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * s / 2) @ R.T + c + rng.normal(0, 0.4, (4, 2))
    return quads
