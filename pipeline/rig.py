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
import tomllib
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


def load_layout(path: str | Path = DEFAULT_LAYOUT) -> Layout:
    """Read a marker layout file (see markers/layout.toml for the format)."""
    import cv2

    path = Path(path)
    top = _Table(path, "", _read_toml(path))
    top.check_keys({"dictionary", "marker_side_mm", "plane_height_mm", "marker", "reference"}, {"units", "note"})
    name = top.string("dictionary")
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(path, "dictionary", f"expected an OpenCV ArUco dictionary name such as DICT_4X4_50, got {name!r}")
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
            f'note = "{note}"\n\n[intrinsics]\nfx_px = {K[0, 0]!r}\nfy_px = {K[1, 1]!r}\n'
            f'cx_px = {K[0, 2]!r}\ncy_px = {K[1, 2]!r}\nwidth_px = {camera.size[0]}\n'
            f'height_px = {camera.size[1]}\n\n[distortion]\n'
            + "".join(f"{k} = {float(v)!r}\n" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), d))
            + f"\n[pose]\nrvec_rad = [{', '.join(repr(float(v)) for v in r)}]\n"
            f"tvec_mm = [{', '.join(repr(float(v)) for v in t)}]\n")
    Path(path).write_text(text)
