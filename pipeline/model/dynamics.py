"""Rigid-body dynamics of the arm on its rail, built once with pinocchio.

World frame (SI, metres): the rail runs along world +z (the ejection direction), world +y is
the table normal (vertical), world x = y cross z... completes a right-handed frame, so the
table plane is x-z. At the start of a test the movable base frame coincides with the world
frame.

One pinocchio model serves every state. Its generalized coordinates are
``[x, z, yaw, q_1, ..., q_n]``: the base origin's world x and z (m), its rotation about world
+y (rad), then the joint variables (rad). A *state* is a choice of which coordinates move:

- rail phase: ``z`` plus the free joints (x and yaw held by the rail),
- flight phase: ``x, z, yaw`` plus the free joints,

and locked joints keep zero velocity. Sub-blocks of the full mass matrix give each state's
dynamics, so nothing is rebuilt per state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
import pinocchio as pin

from pipeline.model.data import Manipulator

__all__ = ["ArmModel", "Centroidal", "N_BASE", "RailResponse", "accelerations", "body_poses", "build",
           "centroidal", "chain_poses_batch", "configuration", "effective_mass", "effective_masses",
           "flight_dofs", "is_planar", "kinetic_energy", "mass_matrix", "named_effective_masses",
           "planar_heading", "rail_dofs", "rail_inertia_batch", "rail_push", "rail_response_batch",
           "reference_axes", "separation_jump", "stick_jerk", "stick_jump", "stuck_at_start", "to_urdf"]

N_BASE = 3  # x, z, yaw
IX, IZ, IYAW = 0, 1, 2


@dataclass(frozen=True)
class ArmModel:
    """A manipulator and its pinocchio model (read once; no per-run data here)."""

    arm: Manipulator
    model: pin.Model

    @property
    def nv(self) -> int:
        return self.model.nv

    def joint_index(self, joint: int) -> int:
        """Velocity index of 1-based joint number ``joint``."""
        return N_BASE + joint - 1

    def body_frame(self, body: int) -> int:
        """Pinocchio frame id of body ``body`` (0 = base, i = link i)."""
        return self.model.getFrameId(self.arm.bodies[body].name)


def build(arm: Manipulator) -> ArmModel:
    """Build the pinocchio model: PX, PZ, RY for the base, then the arm's revolute joints in
    modified DH form, each body's inertia attached in its own DH frame. No gravity (the air
    table carries the weight)."""
    model = pin.Model()
    model.name = arm.name
    model.gravity = pin.Motion.Zero()
    parent = 0
    for name, jm in (("base_x", pin.JointModelPX()), ("base_z", pin.JointModelPZ()),
                     ("base_yaw", pin.JointModelRY())):
        parent = model.addJoint(parent, jm, pin.SE3.Identity(), name)
    _add_body(model, parent, arm.bodies[0])
    for joint, body in zip(arm.joints, arm.bodies[1:]):
        placement = (pin.SE3(_rot_x(joint.alpha_prev), np.array([joint.a_prev, 0.0, 0.0]))
                     * pin.SE3(_rot_z(joint.offset), np.array([0.0, 0.0, joint.d])))
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, joint.name,
                                np.array([1e6]), np.array([1e6]),
                                np.array([joint.lower]), np.array([joint.upper]))
        _add_body(model, parent, body)
    return ArmModel(arm, model)


def _add_body(model: pin.Model, joint_id: int, body) -> None:
    inertia = pin.Inertia(body.mass, body.centroid, body.inertia)
    model.appendBodyToJoint(joint_id, inertia, pin.SE3.Identity())
    model.addFrame(pin.Frame(body.name, joint_id, pin.SE3.Identity(), pin.FrameType.BODY))


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# configurations and index sets


def configuration(q_joints: Sequence[float], base: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Full coordinate vector ``[x, z, yaw, q...]`` (m, m, rad, rad)."""
    return np.concatenate([np.asarray(base, float), np.asarray(q_joints, float)])


def rail_dofs(am: ArmModel, free: Iterable[int]) -> list[int]:
    """Velocity indices moving in the rail phase: base z, then the free joints (1-based)."""
    return [IZ] + [am.joint_index(j) for j in sorted(free)]


def flight_dofs(am: ArmModel, free: Iterable[int]) -> list[int]:
    """Velocity indices moving in free planar flight: x, z, yaw, then the free joints."""
    return [IX, IZ, IYAW] + [am.joint_index(j) for j in sorted(free)]


# --------------------------------------------------------------------------------------------
# mass matrix and effective mass


def mass_matrix(am: ArmModel, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    """Full joint-space inertia matrix (nv x nv, SI) at coordinates ``q``."""
    data = data or am.model.createData()
    M = pin.crba(am.model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def effective_mass(am: ArmModel, q_joints: Sequence[float], free: Iterable[int]) -> float:
    """Equivalent mass along the rail (kg) with joints ``free`` free and the rest locked:
    the Schur complement m = M_zz - h_F^T H_FF^-1 h_F of the rail-phase inertia matrix."""
    return float(effective_masses(am, np.atleast_2d(q_joints), free)[0])


def effective_masses(am: ArmModel, Q: np.ndarray, free: Iterable[int]) -> np.ndarray:
    """Batched :func:`effective_mass`: ``Q`` has shape (N, n_joints) in rad; returns (N,) kg.

    Vectorised over the N configurations with numpy (:func:`rail_inertia_batch`: forward
    kinematics and composite inertias of the serial chain, the CRBA identities), the Schur
    complement by a vectorised Cholesky factor H_FF = L L^T: m = M_zz - |L^-1 h_F|^2. The
    same numbers as pinocchio's CRBA per configuration to rounding (~1e-13 relative)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    idx = [j - 1 for j in sorted(free)]
    if not _chain_is_revolute_z(am):
        return _effective_masses_crba(am, Q, free)
    out = np.empty(len(Q))
    for start in range(0, len(Q), _BATCH):
        mzz, h, H = _rail_blocks(am, Q[start:start + _BATCH])
        out[start:start + len(mzz)] = mzz - _schur_term(h[idx], H[np.ix_(idx, idx)])
    return out


def _schur_term(h: np.ndarray, H: np.ndarray) -> np.ndarray:
    """h^T H^-1 h for stacks laid out configuration-last: ``h`` (k, N), ``H`` (k, k, N) SPD."""
    return _chol_solve(h, H, solve=False)[1]


def _chol_solve(h: np.ndarray, H: np.ndarray, solve: bool = True) -> tuple[np.ndarray | None, np.ndarray]:
    """(H^-1 h, h^T H^-1 h) for configuration-last stacks ``h`` (k, N), ``H`` (k, k, N) SPD:
    Cholesky H = L L^T column by column, forward (and with ``solve`` back) substitution, all
    as vector operations over N."""
    k = len(h)
    if k == 0:
        N = h.shape[-1] if h.ndim == 2 else H.shape[-1]
        return np.zeros((0, N)), np.zeros(N)
    L = np.zeros_like(H)
    for j in range(k):
        d = H[j, j] - np.einsum("mn,mn->n", L[j, :j], L[j, :j]) if j else H[j, j].copy()
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, k):
            off = H[i, j] - (np.einsum("mn,mn->n", L[i, :j], L[j, :j]) if j else 0.0)
            L[i, j] = off / L[j, j]
    y = np.empty_like(h)
    for i in range(k):
        acc = h[i] - (np.einsum("mn,mn->n", L[i, :i], y[:i]) if i else 0.0)
        y[i] = acc / L[i, i]
    quad = np.einsum("mn,mn->n", y, y)
    if not solve:
        return None, quad
    x = np.empty_like(h)
    for i in range(k - 1, -1, -1):
        acc = y[i] - (np.einsum("mn,mn->n", L[i + 1:, i], x[i + 1:]) if i < k - 1 else 0.0)
        x[i] = acc / L[i, i]
    return x, quad


#: Configurations per vectorised block (keeps the temporaries in cache).
_BATCH = 4096


def _chain_is_revolute_z(am: ArmModel) -> bool:
    names = [am.model.joints[i].shortname() for i in range(1, am.model.njoints)]
    return (names[:N_BASE] == ["JointModelPX", "JointModelPZ", "JointModelRY"]
            and all(n == "JointModelRZ" for n in names[N_BASE:])
            and list(am.model.parents[N_BASE + 1:]) == list(range(N_BASE, am.model.njoints - 1)))


def rail_inertia_batch(am: ArmModel, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rail-phase inertia blocks at N attitudes ``Q`` (N, n) rad: (M_zz (N,) kg, h (N, n)
    kg m, H (N, n, n) kg m^2), the [z, q_1..q_n] block of :func:`mass_matrix` with the base at
    rest at the origin (see :func:`_rail_blocks` for the method)."""
    mzz, h, H = _rail_blocks(am, Q)
    return mzz, np.ascontiguousarray(h.T), np.ascontiguousarray(np.moveaxis(H, 2, 0))


def _rail_blocks(am: ArmModel, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rail-phase inertia blocks at N attitudes, vectorised, configuration index last:
    (M_zz (N,), h (n, N), H (n, n, N)). World frame of this module; joint j turns about the z axis Z_j of its frame
    through its origin p_j. For a unit rate of joint j the subtree beyond it (mass m_j,
    first moment s_j about the world origin, inertia I_j about the origin) has linear
    momentum P_j = Z_j x (s_j - m_j p_j) and angular momentum about the origin
    L_j = I_j Z_j + s_j x (p_j x Z_j); then H_ij = Z_i . L_j + (p_i x Z_i) . P_j (i <= j) and
    h_j = e_z . P_j. Arrays are laid out with the configuration index last (contiguous
    vectors of length N) so that every step is a few vector operations."""
    c = _composites(am, Q)
    return c["mzz"], c["lin"][:, 2].copy(), c["H"]


def _composites(am: ArmModel, Q: np.ndarray) -> dict:
    """The vectorised quantities of :func:`_rail_blocks` (configuration index last)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    model = am.model
    N, n = Q.shape
    Rs, ps = chain_poses_batch(am, Q)
    # composite (subtree) mass, first moment and inertia about the origin, tip to base
    eye = np.eye(3)[:, :, None]
    m_sub = np.empty(n + 1)
    s_sub: list = [None] * (n + 1)
    I_sub: list = [None] * (n + 1)
    m_acc, s_acc, I_acc = 0.0, 0.0, 0.0
    for k in range(n, -1, -1):
        Y = model.inertias[N_BASE + k]  # the base body sits on the yaw joint, link k on joint k
        c = ps[k] + np.einsum("ikn,k->in", Rs[k], Y.lever)
        Ic = np.einsum("ibn,jbn->ijn", np.einsum("ian,ab->ibn", Rs[k], Y.inertia), Rs[k])
        m_acc = m_acc + Y.mass
        s_acc = s_acc + Y.mass * c
        I_acc = I_acc + Ic + Y.mass * ((c * c).sum(0) * eye - c[:, None] * c[None])
        m_sub[k], s_sub[k], I_sub[k] = m_acc, s_acc, I_acc
    Z = np.stack([Rs[j][:, 2] for j in range(1, n + 1)])  # (n, 3, N)
    P0 = np.stack(ps[1:])
    S = np.stack(s_sub[1:])
    vO = _cross3(P0, Z)                                     # joint twist: velocity at the origin
    lin = _cross3(Z, S - m_sub[1:, None, None] * P0)        # P_j
    ang = np.einsum("jabn,jbn->jan", np.stack(I_sub[1:]), Z) + _cross3(S, vO)  # L_j
    H = np.einsum("ian,jan->ijn", Z, ang) + np.einsum("ian,jan->ijn", vO, lin)
    upper = np.triu(np.ones((n, n), bool))[:, :, None]  # rows i <= j hold the CRBA identity
    H = np.where(upper, H, np.swapaxes(H, 0, 1))
    return dict(mzz=np.full(N, float(m_sub[0])), mass=float(m_sub[0]), first=s_sub[0], inertia=I_sub[0],
                lin=lin, ang=ang, H=H)


@dataclass(frozen=True)
class RailResponse:
    """The frictionless rail-phase response at N attitudes with velocity terms neglected (the
    paper's approximation), per metre of base travel and per m/s of base velocity along the
    rail (SI, world frame, configuration index first):

    - ``effective_mass`` (N,) kg: the Schur complement of Eq. 15;
    - ``joint_rate`` (N, n) rad/s per m/s: th' = -H_FF^-1 h_F v (zero for locked joints), so
      also the joint change per metre of travel (rad/m);
    - ``com_velocity`` (N, 3) per m/s: linear momentum / total mass;
    - ``spin`` (N, 3) rad/s per m/s: angular momentum about the centre of mass over the
      locked arm's inertia about it (Eq. 41 at the start configuration)."""

    effective_mass: np.ndarray
    joint_rate: np.ndarray
    com_velocity: np.ndarray
    spin: np.ndarray


def rail_response_batch(am: ArmModel, Q: np.ndarray, free: Iterable[int]) -> RailResponse:
    """:class:`RailResponse` at attitudes ``Q`` (N, n) rad with joints ``free`` free."""
    Q = np.atleast_2d(np.asarray(Q, float))
    N, n = Q.shape
    idx = [j - 1 for j in sorted(free)]
    c = _composites(am, Q)
    h = c["lin"][:, 2]
    rate = np.zeros((n, N))
    x, quad = _chol_solve(h[idx], c["H"][np.ix_(idx, idx)])
    rate[idx] = -x
    mass = c["mass"]
    ez = np.array([0.0, 0.0, 1.0])[:, None]
    P = mass * ez + np.einsum("jan,jn->an", c["lin"], rate)
    L_O = _cross3(c["first"][None], np.broadcast_to(ez, (1, 3, N)))[0] + np.einsum("jan,jn->an", c["ang"], rate)
    com = c["first"] / mass
    L_c = L_O - _cross3(com[None], P[None])[0]
    I_c = c["inertia"] - mass * ((com * com).sum(0) * np.eye(3)[:, :, None] - com[:, None] * com[None])
    spin = np.linalg.solve(np.moveaxis(I_c, 2, 0), L_c.T[..., None])[..., 0]
    return RailResponse(mass - quad, rate.T.copy(), (P / mass).T.copy(), spin)


def chain_poses_batch(am: ArmModel, Q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Frames of the base (0) and of every joint i (its DH frame) at N attitudes ``Q``
    (N, n) rad, the base at rest at the origin, vectorised with the configuration index last:
    ``(R, p)``, lists of n + 1 rotation stacks (3, 3, N) and origin stacks (3, N) (m, world).
    Needs the arm of :func:`build` (revolute z joints in a chain)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    N, n = Q.shape
    Qt = np.ascontiguousarray(Q.T)
    R = np.zeros((3, 3, N))
    R[0, 0] = R[1, 1] = R[2, 2] = 1.0
    p = np.zeros((3, N))
    Rs, ps = [R], [p]
    for j in range(n):
        M = am.model.jointPlacements[N_BASE + 1 + j]
        Rp = np.einsum("ikn,kj->ijn", R, M.rotation)
        p = p + np.einsum("ikn,k->in", R, M.translation)
        c, s = np.cos(Qt[j]), np.sin(Qt[j])
        R = np.empty((3, 3, N))
        R[:, 0] = c * Rp[:, 0] + s * Rp[:, 1]
        R[:, 1] = c * Rp[:, 1] - s * Rp[:, 0]
        R[:, 2] = Rp[:, 2]
        Rs.append(R)
        ps.append(p)
    return Rs, ps


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of (m, 3, N) vector stacks along axis 1."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _effective_masses_crba(am: ArmModel, Q: np.ndarray, free: Iterable[int]) -> np.ndarray:
    """:func:`effective_masses` with one pinocchio CRBA per configuration (any joint model)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    idx = [am.joint_index(j) for j in sorted(free)]
    data = am.model.createData()
    q = np.zeros(am.nv)
    n = len(Q)
    mzz = np.empty(n)
    h = np.empty((n, len(idx)))
    H = np.empty((n, len(idx), len(idx)))
    for k in range(n):
        q[N_BASE:] = Q[k]
        M = pin.crba(am.model, data, q)  # upper triangle is filled
        mzz[k] = M[IZ, IZ]
        h[k] = M[IZ, idx]
        sub = M[np.ix_(idx, idx)]
        H[k] = np.triu(sub) + np.triu(sub, 1).T
    if not idx:
        return mzz
    x = np.linalg.solve(H, h[..., None])[..., 0]
    return mzz - np.einsum("ni,ni->n", h, x)


def named_effective_masses(am: ArmModel, q_joints: Sequence[float], friction: bool = False) -> dict[str, float]:
    """Effective mass (kg) for every named joint set of the arm (space, plane, ...). With
    ``friction``, joints of a set that static friction holds when the push starts
    (:func:`stuck_at_start`) count as locked."""
    out = {}
    for name, free in am.arm.joint_sets.items():
        if friction:
            held = stuck_at_start(am, q_joints, free, am.arm.esd.force(0.0), am.arm.friction.static)
            free = [j for j in free if j not in held]
        out[name] = effective_mass(am, q_joints, free)
    return out


# --------------------------------------------------------------------------------------------
# constrained dynamics with locked (stuck) joints


def accelerations(M: np.ndarray, nle: np.ndarray, tau: np.ndarray, moving: list[int],
                  held: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Solve M a = tau - nle + constraint on the ``moving`` indices, with the ``held`` indices'
    acceleration zero. Returns (accelerations of ``moving``, torque the ``held`` coordinates
    need to stay at rest). All SI; the held torque is what friction or the rail must supply."""
    Mff = M[np.ix_(moving, moving)]
    rhs = tau[moving] - nle[moving]
    a = np.linalg.solve(Mff, rhs)
    need = M[np.ix_(held, moving)] @ a + nle[held] - tau[held]
    return a, need


def separation_jump(am: ArmModel, q: np.ndarray, v: np.ndarray, sliding: Iterable[int]) -> float:
    """Jump of the base's acceleration along the rail (m/s^2) at the zero-force separation:
    free planar flight minus the rail phase, both at coordinates ``q`` (nv,) and rates ``v``
    (nv,) (base x and yaw rates zero: the rail held them until then), with the plane joints
    ``sliding`` feeling Coulomb and viscous friction (Eq. 23, opposing their rates) and every
    other joint held. The rail force is zero on both sides; what changes is that the rail no
    longer holds base x and yaw, so the joints' reactions move the base along the rail
    differently (-0.07 to -0.27 m/s^2 at the paper's attitudes)."""
    v = np.array(v, float)
    v[[IX, IYAW]] = 0.0
    M, nle = _mass_and_bias(am, q, v)
    sliding = sorted(sliding)
    flight = _rail_acceleration(am, M, nle, v, sliding, {}, True, 0.0)
    rail = _rail_acceleration(am, M, nle, v, sliding, {}, False, 0.0)
    return flight - rail


def rail_push(am: ArmModel, q: np.ndarray, v: np.ndarray, sliding: Iterable[int], travel: float,
              times: np.ndarray) -> np.ndarray:
    """The base's acceleration along the rail (m/s^2) at ``times`` (s from the given state, any
    sign) on the rail: the motion from coordinates ``q`` (nv,) and rates ``v`` (nv,) at the
    base ``travel`` (m from the push's start), integrated both ways under the rail force with
    the joints ``sliding`` (Coulomb friction keeping the sign of their rate at the state) and
    the others held: how the push's acceleration bends about a measured state. Classical
    Runge-Kutta steps of at most :data:`PUSH_STEP` (the push is smooth over them; scipy's
    integrators would cost the track stage 0.2-0.4 s of import for a 0.1 s stretch)."""
    v = np.array(v, float)
    v[[IX, IYAW]] = 0.0
    q = np.asarray(q, float)
    sliding = sorted(sliding)
    signs = {j: math.copysign(1.0, v[am.joint_index(j)]) for j in sliding}
    esd = am.arm.esd
    nv = am.nv

    def accel(y):
        qq, vv = y[:nv], y[nv:]
        M, nle = _mass_and_bias(am, qq, vv)
        return _accelerations(am, M, nle, vv, sliding, signs, False, esd.force(travel + qq[IZ] - q[IZ]))

    def rhs(y):
        return np.concatenate([y[nv:], accel(y)])

    y0 = np.concatenate([q, v])
    times = np.asarray(times, float)
    out = np.empty(len(times))
    for side in (times <= 0, times > 0):
        now, y = 0.0, y0
        for k in sorted(np.flatnonzero(side), key=lambda k: abs(times[k])):
            n = math.ceil(abs(times[k] - now) / PUSH_STEP - 1e-9)  # none where the time is reached
            h = (times[k] - now) / max(n, 1)
            for _ in range(n):
                k1 = rhs(y)
                k2 = rhs(y + 0.5 * h * k1)
                k3 = rhs(y + 0.5 * h * k2)
                k4 = rhs(y + h * k3)
                y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            now = times[k]
            out[k] = accel(y)[IZ]
    return out


#: Longest step (s) of :func:`rail_push`'s integration.
PUSH_STEP = 5e-3


def stick_jump(am: ArmModel, q: np.ndarray, v: np.ndarray, sliding: Iterable[int], joint: int,
               direction: float, on_rail: bool = False, force: float = 0.0) -> float:
    """Jump of the base's acceleration along the rail (m/s^2) when plane joint ``joint``
    sticks (its rate reaches zero and static friction holds it): held minus sliding, at
    coordinates ``q`` (nv,) and rates ``v`` (nv,), with ``joint``'s Coulomb friction opposing
    the rate it had (``direction``: its sign) until it stops, and the other plane joints of
    ``sliding`` feeling Coulomb and viscous friction. In free planar flight (default) or, with
    ``on_rail``, on the rail (base x and yaw held) under the rail ``force`` (N). A joint that
    stops within a few tens of ms of separation puts this kink into the base's travel beside
    the separation's own (+0.06 to +0.17 m/s^2 for joint 2 at the paper's attitudes)."""
    v = np.array(v, float)
    if on_rail:
        v[[IX, IYAW]] = 0.0
    M, nle = _mass_and_bias(am, q, v)
    before = sorted(set(sliding) | {joint})
    after = [j for j in before if j != joint]
    last = {joint: math.copysign(1.0, direction)}
    a_before = _rail_acceleration(am, M, nle, v, before, last, not on_rail, force)
    a_after = _rail_acceleration(am, M, nle, v, after, {}, not on_rail, force)
    return a_after - a_before


def _mass_and_bias(am: ArmModel, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mass matrix (nv, nv) and nonlinear effects (nv,) at ``q``, ``v``."""
    data = am.model.createData()
    M = mass_matrix(am, np.asarray(q, float), data)
    return M, pin.nonLinearEffects(am.model, data, np.asarray(q, float), v)


def _rail_acceleration(am: ArmModel, M: np.ndarray, nle: np.ndarray, v: np.ndarray, sliding: list[int],
                       stopping: dict[int, float], flight: bool, force: float) -> float:
    """The base's acceleration along the rail (m/s^2) with the joints ``sliding`` free (Coulomb
    friction opposing their rates, or the sign ``stopping`` gives for a joint at its stop, and
    viscous damping) and the others held; in free planar flight or on the rail under ``force``
    (N)."""
    return float(_accelerations(am, M, nle, v, sliding, stopping, flight, force)[IZ])


def _accelerations(am: ArmModel, M: np.ndarray, nle: np.ndarray, v: np.ndarray, sliding: list[int],
                   stopping: dict[int, float], flight: bool, force: float) -> np.ndarray:
    """Every coordinate's acceleration (nv,) as :func:`_rail_acceleration` states it (zero for
    the held ones)."""
    fr = am.arm.friction
    tau = np.zeros(am.nv)
    tau[IZ] = force
    for j in sliding:
        i = am.joint_index(j)
        tau[i] = -(fr.coulomb * stopping.get(j, math.copysign(1.0, v[i])) + fr.damping * v[i])
    moving = flight_dofs(am, sliding) if flight else rail_dofs(am, sliding)
    held = [i for i in range(am.nv) if i not in moving]
    a, _ = accelerations(M, nle, tau, moving, held)
    out = np.zeros(am.nv)
    out[moving] = a
    return out


#: Step (s) of the central difference along the motion for the base's rail jerk.
JERK_STEP = 1e-3


def _rail_jerk(am: ArmModel, q: np.ndarray, v: np.ndarray, sliding: list[int], stopping: dict[int, float],
               flight: bool, force: float, force_rate: float, h: float = JERK_STEP) -> float:
    """The rate of change (m/s^3) of :func:`_rail_acceleration` along the motion it drives: a
    central difference over +-``h`` (s) of the state carried by its own accelerations, the rail
    force changing at ``force_rate`` (N/s)."""
    M, nle = _mass_and_bias(am, q, v)
    a = _accelerations(am, M, nle, v, sliding, stopping, flight, force)

    def along(s: float) -> float:
        qs, vs = q + s * v + 0.5 * s * s * a, v + s * a
        Ms, nles = _mass_and_bias(am, qs, vs)
        return _rail_acceleration(am, Ms, nles, vs, sliding, stopping, flight, force + s * force_rate)

    return (along(h) - along(-h)) / (2 * h)


def stick_jerk(am: ArmModel, q: np.ndarray, v: np.ndarray, sliding: Iterable[int], joint: int,
               direction: float, on_rail: bool = False, force: float = 0.0, force_rate: float = 0.0) -> float:
    """Jump of the base's rail jerk (m/s^3; held minus sliding) where plane joint ``joint``
    sticks, in the state and with the arguments of :func:`stick_jump`; ``force_rate`` (N/s) is
    the rail force's rate there (on the rail). While a joint slides, the base's acceleration in
    flight drifts with the joint's deceleration (+2 to +3.4 m/s^3 for joint 2 at the paper's
    attitudes); once it is held the drift stops, so the travel's kink there is one of the
    jerk as well as of the acceleration."""
    v = np.array(v, float)
    if on_rail:
        v[[IX, IYAW]] = 0.0
    q = np.asarray(q, float)
    before = sorted(set(sliding) | {joint})
    after = [j for j in before if j != joint]
    last = {joint: math.copysign(1.0, direction)}
    j_before = _rail_jerk(am, q, v, before, last, not on_rail, force, force_rate)
    j_after = _rail_jerk(am, q, v, after, {}, not on_rail, force, force_rate)
    return j_after - j_before


def stuck_at_start(am: ArmModel, q_joints: Sequence[float], free: Iterable[int], force: float,
                   static: float) -> tuple[int, ...]:
    """Joints of ``free`` that static friction ``static`` (N m) holds at rest when the rail
    force ``force`` (N) first acts on the arm at rest: start with all of them held, release the
    one whose holding torque most exceeds the limit, repeat. Returns the held joints."""
    held = sorted(free)
    q = configuration(q_joints)
    M = mass_matrix(am, q)
    tau = np.zeros(am.nv)
    tau[IZ] = force
    zero = np.zeros(am.nv)
    while held:
        moving = rail_dofs(am, [j for j in free if j not in held])
        _, need = accelerations(M, zero, tau, moving, [am.joint_index(j) for j in held])
        excess = np.abs(need) - static
        worst = int(np.argmax(excess))
        if excess[worst] <= 0:
            break
        held.pop(worst)
    return tuple(held)


# --------------------------------------------------------------------------------------------
# poses in the table plane, centroidal quantities


def planar_heading(R: np.ndarray, axis: np.ndarray) -> float:
    """Heading (rad) of body axis ``axis`` under rotation ``R``: the angle about world +y from
    world +z to the axis' projection on the table plane."""
    u = R @ axis
    return math.atan2(u[0], u[2])


def reference_axes(am: ArmModel, q_joints: Sequence[float]) -> list[np.ndarray]:
    """For each body, the first of its frame axes (z, x, y) that lies in the table plane at the
    attitude ``q_joints``; its heading is the body's planar angle."""
    data = am.model.createData()
    pin.framesForwardKinematics(am.model, data, configuration(q_joints))
    axes = []
    for b in range(len(am.arm.bodies)):
        R = data.oMf[am.body_frame(b)].rotation
        for col in (2, 0, 1):
            if abs(R[1, col]) < 1e-6:
                axes.append(np.eye(3)[col])
                break
        else:
            axes.append(np.eye(3)[2])
    return axes


def body_poses(am: ArmModel, q: np.ndarray, axes: list[np.ndarray],
               data: pin.Data | None = None) -> np.ndarray:
    """Planar pose of every body at full coordinates ``q``: shape (n_bodies, 3) holding the
    body frame origin's world x, z (m) and its heading (rad) from :func:`planar_heading`."""
    data = data or am.model.createData()
    pin.framesForwardKinematics(am.model, data, q)
    out = np.empty((len(am.arm.bodies), 3))
    for b in range(len(am.arm.bodies)):
        oMf = data.oMf[am.body_frame(b)]
        out[b] = oMf.translation[0], oMf.translation[2], planar_heading(oMf.rotation, axes[b])
    return out


def is_planar(am: ArmModel, q_joints: Sequence[float], tol: float = 1e-6) -> bool:
    """True if every plane joint's axis is vertical (world y) at ``q_joints``."""
    data = am.model.createData()
    pin.forwardKinematics(am.model, data, configuration(q_joints))
    for j in am.arm.plane_joints:
        axis = data.oMi[am.joint_index(j) + 1].rotation[:, 2]
        if abs(abs(axis[1]) - 1.0) > tol:
            return False
    return True


@dataclass(frozen=True)
class Centroidal:
    """Whole-arm quantities at one state: centre of mass (world x, z; m), its velocity (m/s),
    angular momentum about the centre of mass around world +y (kg m^2/s), and the locked-arm
    inertia about the centre of mass around world +y (kg m^2)."""

    com: np.ndarray
    com_velocity: np.ndarray
    angular_momentum: float
    inertia: float


def centroidal(am: ArmModel, q: np.ndarray, v: np.ndarray, data: pin.Data | None = None) -> Centroidal:
    """Centre of mass, its velocity and the angular momentum about it (see :class:`Centroidal`)."""
    data = data or am.model.createData()
    pin.ccrba(am.model, data, q, v)
    hg = data.hg
    mass = data.Ig.mass
    com = data.com[0]
    return Centroidal(np.array([com[0], com[2]]), np.array([hg.linear[0], hg.linear[2]]) / mass,
                      float(hg.angular[1]), float(data.Ig.inertia[1, 1]))


def kinetic_energy(am: ArmModel, q: np.ndarray, v: np.ndarray) -> float:
    """Kinetic energy (J) at coordinates ``q`` and velocities ``v``."""
    return float(pin.computeKineticEnergy(am.model, am.model.createData(), q, v))


# --------------------------------------------------------------------------------------------
# export


def to_urdf(arm: Manipulator) -> str:
    """The arm (base + revolute joints, no rail) as URDF text, SI units, inertias about each
    link's centroid in the link frame."""
    lines = [f'<robot name="{_xml(arm.name)}">']
    for b, body in enumerate(arm.bodies):
        I = body.inertia
        c = body.centroid
        lines += [f'  <link name="{_xml(body.name)}">', "    <inertial>",
                  f'      <origin xyz="{c[0]:.9g} {c[1]:.9g} {c[2]:.9g}" rpy="0 0 0"/>',
                  f'      <mass value="{body.mass:.9g}"/>',
                  f'      <inertia ixx="{I[0, 0]:.9g}" ixy="{I[0, 1]:.9g}" ixz="{I[0, 2]:.9g}" '
                  f'iyy="{I[1, 1]:.9g}" iyz="{I[1, 2]:.9g}" izz="{I[2, 2]:.9g}"/>',
                  "    </inertial>", "  </link>"]
    for i, joint in enumerate(arm.joints):
        M = (pin.SE3(_rot_x(joint.alpha_prev), np.array([joint.a_prev, 0.0, 0.0]))
             * pin.SE3(_rot_z(joint.offset), np.array([0.0, 0.0, joint.d])))
        rpy = pin.rpy.matrixToRpy(M.rotation)
        t = M.translation
        lines += [f'  <joint name="{_xml(joint.name)}" type="revolute">',
                  f'    <parent link="{_xml(arm.bodies[i].name)}"/>',
                  f'    <child link="{_xml(arm.bodies[i + 1].name)}"/>',
                  f'    <origin xyz="{t[0]:.12g} {t[1]:.12g} {t[2]:.12g}" '
                  f'rpy="{rpy[0]:.12g} {rpy[1]:.12g} {rpy[2]:.12g}"/>',
                  '    <axis xyz="0 0 1"/>',
                  f'    <limit lower="{joint.lower:.12g}" upper="{joint.upper:.12g}" effort="0" velocity="0"/>',
                  "  </joint>"]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _xml(text: str) -> str:
    return (text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
            .replace(">", "&gt;"))
