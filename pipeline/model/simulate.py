"""Full nonlinear multibody simulation of the ejection (the paper's ADAMS column).

INTERFACE STUB: the implementation is being written; the signatures below are the contract.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.dynamics import ArmModel
from pipeline.model.results import Characteristics


@dataclass(frozen=True)
class Samples:
    """The simulated motion at caller-chosen times (SI; world frame of dynamics.py).

    - ``t``: (N,) s from the start of the push;
    - ``q``: (N, 3 + n) full coordinates [x, z, yaw, q_1..q_n] (m, m, rad, rad);
    - ``v``: (N, 3 + n) their rates;
    - ``bodies``: (N, n_bodies, 3) every body's planar pose [x, z, heading] (m, m, rad),
      body 0 the base, body i link i (see dynamics.body_poses);
    - ``travel``: (N,) base travel along the rail from its start (m), = q[:, 1];
    - ``force``: (N,) rail force (N), zero after separation.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    bodies: np.ndarray
    travel: np.ndarray
    force: np.ndarray


@dataclass(frozen=True)
class Simulation:
    """Result of :func:`simulate`: the characteristics, the event times, and dense output."""

    am: ArmModel
    q0: np.ndarray
    characteristics: Characteristics
    events: list  # (time s, description) in order: separation, each stick / slip, stable

    def sample(self, times: np.ndarray) -> Samples:
        raise NotImplementedError


def simulate(am: ArmModel, q0, *, t_max: float = 5.0) -> Simulation:
    """Simulate the push and the free flight from the attitude ``q0`` (rad, n joints) with the
    arm's friction, until every joint has stuck after separation or ``t_max`` (s)."""
    raise NotImplementedError
