"""Why the paper's semi-analytic theory differs from the full simulation (an experiment).

The theory (Section 3) drops the velocity-dependent terms c-hat, and its spring recursion
(Eq. 20) moves the base with the effective mass alone, so joint friction enters the base
velocity (Eq. 37) but not the ejection time. This script compares the theory with

- the full simulation, and
- the same simulation with the velocity terms removed (pinocchio's nonLinearEffects replaced
  by zeros for this experiment only),

with and without joint friction, for the five attitudes. Run:

    pipeline bench theory-gap
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.model import dynamics, simulate, theory
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.common.console import table

__all__ = ["bench", "pct"]


def pct(a: float, b: float) -> str:
    return f"{100 * (a / b - 1):+.2f}%"


def bench() -> None:
    arm = load_manipulator()
    real = simulate.pin.nonLinearEffects
    rows = []
    for label, a in (("friction", arm), ("frictionless", arm.without_friction())):
        am = dynamics.build(a)
        for name, att in load_attitudes(DEFAULT_ATTITUDES, a).items():
            th = theory.predict(am, att.q).characteristics
            full = simulate.simulate(am, att.q, t_max=0.6).characteristics
            simulate.pin.nonLinearEffects = lambda model, data, q, v: np.zeros(model.nv)
            try:
                flat = simulate.simulate(am, att.q, t_max=0.6).characteristics
            finally:
                simulate.pin.nonLinearEffects = real
            dq = lambda s: max(abs(math.degrees(th.joint_change_at_separation[j] - s.joint_change_at_separation[j]))
                               for j in s.joint_change_at_separation)
            rows.append([label, name, pct(th.ejection_time, full.ejection_time),
                         pct(th.ejection_velocity, full.ejection_velocity), f"{dq(full):.3f}",
                         pct(th.ejection_time, flat.ejection_time),
                         pct(th.ejection_velocity, flat.ejection_velocity), f"{dq(flat):.3f}"])
    print(table(["friction", "attitude", "t_r vs sim", "v vs sim", "dq deg", "t_r vs sim w/o c",
                 "v vs sim w/o c", "dq deg"], rows,
                title="theory minus simulation, with and without the velocity terms in the simulation"))


if __name__ == "__main__":
    bench()
