"""The flight arm: the manipulator without the air-float supports of the ground test.

Table II of the paper (``model/manipulator.toml``) describes the arm *with* its air-float
supports: that is the arm of the plane (air-table) state. In orbit there are no supports. A
flight file (``model/flight.toml``) names the arm file and lists every support as a separate
rigid body fixed to one of the arm's bodies: its mass, its centre of mass in that body's frame
and (optionally) its own inertia about its centroid. The flight arm is the arm file's bodies
with each support's mass, first moment and inertia taken out; the plane state keeps using the
arm file as it is.

Frames and units: a support's ``position_mm`` is in the frame of its ``body`` (the base frame
for ``"base"``, DH frame i for link i), ``inertia_kg_mm2`` about the support's own centroid in
the same axes. Inside, everything is SI (m, kg, kg m^2).

A bad file raises :class:`~pipeline.errors.InputError` naming the file and the field; a file
without supports is refused (the plane state needs them: Table II includes them, and a flight
arm equal to the air-table arm would silently keep their mass in orbit).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.common import MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError
from pipeline.model.data import Body, Manipulator, load_manipulator

__all__ = ["DEFAULT_FLIGHT", "FlightArm", "Support", "load_flight", "point_inertia",
           "remove_supports"]

#: The default flight file, beside the manipulator file.
DEFAULT_FLIGHT = PROJECT_ROOT / "model" / "flight.toml"

#: Smallest mass (kg) a body may keep once its supports are taken out.
MIN_BODY_MASS = 0.05


@dataclass(frozen=True)
class Support:
    """One air-float support, a rigid body fixed to arm body ``body`` (0 = base, i = link i):
    ``mass`` (kg), centre of mass ``position`` (m, (3,), in the body's frame), ``inertia``
    about its own centroid (kg m^2, (3, 3), body axes; zero for a point mass)."""

    name: str
    body: int
    mass: float
    position: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class FlightArm:
    """The two arms of one flight file: ``plane`` (the arm file as read, supports included:
    the air-table state) and ``space`` (supports removed: the arm in orbit), and the
    ``supports`` taken out."""

    plane: Manipulator
    space: Manipulator
    supports: tuple[Support, ...]
    source: str = ""

    @property
    def support_mass(self) -> float:
        """Total mass of the supports (kg)."""
        return float(sum(s.mass for s in self.supports))


def point_inertia(mass: float, r: np.ndarray) -> np.ndarray:
    """Inertia (kg m^2) of a point mass ``mass`` (kg) at ``r`` (m) about the origin."""
    r = np.asarray(r, float)
    return mass * (float(r @ r) * np.eye(3) - np.outer(r, r))


def _without(body: Body, supports: list[Support], path, field: str) -> Body:
    """``body`` with ``supports`` (all fixed to it) taken out: mass, centroid and inertia
    about the new centroid, by the parallel-axis theorem in the body's frame."""
    mass = body.mass - sum(s.mass for s in supports)
    if mass < MIN_BODY_MASS:
        raise InputError(path, field, f"the supports on {body.name} weigh "
                         f"{body.mass - mass:.4g} kg of its {body.mass:.4g} kg; at least "
                         f"{MIN_BODY_MASS} kg must remain")
    first = body.mass * body.centroid - sum(s.mass * s.position for s in supports)
    about_origin = body.inertia + point_inertia(body.mass, body.centroid)
    for s in supports:
        about_origin = about_origin - s.inertia - point_inertia(s.mass, s.position)
    centroid = first / mass
    inertia = about_origin - point_inertia(mass, centroid)
    inertia = 0.5 * (inertia + inertia.T)
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise InputError(path, field, f"{body.name} without its supports has an inertia tensor "
                         "that is not positive definite (supports too heavy or too far out)")
    return Body(body.name, float(mass), centroid, inertia)


def remove_supports(arm: Manipulator, supports, path=None, field: str = "support") -> Manipulator:
    """A copy of ``arm`` with ``supports`` (a sequence of :class:`Support`) taken out of the
    bodies carrying them; InputError if a body would keep too little mass or a non positive
    definite inertia."""
    bodies = list(arm.bodies)
    for b in sorted({s.body for s in supports}):
        on = [s for s in supports if s.body == b]
        bodies[b] = _without(arm.bodies[b], on, path if path is not None else arm.source, field)
    return replace(arm, bodies=tuple(bodies), name=f"{arm.name} (flight: supports removed)")


def _support(t: TomlTable, arm: Manipulator) -> Support:
    t.check_keys({"name", "body", "mass_kg", "position_mm"}, {"inertia_kg_mm2", "note"})
    names = [b.name for b in arm.bodies]
    body = t.string("body")
    if body not in names:
        raise InputError(t.path, t.name("body"), f"unknown body {body!r}; expected one of {', '.join(names)}")
    inertia = np.zeros((3, 3))
    if "inertia_kg_mm2" in t.data:
        it = t.sub("inertia_kg_mm2")
        it.check_keys({"xx", "yy", "zz"}, {"xy", "xz", "yz"})
        v = {k: it.number(k) if k in it.data else 0.0 for k in ("xx", "yy", "zz", "xy", "xz", "yz")}
        inertia = np.array([[v["xx"], v["xy"], v["xz"]], [v["xy"], v["yy"], v["yz"]],
                            [v["xz"], v["yz"], v["zz"]]]) * MM * MM
        if np.linalg.eigvalsh(inertia).min() < 0:
            raise InputError(t.path, t.name("inertia_kg_mm2"), "inertia tensor is not positive semi-definite")
    return Support(t.string("name"), names.index(body), t.number("mass_kg", positive=True),
                   t.vector("position_mm", 3) * MM, inertia)


def load_flight(path: str | Path = DEFAULT_FLIGHT, arm_path: str | Path | None = None, *,
                arm: Manipulator | None = None) -> FlightArm:
    """Read a flight file: the arm file it names (relative to the flight file; ``arm_path``
    overrides it, an already loaded ``arm`` is used as it is) and its supports. Returns the
    plane and space arms."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"arm"}, {"units", "support", "fit"})
    if arm is not None:
        plane = arm
    else:
        plane = load_manipulator(arm_path if arm_path is not None else path.parent / top.string("arm"))
    if "support" not in top.data or not top.data["support"]:
        raise InputError(path, "support", "no air-float supports listed: the plane state needs "
                         "them (Table II includes them), the space state leaves them out")
    supports = tuple(_support(t, plane) for t in top.tables("support"))
    space = remove_supports(plane, supports, path, "support")
    return FlightArm(plane, space, supports, str(path))
