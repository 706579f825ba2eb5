"""Marker layout: which square markers sit where on the rigid groups and on the table.

Frames. World: origin at the movable base frame at rest, +z along the rail (ejection
direction), +y the table normal pointing up to the camera, +x = y cross z; the table plane is
x-z. A rigid group's *planar frame* has its origin at the group's first body frame origin and
its heading phi (rad) about +y (from dynamics.body_poses); a point (u, w) of the planar frame
sits in the world at  [x, z] = [X, Z] + [[cos phi, sin phi], [-sin phi, cos phi]] @ [u, w].

Heights. Every marker's centre sits at its own height y (m, world, up from the world origin):
the marker's ``height_mm``, else its group's default (``[height_mm]`` table: a group name, or
``references`` for the fixed markers), else ``plane_height_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common import DEG, MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError

__all__ = ["BodyMarker", "DEFAULT_LAYOUT", "Layout", "ReferenceMarker", "aruco_dictionary", "check_heights",
           "load_layout", "planar_to_world", "square_corners"]

DEFAULT_LAYOUT = PROJECT_ROOT / "markers" / "layout.toml"


@dataclass(frozen=True)
class BodyMarker:
    """A square marker on a rigid group: its id, the group's name (the name of the group's
    first body: "base", "link2", ...), its centre in the group's planar frame (u, w) (m), the
    square's turn about +y in that frame (rad), the height of its face, world y (m; NaN:
    not given, the layout's default applies: use :meth:`Layout.height_of`) and the side of
    its black square (m; NaN: the layout's: use :meth:`Layout.side_of`)."""

    id: int
    body: str
    position: tuple[float, float]
    angle: float = 0.0  # rotation of the marker square about +y in the planar frame (rad)
    height: float = math.nan
    side: float = math.nan  # its black square's side (m); NaN: the layout's marker side


@dataclass(frozen=True)
class ReferenceMarker:
    """A fixed marker: its id, the world (x, z) of its centre (m), its turn about +y (rad), the
    height of its face, world y (m; NaN: the layout's default for references) and the side of
    its black square (m; NaN: the layout's)."""

    id: int
    position: tuple[float, float]
    angle: float = 0.0
    height: float = math.nan
    side: float = math.nan


@dataclass(frozen=True)
class Layout:
    """Marker layout: OpenCV ArUco dictionary name, marker side (m), the default marker height
    ``plane_height`` (world y, m), body markers, references, the defaults per group
    ``heights`` ((name, y m), ...; "references" for the fixed markers) and the file read."""

    dictionary: str
    side: float
    plane_height: float
    markers: tuple[BodyMarker, ...]
    references: tuple[ReferenceMarker, ...]
    source: str = ""
    heights: tuple[tuple[str, float], ...] = ()

    def ids(self) -> set[int]:
        return {m.id for m in self.markers} | {r.id for r in self.references}

    def on_body(self, body: str) -> tuple[BodyMarker, ...]:
        return tuple(m for m in self.markers if m.body == body)

    def default_height(self, group: str) -> float:
        """World y (m) of a marker of ``group`` (or "references") that names no height."""
        return dict(self.heights).get(group, self.plane_height)

    def height_of(self, marker: BodyMarker | ReferenceMarker) -> float:
        """World y (m) of ``marker``'s face: its own height, else its group's default."""
        if math.isfinite(marker.height):
            return marker.height
        return self.default_height(marker.body if isinstance(marker, BodyMarker) else "references")

    def side_of(self, marker: BodyMarker | ReferenceMarker) -> float:
        """The side (m) of ``marker``'s black square: its own, else the layout's."""
        return marker.side if math.isfinite(marker.side) else self.side

    def corners_of(self, marker: BodyMarker | ReferenceMarker) -> np.ndarray:
        """:func:`square_corners` (4, 2) m of ``marker`` at its side: in its group's planar
        frame for a body marker, in the world (x, z) for a reference."""
        return square_corners(marker.position, marker.angle, self.side_of(marker))

    def marker_heights(self) -> dict[int, float]:
        """id -> world y (m) of every marker's face."""
        return {m.id: self.height_of(m) for m in (*self.markers, *self.references)}

    def one_plane(self) -> bool:
        """True if every marker sits at the same height (the one-plane model is then exact)."""
        h = list(self.marker_heights().values())
        return not h or max(h) - min(h) < 1e-9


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
    top.check_keys({"dictionary", "marker_side_mm", "plane_height_mm", "marker", "reference"},
                   {"units", "note", "height_mm"})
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

    def height(t: TomlTable) -> float:
        return t.number("height_mm") * MM if "height_mm" in t.data else math.nan

    def side(t: TomlTable) -> float:
        return t.number("side_mm", positive=True) * MM if "side_mm" in t.data else math.nan

    for t in top.tables("marker"):
        t.check_keys({"id", "body", "position_mm"}, {"angle_deg", "height_mm", "side_mm"})
        u, w = t.vector("position_mm", 2) * MM
        angle = t.number("angle_deg") * DEG if "angle_deg" in t.data else 0.0
        markers.append(BodyMarker(take_id(t), t.string("body"), (float(u), float(w)), angle, height(t), side(t)))
    for t in top.tables("reference"):
        t.check_keys({"id", "world_mm"}, {"angle_deg", "height_mm", "side_mm"})
        x, z = t.vector("world_mm", 2) * MM
        angle = t.number("angle_deg") * DEG if "angle_deg" in t.data else 0.0
        refs.append(ReferenceMarker(take_id(t), (float(x), float(z)), angle, height(t), side(t)))
    side = top.number("marker_side_mm", positive=True) * MM
    layout = Layout(name, side, top.number("plane_height_mm") * MM, tuple(markers), tuple(refs), str(path),
                    _group_heights(top, {m.body for m in markers}))
    _check_references(layout)
    return layout


def _group_heights(top: TomlTable, groups: set[str]) -> tuple[tuple[str, float], ...]:
    """The ``[height_mm]`` table: default marker height (m) per group and for "references"."""
    if "height_mm" not in top.data:
        return ()
    t = top.sub("height_mm")
    t.check_keys(set(), groups | {"references"})
    return tuple((k, t.number(k) * MM) for k in sorted(t.data))


def _check_references(layout: Layout) -> None:
    """InputError (one line) if three or more reference markers all stand on one line: the
    mapping from their corners cannot hold the direction across that line."""
    refs = layout.references
    if len(refs) < 3:
        return
    c = np.array([r.position for r in refs])
    _, sv, _ = np.linalg.svd(c - c.mean(axis=0), full_matrices=False)
    spread = sv[-1] / math.sqrt(len(refs))
    if spread < layout.side:
        raise InputError(layout.source, "reference",
                         f"the {len(refs)} reference markers stand on one line (rms {spread / MM:.0f} mm off it, "
                         f"less than the marker side): move at least one off that line, well away from the others")


def check_heights(layout: Layout, camera_centre_y: float, camera_source: str = "") -> None:
    """InputError (one line) if a marker's face is at or above the camera centre's height
    ``camera_centre_y`` (world y, m): its height_mm is wrong or the camera pose is."""
    for mid, h in sorted(layout.marker_heights().items()):
        if h >= camera_centre_y - 0.05:
            raise InputError(layout.source, f"marker id {mid} height_mm",
                             f"{h / MM:.0f} mm is not below the camera ({camera_centre_y / MM:.0f} mm up, "
                             f"{camera_source or 'camera file'}): give the height of the marker's face "
                             f"above the world origin in mm")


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
