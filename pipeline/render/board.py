"""A synthetic ChArUco calibration clip (the board is described by :mod:`pipeline.rig.board`).

:func:`render_board_clip` draws the board moved through the
view of a known camera, for checking the calibration against exact ground truth:

- board poses are tilted up to ~45 deg and spread over the image on a shuffled grid of cells;
- each output pixel is supersampled ``ss`` x ``ss`` times; every sample is undistorted with
  the camera's own model (once per clip), carried onto the board plane by the pose's
  homography and read from a high-resolution board texture with ``cv2.remap``; the samples are
  block-averaged (anti-aliasing), blurred (Gaussian) and given Gaussian noise.

Board frame (OpenCV's): origin at the board's top-left corner, x along the squares across,
y along the squares down, z into the board; the board's front faces the camera when its z
axis points away from it. Pixel centres are at integer coordinates (OpenCV's convention).

The clip is a folder of ``frame_NNNN.png`` beside ``camera.toml`` (the true camera) and
``views.toml`` (the true board pose and blur of every frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.common import MM, TomlTable, read_toml
from pipeline.rig import Board, Camera, write_camera

__all__ = ["Texture", "board_poses", "board_texture", "load_views",
           "render_board_clip", "render_view", "undistorted_grid"]


# --------------------------------------------------------------------------------------------
# poses


def _rotation(tilt_x: float, tilt_y: float, roll: float) -> np.ndarray:
    """Rotation (3, 3) board->camera: roll about the optical axis after tilts about x and y (rad)."""
    cx, sx, cy, sy, cz, sz = (math.cos(tilt_x), math.sin(tilt_x), math.cos(tilt_y), math.sin(tilt_y),
                              math.cos(roll), math.sin(roll))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


def board_poses(camera: Camera, board: Board, n: int, rng: np.random.Generator, *,
                distance: tuple[float, float] | None = None, max_tilt: float = math.radians(35),
                visible: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """``n`` board poses (rvecs (n, 3) rad, tvecs (n, 3) m, board->camera) spread over the view.

    Board centres aim at a shuffled grid of image cells; tilts about x and y are uniform in
    +-``max_tilt``, roll in +-30 deg; distance uniform in ``distance`` (m; default: the board
    spans 35-55 % of the image width). A pose is redrawn until at least ``visible`` of the
    corners fall inside the image (10 px margin) and the board faces the camera.
    """
    W, H = camera.size
    fx = camera.K[0, 0]
    bw, bh = board.extent
    if distance is None:
        distance = (fx * bw / (0.55 * W), fx * bw / (0.35 * W))
    cols, rows = 5, 4
    cells = [(i, j) for i in range(cols) for j in range(rows)]
    obj = board.corners()
    rvecs, tvecs = [], []
    order: list[tuple[int, int]] = []
    while len(rvecs) < n:
        if not order:
            order = [cells[k] for k in rng.permutation(len(cells))]
        i, j = order.pop()
        for _ in range(200):
            px = np.array([[(i + rng.uniform()) / cols * W, (j + rng.uniform()) / rows * H]])
            ray = camera.normalised(px)[0]
            z = rng.uniform(*distance)
            centre = np.array([ray[0] * z, ray[1] * z, z])
            R = _rotation(rng.uniform(-max_tilt, max_tilt), rng.uniform(-max_tilt, max_tilt),
                          rng.uniform(-math.pi / 6, math.pi / 6))
            t = centre - R @ np.array([bw / 2, bh / 2, 0.0])
            if R[:, 2] @ centre / np.linalg.norm(centre) < 0.3 or _horizon_in_view(camera, R):
                continue
            rvec = cv2.Rodrigues(R)[0].ravel()
            img, _ = cv2.projectPoints(obj, rvec, t, camera.K, camera.dist)
            img = img.reshape(-1, 2)
            inside = np.all((img > 10) & (img < np.array([W, H]) - 11), axis=1)
            if inside.mean() >= visible:
                rvecs.append(rvec)
                tvecs.append(t)
                break
    return np.array(rvecs), np.array(tvecs)


def _horizon_in_view(camera: Camera, R: np.ndarray) -> bool:
    """True if rays through the image corners can run parallel to or away from a board
    plane of rotation ``R`` (board->camera) seen from in front."""
    W, H = camera.size
    px = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float)
    rays = camera.normalised(px)
    rays = np.column_stack([rays, np.ones(4)])
    return bool(np.any(rays @ R[:, 2] / np.linalg.norm(rays, axis=1) < 0.1))


# --------------------------------------------------------------------------------------------
# rendering


@dataclass(frozen=True)
class Texture:
    """The printed board as a float32 image: ``px`` texture pixels per metre, the board's
    top-left corner at texture pixel coordinate ``origin`` (x = y), ink and paper grey levels."""

    image: np.ndarray
    px: float
    origin: float


def board_texture(board: Board, px_per_square: int = 160, margin_squares: float = 0.5,
                  ink: float = 25.0, paper: float = 230.0) -> Texture:
    """The board printed on white paper with ``margin_squares`` of margin, as a Texture."""
    sx, sy = board.squares
    img = board.cv().generateImage((sx * px_per_square, sy * px_per_square), marginSize=0, borderBits=1)
    m = int(round(margin_squares * px_per_square))
    img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
    img = ink + (paper - ink) * img / 255.0
    # texture pixel centre k sits at board coordinate (k + 0.5 - m) / px
    return Texture(img.astype(np.float32), px_per_square / board.square, m - 0.5)


def undistorted_grid(camera: Camera, ss: int) -> np.ndarray:
    """Normalised undistorted coordinates (H*ss, W*ss, 2) of the ``ss`` x ``ss`` sample points
    of every pixel (sample k of pixel x at x + (k + 0.5)/ss - 0.5), float32 (~1e-5 px).

    The model is undistorted exactly at every pixel centre (and one pixel beyond the border)
    and interpolated linearly in between: over 1/ss px the map's curvature leaves < 1e-6 px.
    """
    W, H = camera.size
    gx, gy = np.meshgrid(np.arange(-1, W + 1, dtype=float), np.arange(-1, H + 1, dtype=float))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    und = camera.normalised(pts).reshape(H + 2, W + 2, 2)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    out = np.empty((H * ss, W * ss, 2), np.float32)
    for i, oy in enumerate(offs):
        ry = _blend(und, oy, axis=0)
        for j, ox in enumerate(offs):
            out[i::ss, j::ss] = _blend(ry, ox, axis=1)
    return out


def _blend(a: np.ndarray, o: float, axis: int) -> np.ndarray:
    """Linear interpolation of ``a`` (padded by one sample on both ends of ``axis``) at offset
    ``o`` (|o| < 1) from each inner sample along ``axis``."""
    n = a.shape[axis] - 2
    inner = np.take(a, range(1, n + 1), axis=axis)
    side = np.take(a, range(2, n + 2) if o >= 0 else range(0, n), axis=axis)
    return inner * (1 - abs(o)) + side * abs(o)


def render_view(texture: Texture, grid: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, ss: int,
                blur: float, noise: float, rng: np.random.Generator, background: float = 80.0) -> np.ndarray:
    """One grey frame (H, W) uint8 of the board at pose (``rvec``, ``tvec``) (board->camera,
    rad, m): samples ``grid`` (from :func:`undistorted_grid`) mapped to the board plane, read
    from ``texture``, block-averaged, blurred (Gaussian sigma ``blur`` px) and noised (sigma
    ``noise`` grey levels)."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    Hn = np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec, float)])  # board (X, Y, 1) -> normalised
    T = np.array([[texture.px, 0.0, texture.origin], [0.0, texture.px, texture.origin], [0.0, 0.0, 1.0]])
    M = T @ np.linalg.inv(Hn)  # normalised -> texture px
    edge = np.concatenate([grid[0], grid[-1], grid[:, 0], grid[:, -1]]).astype(float)
    if np.min(edge @ M[2, :2] + M[2, 2]) <= 0:
        raise ValueError("the board plane's horizon is in view; tilt the board less")
    maps = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), M).reshape(grid.shape)
    samples = cv2.remap(texture.image, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=background)
    Hs, Ws = samples.shape
    img = cv2.resize(samples, (Ws // ss, Hs // ss), interpolation=cv2.INTER_AREA)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_board_clip(camera: Camera, board: Board, out: str | Path, *, n_views: int, seed: int,
                      ss: int = 3, blur: tuple[float, float] = (0.5, 0.8), noise: float = 1.5,
                      blurred: int = 0, blurred_sigma: float = 2.5) -> Path:
    """Render ``n_views`` frames of ``board`` seen by ``camera`` into the folder ``out``.

    Per-frame blur sigma is uniform in ``blur`` (px); ``blurred`` of the frames (chosen at
    random) are blurred with ``blurred_sigma`` px instead (for checking frame selection).
    Writes ``frame_NNNN.png``, ``camera.toml`` (the true camera) and ``views.toml`` (true
    poses). Returns ``out``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rvecs, tvecs = board_poses(camera, board, n_views, rng)
    sigmas = rng.uniform(*blur, n_views)
    if blurred:
        sigmas[rng.choice(n_views, size=min(blurred, n_views), replace=False)] = blurred_sigma
    texture = board_texture(board)
    grid = undistorted_grid(camera, ss)
    lines = ['units = "rvec rad (Rodrigues, board->camera); tvec mm; blur px"',
             f'note = "true board poses of the synthetic calibration clip (seed {seed})"', ""]
    for k in range(n_views):
        img = render_view(texture, grid, rvecs[k], tvecs[k], ss, float(sigmas[k]), noise, rng)
        cv2.imwrite(str(out / f"frame_{k:04d}.png"), img)
        lines += ["[[view]]", f'frame = "frame_{k:04d}.png"',
                  f"rvec_rad = [{', '.join(repr(float(v)) for v in rvecs[k])}]",
                  f"tvec_mm = [{', '.join(repr(float(v) / MM) for v in tvecs[k])}]",
                  f"blur_px = {float(sigmas[k])!r}", ""]
    write_camera(camera, out / "camera.toml", note="true camera of the synthetic calibration clip")
    (out / "views.toml").write_text("\n".join(lines))
    return out


def load_views(folder: str | Path) -> list[dict]:
    """The true views of a rendered clip: [{"frame": name, "rvec": (3,) rad, "tvec": (3,) m,
    "blur": px}, ...] from ``folder/views.toml``."""
    path = Path(folder) / "views.toml"
    top = TomlTable(path, "", read_toml(path))
    return [dict(frame=t.string("frame"), rvec=t.vector("rvec_rad", 3), tvec=t.vector("tvec_mm", 3) * MM,
                 blur=t.number("blur_px")) for t in top.tables("view")]
