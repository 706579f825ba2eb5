"""Marker layout: which square markers sit where on the rigid groups and on the table.

Frames. World: origin at the movable base frame at rest, +z along the rail (ejection
direction), +y the table normal pointing up to the camera, +x = y cross z; the table plane is
x-z. A rigid group's *planar frame* has its origin at the group's first body frame origin and
its heading phi (rad) about +y (from dynamics.body_poses); a point (u, w) of the planar frame
sits in the world at  [x, z] = [X, Z] + [[cos phi, sin phi], [-sin phi, cos phi]] @ [u, w].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common import DEG, MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError

__all__ = ["BodyMarker", "DEFAULT_LAYOUT", "Layout", "ReferenceMarker", "aruco_dictionary", "load_layout",
           "planar_to_world", "square_corners"]

DEFAULT_LAYOUT = PROJECT_ROOT / "markers" / "layout.toml"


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


def planar_to_world(pose: np.ndarray, uw: np.ndarray) -> np.ndarray:
    """World (x, z) (m) of planar-frame points ``uw`` (N, 2) on a body at ``pose`` (X, Z, phi)."""
    X, Z, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    uw = np.atleast_2d(uw)
    return np.column_stack([X + c * uw[:, 0] + s * uw[:, 1], Z - s * uw[:, 0] + c * uw[:, 1]])


def aruco_dictionary(t: TomlTable, key: str = "dictionary") -> str:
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
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"dictionary", "marker_side_mm", "plane_height_mm", "marker", "reference"}, {"units", "note"})
    name = aruco_dictionary(top)
    markers, refs, seen = [], [], set()

    def take_id(t: TomlTable) -> int:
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
