"""The paper's semi-analytic ejection theory (Section 3, Eqs. 20-42), SI units throughout.

Frames and coordinates are those of :mod:`pipeline.model.dynamics`: the rail runs along world
+z, world +y is the table normal; the pinocchio coordinates are ``[x, z, yaw, q_1..q_n]``.
Only the arm's plane joints (``arm.plane_joints``) can move; the others are held at their
initial values. Angles are rad, rates rad/s, times s, velocities m/s, forces N, torques N m.

Readings chosen where the paper is ambiguous (each is pinned by a test in
``tests/test_theory.py``):

1. **Start.** The plane joints that static friction holds when the rail force ``esd.force(0)``
   first acts (:func:`dynamics.stuck_at_start`) are locked; the rest slide, each with the sign
   of its frictionless acceleration at t = 0. At every step boundary inside the ESD, and at
   every stop, a held joint whose holding torque exceeds ``friction.static`` breaks free (the
   worst one first, as in ``stuck_at_start``), sliding in the direction opposite to the
   holding torque it needed. A sliding joint whose rate reaches zero (the instant is found
   with :func:`scipy.optimize.brentq` on the closed form) sticks if its holding torque is at
   most static friction, else it reverses.
2. **Spring recursion (Eq. 20).** ``dt`` = 0.02 s steps; at step j the equivalent mass
   ``m_b,j`` is the Schur complement along the rail with the currently sliding joints at the
   current attitude; ``omega_j = sqrt(2k / m_b,j)`` with 2k = ``esd.rail_stiffness`` (two
   springs). z follows Eqs. 20a/b from z_0 = -l; the last step has the exact length
   ``atan2(-omega z, z') / omega`` at which z reaches 0 (Eq. 20c). The rail force is Eq. 20d,
   F(t) = 2kl (cos(omega_j t) - dpsi_j), dpsi_j accumulating the jumps
   cos(omega_j t_j) - cos(omega_{j-1} t_j) so that F is continuous at the step boundaries.
3. **Joints inside the ESD (Eqs. 22-30).** With the rail-phase inertia of [z, sliding joints]
   split into M_zz, the coupling column h and the joint block H_r, and the velocity terms
   c-hat neglected as in the paper, eliminating z'' gives
   ``A th'' + B th' = -h F / M_zz - tau_c sgn``, ``A = H_r - h h^T / M_zz``.
   The paper's scalar ``H_theta^-1 B`` is a matrix; the system is decoupled exactly by the
   generalized symmetric eigenproblem ``B phi = beta A phi`` (``phi^T A phi = I``), so each
   mode obeys the paper's scalar equation theta'' + beta theta' = zeta cos(omega t) -
   zeta dpsi - gamma, solved by Eqs. 29/30 (:func:`mode_response`). The Coulomb sign of a
   joint is the sign of its rate (of its acceleration when it has just broken free); A, h,
   M_zz are recomputed at every step from the current attitude.
4. **Base velocity inside the ESD (Eqs. 36-37).** The paper's H_b-hat^-1 is not defined for a
   1 x n H_br. From the rail equation z'' = (F - h^T th'') / M_zz and the joint equation,
   ``z'' = F / m_eff + g^T (tau_c sgn + B th')`` with ``g = A^-1 h / M_zz`` and
   ``1/m_eff = 1/M_zz + h^T A^-1 h / M_zz^2`` (Sherman-Morrison: m_eff is the Schur complement).
   Integrated over a step (Eq. 37's structure):
   ``v_{j+1} = v_j + (1/m_eff) int F dt + g^T tau_c sgn dt + B g^T (th_{j+1} - th_j)``.
   Per step it satisfies M_zz dv + h^T dth' = int F dt exactly (generalized momentum).
5. **Joints outside the ESD (Eqs. 31-34).** The configuration is frozen at t_r (the paper
   ignores inertia changes in flight). With the base free in the plane, the joint inertia is
   the Schur complement A0 of the flight mass matrix [x, z, yaw, sliding joints] onto the
   joints; ``th'' + B A0^-1 th' = -A0^-1 tau_c sgn`` is solved modally like 3. Each stop is
   located with brentq; the joint locks (the paper's stages m = 1, 2, 3) or reverses as in 1,
   and the reduced set continues. t_s is the last stop (Eq. 34); the base velocity in flight
   follows from momentum conservation of the frozen system, dv_base = -H_bb^-1 H_bj dth'.
6. **Angular velocity (Eqs. 41-42).** The angular momentum about the centre of mass at t_r
   (base velocity (0, v(t_r), 0), the joint rates at t_r; :func:`dynamics.centroidal`)
   divided by the locked-arm inertia about the centre of mass at the stable configuration
   q(t_r) + flight changes (the configuration at t_r + t_flight if no stable state is
   reached). About world +y.
7. **Stable velocity (Eq. 40) by energy.** The two springs store (1/2)(2k) l^2 = k l^2; the
   paper's Eq. 40, v_s = sqrt((k l^2 - w^2 I - 2 eta)/M), drops the factor 2 that this implies
   when k is one spring's stiffness. Here
   ``(1/2) M v_s^2 + (1/2) I_all w_s^2 + eta = (1/2)(2k) l^2``, eta the friction work
   sum int (tau_c |th'| + B th'^2) dt inside and outside the ESD, integrated from the theory's
   own closed-form joint trajectories (:func:`scipy.integrate.quad`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.integrate import quad
from scipy.optimize import brentq

from pipeline.errors import PipelineError
from pipeline.model import dynamics as dy
from pipeline.model.dynamics import ArmModel
from pipeline.model.results import Characteristics

__all__ = ["FlightSystem", "Modes", "RailSystem", "Segment", "TheoryResult", "first_stop", "flight_system",
           "mode_response", "modes", "predict", "rail_force", "rail_impulse", "rail_segment", "rail_system",
           "rail_velocity_change", "segment", "settle", "spring_step", "time_to_release"]

#: Sub-intervals per ESD step (and per dt in flight) scanned for a joint's rate crossing zero.
_SCAN_PER_STEP = 8
#: Guard against an endless stick/slip chatter at one instant.
_MAX_EVENTS = 1000
#: Guard on the number of ESD steps (a release takes a quarter period, some tens of steps).
_MAX_STEPS = 10_000


# --------------------------------------------------------------------------------------------
# one scalar mode: Eqs. 29 and 30


def _phi1(x):
    """(1 - e^-x) / x, accurate near x = 0 (limit 1)."""
    x = np.asarray(x, float)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    series = 1 - x / 2 + x**2 / 6 - x**3 / 24 + x**4 / 120 - x**5 / 720
    return np.where(small, series, -np.expm1(-xs) / xs)


def _phi2(x):
    """(x - 1 + e^-x) / x^2, accurate near x = 0 (limit 1/2)."""
    x = np.asarray(x, float)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    series = 0.5 - x / 6 + x**2 / 24 - x**3 / 120 + x**4 / 720 - x**5 / 5040
    return np.where(small, series, (xs + np.expm1(-xs)) / xs**2)


def mode_response(t, t0: float, theta0, rate0, beta, zeta, gamma, omega: float, dpsi: float):
    """Eqs. 29 and 30: the exact solution at time(s) ``t`` (s) of the scalar mode equation

        theta'' + beta theta' = zeta cos(omega t) - zeta dpsi - gamma,

    from theta(t0) = ``theta0`` (rad), theta'(t0) = ``rate0`` (rad/s). ``beta`` (1/s) >= 0,
    ``zeta``, ``gamma`` (rad/s^2), ``omega`` (rad/s; 0 only with zeta = 0), ``dpsi`` (1).
    Arguments broadcast (modes along the last axis, e.g. ``t`` of shape (N, 1)).
    Returns (theta, theta').

    The terms (1 - e^{beta (t_j - t_{j+1})}) / beta and
    [t_{j+1} - t_j - (1 - e^{...}) / beta] / beta of Eq. 29 are evaluated in forms that stay
    exact as beta -> 0 (no damping); otherwise this is Eq. 29/30 term by term.
    """
    t = np.asarray(t, float)
    beta = np.asarray(beta, float)
    d = t - t0
    x = beta * d
    e = np.exp(-x)
    p1 = d * _phi1(x)          # (1 - e^{-beta d}) / beta
    p2 = d * d * _phi2(x)      # [d - (1 - e^{-beta d}) / beta] / beta
    c = zeta * dpsi + gamma
    theta = theta0 + rate0 * p1 - c * p2
    rate = rate0 * e - c * p1
    if omega > 0:
        s0, c0 = math.sin(omega * t0), math.cos(omega * t0)
        s1, c1 = np.sin(omega * t), np.cos(omega * t)
        k = zeta / (omega**2 + beta**2)
        # (omega^2 (e - 1) - beta^2) / (omega beta) = -omega p1 - beta / omega
        theta = theta + k * (beta / omega * s1 + e * c0 - c1 + (-omega * p1 - beta / omega) * s0)
        rate = rate + k * (omega * s1 + beta * c1 - beta * e * c0 - omega * e * s0)
    elif np.any(np.asarray(zeta) != 0):
        raise ValueError("mode_response: omega = 0 needs zeta = 0")
    return theta, rate


# --------------------------------------------------------------------------------------------
# the rail force of Eq. 20d


def rail_force(t, omega: float, dpsi: float, stiffness: float, compression: float):
    """Eq. 20d: F(t) = K l (cos(omega t) - dpsi) (N), K = ``stiffness`` (N/m, both springs),
    l = ``compression`` (m)."""
    return stiffness * compression * (np.cos(omega * np.asarray(t, float)) - dpsi)


def rail_impulse(t0: float, t1: float, omega: float, dpsi: float, stiffness: float,
                 compression: float) -> float:
    """Integral of :func:`rail_force` from ``t0`` to ``t1`` (N s)."""
    return stiffness * compression * ((math.sin(omega * t1) - math.sin(omega * t0)) / omega
                                      - dpsi * (t1 - t0))


def spring_step(z: float, zdot: float, omega: float, dt: float) -> tuple[float, float]:
    """Eqs. 20a/b: spring state z (m, -l at the start, 0 at separation) and z' (m/s) after
    ``dt`` (s) of harmonic motion at ``omega`` (rad/s)."""
    c, s = math.cos(omega * dt), math.sin(omega * dt)
    return z * c + zdot * s / omega, -z * omega * s + zdot * c


def time_to_release(z: float, zdot: float, omega: float) -> float:
    """Eq. 20c in exact form: the time (s) after which z (m, < 0) reaches 0 moving at z' (m/s),
    the first positive root of z cos(omega t) + z'/omega sin(omega t) = 0."""
    return math.atan2(-omega * z, zdot) / omega


# --------------------------------------------------------------------------------------------
# modal systems


@dataclass(frozen=True)
class Modes:
    """Decoupling of A th'' + B th' = r: th = phi eta with phi^T A phi = I and
    phi^T B phi = diag(beta), so eta'' + beta eta' = phi^T r. ``beta`` in 1/s."""

    phi: np.ndarray
    phi_inv: np.ndarray
    beta: np.ndarray


def modes(A: np.ndarray, damping: float) -> Modes:
    """Modes of the joint inertia ``A`` (kg m^2, SPD) with equal joint damping ``damping``
    (N m s/rad), from the generalized symmetric eigenproblem B phi = beta A phi."""
    n = len(A)
    beta, phi = sla.eigh(damping * np.eye(n), A)
    return Modes(phi, phi.T @ A, np.maximum(beta, 0.0))


@dataclass(frozen=True)
class Segment:
    """The sliding joints' closed-form motion over one interval with a fixed system: modal
    initial state at ``t0`` (s), modal forcing ``zeta`` (per the rail-force cosine) and
    ``gamma`` (Coulomb), spring ``omega`` (rad/s) and ``dpsi`` of Eq. 20d."""

    t0: float
    modes: Modes
    eta0: np.ndarray
    etad0: np.ndarray
    zeta: np.ndarray
    gamma: np.ndarray
    omega: float
    dpsi: float

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) and rates (rad/s) at times ``t`` (s): arrays (N, n_sliding)."""
        tt = np.atleast_1d(np.asarray(t, float))[:, None]
        eta, etad = mode_response(tt, self.t0, self.eta0, self.etad0, self.modes.beta,
                                  self.zeta, self.gamma, self.omega, self.dpsi)
        return eta @ self.modes.phi.T, etad @ self.modes.phi.T


def segment(t0: float, md: Modes, theta0, rate0, drive, coulomb_torque, omega: float,
            dpsi: float, amplitude: float) -> Segment:
    """A :class:`Segment` for A th'' + B th' = drive * amplitude (cos(omega t) - dpsi)
    - coulomb_torque, from angles ``theta0`` (rad) and rates ``rate0`` (rad/s) at ``t0``.
    ``drive`` (1/m) is the joint torque per newton of rail force, ``amplitude`` = K l (N)."""
    return Segment(t0, md, md.phi_inv @ np.asarray(theta0, float), md.phi_inv @ np.asarray(rate0, float),
                   md.phi.T @ (np.asarray(drive, float) * amplitude),
                   md.phi.T @ np.asarray(coulomb_torque, float), omega, dpsi)


@dataclass(frozen=True)
class RailSystem:
    """Rail-phase inertia at one attitude with sliding joints ``joints`` (SI): M_zz (kg),
    coupling h (kg m), A = H_r - h h^T / M_zz (kg m^2), m_eff the equivalent mass (kg) and
    g = A^-1 h / M_zz (1/(kg m))."""

    joints: tuple[int, ...]
    mzz: float
    h: np.ndarray
    A: np.ndarray
    m_eff: float
    g: np.ndarray


def rail_system(am: ArmModel, M: np.ndarray, joints) -> RailSystem:
    """:class:`RailSystem` from the full mass matrix ``M`` for the sliding ``joints``."""
    joints = tuple(sorted(joints))
    idx = [am.joint_index(j) for j in joints]
    mzz = float(M[dy.IZ, dy.IZ])
    h = M[dy.IZ, idx]
    A = M[np.ix_(idx, idx)] - np.outer(h, h) / mzz
    if not joints:
        return RailSystem(joints, mzz, h, A, mzz, np.zeros(0))
    Ainv_h = np.linalg.solve(A, h)
    m_eff = 1.0 / (1.0 / mzz + float(h @ Ainv_h) / mzz**2)
    return RailSystem(joints, mzz, h, A, m_eff, Ainv_h / mzz)


def rail_segment(system: RailSystem, damping: float, coulomb: float, signs, theta0, rate0,
                 t0: float, omega: float, dpsi: float, amplitude: float) -> Segment:
    """Closed-form joint motion inside the ESD (Eqs. 24-30) for ``system``'s sliding joints
    with Coulomb signs ``signs`` from angles/rates at ``t0``; rail force Eq. 20d of
    amplitude K l = ``amplitude`` (N)."""
    md = modes(system.A, damping)
    return segment(t0, md, theta0, rate0, -system.h / system.mzz,
                   coulomb * np.asarray(signs, float), omega, dpsi, amplitude)


def rail_velocity_change(system: RailSystem, damping: float, coulomb: float, signs,
                         impulse: float, duration: float, dtheta) -> float:
    """Eq. 37's structure: base velocity change along the rail (m/s) over an interval of
    ``duration`` (s) with rail impulse ``impulse`` (N s) and joint change ``dtheta`` (rad):
    impulse / m_eff + g^T tau_c sgn duration + B g^T dtheta."""
    if not system.joints:
        return impulse / system.mzz
    return float(impulse / system.m_eff
                 + system.g @ (coulomb * np.asarray(signs, float)) * duration
                 + damping * system.g @ np.asarray(dtheta, float))


@dataclass(frozen=True)
class FlightSystem:
    """Free planar flight at a frozen attitude with sliding ``joints``: the joint inertia A0
    (kg m^2, Schur complement onto the joints) and C = -H_bb^-1 H_bj mapping joint-rate
    changes to base [x, z, yaw] velocity changes (m/s, m/s, rad/s per rad/s)."""

    joints: tuple[int, ...]
    A: np.ndarray
    C: np.ndarray


def flight_system(am: ArmModel, M: np.ndarray, joints) -> FlightSystem:
    """:class:`FlightSystem` from the full mass matrix ``M`` for the sliding ``joints``."""
    joints = tuple(sorted(joints))
    b = [dy.IX, dy.IZ, dy.IYAW]
    idx = [am.joint_index(j) for j in joints]
    Hbb, Hbj = M[np.ix_(b, b)], M[np.ix_(b, idx)]
    C = -np.linalg.solve(Hbb, Hbj)
    return FlightSystem(joints, M[np.ix_(idx, idx)] + Hbj.T @ C, C)


# --------------------------------------------------------------------------------------------
# stick / slip


def _holding_torques(am: ArmModel, M, base_dofs, force, plane, sliding, signs, rates):
    """Torques (N m) the held plane joints need to stay at rest, rail force ``force`` (N)
    on z, sliding joints feeling -tau_c sgn - B rate; velocity terms neglected."""
    fr = am.arm.friction
    tau = np.zeros(am.nv)
    tau[dy.IZ] = force
    moving = list(base_dofs)
    held = []
    for k, j in enumerate(plane):
        i = am.joint_index(j)
        if sliding[k]:
            moving.append(i)
            tau[i] = -fr.coulomb * signs[k] - fr.damping * rates[k]
        else:
            held.append(i)
    _, need = dy.accelerations(M, np.zeros(am.nv), tau, moving, held)
    return need


def _stop(am: ArmModel, M, base_dofs, force, plane, sliding, signs, rates, k: int, events: int, t: float):
    """Plane joint ``k``'s rate has reached zero at ``t`` (s): it stops, then sticks or slips
    back as :func:`settle` finds. Sets ``rates[k]`` to zero in place; returns (sliding, signs,
    events + 1). More than ``_MAX_EVENTS`` stops is stick/slip chatter: a PipelineError."""
    events += 1
    if events > _MAX_EVENTS:
        raise PipelineError(f"theory: stick/slip chatter at t = {t:.4f} s (more than {_MAX_EVENTS} "
                            "events); the friction data may be inconsistent")
    sliding, signs = sliding.copy(), signs.copy()
    rates[k], sliding[k], signs[k] = 0.0, False, 0.0
    sliding, signs = settle(am, M, base_dofs, force, plane, sliding, signs, rates)
    return sliding, signs, events


def settle(am: ArmModel, M, base_dofs, force, plane, sliding, signs, rates):
    """Break free held joints whose holding torque exceeds static friction, worst first; a
    joint breaking free slides opposite to the torque it needed (the direction of its
    acceleration once free). ``M`` full mass matrix, ``base_dofs`` the moving base indices
    ([IZ] on the rail, [IX, IZ, IYAW] in flight), ``force`` the rail force (N); ``sliding``,
    ``signs`` (Coulomb signs) and ``rates`` (rad/s) per plane joint. Returns (sliding, signs).
    Velocity terms are neglected, as everywhere in the theory."""
    sliding, signs = sliding.copy(), signs.copy()
    static = am.arm.friction.static
    while not sliding.all():
        need = _holding_torques(am, M, base_dofs, force, plane, sliding, signs, rates)
        excess = np.abs(need) - static
        w = int(np.argmax(excess))
        if excess[w] <= 0:
            break
        k = int(np.flatnonzero(~sliding)[w])
        sliding[k] = True
        signs[k] = -np.sign(need[w])
    return sliding, signs


def first_stop(seg: Segment, t0: float, t1: float, signs: np.ndarray, n_scan: int):
    """Earliest time (s) in (t0, t1] at which a sliding joint's rate reaches zero against its
    Coulomb sign, and its position among the sliding joints; (None, None) if none. The rates
    are scanned at ``n_scan`` sub-intervals, the crossing refined with brentq."""
    ts = np.linspace(t0, t1, n_scan + 1)
    _, rates = seg.at(ts)
    moving = rates * signs
    for i in range(1, len(ts)):
        crossed = np.flatnonzero((moving[i] <= 0) & (signs != 0))
        if crossed.size == 0:
            continue
        best = (None, None)
        for k in crossed:
            f = lambda t, k=k: float(seg.at(t)[1][0, k] * signs[k])  # noqa: E731
            lo = ts[i - 1]
            if f(lo) <= 0:          # just broke free at t0 with zero rate
                lo = t0 + 1e-12 * (t1 - t0)
            if f(lo) <= 0:          # moves against its sign at once: an event right away
                tc = lo
            elif f(ts[i]) == 0:
                tc = ts[i]
            else:
                tc = brentq(f, lo, ts[i], xtol=1e-14, rtol=1e-14)
            if best[0] is None or tc < best[0]:
                best = (tc, int(k))
        return best
    return None, None


def _friction_work(seg: Segment, t0: float, t1: float, theta0, theta1, coulomb, damping) -> float:
    """Friction work (J) of the sliding joints over [t0, t1]: tau_c |dth| + B int th'^2 dt
    (the rates keep their signs inside a segment)."""
    work = coulomb * float(np.sum(np.abs(np.asarray(theta1) - np.asarray(theta0))))
    if damping > 0 and t1 > t0:
        val, _ = quad(lambda t: float(np.sum(seg.at(t)[1] ** 2)), t0, t1, limit=200)
        work += damping * val
    return work


# --------------------------------------------------------------------------------------------
# the prediction


@dataclass(frozen=True)
class TheoryResult:
    """The theory's prediction for one attitude (SI).

    - ``characteristics``: the ejection characteristics;
    - ``t``: (K,) s, step boundaries (and stick/slip instants) inside the ESD, then sample
      times in flight every dt (and stop instants);
    - ``base_velocity``: (K,) m/s, along the rail inside the ESD (Eq. 37), base z velocity in
      flight;
    - ``joints``: (K, n_plane) plane-joint angles q (rad, absolute), columns ``plane_joints``;
    - ``joint_rates``: (K, n_plane) their rates (rad/s);
    - ``plane_joints``: the 1-based joint numbers of the columns.
    """

    characteristics: Characteristics
    t: np.ndarray
    base_velocity: np.ndarray
    joints: np.ndarray
    joint_rates: np.ndarray
    plane_joints: tuple[int, ...]

    def sample(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Linear interpolation at ``times`` (s): base velocity (N,) m/s, joints (N, n_plane) rad."""
        times = np.atleast_1d(np.asarray(times, float))
        v = np.interp(times, self.t, self.base_velocity)
        q = np.column_stack([np.interp(times, self.t, self.joints[:, k])
                             for k in range(self.joints.shape[1])])
        return v, q.reshape(len(times), self.joints.shape[1])


def predict(am: ArmModel, q0, *, dt: float = 0.02, t_flight: float = 10.0) -> TheoryResult:
    """The paper's semi-analytic prediction (Section 3) from the attitude ``q0`` (rad, one per
    joint), with steps ``dt`` (s) inside the ESD and ``t_flight`` (s) of flight after t_r.
    See the module docstring for the method and the readings chosen."""
    arm = am.arm
    fr, esd = arm.friction, arm.esd
    K, l = esd.rail_stiffness, esd.compression
    amp = K * l
    plane = tuple(arm.plane_joints)
    pos = np.array([j - 1 for j in plane], dtype=int)
    q = np.array(q0, float)
    if q.shape != (arm.n_joints,):
        raise ValueError(f"expected {arm.n_joints} joint angles, got shape {q.shape}")
    n_p = len(plane)
    rates = np.zeros(n_p)
    data = am.model.createData()

    # 1. start: stuck joints locked, the rest slide with the sign of their acceleration
    held0 = set(dy.stuck_at_start(am, q, plane, esd.force(0.0), fr.static))
    sliding = np.array([j not in held0 for j in plane])
    signs = np.zeros(n_p)
    M = dy.mass_matrix(am, dy.configuration(q), data)
    if sliding.any():
        tau = np.zeros(am.nv)
        tau[dy.IZ] = esd.force(0.0)
        free = [j for j in plane if j not in held0]
        acc, _ = dy.accelerations(M, np.zeros(am.nv), tau, dy.rail_dofs(am, free),
                                  [am.joint_index(j) for j in held0])
        signs[sliding] = np.sign(acc[1:])

    ts, vs, qs, rs = [0.0], [0.0], [q[pos].copy()], [rates.copy()]
    eta = 0.0
    events = 0

    # 2-4. inside the ESD
    t, z, zd, v, dpsi, omega_prev = 0.0, -l, 0.0, 0.0, 0.0, None
    while True:
        M = dy.mass_matrix(am, dy.configuration(q), data)
        f_now = amp if omega_prev is None else float(rail_force(t, omega_prev, dpsi, K, l))
        sliding, signs = settle(am, M, [dy.IZ], f_now, plane, sliding, signs, rates)
        m_b = rail_system(am, M, [j for j, s in zip(plane, sliding) if s]).m_eff
        omega = math.sqrt(K / m_b)
        if omega_prev is not None:
            dpsi += math.cos(omega * t) - math.cos(omega_prev * t)
        remaining = time_to_release(z, zd, omega)
        last = remaining <= dt
        step = remaining if last else dt
        z, zd = spring_step(z, zd, omega, step)
        if last:
            z = 0.0  # exact by construction of the step length (Eq. 20c)
        t_end = t + step
        while t < t_end:
            s_idx = np.flatnonzero(sliding)
            system = rail_system(am, M, [plane[k] for k in s_idx])
            if s_idx.size == 0:
                v += rail_impulse(t, t_end, omega, dpsi, K, l) / system.mzz
                t = t_end
                break
            seg = rail_segment(system, fr.damping, fr.coulomb, signs[s_idx], q[pos[s_idx]],
                               rates[s_idx], t, omega, dpsi, amp)
            tc, k = first_stop(seg, t, t_end, signs[s_idx], _SCAN_PER_STEP)
            te = t_end if tc is None else tc
            th1, r1 = (a[0] for a in seg.at(te))
            v += rail_velocity_change(system, fr.damping, fr.coulomb, signs[s_idx],
                                      rail_impulse(t, te, omega, dpsi, K, l), te - t,
                                      th1 - q[pos[s_idx]])
            eta += _friction_work(seg, t, te, q[pos[s_idx]], th1, fr.coulomb, fr.damping)
            q[pos[s_idx]] = th1
            rates[s_idx] = r1
            t = te
            if k is not None:
                sliding, signs, events = _stop(am, M, [dy.IZ], float(rail_force(t, omega, dpsi, K, l)), plane,
                                               sliding, signs, rates, s_idx[k], events, t)
                if t < t_end:
                    ts.append(t), vs.append(v), qs.append(q[pos].copy()), rs.append(rates.copy())
        t = t_end
        ts.append(t), vs.append(v), qs.append(q[pos].copy()), rs.append(rates.copy())
        omega_prev = omega
        if last:
            break
        if t > _MAX_STEPS * dt:
            raise PipelineError(f"theory: the spring did not release within {_MAX_STEPS} steps of {dt} s")

    t_r, v_r = t, v
    q_r, rates_r, sliding_r = q.copy(), rates.copy(), sliding.copy()
    change_sep = {j: float(q_r[p] - q0[p]) for j, p in zip(plane, pos)}

    # 5. outside the ESD: frozen configuration, base free in the plane
    M = dy.mass_matrix(am, dy.configuration(q_r), data)
    base = [dy.IX, dy.IZ, dy.IYAW]
    vb = np.array([0.0, v_r, 0.0])
    n_grid = max(int(round(t_flight / dt)), 1)
    grid = t_r + dt * np.arange(1, n_grid + 1)
    t_stop_end = grid[-1]
    last_stop = t_r
    while sliding.any() and t < t_stop_end:
        s_idx = np.flatnonzero(sliding)
        system = flight_system(am, M, [plane[k] for k in s_idx])
        md = modes(system.A, fr.damping)
        seg = segment(t, md, q[pos[s_idx]], rates[s_idx], np.zeros(s_idx.size),
                      fr.coulomb * signs[s_idx], 0.0, 0.0, 0.0)
        n_scan = max(int(math.ceil((t_stop_end - t) / dt)) * _SCAN_PER_STEP // 2, 1)
        tc, k = first_stop(seg, t, t_stop_end, signs[s_idx], n_scan)
        te = t_stop_end if tc is None else tc
        inside = grid[(grid > t) & (grid < te)]
        if inside.size:
            th_g, r_g = seg.at(inside)
            for ti, th, r in zip(inside, th_g, r_g):
                qq = q[pos].copy()
                qq[s_idx] = th
                rr = rates.copy()
                rr[s_idx] = r
                ts.append(float(ti)), vs.append(float(vb[1] + system.C[1] @ (r - rates[s_idx])))
                qs.append(qq), rs.append(rr)
        th1, r1 = (a[0] for a in seg.at(te))
        vb = vb + system.C @ (r1 - rates[s_idx])
        eta += _friction_work(seg, t, te, q[pos[s_idx]], th1, fr.coulomb, fr.damping)
        q[pos[s_idx]] = th1
        rates[s_idx] = r1
        t = te
        if k is not None:
            sliding, signs, events = _stop(am, M, base, 0.0, plane, sliding, signs, rates, s_idx[k], events, t)
            last_stop = t
        ts.append(t), vs.append(float(vb[1])), qs.append(q[pos].copy()), rs.append(rates.copy())
    for ti in grid[grid > t]:
        ts.append(float(ti)), vs.append(float(vb[1])), qs.append(q[pos].copy()), rs.append(rates.copy())

    stable = not sliding.any()
    t_s = last_stop if stable else None
    change_stable = ({j: float(q[p] - q0[p]) for j, p in zip(plane, pos)} if stable else None)

    # 6. angular velocity: momentum about the centre of mass at t_r over the stable inertia
    v_full = np.zeros(am.nv)
    v_full[dy.IZ] = v_r
    for k, j in enumerate(plane):
        if sliding_r[k]:
            v_full[am.joint_index(j)] = rates_r[k]
    momentum = dy.centroidal(am, dy.configuration(q_r), v_full, data).angular_momentum
    inertia = dy.centroidal(am, dy.configuration(q), np.zeros(am.nv), data).inertia
    w_s = momentum / inertia

    # 7. stable velocity by energy: (1/2) M v^2 + (1/2) I w^2 + eta = (1/2)(2k) l^2
    kinetic = 0.5 * K * l**2 - 0.5 * inertia * w_s**2 - eta
    v_s = math.sqrt(2.0 * kinetic / arm.total_mass) if kinetic >= 0 else math.nan

    ch = Characteristics(ejection_time=t_r, ejection_velocity=v_r,
                         joint_change_at_separation=change_sep, stable_time=t_s,
                         joint_change_at_stable=change_stable, stable_velocity=v_s,
                         angular_velocity=w_s)
    return TheoryResult(ch, np.array(ts), np.array(vs), np.array(qs).reshape(len(ts), n_p),
                        np.array(rs).reshape(len(ts), n_p), plane)
