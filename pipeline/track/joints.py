"""From group poses to the arm's coordinates, with the model: joint angles from relative
headings, the initial attitude from the poses at rest, angular momentum about the centre of
mass.

A rigid group is named after its first body ("base", "link2", ...). Plane joint k sits
between the group ending at body k-1 and the group starting at body k; its angle changes by
sign_k times the change of the relative heading (heading after - heading before), sign_k = +1
if the joint axis points along +y at the attitude, -1 along -y.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from pipeline.common.lsq import least_squares
from pipeline.model import dynamics
from pipeline.model.dynamics import ArmModel

__all__ = ["Groups", "attitude_from_poses", "attitude_from_rest", "centroidal_series", "coordinates",
           "groups_at", "joint_changes", "locked_inertia", "wrap"]


@dataclass(frozen=True)
class Groups:
    """The rigid groups of an arm in the plane state at one attitude.

    ``first``: first body of each group (G,); ``names``: their names; ``joints``: the plane
    joint before each group after the first (G-1,), 1-based; ``signs`` (G-1,) +-1;
    ``offsets`` (G-1,) rad: relative heading of each joint's groups when the joint is at 0.
    ``axes``: the reference axis of every body (dynamics.reference_axes); ``q`` (n,) rad the
    attitude these were computed at.
    """

    first: tuple[int, ...]
    names: tuple[str, ...]
    joints: tuple[int, ...]
    signs: np.ndarray
    offsets: np.ndarray
    axes: list
    q: np.ndarray


def groups_at(am: ArmModel, q_joints) -> Groups:
    """The :class:`Groups` of ``am`` at attitude ``q_joints`` (n,) rad."""
    import pinocchio as pin

    arm = am.arm
    q_joints = np.asarray(q_joints, float)
    first = tuple(g[0] for g in arm.rigid_groups())
    joints = tuple(first[1:])  # the plane joint k precedes body k
    axes = dynamics.reference_axes(am, q_joints)
    data = am.model.createData()
    pin.forwardKinematics(am.model, data, dynamics.configuration(q_joints))
    signs = np.array([math.copysign(1.0, data.oMi[am.joint_index(k) + 1].rotation[1, 2]) for k in joints])
    q_zero = q_joints.copy()
    q_zero[[k - 1 for k in joints]] = 0.0
    h = dynamics.body_poses(am, dynamics.configuration(q_zero), axes)[list(first), 2]
    offsets = np.diff(h)
    return Groups(first, tuple(arm.bodies[b].name for b in first), joints, signs, offsets, axes, q_joints)


def wrap(a):
    """Angles mapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def joint_changes(headings: np.ndarray, groups: Groups, rest: np.ndarray) -> np.ndarray:
    """Joint angle changes (F, G-1) rad of the plane joints from unwrapped group headings
    (F, G) rad, relative to the relative headings at rest ``rest`` (G-1,) rad."""
    rel = np.diff(headings, axis=1)
    return groups.signs * wrap(rel - rest)


def attitude_from_rest(groups: Groups, rest: np.ndarray, am: ArmModel) -> np.ndarray:
    """Plane joint angles (G-1,) rad from the relative headings at rest (G-1,) rad, mapped
    with the model's relative headings at q = 0 and wrapped into each joint's range."""
    q = groups.signs * wrap(np.asarray(rest) - groups.offsets)
    out = []
    for k, v in zip(groups.joints, q):
        j = am.arm.joints[k - 1]
        cands = [v + 2 * math.pi * n for n in (-1, 0, 1)]
        inside = [c for c in cands if j.lower - 1e-6 <= c <= j.upper + 1e-6]
        out.append(inside[0] if inside else v)
    return np.array(out)


def attitude_from_poses(am: ArmModel, poses: np.ndarray, sigma_pos: float = 1e-3,
                        sigma_angle: float = 1e-3, held_guess=None) -> tuple[np.ndarray, float]:
    """The whole attitude q (n,) rad from the group poses at rest (G, 3) (m, m, rad) alone:
    every held joint (not a plane joint) is tried at 0 and 180 deg, the plane joints and the
    base pose fitted by least squares to the group positions and headings, attitudes outside
    the joint ranges rejected. A held joint whose flip moves no group (the last one) cannot
    be seen and is reported at 0. ``held_guess`` (n,) rad: an attitude whose held joints are
    taken as they are (only the plane joints and base are fitted). Returns (q, rms normalised
    residual)."""
    arm = am.arm
    first = [g[0] for g in arm.rigid_groups()]
    plane = list(arm.plane_joints)
    held = [k for k in range(1, arm.n_joints + 1) if k not in plane]
    best = (None, math.inf)
    data = am.model.createData()
    combos = (itertools.product((0.0, math.pi), repeat=len(held)) if held_guess is None
              else [tuple(np.asarray(held_guess)[[k - 1 for k in held]])])
    for combo in combos:
        q = np.zeros(arm.n_joints)
        q[[k - 1 for k in held]] = wrap(np.array(combo))
        axes = dynamics.reference_axes(am, q)
        g = groups_at(am, q)
        rel = np.diff(poses[:, 2])
        q[[k - 1 for k in plane]] = attitude_from_rest(g, rel, am)

        def resid(p):
            qq = q.copy()
            qq[[k - 1 for k in plane]] = p[3:]
            bp = dynamics.body_poses(am, dynamics.configuration(qq, p[:3]), axes, data)[first]
            return np.concatenate([(bp[:, :2] - poses[:, :2]).ravel() / sigma_pos,
                                   wrap(bp[:, 2] - poses[:, 2]) / sigma_angle])

        p0 = np.concatenate([[poses[0, 0], poses[0, 1], poses[0, 2]], q[[k - 1 for k in plane]]])
        r = least_squares(resid, p0)
        rms = float(np.sqrt(np.mean(r.fun**2)))
        qq = q.copy()
        qq[[k - 1 for k in plane]] = wrap(r.x[3:])
        inside = all(j.lower - 1e-3 <= v <= j.upper + 1e-3 for v, j in zip(qq, arm.joints))
        if inside and rms < best[1] - 1e-6:  # ties (unobservable flips) keep the earlier: 0 deg
            best = (qq, rms)
    return best


def coordinates(groups: Groups, base_pose: np.ndarray, changes: np.ndarray, am: ArmModel) -> np.ndarray:
    """Full coordinates (F, 3 + n) [x, z, yaw, q...] from the base group's pose (F, 3) and the
    plane joints' changes (F, G-1) from ``groups.q``."""
    F = len(base_pose)
    h0 = dynamics.body_poses(am, dynamics.configuration(groups.q), groups.axes)[0, 2]
    Q = np.tile(dynamics.configuration(groups.q), (F, 1))
    Q[:, 0], Q[:, 1], Q[:, 2] = base_pose[:, 0], base_pose[:, 1], base_pose[:, 2] - h0
    for i, k in enumerate(groups.joints):
        Q[:, am.joint_index(k)] += changes[:, i]
    return Q


def centroidal_series(am: ArmModel, Q: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular momentum about the centre of mass around +y (F,) kg m^2/s and the centre of
    mass velocity (F, 2) m/s at coordinates Q (F, nv) and rates V (F, nv); NaN rows stay NaN."""
    data = am.model.createData()
    L = np.full(len(Q), np.nan)
    vc = np.full((len(Q), 2), np.nan)
    for i in range(len(Q)):
        if np.all(np.isfinite(Q[i])) and np.all(np.isfinite(V[i])):
            c = dynamics.centroidal(am, Q[i], V[i], data)
            L[i], vc[i] = c.angular_momentum, c.com_velocity
    return L, vc


def locked_inertia(am: ArmModel, q: np.ndarray) -> float:
    """Inertia of the arm locked at coordinates ``q`` about its centre of mass around +y
    (kg m^2)."""
    return dynamics.centroidal(am, q, np.zeros(am.nv)).inertia
