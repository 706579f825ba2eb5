"""The test rig as data: marker layout, camera calibration and the footage sidecar.

These are the files a lab edits for its own rig (``markers/*.toml``, ``videos/*.toml``); the
render stage draws from them and the track stage measures with them.

Frames. World: origin at the movable base frame at rest, +z along the rail (ejection
direction), +y the table normal pointing up to the camera, +x = y cross z; the table plane is
x-z. A rigid group's *planar frame* has its origin at the group's first body frame origin and
its heading phi (rad) about +y (from dynamics.body_poses); a point (u, w) of the planar frame
sits in the world at  [x, z] = [X, Z] + [[cos phi, sin phi], [-sin phi, cos phi]] @ [u, w].
All markers lie in one plane parallel to the table at height ``plane_height`` (world y); the
fixed reference markers lie in it too, so one homography maps image to marker plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.model.data import MM, DEG, PROJECT_ROOT, _Table, _read_toml

DEFAULT_LAYOUT = PROJECT_ROOT / "markers" / "layout.toml"
DEFAULT_CAMERA = PROJECT_ROOT / "markers" / "camera.toml"


@dataclass(frozen=True)
class BodyMarker:
    """A square marker on a rigid group: its id, the group's name (the name of the group's
    first body: "base", "link2", ...), its centre in the group's planar frame (u, w) (m)."""

    id: int
    body: str
    position: tuple[float, float]
    angle: float = 0.0  # rotation of the marker square about +y in the planar frame (rad)


@dataclass(frozen=True)
class ReferenceMarker:
    """A fixed marker: its id and the world (x, z) of its centre (m)."""

    id: int
    position: tuple[float, float]
    angle: float = 0.0


@dataclass(frozen=True)
class Layout:
    """Marker layout: OpenCV ArUco dictionary name, marker side (m), marker plane height (m)."""

    dictionary: str
    side: float
    plane_height: float
    markers: tuple[BodyMarker, ...]
    references: tuple[ReferenceMarker, ...]
    source: str = ""

    def ids(self) -> set[int]:
        return {m.id for m in self.markers} | {r.id for r in self.references}

    def on_body(self, body: str) -> tuple[BodyMarker, ...]:
        return tuple(m for m in self.markers if m.body == body)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with OpenCV distortion, posed over the table.

    ``K`` (3, 3) px; ``dist`` (5,) [k1, k2, p1, p2, k3]; ``size`` (width, height) px;
    ``rvec``, ``tvec`` map world (m) to camera: X_cam = R(rvec) X_world + tvec.
    """

    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    rvec: np.ndarray
    tvec: np.ndarray
    source: str = ""

    def project(self, world_xyz: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points (N, 3) in metres, with distortion."""
        import cv2

        pts = np.asarray(world_xyz, float).reshape(-1, 1, 3)
        px, _ = cv2.projectPoints(pts, self.rvec, self.tvec, self.K, self.dist)
        return px.reshape(-1, 2)


def planar_to_world(pose: np.ndarray, uw: np.ndarray) -> np.ndarray:
    """World (x, z) (m) of planar-frame points ``uw`` (N, 2) on a body at ``pose`` (X, Z, phi)."""
    X, Z, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    uw = np.atleast_2d(uw)
    return np.column_stack([X + c * uw[:, 0] + s * uw[:, 1], Z - s * uw[:, 0] + c * uw[:, 1]])


# --------------------------------------------------------------------------------------------
# files


def aruco_dictionary(t: _Table, key: str = "dictionary") -> str:
    """The OpenCV ArUco dictionary name at ``key`` of a file's table, checked."""
    import cv2

    name = t.string(key)
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(t.path, t.name(key),
                         f"expected an OpenCV ArUco dictionary name such as DICT_4X4_50, got {name!r}")
    return name


def load_layout(path: str | Path = DEFAULT_LAYOUT) -> Layout:
    """Read a marker layout file (see markers/layout.toml for the format)."""
    path = Path(path)
    top = _Table(path, "", _read_toml(path))
    top.check_keys({"dictionary", "marker_side_mm", "plane_height_mm", "marker", "reference"}, {"units", "note"})
    name = aruco_dictionary(top)
    markers, refs, seen = [], [], set()

    def take_id(t: _Table) -> int:
        value = t.data["id"]
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(path, t.name("id"), f"expected a marker id >= 0, got {value!r}")
        if value in seen:
            raise InputError(path, t.name("id"), f"marker id {value} appears twice")
        seen.add(value)
        return value

    for t in top.tables("marker"):
        t.check_keys({"id", "body", "position_mm"}, {"angle_deg"})
        u, w = t.vector("position_mm", 2) * MM
        angle = t.number("angle_deg") * DEG if "angle_deg" in t.data else 0.0
        markers.append(BodyMarker(take_id(t), t.string("body"), (float(u), float(w)), angle))
    for t in top.tables("reference"):
        t.check_keys({"id", "world_mm"}, {"angle_deg"})
        x, z = t.vector("world_mm", 2) * MM
        angle = t.number("angle_deg") * DEG if "angle_deg" in t.data else 0.0
        refs.append(ReferenceMarker(take_id(t), (float(x), float(z)), angle))
    return Layout(name, top.number("marker_side_mm", positive=True) * MM, top.number("plane_height_mm") * MM,
                  tuple(markers), tuple(refs), str(path))


def load_camera(path: str | Path = DEFAULT_CAMERA) -> Camera:
    """Read a camera file: ``[intrinsics]`` fx_px, fy_px, cx_px, cy_px, width_px, height_px;
    ``[distortion]`` k1, k2, p1, p2, k3 (OpenCV model, dimensionless); ``[pose]`` rvec_rad
    (3, Rodrigues world->camera) and tvec_mm (3)."""
    path = Path(path)
    top = _Table(path, "", _read_toml(path))
    top.check_keys({"intrinsics", "distortion", "pose"}, {"units", "note"})
    it = top.sub("intrinsics")
    it.check_keys({"fx_px", "fy_px", "cx_px", "cy_px", "width_px", "height_px"})
    K = np.array([[it.number("fx_px", positive=True), 0.0, it.number("cx_px")],
                  [0.0, it.number("fy_px", positive=True), it.number("cy_px")], [0.0, 0.0, 1.0]])
    size = (int(it.number("width_px", positive=True)), int(it.number("height_px", positive=True)))
    ds = top.sub("distortion")
    ds.check_keys({"k1", "k2", "p1", "p2", "k3"})
    dist = np.array([ds.number(k) for k in ("k1", "k2", "p1", "p2", "k3")])
    po = top.sub("pose")
    po.check_keys({"rvec_rad", "tvec_mm"})
    return Camera(K, dist, size, po.vector("rvec_rad", 3), po.vector("tvec_mm", 3) * MM, str(path))


def write_camera(camera: Camera, path: str | Path, note: str = "") -> None:
    """Write ``camera`` in the format :func:`load_camera` reads."""
    K, d = camera.K, camera.dist
    r, t = camera.rvec, camera.tvec / MM
    text = (f'units = "px; distortion dimensionless; rvec rad (Rodrigues, world->camera); tvec mm"\n'
            f'note = "{note}"\n\n[intrinsics]\nfx_px = {float(K[0, 0])!r}\nfy_px = {float(K[1, 1])!r}\n'
            f'cx_px = {float(K[0, 2])!r}\ncy_px = {float(K[1, 2])!r}\nwidth_px = {camera.size[0]}\n'
            f'height_px = {camera.size[1]}\n\n[distortion]\n'
            + "".join(f"{k} = {float(v)!r}\n" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), d))
            + f"\n[pose]\nrvec_rad = [{', '.join(repr(float(v)) for v in r)}]\n"
            f"tvec_mm = [{', '.join(repr(float(v)) for v in t)}]\n")
    Path(path).write_text(text)


def square_corners(centre: tuple[float, float], angle: float, side: float) -> np.ndarray:
    """Corners (4, 2) of a marker square of side ``side`` (m) centred at ``centre`` (u, w) (m)
    and turned by ``angle`` (rad), in ArUco order (the marker image's top-left, top-right,
    bottom-right, bottom-left): the marker image's x axis runs along R(angle) @ [1, 0] and its
    y axis along R(angle) @ [0, 1], R(a) = [[cos a, sin a], [-sin a, cos a]]. The frame is the
    group's planar frame for body markers and the world (x, z) for references."""
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, s], [-s, c]])
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * (side / 2)
    return np.asarray(centre, float) + unit @ R.T


# --------------------------------------------------------------------------------------------
# footage sidecar


@dataclass(frozen=True)
class Sidecar:
    """What a clip's sidecar ``<clip>.toml`` says (SI; file paths resolved to absolute).

    - ``video``: the clip (an .mp4 file, or a folder of numbered PNG frames);
    - ``capture_fps``: frames per second of capture; ``frames``: frame count of the clip;
    - ``start_time``: time of frame 0 (s) relative to the start of the push (negative: the clip
      starts at rest), e.g. from the ESD release trigger; frame i was captured at start_time +
      i / capture_fps unless the recorder dropped or repeated frames. None where the sidecar
      does not know it (no trigger): the track stage then measures the push start itself;
    - ``layout``, ``camera``, ``model``: the rig files the clip was made with;
    - ``attitude``: attitude name (None for a --joints attitude); ``joints``: q0 (rad, n);
    - ``true_damping``: joint damping B (N m s/rad) simulated with, if it differs from the model
      file's, else None;
    - ``render``: the render settings (seed and degradations), as written, for the record.
    """

    video: Path
    capture_fps: float
    frames: int
    start_time: float | None
    layout: Path
    camera: Path
    model: Path
    attitude: str | None
    joints: tuple[float, ...]
    true_damping: float | None = None
    render: dict | None = None
    source: str = ""


SIDECAR_UNITS = ("paths relative to this file's folder; capture_fps 1/s; times s from the start "
                 "of the push; angles deg")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def write_sidecar(sidecar: Sidecar, path: str | Path) -> None:
    """Write ``sidecar`` to ``path`` in the format :func:`load_sidecar` reads; file paths are
    written relative to the sidecar's folder."""
    import os

    path = Path(path)
    folder = path.resolve().parent

    def rel(p: Path) -> str:
        return Path(os.path.relpath(Path(p).resolve(), folder)).as_posix()

    lines = [f"units = {_toml_value(SIDECAR_UNITS)}",
             f"video = {_toml_value(rel(sidecar.video))}",
             f"capture_fps = {_toml_value(float(sidecar.capture_fps))}",
             f"frames = {int(sidecar.frames)}"]
    if sidecar.start_time is not None:
        lines.append(f"start_time_s = {_toml_value(float(sidecar.start_time))}")
    lines += [f"layout = {_toml_value(rel(sidecar.layout))}",
              f"camera = {_toml_value(rel(sidecar.camera))}",
              f"model = {_toml_value(rel(sidecar.model))}"]
    if sidecar.attitude is not None:
        lines.append(f"attitude = {_toml_value(sidecar.attitude)}")
    lines.append(f"joints_deg = {_toml_value([round(math.degrees(q), 9) for q in sidecar.joints])}")
    lines.append("")
    lines.append("[truth]  # parameters simulated with where they differ from the model file")
    if sidecar.true_damping is not None:
        lines.append(f"damping_Nms_rad = {_toml_value(float(sidecar.true_damping))}")
    if sidecar.render:
        lines += ["", "[render]  # how the clip was made (for the record; not needed to track it)"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in sidecar.render.items()]
    path.write_text("\n".join(lines) + "\n")


def load_sidecar(path: str | Path) -> Sidecar:
    """Read a clip's sidecar (see :class:`Sidecar`); every path in it is taken relative to the
    sidecar's folder and must exist."""
    path = Path(path)
    top = _Table(path, "", _read_toml(path))
    top.check_keys({"video", "capture_fps", "frames", "layout", "camera", "model", "joints_deg"},
                   {"units", "start_time_s", "attitude", "truth", "render", "note"})
    folder = path.resolve().parent

    def file(key: str) -> Path:
        p = folder / top.string(key)
        if not p.exists():
            raise InputError(path, key, f"{top.string(key)!r} not found (paths are relative to the sidecar's folder)")
        return p.resolve()

    frames = top.data["frames"]
    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
        raise InputError(path, "frames", f"expected a positive whole number, got {frames!r}")
    joints = top.data["joints_deg"]
    if (not isinstance(joints, list) or not joints
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in joints)):
        raise InputError(path, "joints_deg", f"expected a list of numbers, got {joints!r}")
    attitude = top.string("attitude") if "attitude" in top.data else None
    damping = None
    if "truth" in top.data:
        tr = top.sub("truth")
        tr.check_keys(set(), {"damping_Nms_rad"})
        if "damping_Nms_rad" in tr.data:
            damping = tr.number("damping_Nms_rad", nonnegative=True)
    render = dict(top.sub("render").data) if "render" in top.data else None
    return Sidecar(file("video"), top.number("capture_fps", positive=True), frames,
                   top.number("start_time_s") if "start_time_s" in top.data else None, file("layout"), file("camera"), file("model"),
                   attitude, tuple(float(v) * DEG for v in joints), damping, render, str(path))
