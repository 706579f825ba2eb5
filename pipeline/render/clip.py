"""Render stage: synthetic high-speed footage of the air-table ejection test, with its truth.

A camera looks down on the air table (world frame of :mod:`pipeline.rig`): the fixed ESD
bracket and rail, the movable base, each rigid group of the arm as a shaped body on its
air-float pads, ArUco markers where ``markers/layout.toml`` puts them, fixed reference markers
on posts and on the bracket. The arm moves as :func:`pipeline.model.simulate.simulate` says.

Exactness. Markers are drawn by warping their bit pattern into the frame with the homography
from the marker square to the pixels of its four projected (distorted) corners, on a grid
``supersample`` times finer per axis, then box-averaged (``INTER_AREA``), so a marker's
corners, edges and centre are where the camera model puts them to a few thousandths of a
pixel (``bench()`` measures it). Motion blur averages ``sub_exposures`` positions spread over
the shutter time; a frame's time is the middle of its exposure. Bodies other than markers are
anti-aliased polygons (not exact; they carry no measurement).

Clock. Every time here (truth, occlusions, shake) is seconds from the start of the push; the
clip starts ``preroll_s`` before it (``start_time_s`` in the sidecar, negative).

Outputs beside ``PATH.mp4``: ``PATH.toml`` (sidecar, :func:`pipeline.rig.load_sidecar`),
``PATH.truth.csv`` (per-frame truth) and ``PATH.truth.json`` (ejection characteristics).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from tqdm import tqdm

from pipeline import rig
from pipeline.errors import InputError
from pipeline.model import dynamics as dy
from pipeline.common import MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.render import writer as wr
from pipeline.model.data import (DEFAULT_ATTITUDES, DEFAULT_MODEL, Attitude,
                                 load_attitudes, load_manipulator)

DEFAULT_SCENE = PROJECT_ROOT / "markers" / "scene.toml"
SHIFT = 4  # fixed-point bits for cv2 polygon drawing (1/16 px)
PATTERN_PPC = 64  # source pattern pixels per bit cell
SS_SIGMA = 0.7  # pre-filter of marker patterns, in supersampled pixels (see _pattern)


# --------------------------------------------------------------------------------------------
# scene appearance (markers/scene.toml)


@dataclass(frozen=True)
class Look:
    """Appearance of the scene, SI (m, s) and grey levels 0..255; see markers/scene.toml."""

    table_grey: float
    texture_grey: float
    texture_scale: float
    link_grey: float
    base_grey: float
    joint_grey: float
    pad_grey: float
    edge_grey: float
    base_size: tuple[float, float]
    base_centre: tuple[float, float]
    turret_radius: float
    link_width: float
    wrist_width: float
    wrist_length: float
    joint_radius: float
    pad_radius: float
    pads_per_link: int
    bracket: np.ndarray  # (n, 2) world x, z (m)
    rail_half_gap: float
    rail_width: float
    rail_z: tuple[float, float]
    bracket_grey: float
    rail_grey: float
    ink_grey: float
    paper_grey: float
    quiet_cells: int
    shutter: float
    sub_exposures: int
    supersample: int
    centre_gain: float
    falloff: float
    tilt: float
    noise_grey: float
    read_offset_grey: float
    preroll: float
    flight: float
    gop_frames: int
    shake_hz: tuple[float, float]
    source: str = ""
    flicker_depth: float = 0.08  # [realism] relative peak illumination swing of mains lights
    vignetting: float = 0.25  # [realism] extra light lost at the image corners (fraction)
    defocus_px: float = 0.7  # [realism] Gaussian sigma of a slight defocus (px)
    glint_grey: float = 140.0  # [realism] peak grey of a specular glint
    glint_radius: float = 0.020  # [realism] its 1/e radius on the marker (m)
    glint_s: tuple[float, float] = (0.0, 0.2)  # [realism] push-clock times it crosses the marker (s)


def load_look(path: str | Path = DEFAULT_SCENE) -> Look:
    """Read the scene appearance file (markers/scene.toml)."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"table", "bodies", "esd", "marker", "exposure", "illumination", "sensor", "recording"},
                   {"units", "note", "realism"})
    t, b, e, m = top.sub("table"), top.sub("bodies"), top.sub("esd"), top.sub("marker")
    x, il, se, rc = top.sub("exposure"), top.sub("illumination"), top.sub("sensor"), top.sub("recording")

    def whole(tab: TomlTable, key: str, lo: int) -> int:
        v = tab.data.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise InputError(path, tab.name(key), f"expected a whole number >= {lo}, got {v!r}")
        return v

    bracket = e.data.get("bracket_mm")
    if (not isinstance(bracket, list) or len(bracket) < 3
            or not all(isinstance(p, list) and len(p) == 2 for p in bracket)):
        raise InputError(path, "esd.bracket_mm", "expected a list of at least 3 [x, z] points")
    return Look(
        t.number("grey"), t.number("texture_grey", nonnegative=True), t.number("texture_scale_mm", positive=True) * MM,
        b.number("link_grey"), b.number("base_grey"), b.number("joint_grey"), b.number("pad_grey"),
        b.number("edge_grey"), tuple(b.vector("base_size_mm", 2) * MM), tuple(b.vector("base_centre_mm", 2) * MM),
        b.number("turret_radius_mm", positive=True) * MM, b.number("link_width_mm", positive=True) * MM,
        b.number("wrist_width_mm", positive=True) * MM, b.number("wrist_length_mm", positive=True) * MM,
        b.number("joint_radius_mm", positive=True) * MM, b.number("pad_radius_mm", positive=True) * MM,
        whole(b, "pads_per_link", 0),
        np.array(bracket, float) * MM, e.number("rail_half_gap_mm", positive=True) * MM,
        e.number("rail_width_mm", positive=True) * MM, tuple(e.vector("rail_z_mm", 2) * MM),
        e.number("bracket_grey"), e.number("rail_grey"),
        m.number("ink_grey"), m.number("paper_grey"), whole(m, "quiet_cells", 1),
        x.number("shutter_s", nonnegative=True), whole(x, "sub_exposures", 1), whole(x, "supersample", 1),
        il.number("centre_gain", positive=True), il.number("falloff"), il.number("tilt"),
        se.number("noise_grey", nonnegative=True), se.number("read_offset_grey"),
        rc.number("preroll_s", nonnegative=True), rc.number("flight_s", positive=True), whole(rc, "gop_frames", 1),
        tuple(rc.vector("shake_hz", 2)), str(path), **_realism_look(top))


def _realism_look(top: TomlTable) -> dict:
    """The optional ``[realism]`` table of the scene file as Look fields (SI)."""
    if "realism" not in top.data:
        return {}
    r = top.sub("realism")
    r.check_keys(set(), {"flicker_depth", "vignetting", "defocus_px", "glint_grey", "glint_radius_mm", "glint_s"})
    out = {}
    for key in ("flicker_depth", "vignetting", "defocus_px", "glint_grey"):
        if key in r.data:
            out[key] = r.number(key, nonnegative=True)
    if "glint_radius_mm" in r.data:
        out["glint_radius"] = r.number("glint_radius_mm", positive=True) * MM
    if "glint_s" in r.data:
        out["glint_s"] = tuple(float(v) for v in r.vector("glint_s", 2))
    return out


# --------------------------------------------------------------------------------------------
# options


@dataclass(frozen=True)
class Realism:
    """Render options that make the rig harder the way real ones are (all off by default).

    ``references``: ids of the layout's reference markers drawn (None: all; few and clustered
    ones are a layout choice, this only hides some); ``flicker_hz``: mains-light flicker
    frequencies (Hz; 100 for 50 Hz mains, 120 for 60 Hz), each modulating the illumination by
    the scene's ``flicker_depth``; ``vignetting``: the scene's corner light loss on top of its
    illumination falloff; ``defocus``: the scene's slight defocus blur; ``glint``: a marker id
    a specular glint crosses (centre to edge along its image x axis, over the scene's
    ``glint_s``), None for none."""

    references: tuple[int, ...] | None = None
    flicker_hz: tuple[float, ...] = ()
    vignetting: bool = False
    defocus: bool = False
    glint: int | None = None

    def describe(self) -> str:
        """One line for the sidecar ("none" when all are off)."""
        parts = ([f"references {','.join(map(str, self.references))}"] if self.references is not None else []) + \
            ([f"flicker {','.join(f'{f:g}' for f in self.flicker_hz)} Hz"] if self.flicker_hz else []) + \
            (["vignetting"] if self.vignetting else []) + (["defocus"] if self.defocus else []) + \
            ([f"glint on {self.glint}"] if self.glint is not None else [])
        return "; ".join(parts) or "none"

    @classmethod
    def harsh(cls, glint: int | None = None) -> "Realism":
        """Flicker at 100 and 120 Hz, vignetting, defocus, and a glint on marker ``glint``."""
        return cls(None, (100.0, 120.0), True, True, glint)


def flicker_gain(t: float, realism: Realism, look: Look) -> float:
    """Illumination factor (dimensionless) at push-clock time ``t`` (s): each flicker frequency
    f contributes depth * cos(2 pi f t + phase), phases fixed per frequency."""
    g = 1.0
    for k, f in enumerate(realism.flicker_hz):
        g += look.flicker_depth * math.cos(2 * math.pi * f * t + 1.3 * k)
    return g


@dataclass(frozen=True)
class Occlusion:
    """Marker ``id`` hidden from ``t0`` to ``t1`` (s from the start of the push)."""

    id: int
    t0: float
    t1: float


def parse_occlusion(text: str) -> Occlusion:
    """``"ID:T0:T1"`` (marker id, times in s from the push start) -> :class:`Occlusion`."""
    parts = str(text).split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        mid, t0, t1 = int(parts[0]), float(parts[1]), float(parts[2])
    except ValueError:
        raise InputError("--occlude", "", f"expected ID:T0:T1 (marker id, start and end s), got {text!r}") from None
    if mid < 0 or not (math.isfinite(t0) and math.isfinite(t1)) or t1 < t0:
        raise InputError("--occlude", "", f"expected a marker id >= 0 and T0 <= T1, got {text!r}")
    return Occlusion(mid, t0, t1)


# --------------------------------------------------------------------------------------------
# geometry of the drawn bodies (planar frames, m)


def _capsule(p0: np.ndarray, p1: np.ndarray, r: float, step: float = 0.05) -> np.ndarray:
    """Outline (n, 2) of a stadium of radius ``r`` around segment p0-p1, points <= step apart."""
    d = np.asarray(p1, float) - np.asarray(p0, float)
    a = math.atan2(d[1], d[0]) if np.hypot(*d) > 0 else 0.0
    n_arc = max(8, int(math.pi * r / step))
    arcs = []
    for centre, start in ((p1, a - math.pi / 2), (p0, a + math.pi / 2)):
        ang = start + np.linspace(0, math.pi, n_arc + 1)
        arcs.append(np.asarray(centre, float) + r * np.column_stack([np.cos(ang), np.sin(ang)]))
    return _densify(np.vstack(arcs), step)


def _disc(c, r: float, step: float = 0.04) -> np.ndarray:
    n = max(12, int(2 * math.pi * r / step))
    ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.asarray(c, float) + r * np.column_stack([np.cos(ang), np.sin(ang)])


def _rect(centre, size, step: float = 0.05) -> np.ndarray:
    cx, cz = centre
    hx, hz = size[0] / 2, size[1] / 2
    corners = np.array([[cx - hx, cz - hz], [cx + hx, cz - hz], [cx + hx, cz + hz], [cx - hx, cz + hz]])
    return _densify(corners, step)


def _densify(poly: np.ndarray, step: float) -> np.ndarray:
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / step)))
        out.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    return np.vstack(out)


def _to_planar(pose: np.ndarray, xz: np.ndarray) -> np.ndarray:
    """Inverse of rig.planar_to_world for one point: world (x, z) -> (u, w) (m)."""
    X, Z, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    dx, dz = xz[0] - X, xz[1] - Z
    return np.array([c * dx - s * dz, s * dx + c * dz])


@dataclass(frozen=True)
class GroupShape:
    """A rigid group's drawing: name, first body, layers [(grey, outline (n, 2) m)] in draw
    order in its planar frame, and the outlines a marker must lie within to be drawn."""

    name: str
    body: int
    layers: tuple[tuple[float, np.ndarray], ...]
    surface: tuple[np.ndarray, ...]


def group_shapes(am: dy.ArmModel, q0: Sequence[float], look: Look) -> tuple[GroupShape, ...]:
    """Outlines of every rigid group at attitude ``q0`` (rad) in the groups' planar frames:
    a base box with the joint-1 turret; capsules along the segments between the body origins
    of the other groups (the wrist group extended to ``wrist_length``); pads and joint housings."""
    arm = am.arm
    axes = dy.reference_axes(am, q0)
    P = dy.body_poses(am, dy.configuration(q0), axes)
    groups = arm.rigid_groups()
    out = []
    for gi, g in enumerate(groups):
        pose = P[g[0]]
        name = arm.bodies[g[0]].name
        pts = [_to_planar(pose, P[b][:2]) for b in g]
        if gi + 1 < len(groups):
            pts.append(_to_planar(pose, P[groups[gi + 1][0]][:2]))
        chain = [pts[0]]
        for p in pts[1:]:
            if np.hypot(*(p - chain[-1])) > 1e-3:
                chain.append(p)
        layers: list[tuple[float, np.ndarray]] = []
        if gi == 0:
            box = _rect(look.base_centre, look.base_size)
            cx, cz = look.base_centre
            hx, hz = look.base_size[0] / 2, look.base_size[1] / 2
            for sx in (-1, 1):
                for sz in (-1, 1):
                    layers.append((look.pad_grey, _disc((cx + sx * (hx - 0.08), cz + sz * (hz - 0.08)), look.pad_radius)))
            layers.append((look.base_grey, box))
            turret = chain[1] if len(chain) > 1 else chain[0]
            layers.append((look.joint_grey, _disc(turret, look.turret_radius)))
            out.append(GroupShape(name, g[0], tuple(layers), (box,)))
            continue
        last = gi + 1 == len(groups)
        if last:
            end = chain[-1] if len(chain) > 1 else chain[0] + np.array([0.0, 1.0])
            d = (end - chain[0]) / max(np.hypot(*(end - chain[0])), 1e-9)
            chain = [chain[0], chain[0] + d * look.wrist_length]
            width = look.wrist_width
        else:
            width = look.link_width
        caps = [_capsule(a, b, width / 2) for a, b in zip(chain[:-1], chain[1:])]
        main = int(np.argmax([np.hypot(*(b - a)) for a, b in zip(chain[:-1], chain[1:])]))
        a, b = chain[main], chain[main + 1]
        n_pads = 1 if last else look.pads_per_link
        for k in range(n_pads):
            f = (k + 0.5) / n_pads if not last else 0.55
            layers.append((look.pad_grey, _disc(a + f * (b - a), look.pad_radius)))
        layers += [(look.link_grey, c) for c in caps]
        layers.append((look.joint_grey, _disc(chain[0], look.joint_radius)))
        out.append(GroupShape(name, g[0], tuple(layers), tuple(caps)))
    return tuple(out)


def _inside(polys: Sequence[np.ndarray], pts: np.ndarray) -> bool:
    """True if every point (n, 2) lies inside one of the outlines."""
    for p in pts:
        if not any(cv2.pointPolygonTest(poly.astype(np.float32), (float(p[0]), float(p[1])), False) >= 0
                   for poly in polys):
            return False
    return True


# --------------------------------------------------------------------------------------------
# the scene, prepared once


@dataclass(frozen=True)
class MarkerSprite:
    """One drawable marker: id, group index (-1: fixed reference), black-square corners (4, 2)
    (planar frame or world x, z; m), the supersampled source (premultiplied grey, alpha), the
    face's height and the square's side (m)."""

    id: int
    group: int
    corners: np.ndarray
    src: np.ndarray  # (N, N) float32 grey, premultiplied by alpha
    alpha: np.ndarray  # (N, N) float32 coverage of the printed square (with quiet border)
    pad: int  # source pixels of padding around the printed square
    height: float  # world y of the marker's face (m)
    side: float  # its black square's side (m)


@dataclass(frozen=True)
class Scene:
    """Everything fixed during a clip: camera, layout, look, group shapes, drawable markers,
    the static background (H, W) float32 and the illumination gain (H, W) float32."""

    camera: rig.Camera
    layout: rig.Layout
    look: Look
    groups: tuple[GroupShape, ...]
    markers: tuple[MarkerSprite, ...]
    background: np.ndarray
    gain: np.ndarray
    unseen: tuple[int, ...]  # layout marker ids not drawn (off the upward face)
    realism: Realism = Realism()


def _pattern(dictionary, mid: int, look: Look, sigma: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Source images of marker ``mid`` with its quiet border, PATTERN_PPC pixels per bit cell,
    padded by ``pad`` pixels: (premultiplied grey (N, N) float32, alpha (N, N) float32, pad).

    Both are pre-filtered with a Gaussian of ``sigma`` source pixels (SS_SIGMA supersampled
    pixels): point samples of a sharp edge alias with the sampling phase, samples of an edge
    smoothed over >= 0.7 sample spacings sum to its exact area integral (error ~1e-4), and a
    symmetric filter moves no edge. The box average over the supersamples then gives the
    pixel coverage."""
    bits = dictionary.markerSize + 2
    try:
        cells = cv2.aruco.generateImageMarker(dictionary, mid, bits)
    except cv2.error:
        raise InputError(None, "id", f"marker id {mid} is not in the dictionary") from None
    q = look.quiet_cells
    grid = np.pad(cells, q, constant_values=255).astype(np.float32) / 255.0
    grey = look.ink_grey + grid * (look.paper_grey - look.ink_grey)
    big = cv2.resize(grey, None, fx=PATTERN_PPC, fy=PATTERN_PPC, interpolation=cv2.INTER_NEAREST)
    pad = int(math.ceil(4 * sigma)) + 1
    alpha = np.pad(np.ones_like(big), pad)
    prem = np.pad(big, pad)
    if sigma > 0:
        alpha = cv2.GaussianBlur(alpha, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        prem = cv2.GaussianBlur(prem, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return prem.astype(np.float32), alpha.astype(np.float32), pad


def build_scene(am: dy.ArmModel, q0: Sequence[float], camera: rig.Camera, layout: rig.Layout,
                look: Look, seed: int = 0, realism: Realism = Realism()) -> Scene:
    """Prepare the scene for attitude ``q0`` (rad): group shapes, marker sprites (only those on
    a body's upward face), the textured table with ESD, rail and reference markers. Every
    marker is drawn at its layout height (world y), each group's body at its group's default
    height, the table features at the references' default height. InputError if a marker
    height is not below the camera."""
    from pipeline.rig.layout import check_heights

    check_heights(layout, float(camera.centre[1]), camera.source)
    heights = layout.marker_heights()
    groups = group_shapes(am, q0, look)
    names = [g.name for g in groups]
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.dictionary))
    quiet = look.quiet_cells / (dictionary.markerSize + 2)
    depth = _plane_depth(camera, layout.plane_height)

    def sigma(side: float) -> float:
        # source pixels per supersampled pixel at the marker plane, for the pre-filter
        cell_px = side / (dictionary.markerSize + 2) * camera.K[0, 0] / depth
        return SS_SIGMA * PATTERN_PPC / (look.supersample * cell_px)

    sprites, unseen = [], []
    for m in layout.markers:
        if m.body not in names:
            raise InputError(layout.source, f"marker id {m.id} body",
                             f"unknown group {m.body!r}; expected one of {', '.join(names)}")
        gi = names.index(m.body)
        side = layout.side_of(m)
        corners = rig.square_corners(m.position, m.angle, side)
        patch = rig.square_corners(m.position, m.angle, side * (1 + 2 * quiet))
        if not _inside(groups[gi].surface, patch):
            unseen.append(m.id)
            continue
        sprites.append(MarkerSprite(m.id, gi, corners, *_pattern(dictionary, m.id, look, sigma(side)), heights[m.id],
                                    side))
    refs = []
    for r in layout.references:
        if realism.references is not None and r.id not in realism.references:
            continue
        side = layout.side_of(r)
        refs.append(MarkerSprite(r.id, -1, rig.square_corners(r.position, r.angle, side),
                                 *_pattern(dictionary, r.id, look, sigma(side)), heights[r.id], side))
    W, H = camera.size
    rng = np.random.default_rng([seed, 7])
    background = _table(rng, camera, look, layout.plane_height)
    _draw_static(background, camera, look, layout)
    for r in refs:
        _composite_marker(background, camera, look, r, [np.array([0.0, 0.0, 0.0])], 1)
    return Scene(camera, layout, look, groups, tuple(sprites), background, _gain(camera, look, realism),
                 tuple(unseen), realism)


def _plane_depth(camera: rig.Camera, height: float) -> float:
    """Distance (m) along the optical axis from the camera to the marker plane below it."""
    R, _ = cv2.Rodrigues(camera.rvec)
    centre = -R.T @ camera.tvec
    return float(abs(centre[1] - height) / max(abs(R[2, 1]), 1e-9))


def _table(rng, camera: rig.Camera, look: Look, plane_height: float) -> np.ndarray:
    """Mottled granite table (H, W) float32 at the camera's scale."""
    W, H = camera.size
    scale_px = look.texture_scale / (camera.tvec[2] / camera.K[0, 0])
    coarse = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), scale_px / 2)
    coarse /= max(float(coarse.std()), 1e-9)
    fine = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 0.8)
    fine /= max(float(fine.std()), 1e-9)
    return (look.table_grey + look.texture_grey * coarse + 0.3 * look.texture_grey * fine).astype(np.float32)


def _project_xz(camera: rig.Camera, xz: np.ndarray, height: float) -> np.ndarray:
    xz = np.asarray(xz, float).reshape(-1, 2)
    return camera.project(np.column_stack([xz[:, 0], np.full(len(xz), height), xz[:, 1]]))


def _fixed(px: np.ndarray, origin=(0, 0)) -> np.ndarray:
    return np.round((px - np.asarray(origin, float)) * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def _draw_static(img: np.ndarray, camera: rig.Camera, look: Look, layout: rig.Layout) -> None:
    """ESD bracket and rail into the background (float32, in place)."""
    g, z0, z1 = look.rail_half_gap, look.rail_z[0], look.rail_z[1]
    hw = look.rail_width / 2
    shapes = [(look.rail_grey, _densify(np.array([[s * g - hw, z0], [s * g + hw, z0], [s * g + hw, z1],
                                                  [s * g - hw, z1]]), 0.05)) for s in (-1, 1)]
    shapes.append((look.bracket_grey, _densify(look.bracket, 0.05)))
    h = layout.default_height("references")
    for grey, poly in shapes:
        px = _project_xz(camera, poly, h)
        _composite_polys(img, [(grey, px)], [0, 0, img.shape[1], img.shape[0]], 1)


def _gain(camera: rig.Camera, look: Look, realism: Realism = Realism()) -> np.ndarray:
    """Illumination gain (H, W) float32: bright centre, radial falloff, a slight side tilt;
    with vignetting, a further (1 - v r^4) lens falloff (r normalised by the half diagonal)."""
    W, H = camera.size
    x = (np.arange(W, dtype=np.float32) - W / 2) / (math.hypot(W, H) / 2)
    y = (np.arange(H, dtype=np.float32) - H / 2) / (math.hypot(W, H) / 2)
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    gain = look.centre_gain - look.falloff * r2 + look.tilt * x[None, :]
    if realism.vignetting:
        gain = gain * (1.0 - look.vignetting * r2**2)
    return gain.astype(np.float32)


# --------------------------------------------------------------------------------------------
# drawing


def _roi(px_sets: Sequence[np.ndarray], size: tuple[int, int], margin: int = 2) -> list[int] | None:
    pts = np.vstack(px_sets)
    x0 = max(int(math.floor(pts[:, 0].min())) - margin, 0)
    y0 = max(int(math.floor(pts[:, 1].min())) - margin, 0)
    x1 = min(int(math.ceil(pts[:, 0].max())) + margin + 1, size[0])
    y1 = min(int(math.ceil(pts[:, 1].max())) + margin + 1, size[1])
    if x1 <= x0 or y1 <= y0:
        return None
    return [x0, y0, x1, y1]


def _composite_polys(img: np.ndarray, layers_k, roi, K: int) -> None:
    """Composite anti-aliased polygon layers into ``img`` (float32, in place) over ``roi``.
    ``layers_k``: for each of K sub-exposures, a list of (grey, px (n, 2)) in draw order, given
    flat (K * layers) in sub-exposure order; the K drawings are averaged (motion blur)."""
    x0, y0, x1, y1 = roi
    shape = (y1 - y0, x1 - x0)
    acc_s = np.zeros(shape, np.float32)
    acc_a = np.zeros(shape, np.float32)
    per = len(layers_k) // K
    for k in range(K):
        s = np.zeros(shape, np.uint8)
        a = np.zeros(shape, np.uint8)
        for grey, px in layers_k[k * per:(k + 1) * per]:
            pts = _fixed(px, (x0, y0))
            cv2.fillPoly(s, [pts], int(round(grey)), cv2.LINE_AA, SHIFT)
            cv2.fillPoly(a, [pts], 255, cv2.LINE_AA, SHIFT)
        acc_s += s
        acc_a += a
    view = img[y0:y1, x0:x1]
    view *= 1.0 - acc_a * (1.0 / (255.0 * K))
    view += acc_s * (1.0 / K)


def _composite_marker(img: np.ndarray, camera: rig.Camera, look: Look,
                      sprite: MarkerSprite, poses: Sequence[np.ndarray], K: int) -> None:
    """Warp ``sprite`` into ``img`` (float32, in place), averaged over the K group ``poses``
    (X, Z, phi each; ignored for references): per pose, the homography from the source pattern
    to the supersampled pixels of the projected black-square corners, then a box average."""
    S = look.supersample
    N = sprite.src.shape[0] - 2 * sprite.pad  # printed square, source pixels
    side = sprite.side
    patch = side * N / (PATTERN_PPC * (N // PATTERN_PPC - 2 * look.quiet_cells))
    half = side / 2
    local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], np.float32)
    # source pixel j <-> marker coordinate (j - pad + 0.5) * patch / N - patch / 2
    e = patch / N
    off = (0.5 - sprite.pad) * e - patch / 2
    B = np.array([[e, 0, off], [0, e, off], [0, 0, 1.0]])
    pxs = []
    for pose in poses:
        xz = sprite.corners if sprite.group < 0 else rig.planar_to_world(pose, sprite.corners)
        pxs.append(_project_xz(camera, xz, sprite.height))
    extra = (patch + 2 * sprite.pad * e - side) / side  # quiet border and padding, relative to the black square
    grown = [c.mean(0) + (c - c.mean(0)) * (1 + extra) for c in pxs]
    roi = _roi(grown, camera.size, 2)
    if roi is None:
        return
    x0, y0, x1, y1 = roi
    w, h = x1 - x0, y1 - y0
    # the blur needs only as many positions as the corners move in tenths of a pixel
    travel = max(float(np.abs(p - pxs[0]).max()) for p in pxs)
    n = min(len(pxs), max(1, int(math.ceil(travel / 0.1))))
    if n == 1:  # the mid-exposure position
        K_ = len(pxs)
        use = [pxs[K_ // 2] if K_ % 2 else 0.5 * (pxs[K_ // 2 - 1] + pxs[K_ // 2])]
    else:  # positions spread symmetrically over the exposure
        use = [pxs[int(round(i))] for i in np.linspace(0, len(pxs) - 1, n)]
    acc_p = np.zeros((h * S, w * S), np.float32)
    acc_a = np.zeros((h * S, w * S), np.float32)
    A = np.array([[S, 0, S * -x0 + (S - 1) / 2], [0, S, S * -y0 + (S - 1) / 2], [0, 0, 1.0]])
    for px in use:
        Hm = A @ cv2.getPerspectiveTransform(local, px.astype(np.float32)).astype(float) @ B
        acc_p += cv2.warpPerspective(sprite.src, Hm, (w * S, h * S), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        acc_a += cv2.warpPerspective(sprite.alpha, Hm, (w * S, h * S), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    k = 1.0 / len(use)
    small_p = cv2.resize(acc_p, (w, h), interpolation=cv2.INTER_AREA)
    small_a = cv2.resize(acc_a, (w, h), interpolation=cv2.INTER_AREA)
    view = img[y0:y1, x0:x1]
    view *= 1.0 - small_a * k
    view += small_p * k


def draw(scene: Scene, poses_k: np.ndarray, hidden: frozenset[int] = frozenset(),
         t: float | None = None) -> np.ndarray:
    """The scene (H, W) float32, grey levels, no illumination or noise, with the rigid groups
    at ``poses_k`` (K, n_groups, 3) [X, Z, phi] (m, m, rad), one per sub-exposure (averaged);
    markers with ids in ``hidden`` are not drawn; at push-clock time ``t`` (s) the scene's
    glint, if any, is added."""
    img = scene.background.copy()
    K = len(poses_k)
    for gi, g in enumerate(scene.groups):
        h = scene.layout.default_height(g.name)
        flat, pxs = [], []
        for k in range(K):
            for grey, poly in g.layers:
                px = _project_xz(scene.camera, rig.planar_to_world(poses_k[k, gi], poly), h)
                flat.append((grey, px))
                pxs.append(px)
        roi = _roi(pxs, scene.camera.size, 2)
        if roi is not None:
            _composite_polys(img, flat, roi, K)
        for m in scene.markers:
            if m.group == gi and m.id not in hidden:
                _composite_marker(img, scene.camera, scene.look, m, poses_k[:, gi], K)
    if t is not None and scene.realism.glint is not None:
        _add_glint(img, scene, poses_k[len(poses_k) // 2], t)
    return img


def _add_glint(img: np.ndarray, scene: Scene, poses: np.ndarray, t: float) -> None:
    """A specular glint (Gaussian spot, peak ``glint_grey``) on marker ``realism.glint``,
    moving from one edge of its black square through the centre to the other along the
    square's image x axis over ``glint_s`` (push clock, s); in place."""
    look = scene.look
    t0, t1 = look.glint_s
    if not (t0 <= t <= t1):
        return
    sprite = next((m for m in scene.markers if m.id == scene.realism.glint), None)
    if sprite is None:
        return
    xz = sprite.corners if sprite.group < 0 else rig.planar_to_world(poses[sprite.group], sprite.corners)
    px = _project_xz(scene.camera, xz, sprite.height)
    s = (t - t0) / max(t1 - t0, 1e-9) * 2 - 1  # -1 .. 1 across the square
    centre = px.mean(0) + 0.5 * s * ((px[1] + px[2]) / 2 - (px[0] + px[3]) / 2)
    r_px = look.glint_radius / sprite.side * float(np.mean(np.hypot(*(px - np.roll(px, -1, 0)).T)))
    half = int(math.ceil(4 * r_px)) + 1
    x0, y0 = int(round(centre[0])) - half, int(round(centre[1])) - half
    H, W = img.shape
    if x0 < 0 or y0 < 0 or x0 + 2 * half >= W or y0 + 2 * half >= H:
        return
    yy, xx = np.mgrid[y0:y0 + 2 * half + 1, x0:x0 + 2 * half + 1]
    spot = np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / r_px**2).astype(np.float32)
    img[y0:y0 + 2 * half + 1, x0:x0 + 2 * half + 1] += look.glint_grey * spot


def shake_rotation(camera: rig.Camera, shake: tuple[float, float]) -> np.ndarray:
    """The small turn omega (3,) rad (camera frame, X_cam -> Exp(omega) X_cam) of the camera
    about its centre that moves the image content at the principal point by ``shake`` (px)."""
    K = camera.K
    return np.array([-shake[1] / K[1, 1], shake[0] / K[0, 0], 0.0])


_SHAKE_STEP = 1e-3  # rad, the finite step of the shake fields


@functools.lru_cache(maxsize=4)
def _shake_fields(K: tuple, dist: tuple, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel grid (H, W, 2) and the source-pixel displacement per radian of camera turn about
    its x and y axes (H, W, 2 each), through the lens distortion: the frame a turned camera
    records samples the unturned frame at grid + Fx wx + Fy wy (first order in the turn: for
    1.5 px of shake 1e-3 px median, 0.008 px at the corners of the rig camera's frame, 0.016 px
    through a short lens with k1 = -0.22)."""
    K_, d_ = np.array(K, float).reshape(3, 3), np.array(dist, float)
    W, H = size
    step = 8  # the fields are smooth: computed every 8 px, interpolated bicubically
    cw, ch = W // step + 3, H // step + 3
    coarse = np.stack(np.meshgrid(np.arange(cw) * float(step), np.arange(ch) * float(step)), axis=-1)
    rays = rig.Camera(K_, d_, size, np.zeros(3), np.zeros(3)).normalised(coarse.reshape(-1, 2))
    rays = np.column_stack([rays, np.ones(len(rays))]).reshape(-1, 1, 3)
    # the difference of two forward projections of each ray: what is left of the inverse's
    # error (up to 1 px at OpenCV's five default steps for a short lens, which divided by the
    # step made the shake's map 0.4 px wrong in the median, 2 px at worst) then only moves
    # where the field is read
    at_rest = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K_, d_)[0].reshape(ch, cw, 2)
    grid = np.stack(np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32)), axis=-1)
    at = (grid / np.float32(step)).astype(np.float32)
    fields = []
    for axis in (0, 1):
        w = np.zeros(3)
        w[axis] = -_SHAKE_STEP  # the source of a turn by +w is seen through the inverse turn
        src, _ = cv2.projectPoints(rays, cv2.Rodrigues(w)[0], np.zeros(3), K_, d_)
        F = ((src.reshape(ch, cw, 2) - at_rest) / _SHAKE_STEP).astype(np.float32)
        fields.append(cv2.remap(F, at[..., 0], at[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE))
    return grid, fields[0], fields[1]


def shake_maps(camera: rig.Camera, shake: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (x, y; (H, W) float32 each) of the frame a camera turned by
    :func:`shake_rotation` records, from the frame it records unturned."""
    grid, Fx, Fy = _shake_fields(tuple(camera.K.ravel()), tuple(camera.dist.ravel()), tuple(camera.size))
    w = shake_rotation(camera, shake)
    m = grid + Fx * np.float32(w[0]) + Fy * np.float32(w[1])
    return np.ascontiguousarray(m[..., 0]), np.ascontiguousarray(m[..., 1])


def finish(scene: Scene, img: np.ndarray, shake: tuple[float, float], noise: float,
           noise_bank: np.ndarray | None, rng, t: float = 0.0) -> np.ndarray:
    """Camera effects on a drawn frame: camera shake ``shake`` (px at the principal point, a
    turn of the camera through its lens, :func:`shake_maps`), the scene's defocus, illumination (with
    flicker at push-clock time ``t``, s), black level, sensor noise ``noise`` (grey sigma,
    drawn from ``noise_bank`` at a random offset); -> uint8."""
    if shake[0] != 0.0 or shake[1] != 0.0:
        mx, my = shake_maps(scene.camera, shake)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if scene.realism.defocus and scene.look.defocus_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), scene.look.defocus_px)
    out = cv2.multiply(img, scene.gain)
    if scene.realism.flicker_hz:
        out *= flicker_gain(t, scene.realism, scene.look)
    if noise > 0 and noise_bank is not None:
        H, W = out.shape
        i = int(rng.integers(len(noise_bank)))
        dy_ = int(rng.integers(0, noise_bank.shape[1] - H + 1))
        dx_ = int(rng.integers(0, noise_bank.shape[2] - W + 1))
        out = cv2.scaleAdd(noise_bank[i, dy_:dy_ + H, dx_:dx_ + W], noise, out)
    # saturate and round to 8 bits (values stay positive: the darkest ink is well above 0)
    return cv2.convertScaleAbs(out, alpha=1.0, beta=scene.look.read_offset_grey)


# --------------------------------------------------------------------------------------------
# the clip


@dataclass(frozen=True)
class RenderResult:
    """Files written and timing: ``video`` (mp4 or PNG folder), ``sidecar``, ``truth_csv``,
    ``truth_json``; ``frames`` in the clip; ``seconds`` wall time; ``fps`` frames rendered/s."""

    video: Path
    sidecar: Path
    truth_csv: Path
    truth_json: Path
    frames: int
    seconds: float
    fps: float


def _resolve_attitude(attitude: str | Attitude, arm) -> Attitude:
    if isinstance(attitude, Attitude):
        return attitude
    attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
    if attitude not in attitudes:
        raise InputError(DEFAULT_ATTITUDES, str(attitude),
                         f"unknown attitude; expected one of {', '.join(attitudes)}")
    return attitudes[attitude]


def _shake(t: np.ndarray, amplitude: float, hz: tuple[float, float], rng) -> np.ndarray:
    """Camera shake (N, 2) px at push times ``t``: zero before the push, then two sinusoids
    (random phases and directions) rising over 10 ms, peak amplitude about ``amplitude``."""
    if amplitude <= 0:
        return np.zeros((len(t), 2))
    ph = rng.uniform(0, 2 * math.pi, (2, 2))
    ramp = np.clip(t / 0.010, 0.0, 1.0)[:, None]
    s = (0.75 * np.sin(2 * math.pi * hz[0] * t[:, None] + ph[0])
         + 0.25 * np.sin(2 * math.pi * hz[1] * t[:, None] + ph[1]))
    return amplitude * ramp * s


def render(attitude: str | Attitude, arm_model_path: str | Path = DEFAULT_MODEL, out_path: str | Path = "clip.mp4",
           *, fps: float = 1000.0, duration: float | None = None, seed: int = 0, true_B: float | None = None,
           layout_path: str | Path = rig.DEFAULT_LAYOUT, camera_path: str | Path = rig.DEFAULT_CAMERA,
           scene_path: str | Path = DEFAULT_SCENE, images: bool = False, noise: float | None = None,
           occlusions: Sequence[Occlusion | str] = (), shake_px: float = 0.0, drop_frames: int = 0,
           progress: bool = True, realism: Realism = Realism(), writer: str = "mp4v", keyframe_interval: int | None = None,
           quality: float | None = None, frame_times: bool = False, lost: int = 0, replaced: int = 0,
           inserted: int = 0, bframes: int = 0) -> RenderResult:
    """Simulate the ejection from ``attitude`` (a name in model/attitudes.toml or an Attitude)
    and render it as the overhead camera sees it, with the sidecar and truth files.

    ``fps`` capture rate (1/s); ``duration`` clip length (s; default: from ``preroll_s`` before
    the push to ``flight_s`` after separation); ``true_B`` joint damping to simulate with
    (N m s/rad) instead of the model file's; ``noise`` sensor sigma (grey levels; default from
    the scene file); ``occlusions`` markers to hide (Occlusion or "ID:T0:T1", s from the push);
    ``shake_px`` camera vibration amplitude after the push (px); ``drop_frames`` frames the
    recorder loses or repeats; ``images`` writes ``PATH/`` with PNG frames instead of PATH.mp4.
    Recording (:mod:`pipeline.render.writer`): ``writer`` (mp4v, h264, mpeg4, ffv1, png, tiff,
    cine, mraw; the footage goes to PATH with that format's suffix), ``keyframe_interval``
    (frames; default the scene's), ``quality`` (crf / qscale), ``frame_times`` (also write
    PATH.frame_times.csv and name it in the sidecar), ``bframes`` (B-frames, h264 and mpeg4),
    ``lost`` captures, ``replaced`` and ``inserted`` repeats after the push.
    """
    from pipeline.model.simulate import simulate

    t_wall = time.perf_counter()
    out_path = Path(out_path)
    if images:
        writer = "png"
    options = wr.WriterOptions(writer, keyframe_interval, quality, bool(frame_times), bframes)
    options.check()
    if writer in wr.VIDEO_WRITERS and writer != "ffv1" and out_path.suffix.lower() != ".mp4":
        raise InputError("--out", "", f"expected a PATH.mp4 file name, got {str(out_path)!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError("--fps", "", f"expected a positive number, got {fps!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError("--duration", "", f"expected a positive number of seconds, got {duration!r}")
    if not (math.isfinite(shake_px) and shake_px >= 0):
        raise InputError("--shake", "", f"expected a number of pixels >= 0, got {shake_px!r}")
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise InputError("--noise", "", f"expected a grey-level sigma >= 0, got {noise!r}")
    if not isinstance(drop_frames, int) or drop_frames < 0:
        raise InputError("--drop-frames", "", f"expected a whole number >= 0, got {drop_frames!r}")
    for name, v in (("--lost", lost), ("--replaced", replaced), ("--inserted", inserted)):
        if not isinstance(v, int) or v < 0:
            raise InputError(name, "", f"expected a whole number >= 0, got {v!r}")
    occl = tuple(o if isinstance(o, Occlusion) else parse_occlusion(o) for o in occlusions)

    arm = load_manipulator(arm_model_path)
    att = _resolve_attitude(attitude, arm)
    if true_B is not None:
        arm = arm.with_damping(float(true_B))
    am = dy.build(arm)
    q0 = np.array(att.q, float)
    if not dy.is_planar(am, q0):
        raise InputError("--joints" if att.name is None else DEFAULT_ATTITUDES, att.name or "",
                         "attitude is not planar (a plane joint's axis is not vertical); cannot render it on the table")
    layout = rig.load_layout(layout_path)
    camera = rig.load_camera(camera_path)
    look = load_look(scene_path)
    for o in occl:
        if o.id not in layout.ids():
            raise InputError("--occlude", "", f"marker id {o.id} is not in {layout.source}")
    scene = build_scene(am, q0, camera, layout, look, seed, realism)

    sim = simulate(am, q0)
    ch = sim.characteristics
    start = -look.preroll
    if duration is None:
        duration = look.preroll + ch.ejection_time + look.flight
    n = int(round(duration * fps))
    if n < 1:
        raise InputError("--duration", "", f"expected at least one frame, got {duration} s at {fps} fps")
    rng = np.random.default_rng(seed)
    times = start + np.arange(n) / fps
    first_moving = int(np.searchsorted(times, 0.0, side="right"))
    order, slots = wr.schedule(n, first_moving, wr.Faults(lost, replaced, inserted, drop_frames), rng)
    K = look.sub_exposures if look.shutter > 0 else 1
    offs = (np.arange(K) + 0.5) / K * look.shutter - look.shutter / 2 if K > 1 else np.zeros(1)
    needed = sorted(set(order))
    firsts = [g.body for g in scene.groups]
    sub_t = (times[needed][:, None] + offs[None, :]).ravel()
    sub = sim.sample(np.clip(sub_t, 0.0, None)).bodies[:, firsts].reshape(len(needed), K, len(firsts), 3)
    mid = sim.sample(np.clip(times, 0.0, None))
    shake = _shake(times, shake_px, look.shake_hz, rng)
    sigma = look.noise_grey if noise is None else float(noise)
    H, W = camera.size[1], camera.size[0]
    bank = rng.standard_normal((4, H + 16, W + 16), dtype=np.float32) if sigma > 0 else None

    video = wr.output_path(out_path, options.writer)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    recorder = wr.Writer(video, options, fps, camera.size, look.gop_frames, order, slots, times)
    rendered: dict[int, np.ndarray] = {}
    try:
        for vi, ci in enumerate(tqdm(order, desc="render", unit="frame", disable=not progress)):
            if ci not in rendered:
                t = times[ci]
                hidden = frozenset(o.id for o in occl if o.t0 <= t <= o.t1)
                img = draw(scene, sub[_index(needed, ci)], hidden, t)
                rendered = {ci: finish(scene, img, tuple(shake[ci]), sigma, bank, rng, t)}
            recorder.put(rendered[ci])
    finally:
        recorder.close()

    sidecar = out_path.with_suffix(".toml")
    truth_csv = out_path.with_suffix(".truth.csv")
    truth_json = out_path.with_suffix(".truth.json")
    _write_truth_csv(truth_csv, am, firsts, [g.name for g in scene.groups], times, mid, order, shake)
    end_time = times[-1]
    js = ch.to_json()
    if ch.stable_time is None or ch.stable_time > end_time:
        # The clip ends before the arm moves as one body: the angular velocity it can show is
        # the angular momentum about the centre of mass over the locked inertia at its last
        # configuration (results.Characteristics), which the track stage measures too.
        js["stable_time_s"] = None
        js["joint_change_at_stable_deg"] = None
        last = sim.sample(np.array([end_time]))
        c = dy.centroidal(am, last.q[0], last.v[0])
        js["angular_velocity_deg_s"] = math.degrees(c.angular_momentum / c.inertia)
    truth_json.write_text(json.dumps(js, indent=2) + "\n")
    model_path = Path(arm_model_path)
    times_csv = out_path.with_suffix(".frame_times.csv") if options.frame_times else None
    if times_csv is not None:
        wr.write_frame_times(times_csv, order, times)
    rig.write_sidecar(rig.Sidecar(
        video, float(fps), len(order), float(start), Path(layout_path), Path(camera_path), model_path,
        att.name, tuple(att.q), None if true_B is None else float(true_B),
        {"seed": int(seed), "noise_grey": float(sigma), "shake_px": float(shake_px),
         "drop_frames": int(drop_frames), "realism": realism.describe(), "lost": int(lost), "replaced": int(replaced), "inserted": int(inserted),
         "writer": options.writer, "keyframe_interval": int(options.keyframe_interval or look.gop_frames),
         **({} if quality is None else {"quality": float(quality)}),
         **({"bframes": int(bframes)} if bframes else {}),
         "occlusions": [f"{o.id}:{o.t0!r}:{o.t1!r}" for o in occl],
         "scene": _rel_to_root(Path(scene_path)), "unseen_markers": list(scene.unseen)}, frame_times=times_csv),
        sidecar)
    seconds = time.perf_counter() - t_wall
    return RenderResult(video, sidecar, truth_csv, truth_json, len(order), seconds, len(order) / seconds)


def _index(sorted_list: list[int], value: int) -> int:
    import bisect

    return bisect.bisect_left(sorted_list, value)


def _rel_to_root(p: Path) -> str:
    try:
        return p.resolve().relative_to(PROJECT_ROOT).as_posix()
    except ValueError:
        return str(p.resolve())


def _write_truth_csv(path: Path, am: dy.ArmModel, firsts: list[int], names: list[str], times: np.ndarray,
                     samples, order: list[int], shake: np.ndarray) -> None:
    """Per video frame: frame, time_s (push clock, of the captured content), each group's pose
    (x_mm, z_mm, angle_deg, angles unwrapped over the clip), the plane joints' absolute angles
    (deg), base travel (mm) and rail velocity (mm/s), the capture index shown and the shake (px)."""
    joints = am.arm.plane_joints
    header = ["frame", "time_s"]
    for nm in names:
        header += [f"{nm}_x_mm", f"{nm}_z_mm", f"{nm}_angle_deg"]
    header += [f"joint{j}_deg" for j in joints] + ["travel_mm", "velocity_mm_s", "capture_index",
                                                   "shake_x_px", "shake_y_px"]
    B = samples.bodies[:, firsts]  # (n, G, 3)
    ang = np.degrees(np.unwrap(B[:, :, 2], axis=0))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for vi, ci in enumerate(order):
            row = [vi, f"{times[ci]:.9f}"]
            for g in range(len(names)):
                row += [f"{B[ci, g, 0] / MM:.6f}", f"{B[ci, g, 1] / MM:.6f}", f"{ang[ci, g]:.8f}"]
            row += [f"{math.degrees(samples.q[ci, am.joint_index(j)]):.8f}" for j in joints]
            row += [f"{samples.travel[ci] / MM:.6f}", f"{samples.v[ci, dy.IZ] / MM:.6f}", ci,
                    f"{shake[ci, 0]:.6f}", f"{shake[ci, 1]:.6f}"]
            w.writerow(row)


# --------------------------------------------------------------------------------------------
# measuring what was drawn (independent of the drawing: edges from pixel sums, ArUco detection)


def _edge_points(img: np.ndarray, a: np.ndarray, b: np.ndarray, inside: np.ndarray,
                 white: float, black: float) -> np.ndarray:
    """Sub-pixel points (n, 2) on the straight dark/light edge near segment a-b (px) of a
    box-filtered image: along each pixel row (or column) crossing the middle of the edge, the
    summed light fraction over a 6-pixel window locates the crossing exactly."""
    d = b - a
    along_y = abs(d[1]) > abs(d[0])  # the edge is steep: scan rows
    i_ax, j_ax = (1, 0) if along_y else (0, 1)
    lo, hi = sorted((a[i_ax], b[i_ax]))
    span = hi - lo
    pts = []
    for r in range(int(math.ceil(lo + 0.3 * span)), int(math.floor(hi - 0.3 * span)) + 1):
        x_p = a[j_ax] + (r - a[i_ax]) * d[j_ax] / d[i_ax]
        i0 = int(math.floor(x_p))
        vals = img[r, i0 - 2:i0 + 4] if along_y else img[i0 - 2:i0 + 4, r]
        if len(vals) != 6:
            continue
        f = float(np.sum((vals - black) / (white - black)))
        x_e = (i0 - 2.5 + f) if inside[j_ax] > x_p else (i0 + 3.5 - f)
        pts.append((x_e, r) if along_y else (r, x_e))
    return np.array(pts, float)


def _line(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c)
    return c, vt[0]


def _intersect(l1, l2) -> np.ndarray:
    (p, u), (q, v) = l1, l2
    s = np.linalg.solve(np.column_stack([u, -v]), q - p)
    return p + s[0] * u


def fit_marker_centre(img: np.ndarray, corners: np.ndarray, cell: float) -> np.ndarray:
    """Centre (2,) px of a square marker's black square in a flat-fielded grey image (H, W)
    float, from rough corners (4, 2) px and the bit cell size ``cell`` (px): each side's edge
    points (:func:`_edge_points`), a straight line through them, corners where the lines meet,
    the centre where the diagonals cross. Light and dark levels are read half a cell outside
    (quiet border) and inside (black border) of every side."""
    centre0 = corners.mean(0)
    H, W = img.shape
    levels_w, levels_b = [], []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        mid = (a + b) / 2
        out = mid - centre0
        out /= np.hypot(*out)
        for sgn, store in ((1, levels_w), (-1, levels_b)):
            p = np.round(mid + sgn * 0.5 * cell * out).astype(int)
            store.append(img[min(max(p[1], 0), H - 1), min(max(p[0], 0), W - 1)])
    white, black = float(np.median(levels_w)), float(np.median(levels_b))
    lines = [_line(_edge_points(img, corners[i], corners[(i + 1) % 4], centre0, white, black)) for i in range(4)]
    c = [_intersect(lines[(i - 1) % 4], lines[i]) for i in range(4)]
    return _intersect(_line(np.array([c[0], c[2]])), _line(np.array([c[1], c[3]])))


def centre_errors(scene: Scene, poses: np.ndarray, frame: np.ndarray) -> dict[int, float]:
    """Distance (px) between each detected marker's fitted centre (:func:`fit_marker_centre`
    on the flat-fielded ``frame``, uint8 (H, W), rendered without noise) and the camera model's
    projection of its true centre, groups at ``poses`` (n_groups, 3) [X, Z, phi]."""
    layout, camera = scene.layout, scene.camera
    flat = (frame.astype(np.float64) - scene.look.read_offset_grey) / scene.gain
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.dictionary))
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters()).detectMarkers(frame)
    truth = {r.id: np.array(r.position) for r in layout.references}
    heights = layout.marker_heights()
    names = [g.name for g in scene.groups]
    for m in layout.markers:
        truth[m.id] = rig.planar_to_world(poses[names.index(m.body)], np.array(m.position))[0]
    errors = {}
    for c, i in zip(corners, [] if ids is None else ids.ravel()):
        c = c.reshape(4, 2).astype(float)
        cell = float(np.mean(np.hypot(*(c - np.roll(c, -1, 0)).T))) / (dictionary.markerSize + 2)
        fitted = fit_marker_centre(flat, c, cell)
        xz = truth[int(i)]
        true_px = camera.project(np.array([[xz[0], heights[int(i)], xz[1]]]))[0]
        errors[int(i)] = float(np.hypot(*(fitted - true_px)))
    return errors


def still_frame(scene: Scene, poses: np.ndarray, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """One frame uint8 (H, W) with the groups at rest at ``poses`` (n_groups, 3)."""
    img = draw(scene, poses[None])
    return finish(scene, img, (0.0, 0.0), noise, None if noise == 0 else
                  np.random.default_rng(seed).standard_normal((1,) + tuple(s + 16 for s in img.shape),
                                                              dtype=np.float32), np.random.default_rng(seed))
