"""The space state: the flight arm ejected in orbit (paper Section 2.3), theory and simulation.

During the push the movable base slides along the rail (world +z) with its other five
degrees held; the free joints (all seven by default) turn under the rail force against their
friction (Eq. 23: static, Coulomb, damping). From the zero-force separation instant t_r the
arm floats free: 6 base degrees + 7 joints, no gravity, no external force. The joints stop one
by one under friction; from the stable instant t_s the arm is one rigid body.

World frame of :mod:`pipeline.model.dynamics`: origin at the movable base at rest, +z along
the rail (ejection), +y the air table's normal. The pinocchio model here has a free-flyer base
(``q = [x, y, z, quaternion (x, y, z, w), q_1..q_n]``, ``v = [base linear, base angular (both in
the base frame), joint rates]``); at rest the base frame is the world frame. SI inside: m, s,
rad, kg; :meth:`SpaceCharacteristics.to_json` gives the edge form (mm/s, deg, deg/s).

Two predictions, both giving :class:`SpaceCharacteristics`:

- :func:`space_theory`: the paper's method. Inside the ESD the inertia of Eq. 13 (the rail
  and the seven joints: the paper's reduced matrix; it calls it 10 x 10, but with Eq. 12's five
  held base degrees it has 1 + 7 rows) gives the equivalent mass of Eq. 15 (a Schur complement,
  see READING-NOTES) for the spring recursion of Eq. 20 and the modal joint solution of
  Eqs. 24-30: :func:`pipeline.model.theory.predict` with every joint counted as free. Outside
  the ESD the configuration is frozen at t_r (as the paper does); the joint inertia is the
  Schur complement of the full 13 x 13 free-floating matrix (Eq. 7) onto the sliding joints,
  the joints stop modally (Eqs. 31-34), the base velocity follows from momentum conservation,
  dv_base = -H_bb^-1 H_bj dth'. The final spin is Eq. 41: the angular momentum about the
  centre of mass at t_r (exact for the theory's state at t_r, conserved) over the locked-arm
  inertia about the centre of mass at the stable configuration, in the frozen (t_r) axes; the
  centre-of-mass velocity is the linear momentum at t_r over the total mass.
- :func:`simulate_space`: the full nonlinear free-flyer simulation (pinocchio CRBA + RNEA,
  scipy DOP853 with events), the same stick/slip law as :mod:`pipeline.model.simulate`.
  ``free`` picks the free joints (the others locked at the attitude) and ``flight_base``
  ``"table"`` keeps the base on the air table after separation (x, z and yaw only): with the
  plane arm, joints 2, 4, 6 and ``"table"`` it is the plane simulation in other coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from pipeline.errors import PipelineError
from pipeline.model import dynamics as dy
from pipeline.model import theory
from pipeline.model.data import Attitude, Manipulator, check_joints
from pipeline.model.simulate import integrate_to_event, mode_events

__all__ = ["ALL_FREE", "FREE", "TABLE", "SpaceCharacteristics", "SpaceModel", "SpacePrediction",
           "SpaceSimulation", "SpaceTheory", "bench", "build_space", "predict_orbit",
           "predict_space", "simulate_space", "space_table", "space_theory", "Whole", "whole",
           "mass_matrix", "base_velocity_world", "VX", "VY", "VZ", "WX", "WY", "WZ"]

RAIL, FLIGHT = "rail", "flight"
#: flight_base choices: the arm floats freely (6 base degrees) or stays on the air table
FREE, TABLE = "free", "table"
RTOL, ATOL = 1e-10, 1e-12
MAX_MODES = 5000
NQ_BASE, NV_BASE = 7, 6
#: base velocity indices (base frame): linear x, y, z, angular x, y, z
VX, VY, VZ, WX, WY, WZ = range(6)
#: every joint of a 7-joint arm free
ALL_FREE = (1, 2, 3, 4, 5, 6, 7)


# --------------------------------------------------------------------------------------------
# the free-floating model


@dataclass(frozen=True)
class SpaceModel:
    """An arm on a free-flyer base, built once: ``arm`` (SI data) and its pinocchio ``model``
    (no gravity). Duck-types the part of :class:`~pipeline.model.dynamics.ArmModel` that
    :func:`pipeline.model.theory.settle` uses (``arm``, ``nv``, ``joint_index``)."""

    arm: Manipulator
    model: pin.Model

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    def joint_index(self, joint: int) -> int:
        """Velocity index of 1-based joint ``joint``."""
        return NV_BASE + joint - 1

    def joint_q(self, joint: int) -> int:
        """Configuration index of 1-based joint ``joint``."""
        return NQ_BASE + joint - 1

    def configuration(self, q_joints, position=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Full configuration (nq,) with the base at ``position`` (m), unrotated."""
        return np.concatenate([np.asarray(position, float), [0.0, 0.0, 0.0, 1.0],
                               np.asarray(q_joints, float)])


def build_space(arm: Manipulator) -> SpaceModel:
    """The pinocchio model of ``arm`` on a free-flyer base: the same joints, placements and
    inertias as :func:`pipeline.model.dynamics.build` (modified DH), no gravity."""
    planar = dy.build(arm).model
    model = pin.Model()
    model.name = f"{arm.name} (free-floating)"
    model.gravity = pin.Motion.Zero()
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base_free_flyer")
    model.appendBodyToJoint(parent, planar.inertias[dy.N_BASE], pin.SE3.Identity())
    model.addFrame(pin.Frame(arm.bodies[0].name, parent, pin.SE3.Identity(), pin.FrameType.BODY))
    for k, (joint, body) in enumerate(zip(arm.joints, arm.bodies[1:])):
        pid = dy.N_BASE + 1 + k
        parent = model.addJoint(parent, pin.JointModelRZ(), planar.jointPlacements[pid], joint.name,
                                np.array([1e6]), np.array([1e6]),
                                np.array([joint.lower]), np.array([joint.upper]))
        model.appendBodyToJoint(parent, planar.inertias[pid], pin.SE3.Identity())
        model.addFrame(pin.Frame(body.name, parent, pin.SE3.Identity(), pin.FrameType.BODY))
    return SpaceModel(arm, model)


def mass_matrix(sm: SpaceModel, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    """Full 13 x 13 (6 + n) inertia matrix (SI) at configuration ``q`` (Eq. 7)."""
    data = data or sm.model.createData()
    M = pin.crba(sm.model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def _rotation(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = quat
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class Whole:
    """Whole-arm quantities at one state (world frame, SI): centre of mass (3,) m, its
    velocity (3,) m/s, angular momentum about it (3,) kg m^2/s, the locked arm's inertia
    about it (3, 3) kg m^2, and the kinetic energy (J)."""

    com: np.ndarray
    com_velocity: np.ndarray
    angular_momentum: np.ndarray
    inertia: np.ndarray
    kinetic_energy: float

    @property
    def spin(self) -> np.ndarray:
        """Angular velocity (rad/s, world) of the arm locked at this configuration with this
        angular momentum: I^-1 L."""
        return np.linalg.solve(self.inertia, self.angular_momentum)


def whole(sm: SpaceModel, q: np.ndarray, v: np.ndarray, data: pin.Data | None = None) -> Whole:
    """:class:`Whole` at configuration ``q`` and velocity ``v`` (free-flyer conventions)."""
    data = data or sm.model.createData()
    pin.ccrba(sm.model, data, q, v)
    hg = data.hg
    mass = data.Ig.mass
    energy = pin.computeKineticEnergy(sm.model, data, q, v)
    return Whole(data.com[0].copy(), hg.linear.copy() / mass, hg.angular.copy(),
                 data.Ig.inertia.copy(), float(energy))


def base_velocity_world(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base origin's linear velocity and base angular velocity, both in the world frame."""
    R = _rotation(q[3:7] / np.linalg.norm(q[3:7]))
    return R @ v[:3], R @ v[3:6]


# --------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class SpaceCharacteristics:
    """Ejection characteristics of the space state (SI, world frame).

    - ``ejection_time``: zero-force separation instant t_r (s);
    - ``base_velocity``: base origin velocity (3,) m/s at t_r (along +z on the rail);
    - ``joint_change_at_separation``: joint -> q(t_r) - q(0) (rad), every free joint;
    - ``stable_time``: t_s (s) when every joint has stuck after separation; None if not reached;
    - ``joint_change_at_stable``: joint -> q(t_s) - q(0) (rad); None if not reached;
    - ``base_velocity_stable`` / ``base_angular_velocity_stable``: the base's linear (m/s)
      and angular (rad/s) velocity (3,) at t_s (at the end of the run if not reached);
    - ``spin``: the whole arm's angular velocity (3,) rad/s at t_s: its angular momentum about
      the centre of mass (conserved) over its locked inertia there (at the end if not reached);
      a non-spherical rigid body keeps its angular momentum, not its spin: the vector then
      precesses;
    - ``com_velocity``: centre-of-mass velocity (3,) m/s, constant after separation.
    """

    ejection_time: float
    base_velocity: np.ndarray
    joint_change_at_separation: dict[int, float]
    stable_time: float | None
    joint_change_at_stable: dict[int, float] | None
    base_velocity_stable: np.ndarray
    base_angular_velocity_stable: np.ndarray
    spin: np.ndarray
    com_velocity: np.ndarray

    @property
    def ejection_velocity(self) -> float:
        """Base speed along the rail at t_r (m/s)."""
        return float(self.base_velocity[2])

    def to_json(self) -> dict:
        """Edge form, units in the names (see the README's space-state contract)."""
        def deg(changes):
            return None if changes is None else {str(j): math.degrees(v) for j, v in sorted(changes.items())}

        def mm(v):
            return [float(x) * 1e3 for x in v]

        def dps(v):
            return [math.degrees(float(x)) for x in v]

        return {
            "ejection_time_s": self.ejection_time,
            "ejection_velocity_mm_s": self.ejection_velocity * 1e3,
            "base_velocity_mm_s": mm(self.base_velocity),
            "joint_change_at_separation_deg": deg(self.joint_change_at_separation),
            "stable_time_s": self.stable_time,
            "joint_change_at_stable_deg": deg(self.joint_change_at_stable),
            "base_velocity_stable_mm_s": mm(self.base_velocity_stable),
            "base_angular_velocity_stable_deg_s": dps(self.base_angular_velocity_stable),
            "spin_deg_s": dps(self.spin),
            "spin_magnitude_deg_s": math.degrees(float(np.linalg.norm(self.spin))),
            "com_velocity_mm_s": mm(self.com_velocity),
        }


# --------------------------------------------------------------------------------------------
# the simulation: modes, right-hand side, events


@dataclass(frozen=True)
class Mode:
    """One smooth piece of the motion: phase, free joints held by static friction, the slip
    sign of every sliding joint."""

    phase: str
    stuck: frozenset
    signs: tuple  # ((joint, sign), ...)

    @property
    def sign(self) -> dict[int, int]:
        return dict(self.signs)


@dataclass(frozen=True)
class Segment:
    """The motion in one mode over [t0, t1] (s): ``dense(t)`` gives [q, v, friction work]."""

    t0: float
    t1: float
    mode: Mode
    dense: object


class _Dynamics:
    """Everything one simulation run shares: model, data, index sets."""

    def __init__(self, sm: SpaceModel, free: tuple[int, ...], flight_base: str):
        self.sm, self.data = sm, sm.model.createData()
        self.nq, self.nv = sm.nq, sm.nv
        self.free = free
        self.flight_base = [VX, VY, VZ, WX, WY, WZ] if flight_base == FREE else [VX, VZ, WY]
        fr = sm.arm.friction
        self.coulomb, self.damping, self.static = fr.coulomb, fr.damping, fr.static
        self.esd = sm.arm.esd

    def indices(self, mode: Mode) -> tuple[list[int], list[int]]:
        sliding = [self.sm.joint_index(j) for j, _ in mode.signs]
        moving = ([VZ] if mode.phase == RAIL else list(self.flight_base)) + sliding
        held = [i for i in range(self.nv) if i not in moving]
        return moving, held

    def solve(self, mode: Mode, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, dict[int, float], float]:
        """Accelerations (nv,), holding torques of the stuck joints (N m) and the friction
        power (W, >= 0) in ``mode`` at (q, v); ``q``'s quaternion is normalised first."""
        moving, held = self.indices(mode)
        M = mass_matrix(self.sm, q, self.data)
        nle = pin.nonLinearEffects(self.sm.model, self.data, q, v)
        tau = np.zeros(self.nv)
        if mode.phase == RAIL:
            tau[VZ] = self.esd.force(q[2])
        power = 0.0
        for j, s in mode.signs:
            i = self.sm.joint_index(j)
            tau[i] = -(self.coulomb * s + self.damping * v[i])
            power -= tau[i] * v[i]
        a_moving, need = dy.accelerations(M, nle, tau, moving, held)
        a = np.zeros(self.nv)
        a[moving] = a_moving
        hold = {i - NV_BASE + 1: float(n) for i, n in zip(held, need)
                if i >= NV_BASE and (i - NV_BASE + 1) in mode.stuck}
        return a, hold, power

    def settle(self, phase: str, q, v, rest: set[int], signs: dict[int, int], t: float,
               events: list) -> Mode:
        """Hold every resting free joint, release (worst first) those whose holding torque
        exceeds static friction, each the way its load pushes it."""
        held, signs = set(rest), dict(signs)
        while True:
            mode = Mode(phase, frozenset(held), tuple(sorted(signs.items())))
            if not held:
                return mode
            _, hold, _ = self.solve(mode, q, v)
            worst = max(hold, key=lambda j: abs(hold[j]))
            if abs(hold[worst]) <= self.static * (1 + 1e-12):
                return mode
            held.remove(worst)
            signs[worst] = -1 if hold[worst] > 0 else 1
            events.append((t, f"joint {worst} slips ({'+' if signs[worst] > 0 else '-'}), "
                              f"holding torque {hold[worst]:+.3f} N m"))


class _RHS:
    """Right-hand side of y = [q (nq), v (nv), friction work W (J)] in one mode."""

    def __init__(self, dyn: _Dynamics, mode: Mode):
        self.dyn, self.mode = dyn, mode
        self.held = dyn.indices(mode)[1]
        self._key = None
        self._val = None

    def state(self, y):
        nq = self.dyn.nq
        q = y[:nq].copy()
        q[3:7] /= np.linalg.norm(q[3:7])
        return q, y[nq:nq + self.dyn.nv]

    def eval(self, t, y):
        key = (t, y.tobytes())
        if key != self._key:
            q, v = self.state(y)
            self._val = self.dyn.solve(self.mode, q, v)
            self._key = key
        return self._val

    def __call__(self, t, y):
        a, _, power = self.eval(t, y)
        q, v = self.state(y)
        v = v.copy()
        v[self.held] = 0.0
        quat = q[3:7]
        w = v[3:6]
        dquat = np.empty(4)  # q' = q (x) (0, w) / 2, body angular velocity w
        dquat[:3] = 0.5 * (quat[3] * w + np.cross(quat[:3], w))
        dquat[3] = -0.5 * float(quat[:3] @ w)
        dq = np.concatenate([_rotation(quat) @ v[:3], dquat, v[NV_BASE:]])
        return np.concatenate([dq, a, [power]])

    def events(self):
        dyn = self.dyn
        return mode_events(self, self.mode, 2, dyn.esd.compression, lambda j: dyn.nq + dyn.sm.joint_index(j),
                           dyn.static)


@dataclass(frozen=True)
class SpaceSimulation:
    """Result of :func:`simulate_space`: characteristics, events (time s, text), the per-mode
    dense output and the initial configuration ``q0`` (nq,)."""

    sm: SpaceModel
    q0: np.ndarray
    free: tuple[int, ...]
    characteristics: SpaceCharacteristics
    events: list
    segments: tuple
    t_end: float
    separation_time: float

    def sample(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Configurations (N, nq), velocities (N, nv) and accumulated friction work (N,) J
        at ``times`` (s) within [0, t_end]; the initial rest before 0."""
        t = np.atleast_1d(np.asarray(times, float))
        nq, nv = self.sm.nq, self.sm.nv
        out = np.empty((len(t), nq + nv + 1))
        out[:] = np.concatenate([self.q0, np.zeros(nv + 1)])
        for k, seg in enumerate(self.segments):
            last = k == len(self.segments) - 1
            sel = (t >= seg.t0) & ((t <= seg.t1) if last else (t < seg.t1))
            if sel.any():
                out[sel] = seg.dense(np.clip(t[sel], seg.t0, seg.t1)).reshape(nq + nv + 1, -1).T
        if (t > self.t_end).any():
            raise PipelineError(f"sample: times beyond the simulated {self.t_end:.3f} s")
        q = out[:, :nq].copy()
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        return q, out[:, nq:nq + nv], out[:, -1]

    def energy(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kinetic J, spring potential J, friction work J) at ``times`` (s)."""
        q, v, work = self.sample(times)
        data = self.sm.model.createData()
        kin = np.array([pin.computeKineticEnergy(self.sm.model, data, qi, vi) for qi, vi in zip(q, v)])
        esd = self.sm.arm.esd
        travel = np.where(np.asarray(times) <= self.separation_time, q[:, 2], esd.compression)
        spring = 0.5 * esd.rail_stiffness * np.maximum(esd.compression - travel, 0.0) ** 2
        return kin, spring, work


def _free_joints(arm: Manipulator, free: Iterable[int] | None) -> tuple[int, ...]:
    free = tuple(sorted(set(range(1, arm.n_joints + 1) if free is None else free)))
    if not all(1 <= j <= arm.n_joints for j in free):
        raise PipelineError(f"space: free joints must be among 1..{arm.n_joints}, got {free}")
    return free


def simulate_space(sm: SpaceModel, q0, *, free: Iterable[int] | None = None,
                   flight_base: str = FREE, t_max: float = 10.0, rtol: float = RTOL,
                   atol: float = ATOL) -> SpaceSimulation:
    """Simulate the push and the free flight from the attitude ``q0`` (rad, n joints, any
    attitude in range) with the arm's friction, until every free joint has stuck after
    separation or ``t_max`` (s). ``free``: the free joints (default all), the others locked;
    ``flight_base``: :data:`FREE` (6 base degrees) or :data:`TABLE` (x, z, yaw)."""
    arm = sm.arm
    q0 = np.asarray(q0, float)
    if q0.shape != (arm.n_joints,):
        raise PipelineError(f"simulate_space: expected {arm.n_joints} joint angles, got shape {q0.shape}")
    if flight_base not in (FREE, TABLE):
        raise PipelineError(f"simulate_space: flight_base must be {FREE!r} or {TABLE!r}, got {flight_base!r}")
    if not (t_max > 0 and math.isfinite(t_max)):
        raise PipelineError(f"simulate_space: t_max must be a positive number of seconds, got {t_max}")
    free = _free_joints(arm, free)
    dyn = _Dynamics(sm, free, flight_base)
    nq, nv = sm.nq, sm.nv
    events: list = []
    segments: list[Segment] = []
    t = 0.0
    y = np.concatenate([sm.configuration(q0), np.zeros(nv + 1)])
    mode = dyn.settle(RAIL, y[:nq], y[nq:nq + nv], set(free), {}, t, events)
    events.insert(0, (0.0, "push starts; stuck: " + (", ".join(f"joint {j}" for j in sorted(mode.stuck)) or "none")))
    y_r = None
    t_r = None
    t_s = None
    for _ in range(MAX_MODES):
        if mode.phase == FLIGHT and mode.stuck == frozenset(free):
            t_s = t
            events.append((t, "stable: every joint stuck, the arm moves as one body"))
            break
        if t >= t_max:
            break
        rhs = _RHS(dyn, mode)
        funcs, tags = rhs.events()
        t_e, y, dense, hit = integrate_to_event(rhs, funcs, t, t_max, y, rtol=rtol, atol=atol, who="simulate_space")
        segments.append(Segment(t, t_e, mode, dense))
        t = t_e
        if hit is None:
            break
        mode, y = _next_mode(dyn, mode, [tags[k] for k in hit], t, y, events)
        if mode.phase == FLIGHT and t_r is None:
            t_r, y_r = t, y.copy()
    else:
        raise PipelineError(f"simulate_space: more than {MAX_MODES} stick/slip changes before t = {t:.6f} s")
    if t_r is None:
        raise PipelineError(f"simulate_space: the arm did not leave the rail within t_max = {t_max} s")
    y[3:7] /= np.linalg.norm(y[3:7])
    y_r[3:7] /= np.linalg.norm(y_r[3:7])
    q_e, v_e = y[:nq], y[nq:nq + nv]
    end = whole(sm, q_e, v_e)
    sep = whole(sm, y_r[:nq], y_r[nq:nq + nv])
    vb, wb = base_velocity_world(q_e, v_e)

    def change(yy):
        return {j: float(yy[sm.joint_q(j)] - q0[j - 1]) for j in free}

    ch = SpaceCharacteristics(
        ejection_time=t_r, base_velocity=base_velocity_world(y_r[:nq], y_r[nq:nq + nv])[0],
        joint_change_at_separation=change(y_r), stable_time=t_s,
        joint_change_at_stable=change(y) if t_s is not None else None,
        base_velocity_stable=vb, base_angular_velocity_stable=wb,
        spin=end.spin, com_velocity=sep.com_velocity)
    return SpaceSimulation(sm, sm.configuration(q0), free, ch, events, tuple(segments), t, t_r)


def _next_mode(dyn: _Dynamics, mode: Mode, tags: list, t: float, y: np.ndarray, events: list):
    """The mode after the events ``tags`` at ``t`` (rates of joints coming to rest set to 0)."""
    nq, nv = dyn.nq, dyn.nv
    phase = mode.phase
    rest = set(mode.stuck)
    signs = mode.sign
    y = y.copy()
    forced: dict[int, int] = {}
    for kind, j, s in tags:
        if kind == "separation":
            phase = FLIGHT
            events.append((t, f"separation: base velocity {y[nq + VZ] * 1e3:.3f} mm/s"))
        elif kind == "rest":
            signs.pop(j, None)
            rest.add(j)
            y[nq + dyn.sm.joint_index(j)] = 0.0
            events.append((t, f"joint {j} stops"))
        elif kind == "slip":
            rest.discard(j)
            forced[j] = s
            events.append((t, f"joint {j} slips ({'+' if s > 0 else '-'}), holding torque reached static friction"))
    signs.update(forced)
    q = y[:nq].copy()
    q[3:7] /= np.linalg.norm(q[3:7])
    return dyn.settle(phase, q, y[nq:nq + nv], rest, signs, t, events), y


# --------------------------------------------------------------------------------------------
# the theory


@dataclass(frozen=True)
class SpaceTheory:
    """Result of :func:`space_theory`: the characteristics, the rail-phase theory it built on
    (:class:`pipeline.model.theory.TheoryResult` with every free joint counted, its flight part
    unused) and the stop instants after separation (s)."""

    characteristics: SpaceCharacteristics
    rail: theory.TheoryResult
    stops: tuple[float, ...]


def _all_free(arm: Manipulator, free: tuple[int, ...]) -> Manipulator:
    return replace(arm, joint_sets={**arm.joint_sets, "plane": free})


def space_theory(sm: SpaceModel, q0, *, free: Iterable[int] | None = None, dt: float = 0.02,
                 t_flight: float = 10.0) -> SpaceTheory:
    """The paper's semi-analytic prediction for the space state from the attitude ``q0``
    (rad); steps ``dt`` (s) in the ESD, at most ``t_flight`` (s) of flight. Module docstring."""
    arm = sm.arm
    q0 = np.asarray(q0, float)
    if q0.shape != (arm.n_joints,):
        raise PipelineError(f"space_theory: expected {arm.n_joints} joint angles, got shape {q0.shape}")
    free = _free_joints(arm, free)
    fr = arm.friction
    # inside the ESD: the rail + free joints block (Eq. 13) is the planar model's [z, q] block
    am_rail = dy.build(_all_free(arm, free))
    rail = theory.predict(am_rail, q0, dt=dt, t_flight=dt)
    ch_r = rail.characteristics
    t_r = ch_r.ejection_time
    k_r = int(np.flatnonzero(np.isclose(rail.t, t_r, rtol=0, atol=1e-12))[0])
    pos = np.array([j - 1 for j in free])
    q = q0.copy()
    q[pos] = rail.joints[k_r]
    rates = rail.joint_rates[k_r].copy()
    v_r = float(rail.base_velocity[k_r])

    # the state at t_r in free-flyer coordinates; momentum from here on is conserved
    q_full = sm.configuration(q, (0.0, 0.0, arm.esd.compression))
    v_full = np.zeros(sm.nv)
    v_full[VZ] = v_r
    for k, j in enumerate(free):
        v_full[sm.joint_index(j)] = rates[k]
    data = sm.model.createData()
    at_r = whole(sm, q_full, v_full, data)

    # outside the ESD: frozen configuration, six base degrees free
    M = mass_matrix(sm, q_full, data)
    base = list(range(NV_BASE))
    vb = v_full[:NV_BASE].copy()
    sliding = rates != 0
    signs = np.sign(rates)
    t = t_r
    t_end = t_r + t_flight
    sliding, signs = theory.settle(sm, M, base, 0.0, free, sliding, signs, rates)
    stops = []
    for _ in range(10 * len(free) + 10):
        if not sliding.any() or t >= t_end:
            break
        s_idx = np.flatnonzero(sliding)
        idx = [sm.joint_index(free[k]) for k in s_idx]
        Hbb, Hbj = M[np.ix_(base, base)], M[np.ix_(base, idx)]
        C = -np.linalg.solve(Hbb, Hbj)
        A0 = M[np.ix_(idx, idx)] + Hbj.T @ C
        md = theory.modes(A0, fr.damping)
        seg = theory.segment(t, md, q[pos[s_idx]], rates[s_idx], np.zeros(s_idx.size),
                             fr.coulomb * signs[s_idx], 0.0, 0.0, 0.0)
        n_scan = max(int(math.ceil((t_end - t) / dt)) * 4, 1)
        tc, k = theory.first_stop(seg, t, t_end, signs[s_idx], n_scan)
        te = t_end if tc is None else tc
        th1, r1 = (a[0] for a in seg.at(te))
        vb = vb + C @ (r1 - rates[s_idx])
        q[pos[s_idx]] = th1
        rates[s_idx] = r1
        t = te
        if k is not None:
            kk = s_idx[k]
            rates[kk], sliding[kk], signs[kk] = 0.0, False, 0.0
            sliding, signs = theory.settle(sm, M, base, 0.0, free, sliding, signs, rates)
            stops.append(t)
    stable = not sliding.any()
    t_s = (stops[-1] if stops else t_r) if stable else None
    locked = whole(sm, sm.configuration(q), np.zeros(sm.nv), data)
    spin = np.linalg.solve(locked.inertia, at_r.angular_momentum)
    ch = SpaceCharacteristics(
        ejection_time=t_r, base_velocity=np.array([0.0, 0.0, v_r]),
        joint_change_at_separation={j: float(rail.joints[k_r][k] - q0[j - 1]) for k, j in enumerate(free)},
        stable_time=t_s,
        joint_change_at_stable={j: float(q[j - 1] - q0[j - 1]) for j in free} if stable else None,
        base_velocity_stable=vb[:3].copy(), base_angular_velocity_stable=vb[3:].copy(),
        spin=spin, com_velocity=at_r.com_velocity)
    return SpaceTheory(ch, rail, tuple(stops))


# --------------------------------------------------------------------------------------------
# one prediction for orbit


@dataclass(frozen=True)
class SpacePrediction:
    """The prediction for orbit at one attitude (SI inside; :meth:`to_json` is the edge form):
    the flight arm's effective mass along the rail with all joints free (kg; Table III's Space
    column is the paper's), the theory and the simulation."""

    attitude: Attitude
    effective_mass: float
    theory: SpaceTheory
    simulation: SpaceSimulation
    support_mass: float = field(default=math.nan)

    def to_json(self) -> dict:
        """The ``pipeline model --state space --json`` contract."""
        return {
            "state": "space",
            "attitude": self.attitude.name,
            "joints_deg": self.attitude.q_deg,
            "effective_mass_kg": {"space": self.effective_mass},
            "support_mass_removed_kg": self.support_mass,
            "theory": self.theory.characteristics.to_json(),
            "simulation": self.simulation.characteristics.to_json(),
        }


def predict_space(sm: SpaceModel, attitude: Attitude, *, support_mass: float = math.nan) -> SpacePrediction:
    """Effective mass, theory and simulation of the space state at ``attitude`` (any attitude
    within the joint ranges: nothing here needs it planar). ``sm`` is the flight arm's model
    (:func:`build_space` of :attr:`pipeline.model.flight.FlightArm.space`)."""
    check_joints(attitude.q, sm.arm, "--joints", "")
    am = dy.build(sm.arm)
    mass = dy.effective_mass(am, attitude.q, range(1, sm.arm.n_joints + 1))
    return SpacePrediction(attitude, mass, space_theory(sm, attitude.q), simulate_space(sm, attitude.q),
                           support_mass)


def predict_orbit(attitude: Attitude, flight=None, *, arm_path=None, damping: float | None = None
                  ) -> SpacePrediction:
    """The report's "prediction for orbit": the space state of the flight arm at ``attitude``.
    ``flight``: a flight file path (default ``model/flight.toml``) or a loaded
    :class:`~pipeline.model.flight.FlightArm`; ``arm_path`` replaces the arm file it names
    (e.g. a test's calibrated model file); ``damping`` (N m s/rad) replaces the joint damping B."""
    from pipeline.model.flight import DEFAULT_FLIGHT, FlightArm, load_flight

    fl = flight if isinstance(flight, FlightArm) else load_flight(flight or DEFAULT_FLIGHT, arm_path)
    arm = fl.space if damping is None else fl.space.with_damping(damping)
    return predict_space(build_space(arm), attitude, support_mass=fl.support_mass)


# --------------------------------------------------------------------------------------------
# terminal summary and benchmark


def space_table(d: dict) -> str:
    """Plain-text summary of a :meth:`SpacePrediction.to_json` dictionary."""
    from pipeline.common.console import fmt, table

    name = d["attitude"] or "joints " + ", ".join(f"{v:g}" for v in d["joints_deg"])
    th, si = d["theory"], d["simulation"]

    def vec(v, digits=1):
        return "(" + ", ".join(fmt(x, digits) for x in v) + ")"

    rows = [["ejection time t_r (s)", fmt(th["ejection_time_s"], 4), fmt(si["ejection_time_s"], 4)],
            ["base velocity at t_r (mm/s, x y z)", vec(th["base_velocity_mm_s"]), vec(si["base_velocity_mm_s"])]]
    for j in th["joint_change_at_separation_deg"]:
        rows.append([f"joint {j} change at t_r (deg)", fmt(th["joint_change_at_separation_deg"][j], 3),
                     fmt(si["joint_change_at_separation_deg"][j], 3)])
    rows.append(["stable instant t_s (s)", fmt(th["stable_time_s"], 3), fmt(si["stable_time_s"], 3)])
    for j in th["joint_change_at_separation_deg"]:
        a, b = th["joint_change_at_stable_deg"], si["joint_change_at_stable_deg"]
        rows.append([f"joint {j} change at t_s (deg)", fmt(a[j] if a else None, 3), fmt(b[j] if b else None, 3)])
    rows += [["base velocity at t_s (mm/s)", vec(th["base_velocity_stable_mm_s"]), vec(si["base_velocity_stable_mm_s"])],
             ["final spin (deg/s, x y z)", vec(th["spin_deg_s"], 2), vec(si["spin_deg_s"], 2)],
             ["final spin magnitude (deg/s)", fmt(th["spin_magnitude_deg_s"], 2), fmt(si["spin_magnitude_deg_s"], 2)],
             ["centre-of-mass velocity (mm/s)", vec(th["com_velocity_mm_s"]), vec(si["com_velocity_mm_s"])]]
    head = (f"{name}: space state (flight arm, supports removed: {d['support_mass_removed_kg']:.2f} kg), "
            f"all joints free; effective mass along the rail {d['effective_mass_kg']['space']:.2f} kg")
    return head + "\n\n" + table(["characteristic (world frame)", "theory", "simulation"], rows)


def bench(n_random: int = 5) -> dict:
    """Space-state figures: flight-arm effective masses beside Table III's Space column (a
    labelled reference), theory against simulation at the five attitudes and at ``n_random``
    non-planar attitudes, and the time of one simulation to the stable state. Prints a table
    and returns the worst figures."""
    import time

    from pipeline.common import PROJECT_ROOT, read_toml
    from pipeline.common.console import fmt, table
    from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes
    from pipeline.model.flight import load_flight

    fl = load_flight()
    sm = build_space(fl.space)
    am = dy.build(fl.space)
    paper = read_toml(PROJECT_ROOT / "model" / "paper.toml").get("table_iii", {})
    cases = [(n, a.q) for n, a in load_attitudes(DEFAULT_ATTITUDES, fl.plane).items()]
    rng = np.random.default_rng(11)
    lo = np.array([j.lower for j in fl.space.joints])
    hi = np.array([j.upper for j in fl.space.joints])
    cases += [(f"random{k + 1}", tuple(rng.uniform(lo, hi))) for k in range(n_random)]
    rows, sim_times, worst = [], [], dict(t=0.0, v=0.0)
    for name, q in cases:
        m = dy.effective_mass(am, q, range(1, fl.space.n_joints + 1))
        ref = paper.get(name, {}).get("mass_kg", {}).get("space")
        t0 = time.perf_counter()
        th = space_theory(sm, q).characteristics
        t_th = time.perf_counter() - t0
        t0 = time.perf_counter()
        si = simulate_space(sm, q).characteristics
        t_si = time.perf_counter() - t0
        sim_times.append(t_si)
        dt = th.ejection_time / si.ejection_time - 1
        dv = th.ejection_velocity / si.ejection_velocity - 1
        worst = dict(t=max(worst["t"], abs(dt)), v=max(worst["v"], abs(dv)))
        rows.append([name, fmt(m, 2), f"{ref} ({100 * (m / ref - 1):+.1f}%)" if ref else "",
                     fmt(th.ejection_time, 4), fmt(si.ejection_time, 4), f"{100 * dt:+.2f}%",
                     fmt(th.ejection_velocity * 1e3, 1), fmt(si.ejection_velocity * 1e3, 1), f"{100 * dv:+.2f}%",
                     fmt(th.stable_time, 2), fmt(si.stable_time, 2),
                     fmt(math.degrees(np.linalg.norm(th.spin)), 2), fmt(math.degrees(np.linalg.norm(si.spin)), 2),
                     f"{t_th:.3f}/{t_si:.3f}"])
    print(table(["attitude", "m space kg", "paper Space (diff)", "t_r th", "t_r sim", "diff", "v th", "v sim",
                 "diff", "t_s th", "t_s sim", "|spin| th", "|spin| sim", "time th/sim s"], rows,
                title=f"space state: flight arm of {fl.source} ({fl.space.total_mass:.2f} kg, "
                      f"{fl.support_mass:.2f} kg of supports removed), all joints free"))
    Q = rng.uniform(lo, hi, (20000, fl.space.n_joints))
    t0 = time.perf_counter()
    dy.effective_masses(am, Q, range(1, fl.space.n_joints + 1))
    rate = len(Q) / (time.perf_counter() - t0)
    print(f"\nworst theory-simulation difference at separation: t_r {100 * worst['t']:.2f} %, "
          f"velocity {100 * worst['v']:.2f} %")
    print(f"space simulation to the stable state: max {max(sim_times):.3f} s (target 0.5 s)")
    print(f"effective mass, flight arm, all joints free: {rate:,.0f} evaluations/s (batched)")
    return dict(worst=worst, sim_time=max(sim_times), rate=rate)
