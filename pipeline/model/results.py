"""Ejection characteristics: the values theory, simulation and tracking all produce.

Inside the program they are SI (s, m/s, rad, rad/s); :meth:`Characteristics.to_json` gives
the edge form with units in the names (mm/s, deg, deg/s) that measured.json, truth.json and
``pipeline model --json`` share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Characteristics"]


@dataclass(frozen=True)
class Characteristics:
    """Ejection characteristics of one test or prediction (SI units).

    - ``ejection_time``: zero-force separation instant t_r (s) from the start of the push;
    - ``ejection_velocity``: base velocity along the rail at t_r (m/s);
    - ``joint_change_at_separation``: joint number -> q(t_r) - q(0) (rad);
    - ``stable_time``: instant every joint has stuck again, t_s (s), None if not reached;
    - ``joint_change_at_stable``: joint number -> q(t_s) - q(0) (rad), None if not reached;
    - ``stable_velocity``: speed of the arm's centre of mass once it moves as one body (m/s);
    - ``angular_velocity``: the whole arm's rotation rate about world +y once it moves as one
      body (rad/s): its angular momentum about the centre of mass (conserved in flight) over
      the locked arm's inertia about the centre of mass at the stable configuration; where the
      stable instant is not reached (within the simulated time, or within a clip), at the last
      configuration there is.
    """

    ejection_time: float
    ejection_velocity: float
    joint_change_at_separation: dict[int, float]
    stable_time: float | None
    joint_change_at_stable: dict[int, float] | None
    stable_velocity: float
    angular_velocity: float

    def to_json(self) -> dict:
        """The edge form: ``ejection_time_s``, ``ejection_velocity_mm_s``, ... (see module)."""
        def deg(changes):
            if changes is None:
                return None
            return {str(j): math.degrees(v) for j, v in sorted(changes.items())}

        return {
            "ejection_time_s": self.ejection_time,
            "ejection_velocity_mm_s": self.ejection_velocity * 1e3,
            "joint_change_at_separation_deg": deg(self.joint_change_at_separation),
            "stable_time_s": self.stable_time,
            "joint_change_at_stable_deg": deg(self.joint_change_at_stable),
            "stable_velocity_mm_s": self.stable_velocity * 1e3,
            "angular_velocity_deg_s": math.degrees(self.angular_velocity),
        }

    @classmethod
    def from_json(cls, d: dict) -> "Characteristics":
        """Inverse of :meth:`to_json` (extra keys such as ``..._unc`` are ignored)."""
        def rad(changes):
            if changes is None:
                return None
            return {int(j): math.radians(v) for j, v in changes.items()}

        stable_v = d.get("stable_velocity_mm_s")
        return cls(d["ejection_time_s"], d["ejection_velocity_mm_s"] * 1e-3,
                   rad(d["joint_change_at_separation_deg"]), d.get("stable_time_s"),
                   rad(d.get("joint_change_at_stable_deg")),
                   math.nan if stable_v is None else stable_v * 1e-3,
                   math.radians(d["angular_velocity_deg_s"]))
