"""One prediction at one attitude: effective masses, the paper's theory and the simulation."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.model import dynamics, simulate as sim, theory
from pipeline.model.data import Attitude

__all__ = ["Prediction", "predict"]


@dataclass(frozen=True)
class Prediction:
    """Theory predictions for one attitude (SI inside; :meth:`to_json` is the edge form).
    ``effective_mass`` treats the named sets' joints as free (Table III's columns);
    ``effective_mass_friction`` locks those that static friction holds at the start."""

    attitude: Attitude
    effective_mass: dict[str, float]
    effective_mass_friction: dict[str, float]
    theory: "theory.TheoryResult"
    simulation: "sim.Simulation"

    def to_json(self) -> dict:
        """The ``pipeline model --json`` contract (units in the names)."""
        return {
            "attitude": self.attitude.name,
            "joints_deg": self.attitude.q_deg,
            "effective_mass_kg": {k: self.effective_mass[k] for k in
                                  ("space", "plane", "joint4_locked", "joint4_only")},
            "theory": self.theory.characteristics.to_json(),
            "simulation": self.simulation.characteristics.to_json(),
        }


def predict(am: dynamics.ArmModel, attitude: Attitude) -> Prediction:
    """Effective masses, theory and simulation at ``attitude`` with the arm's friction."""
    return Prediction(attitude, dynamics.named_effective_masses(am, attitude.q),
                      dynamics.named_effective_masses(am, attitude.q, friction=True),
                      theory.predict(am, attitude.q), sim.simulate(am, attitude.q))
