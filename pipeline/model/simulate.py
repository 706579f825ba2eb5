"""Full nonlinear multibody simulation of the ejection (the paper's ADAMS column).

The arm starts at rest in a planar attitude. Phase 1 (*rail*): the rail holds base x and yaw,
the ESD pushes base z with F = springs k (l - s). Phase 2 (*flight*): from the zero-force
separation instant t_r (travel s = l) the base is free in the table plane (x, z, yaw) and no
external force acts. Joints outside ``arm.plane_joints`` stay locked at the attitude (the
air-table state); plane joints obey the friction law of Eq. 23 with friction opposing motion:

- a joint at rest *sticks* while the torque needed to hold it (constraint torque from
  :func:`dynamics.accelerations` with it held) satisfies |tau_hold| <= static;
- when |tau_hold| exceeds static it *slips*; it moves the way the unbalanced load pushes it,
  i.e. with sign s = -sgn(tau_hold) (tau_hold is the torque friction would have to supply);
- a sliding joint feels tau = -(coulomb s + B qdot) with s fixed for the mode;
- when its rate reaches zero it sticks if its holding torque is at most static, otherwise it
  slides on in the direction -sgn(tau_hold).

The motion is integrated mode by mode (mode = phase, stuck joints, slip signs) with
``scipy.integrate.solve_ivp`` (DOP853, dense output) and terminal events for separation, a
sliding joint's rate reaching zero, and a stuck joint's holding torque reaching +-static.
Each mode's right-hand side is one CRBA, one RNEA (nonlinear effects) and one small solve.
The run ends when every plane joint is stuck in flight (the stable instant t_s; from then on
the arm is one rigid body in free planar motion, continued analytically) or at ``t_max``.

All quantities SI; coordinates ``[x, z, yaw, q_1..q_n]`` of :mod:`pipeline.model.dynamics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

from pipeline.errors import PipelineError
from pipeline.model import dynamics
from pipeline.model.dynamics import IX, IYAW, IZ, N_BASE, ArmModel
from pipeline.model.results import Characteristics

__all__ = ["integrate_to_event", "mode_events", "MAX_MODES", "Mode", "Rigid", "Samples", "Segment", "Simulation", "simulate"]

RAIL, FLIGHT = "rail", "flight"
RTOL, ATOL = 1e-10, 1e-12
MAX_MODES = 5000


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
class Mode:
    """One smooth piece of the motion: the phase (``"rail"`` or ``"flight"``), the plane joints
    held by static friction, and the slip sign (+1 / -1) of every sliding plane joint."""

    phase: str
    stuck: frozenset
    signs: tuple  # ((joint, sign), ...) sorted by joint

    @property
    def sign(self) -> dict[int, int]:
        return dict(self.signs)


@dataclass(frozen=True)
class Segment:
    """The motion in one mode between ``t0`` and ``t1`` (s): ``dense(t)`` gives the state
    [q, v] (SI) for t in [t0, t1]."""

    t0: float
    t1: float
    mode: Mode
    dense: object  # scipy OdeSolution


@dataclass(frozen=True)
class Rigid:
    """Rigid free planar motion after ``t0`` (s): the state ``q0`` / ``v0`` at t0, the centre of
    mass ``com`` (world x, z; m) and its velocity ``com_velocity`` (m/s) at t0, and the whole-arm
    rotation rate ``omega`` about world +y (rad/s). Joints stay at q0's values."""

    t0: float
    q0: np.ndarray
    com: np.ndarray
    com_velocity: np.ndarray
    omega: float

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates and rates (N, nv) at times ``t`` (s, >= t0)."""
        dt = np.asarray(t, float) - self.t0
        phi = self.omega * dt
        c, s = np.cos(phi), np.sin(phi)
        r = self.com - self.q0[[IX, IZ]]  # base origin -> com, world (x, z), at t0
        # rotation by phi about +y acting on (x, z): x' = c x + s z, z' = -s x + c z
        rx, rz = c * r[0] + s * r[1], -s * r[0] + c * r[1]
        q = np.tile(self.q0, (len(dt), 1))
        v = np.zeros_like(q)
        q[:, IX] = self.com[0] + self.com_velocity[0] * dt - rx
        q[:, IZ] = self.com[1] + self.com_velocity[1] * dt - rz
        q[:, IYAW] = self.q0[IYAW] + phi
        v[:, IX] = self.com_velocity[0] - self.omega * rz
        v[:, IZ] = self.com_velocity[1] + self.omega * rx
        v[:, IYAW] = self.omega
        return q, v


@dataclass(frozen=True)
class Simulation:
    """Result of :func:`simulate`: the characteristics, the event times, and dense output.

    ``segments`` hold the per-mode dense outputs, ``rigid`` the motion after their end (exact
    rigid-body flight if the stable instant was reached; otherwise the arm frozen at its final
    configuration moving with the centre-of-mass velocity and the rate L/I). ``axes`` are the
    reference axes of :func:`dynamics.reference_axes` at the attitude, computed once."""

    am: ArmModel
    q0: np.ndarray
    characteristics: Characteristics
    events: list  # (time s, description) in order: separation, each stick / slip, stable
    segments: tuple = ()
    rigid: Rigid | None = None
    axes: tuple = ()
    t_end: float = 0.0
    separation_time: float = 0.0
    _data: object = field(default=None, repr=False, compare=False)

    def sample(self, times: np.ndarray) -> Samples:
        """The motion at ``times`` (s, any order, any values): up to 0 the initial rest,
        within the simulated span the dense output, from its end on the rigid continuation.
        At an event time the state after the event is returned (a joint that sticks there has
        rate exactly zero)."""
        t = np.atleast_1d(np.asarray(times, float))
        nv = self.am.nv
        q = np.empty((len(t), nv))
        v = np.empty((len(t), nv))
        done = np.zeros(len(t), bool)
        before = t <= 0.0
        q[before] = dynamics.configuration(self.q0)
        v[before] = 0.0
        done |= before
        last = len(self.segments) - 1
        for k, seg in enumerate(self.segments):
            # right-continuous at events; the final segment keeps its end when the run stopped
            # at t_max (the continuation after it is only an approximation)
            inclusive = k == last and self.characteristics.stable_time is None
            sel = ~done & ((t <= seg.t1) if inclusive else (t < seg.t1))
            if sel.any():
                y = seg.dense(np.clip(t[sel], seg.t0, seg.t1))
                y = y.reshape(2 * nv, -1).T
                q[sel], v[sel] = y[:, :nv], y[:, nv:]
                done |= sel
        if (~done).any():
            q[~done], v[~done] = self.rigid.state(t[~done])
        data = self._data or self.am.model.createData()
        bodies = np.stack([dynamics.body_poses(self.am, qi, list(self.axes), data) for qi in q]) \
            if len(t) else np.empty((0, len(self.am.arm.bodies), 3))
        travel = q[:, IZ].copy()
        esd = self.am.arm.esd
        force = np.where((t >= 0.0) & (t <= self.separation_time),
                         esd.rail_stiffness * np.maximum(esd.compression - travel, 0.0), 0.0)
        return Samples(t, q, v, bodies, travel, force)


# --------------------------------------------------------------------------------------------
# dynamics of one mode


def _indices(am: ArmModel, mode: Mode) -> tuple[list[int], list[int], list[int]]:
    """(moving velocity indices, held velocity indices, plane joints of ``held`` in order)."""
    sliding = [j for j, _ in mode.signs]
    moving = (dynamics.rail_dofs(am, sliding) if mode.phase == RAIL
              else dynamics.flight_dofs(am, sliding))
    held = [i for i in range(am.nv) if i not in moving]
    held_joints = [i - N_BASE + 1 for i in held if i >= N_BASE]
    return moving, held, held_joints


def _solve(am: ArmModel, data: pin.Data, mode: Mode, q: np.ndarray, v: np.ndarray
           ) -> tuple[np.ndarray, dict[int, float]]:
    """Accelerations (nv,) in ``mode`` at state (q, v) and the holding torque (N m) of every
    stuck plane joint."""
    moving, held, _ = _indices(am, mode)
    M = dynamics.mass_matrix(am, q, data)
    nle = pin.nonLinearEffects(am.model, data, q, v).copy()
    tau = np.zeros(am.nv)
    if mode.phase == RAIL:
        tau[IZ] = am.arm.esd.force(q[IZ])
    fr = am.arm.friction
    for j, s in mode.signs:
        i = am.joint_index(j)
        tau[i] = -(fr.coulomb * s + fr.damping * v[i])
    a_moving, need = dynamics.accelerations(M, nle, tau, moving, held)
    a = np.zeros(am.nv)
    a[moving] = a_moving
    hold = {i - N_BASE + 1: float(n) for i, n in zip(held, need)
            if i >= N_BASE and (i - N_BASE + 1) in mode.stuck}
    return a, hold


def _settle(am: ArmModel, data: pin.Data, phase: str, q: np.ndarray, v: np.ndarray,
            rest: set[int], signs: dict[int, int], t: float, events: list) -> Mode:
    """The mode at an instant: joints in ``rest`` are at rest, those in ``signs`` slide.
    Hold every resting joint, then release (one at a time, worst first) those whose holding
    torque exceeds static friction, each in the direction its load pushes it."""
    held, signs = set(rest), dict(signs)
    static = am.arm.friction.static
    while True:
        mode = Mode(phase, frozenset(held), tuple(sorted(signs.items())))
        if not held:
            return mode
        _, hold = _solve(am, data, mode, q, v)
        worst = max(hold, key=lambda j: abs(hold[j]))
        if abs(hold[worst]) <= static * (1 + 1e-12):
            return mode
        held.remove(worst)
        signs[worst] = -1 if hold[worst] > 0 else 1
        events.append((t, f"joint {worst} slips ({'+' if signs[worst] > 0 else '-'}), "
                          f"holding torque {hold[worst]:+.3f} N m"))


class _RHS:
    """Right-hand side and event functions of one mode, sharing a one-entry cache."""

    def __init__(self, am: ArmModel, data: pin.Data, mode: Mode):
        self.am, self.data, self.mode = am, data, mode
        self.nv = am.nv
        self.held = _indices(am, mode)[1]
        self._key = None
        self._val = None

    def eval(self, t: float, y: np.ndarray):
        key = (t, y.tobytes())
        if key != self._key:
            q, v = y[:self.nv], y[self.nv:]
            self._val = _solve(self.am, self.data, self.mode, q, v)
            self._key = key
        return self._val

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        a, _ = self.eval(t, y)
        v = y[self.nv:].copy()
        v[self.held] = 0.0
        return np.concatenate([v, a])

    def events(self) -> tuple[list, list]:
        """(event functions, their descriptions as (kind, joint, extra))."""
        am = self.am
        return mode_events(self, self.mode, IZ, am.arm.esd.compression, lambda j: self.nv + am.joint_index(j),
                           am.arm.friction.static)


# --------------------------------------------------------------------------------------------
# the simulation


def mode_events(rhs, mode, z_index: int, stroke: float, rate_index, static: float) -> tuple[list, list]:
    """The terminal events of one friction ``mode`` for solve_ivp, and their descriptions as
    (kind, joint, extra): on the rail, separation (state ``z_index`` reaches the spring
    ``stroke``, m); a sliding joint coming to rest (its rate, state ``rate_index(j)``, crosses
    zero against its sign); a stuck joint's friction torque (``rhs.eval(t, y)[1][j]``) reaching
    the static limit ``static`` (N m) either way."""
    funcs, tags = [], []

    def make(fn, direction, tag):
        fn.terminal = True
        fn.direction = direction
        funcs.append(fn)
        tags.append(tag)

    if mode.phase == RAIL:
        make(lambda t, y: y[z_index] - stroke, 1.0, ("separation", None, None))
    for j, s in mode.signs:
        i = rate_index(j)
        make(lambda t, y, i=i, s=s: s * y[i], -1.0, ("rest", j, None))
    for j in sorted(mode.stuck):
        make(lambda t, y, j=j: rhs.eval(t, y)[1][j] - static, 1.0, ("slip", j, -1))
        make(lambda t, y, j=j: -rhs.eval(t, y)[1][j] - static, 1.0, ("slip", j, +1))
    return funcs, tags


def integrate_to_event(rhs, events, t: float, t_max: float, y: np.ndarray, *, rtol: float, atol: float,
                       who: str) -> tuple[float, np.ndarray, object, list[int] | None]:
    """Integrate ``rhs`` (DOP853, dense output) from (t, y) until the first of ``events``
    fires or ``t_max``: (end time s, end state, the dense solution, the indices of the events
    that fired at the end time, or None at t_max). One mode of an event-driven simulation;
    the plane-state and the space-state simulations share it. ``who`` names the caller in
    the error a failed integration raises."""
    sol = solve_ivp(rhs, (t, t_max), y, method="DOP853", rtol=rtol, atol=atol, dense_output=True, events=events)
    if sol.status < 0:
        raise PipelineError(f"{who}: integration failed at t = {t:.6f} s: {sol.message}")
    if sol.status == 0:
        return float(sol.t[-1]), sol.y[:, -1].copy(), sol.sol, None
    hit = [k for k, te in enumerate(sol.t_events) if len(te)]
    t_e = min(float(sol.t_events[k][0]) for k in hit)
    hit = [k for k in hit if float(sol.t_events[k][0]) <= t_e]
    return t_e, sol.y_events[hit[0]][0].copy(), sol.sol, hit


def simulate(am: ArmModel, q0, *, t_max: float = 10.0, rtol: float = RTOL, atol: float = ATOL) -> Simulation:
    """Simulate the push and the free flight from the attitude ``q0`` (rad, n joints) with the
    arm's friction, until every joint has stuck after separation or ``t_max`` (s); ``rtol``,
    ``atol`` the integrator's tolerances (a solver-tolerance study varies them)."""
    arm = am.arm
    q0 = np.asarray(q0, float)
    if q0.shape != (arm.n_joints,):
        raise PipelineError(f"simulate: expected {arm.n_joints} joint angles, got shape {q0.shape}")
    if not dynamics.is_planar(am, q0):
        raise PipelineError("simulate: the attitude is not planar (a plane joint's axis is not "
                            "vertical); the air-table simulation needs joints "
                            f"{', '.join(str(j) for j in arm.plane_joints)} vertical")
    if not (t_max > 0 and math.isfinite(t_max)):
        raise PipelineError(f"simulate: t_max must be a positive number of seconds, got {t_max}")
    nv = am.nv
    data = am.model.createData()
    plane = set(arm.plane_joints)
    events: list = []
    segments: list[Segment] = []

    t = 0.0
    y = np.concatenate([dynamics.configuration(q0), np.zeros(nv)])
    mode = _settle(am, data, RAIL, y[:nv], y[nv:], plane, {}, t, events)
    events.insert(0, (0.0, "push starts; stuck: "
                      + (", ".join(f"joint {j}" for j in sorted(mode.stuck)) or "none")))
    t_r = y_r = None
    t_s = None
    for _ in range(MAX_MODES):
        if mode.phase == FLIGHT and mode.stuck == plane:
            t_s = t
            events.append((t, "stable: every plane joint stuck, the arm moves as one body"))
            break
        if t >= t_max:
            break
        rhs = _RHS(am, data, mode)
        funcs, tags = rhs.events()
        t_e, y, dense, hit = integrate_to_event(rhs, funcs, t, t_max, y, rtol=rtol, atol=atol, who="simulate")
        segments.append(Segment(t, t_e, mode, dense))
        t = t_e
        if hit is None:
            break
        mode, y = _next_mode(am, data, mode, [tags[k] for k in hit], t, y, events)
        if mode.phase == FLIGHT and t_r is None:
            t_r, y_r = t, y.copy()
    else:
        raise PipelineError(f"simulate: more than {MAX_MODES} stick/slip changes before "
                            f"t = {t:.6f} s (chattering)")
    if t_r is None:
        raise PipelineError(f"simulate: the arm did not leave the rail within t_max = {t_max} s")

    q_e, v_e = y[:nv], y[nv:]
    cen_r = dynamics.centroidal(am, y_r[:nv], y_r[nv:], data)
    cen_e = dynamics.centroidal(am, q_e, v_e, data)
    omega = cen_e.angular_momentum / cen_e.inertia
    rigid = Rigid(t, q_e.copy(), cen_e.com, cen_e.com_velocity, float(omega))

    def change(yy):
        return {j: float(yy[am.joint_index(j)] - q0[j - 1]) for j in sorted(plane)}

    ch = Characteristics(
        ejection_time=t_r,
        ejection_velocity=float(y_r[nv + IZ]),
        joint_change_at_separation=change(y_r),
        stable_time=t_s,
        joint_change_at_stable=change(y) if t_s is not None else None,
        stable_velocity=float(np.linalg.norm(cen_r.com_velocity)),
        angular_velocity=float(omega),
    )
    axes = tuple(dynamics.reference_axes(am, q0))
    return Simulation(am, q0.copy(), ch, events, tuple(segments), rigid, axes, t, t_r, data)


def _next_mode(am: ArmModel, data: pin.Data, mode: Mode, tags: list, t: float, y: np.ndarray,
               events: list) -> tuple[Mode, np.ndarray]:
    """The mode after the events ``tags`` at time ``t``, state ``y`` (rates of joints coming to
    rest are set to exactly zero)."""
    nv = am.nv
    phase = mode.phase
    rest = set(mode.stuck)
    signs = mode.sign
    y = y.copy()
    forced: dict[int, int] = {}
    stopped = []
    for kind, j, s in tags:
        if kind == "separation":
            phase = FLIGHT
            events.append((t, f"separation: travel = l, rail force zero, "
                              f"base velocity {y[nv + IZ] * 1e3:.3f} mm/s"))
        elif kind == "rest":
            signs.pop(j, None)
            rest.add(j)
            y[nv + am.joint_index(j)] = 0.0
            stopped.append(j)
        elif kind == "slip":
            rest.discard(j)
            forced[j] = s
    signs.update(forced)
    for j, s in forced.items():
        events.append((t, f"joint {j} slips ({'+' if s > 0 else '-'}), holding torque reached "
                          f"static friction"))
    before = len(events)
    new = _settle(am, data, phase, y[:nv], y[nv:], rest, signs, t, events)
    for j in stopped:
        if j in new.stuck:
            events.insert(before, (t, f"joint {j} sticks"))
        else:
            events[before:] = [(te, txt.replace(f"joint {j} slips", f"joint {j} stops and slips"))
                               for te, txt in events[before:]]
    return new, y
