"""Manipulator and attitude data: read once from TOML, validated, converted to SI.

Files state their units in key names (``d_mm``, ``mass_kg``, ``inertia_kg_mm2``, ...). Every
value in the dataclasses below is SI: metres, radians, kilograms, kg m^2, N/m, N m, N m s/rad.
A bad file raises :class:`~pipeline.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline.common import DEG, MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError

__all__ = ["Attitude", "Body", "DEFAULT_ATTITUDES", "DEFAULT_MODEL", "ESD", "Friction", "Joint",
           "Manipulator", "NAMED_SETS", "attitude_from_joints_deg", "check_joints", "load_attitudes",
           "load_manipulator", "resolve_attitude"]

#: Default data files, beside the package in the project tree.
DEFAULT_MODEL = PROJECT_ROOT / "model" / "manipulator.toml"
DEFAULT_ATTITUDES = PROJECT_ROOT / "model" / "attitudes.toml"

NAMED_SETS = ("space", "plane", "joint4_locked", "joint4_only")


@dataclass(frozen=True)
class Joint:
    """One revolute joint in modified (Craig) DH form, SI units.

    Frame i from frame i-1: RotX(alpha_prev) TransX(a_prev) RotZ(offset + q) TransZ(d).
    ``lower``/``upper`` bound the joint variable q (rad).
    """

    name: str
    alpha_prev: float
    a_prev: float
    d: float
    offset: float
    lower: float
    upper: float


@dataclass(frozen=True)
class Body:
    """A rigid body: mass (kg), centroid in its own frame (m, shape (3,)), inertia about the
    centroid in its own axes (kg m^2, shape (3, 3), the tensor)."""

    name: str
    mass: float
    centroid: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class ESD:
    """Emergency separation device: ``springs`` in parallel, each ``stiffness`` (N/m),
    compressed by ``compression`` (m) before the ejection."""

    springs: int
    stiffness: float
    compression: float

    @property
    def rail_stiffness(self) -> float:
        """Stiffness of the rail force springs * k (N/m)."""
        return self.springs * self.stiffness

    def force(self, travel: float) -> float:
        """Rail force (N) at base travel ``travel`` (m): springs*k*(l - s) inside, 0 outside."""
        return self.rail_stiffness * max(self.compression - travel, 0.0)


@dataclass(frozen=True)
class Friction:
    """Joint friction of Eq. 23: static (N m), Coulomb (N m), damping B (N m s/rad) and the
    damping before calibration B0 (N m s/rad)."""

    static: float
    coulomb: float
    damping: float
    damping_initial: float


@dataclass(frozen=True)
class Manipulator:
    """Everything the model stage knows about one arm, read from one file.

    ``bodies[0]`` is the movable base, ``bodies[i]`` is link i. ``joint_sets`` maps a set name
    to the 1-based numbers of its free joints; ``plane`` lists the joints whose axes are
    vertical on the air table.
    """

    name: str
    joints: tuple[Joint, ...]
    bodies: tuple[Body, ...]
    esd: ESD
    friction: Friction
    joint_sets: dict[str, tuple[int, ...]]
    source: str = ""
    products_of_inertia: str = "tensor"

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def total_mass(self) -> float:
        return float(sum(b.mass for b in self.bodies))

    @property
    def plane_joints(self) -> tuple[int, ...]:
        return self.joint_sets["plane"]

    def rigid_groups(self) -> tuple[tuple[int, ...], ...]:
        """Bodies (0 = base, i = link i) that move together in the plane state: a new group
        starts at every plane joint. For the paper's arm: (0, 1), (2, 3), (4, 5), (6, 7)."""
        groups: list[list[int]] = [[0]]
        for i in range(1, self.n_joints + 1):
            if i in self.plane_joints:
                groups.append([i])
            else:
                groups[-1].append(i)
        return tuple(tuple(g) for g in groups)

    def with_damping(self, damping: float) -> "Manipulator":
        """A copy whose joint damping B is ``damping`` (N m s/rad)."""
        if not (math.isfinite(damping) and damping >= 0):
            raise InputError(self.source, "friction.damping_Nms_rad",
                             f"expected a non-negative number, got {damping}")
        f = self.friction
        return _replace(self, friction=Friction(f.static, f.coulomb, damping, f.damping_initial))

    def without_friction(self) -> "Manipulator":
        """A copy with every friction term zero (for identity checks)."""
        return _replace(self, friction=Friction(0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class Attitude:
    """A named initial attitude: joint variables q (rad, one per joint) and, where the file
    records them, the reference values it was chosen to reproduce (free-form, for reports)."""

    name: str | None
    q: tuple[float, ...]
    targets: dict = field(default_factory=dict)

    @property
    def q_deg(self) -> list[float]:
        return [math.degrees(v) for v in self.q]


def _replace(obj, **changes):
    from dataclasses import replace

    return replace(obj, **changes)


# --------------------------------------------------------------------------------------------
# reading and checking


def _joint(t: TomlTable) -> Joint:
    t.check_keys({"name", "alpha_prev_deg", "a_prev_mm", "d_mm", "offset_deg", "range_deg"})
    lo, hi = t.vector("range_deg", 2)
    if not lo < hi:
        raise InputError(t.path, t.name("range_deg"), f"expected [lower, upper] with lower < upper, got {[lo, hi]}")
    return Joint(t.string("name"), t.number("alpha_prev_deg") * DEG, t.number("a_prev_mm") * MM,
                 t.number("d_mm") * MM, t.number("offset_deg") * DEG, lo * DEG, hi * DEG)


def _inertia(t: TomlTable, convention: str) -> np.ndarray:
    t.check_keys({"xx", "yy", "zz", "xy", "xz", "yz"})
    v = {k: t.number(k) for k in ("xx", "yy", "zz", "xy", "xz", "yz")}
    s = 1.0 if convention == "tensor" else -1.0
    inertia = np.array([[v["xx"], s * v["xy"], s * v["xz"]],
                        [s * v["xy"], v["yy"], s * v["yz"]],
                        [s * v["xz"], s * v["yz"], v["zz"]]]) * MM * MM
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise InputError(t.path, t.where, "inertia tensor is not positive definite")
    return inertia


def _body(t: TomlTable, convention: str) -> Body:
    t.check_keys({"name", "mass_kg", "centroid_mm", "inertia_kg_mm2"})
    return Body(t.string("name"), t.number("mass_kg", positive=True),
                t.vector("centroid_mm", 3) * MM, _inertia(t.sub("inertia_kg_mm2"), convention))


def _joint_sets(t: TomlTable, n: int) -> dict[str, tuple[int, ...]]:
    t.check_keys({"plane"}, set(NAMED_SETS) - {"plane"})
    sets = {}
    for key, value in t.data.items():
        if (not isinstance(value, list)
                or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= n for v in value)
                or len(set(value)) != len(value)):
            raise InputError(t.path, t.name(key), f"expected a list of distinct joint numbers 1..{n}, got {value!r}")
        sets[key] = tuple(sorted(value))
    sets.setdefault("space", tuple(range(1, n + 1)))
    # A missing named set is derived: joint 4's sets only make sense on an arm with a joint 4
    # among its plane joints; elsewhere they fall back to the plane set.
    plane = sets["plane"]
    sets.setdefault("joint4_locked", tuple(j for j in plane if j != 4) if 4 in plane else plane)
    sets.setdefault("joint4_only", (4,) if 4 in plane else plane)
    return sets


def load_manipulator(path: str | Path = DEFAULT_MODEL) -> Manipulator:
    """Read and validate a manipulator file; return it in SI units."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"name", "joint", "body", "esd", "friction", "joint_sets"},
                   {"units", "products_of_inertia"})
    convention = top.string("products_of_inertia") if "products_of_inertia" in top.data else "tensor"
    if convention not in ("tensor", "integral"):
        raise InputError(path, "products_of_inertia", f"expected 'tensor' or 'integral', got {convention!r}")
    joints = tuple(_joint(t) for t in top.tables("joint"))
    bodies = tuple(_body(t, convention) for t in top.tables("body"))
    if len(bodies) != len(joints) + 1:
        raise InputError(path, "body", f"expected {len(joints) + 1} bodies (the base and one per joint), got {len(bodies)}")
    esd_t = top.sub("esd")
    esd_t.check_keys({"springs", "stiffness_per_spring_N_m", "compression_mm"})
    springs = esd_t.data["springs"]
    if not isinstance(springs, int) or isinstance(springs, bool) or springs < 1:
        raise InputError(path, "esd.springs", f"expected a positive whole number, got {springs!r}")
    esd = ESD(springs, esd_t.number("stiffness_per_spring_N_m", positive=True),
              esd_t.number("compression_mm", positive=True) * MM)
    fr = top.sub("friction")
    fr.check_keys({"static_Nm", "coulomb_Nm", "damping_Nms_rad", "damping_before_calibration_Nms_rad"})
    friction = Friction(fr.number("static_Nm", nonnegative=True), fr.number("coulomb_Nm", nonnegative=True),
                        fr.number("damping_Nms_rad", nonnegative=True),
                        fr.number("damping_before_calibration_Nms_rad", nonnegative=True))
    if friction.coulomb > friction.static:
        raise InputError(path, "friction.coulomb_Nm", f"expected at most static_Nm ({friction.static}), got {friction.coulomb}")
    sets = _joint_sets(top.sub("joint_sets"), len(joints))
    return Manipulator(top.string("name"), joints, bodies, esd, friction, sets, str(path), convention)


def load_attitudes(path: str | Path, arm: Manipulator) -> dict[str, Attitude]:
    """Read named attitudes ``[<name>] joints_deg = [...]`` and check them against ``arm``."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    out = {}
    for name, value in top.data.items():
        if name == "units":
            continue
        t = TomlTable(path, name, value)
        t.check_keys({"joints_deg"}, {"targets", "note"})
        q_deg = t.vector("joints_deg", arm.n_joints)
        attitude = Attitude(name, tuple(float(v) * DEG for v in q_deg), dict(t.data.get("targets", {})))
        check_joints(attitude.q, arm, path, f"{name}.joints_deg")
        out[name] = attitude
    if not out:
        raise InputError(path, "", "expected at least one [attitude] table")
    return out


def check_joints(q, arm: Manipulator, path, field: str) -> None:
    """Raise InputError if ``q`` (rad) has the wrong length or leaves a joint's range."""
    q = list(q)
    if len(q) != arm.n_joints:
        raise InputError(path, field, f"expected {arm.n_joints} joint angles, got {len(q)}")
    for i, (v, j) in enumerate(zip(q, arm.joints)):
        tol = 1e-9
        if not (math.isfinite(v) and j.lower - tol <= v <= j.upper + tol):
            raise InputError(path, field, f"joint {i + 1} = {math.degrees(v):.3f} deg is outside "
                             f"its range [{math.degrees(j.lower):g}, {math.degrees(j.upper):g}] deg")


def attitude_from_joints_deg(text: str, arm: Manipulator) -> Attitude:
    """Parse a command-line ``q1,...,qn`` list (deg) into an unnamed Attitude."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError("--joints", "", f"expected {arm.n_joints} comma-separated numbers (deg), got {text!r}") from None
    q = tuple(v * DEG for v in values)
    check_joints(q, arm, "--joints", "")
    return Attitude(None, q)


def resolve_attitude(name: str | None, joints: Sequence[float] | None, arm: Manipulator, where,
                     attitudes: str | Path = DEFAULT_ATTITUDES) -> Attitude:
    """The one attitude resolver: ``joints`` (rad) when given (labelled ``name``), else the
    attitude ``name`` of the ``attitudes`` file. ``where`` names the file that asked (errors)."""
    if joints is not None:
        q = tuple(float(v) for v in joints)
        check_joints(q, arm, where, "joints_deg")
        return Attitude(name, q)
    if name is None:
        raise InputError(where, "attitude", "missing: give an attitude name or joints_deg")
    known = load_attitudes(attitudes, arm)
    if name not in known:
        shown = Path(attitudes).relative_to(PROJECT_ROOT) if Path(attitudes).is_relative_to(PROJECT_ROOT) else attitudes
        raise InputError(where, "attitude", f"attitude {name!r} is not in {Path(shown).as_posix()} "
                         f"(known: {', '.join(known)})")
    return known[name]
