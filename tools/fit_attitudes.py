"""Choose the five named attitudes of model/attitudes.toml (run once; its output is committed).

The paper does not state its attitudes. For each Table III row this searches planar attitudes
(joints 1, 3, 5, 7 at 0 or 180 deg; joints 2, 4, 6 within their ranges) whose plane effective
mass matches the row's Plane column and whose joint-4-locked mass matches its "Joint 4 free"
column (read as joints 2 and 6 free). Each row is matched by a one-parameter family; the
tie-breaks, in order: the first joint accelerations of joints 2 and 4 have the signs of the
row's joint changes, joints 1, 3, 5, 7 flipped as little as possible, least total bending.

    python tools/fit_attitudes.py > model/attitudes.toml
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.optimize import least_squares

from pipeline.model import dynamics as dy
from pipeline.model.data import load_manipulator

# Table III: plane mass (kg), "joint 4 free" mass (kg), signs of joint 2 and joint 4 changes.
TABLE_III = {
    "attitude1": (48.73, 53.47, -1, -1),
    "attitude2": (33.05, 83.74, -1, -1),
    "attitude3": (33.76, 53.45, -1, -1),
    "attitude4": (44.95, 56.47, +1, -1),
    "attitude5": (84.87, 85.91, +1, +1),
}


def first_joint_accelerations(am, q):
    M = dy.mass_matrix(am, dy.configuration(q))
    tau = np.zeros(am.nv)
    tau[dy.IZ] = am.arm.esd.force(0.0)
    moving = dy.rail_dofs(am, am.arm.plane_joints)
    a, _ = dy.accelerations(M, np.zeros(am.nv), tau, moving, [])
    return a[1:]


def fit(am, target, rng):
    plane_t, j4_t, s2, s4 = target
    lo = np.radians([-90, -180, -90])
    hi = np.radians([90, 0, 90])
    found = []
    for flips in itertools.product((0.0, math.pi), repeat=4):
        def full(x):
            return np.array([flips[0], x[0], flips[1], x[1], flips[2], x[2], flips[3]])

        def residual(x):
            q = full(x)
            return [dy.effective_mass(am, q, [2, 4, 6]) / plane_t - 1,
                    dy.effective_mass(am, q, [2, 6]) / j4_t - 1]

        for _ in range(12):
            x0 = rng.uniform(lo + 0.05, hi - 0.05)
            sol = least_squares(residual, x0, bounds=(lo, hi))
            r = np.abs(sol.fun)
            if r[0] > 0.001 or r[1] > 0.002:
                continue
            q = full(sol.x)
            acc = first_joint_accelerations(am, q)
            signs_ok = np.sign(acc[0]) == s2 and np.sign(acc[1]) == s4
            n_flips = sum(f != 0 for f in flips)
            found.append((not signs_ok, n_flips, float(np.abs(sol.x).sum()), q, r))
    found.sort(key=lambda f: (f[0], f[1], f[2]))
    return found[0]


def main():
    arm = load_manipulator()
    am = dy.build(arm)
    rng = np.random.default_rng(20261213)
    print("# Five named planar attitudes of the air-float test (joint variables q_i, deg).")
    print("# The paper does not state them: each was chosen by tools/fit_attitudes.py so that its")
    print("# plane effective mass matches Table III's Plane column (within 0.5 %) and its")
    print("# joint-4-locked mass (joints 2 and 6 free) the \"Joint 4 free\" column (within 1 %).")
    print("# targets: the Table III values the attitude was chosen for (references, kg).")
    print('units = "deg; targets in kg"\n')
    for name, target in TABLE_III.items():
        bad_sign, _, _, q, r = fit(am, target, rng)
        q_deg = [round(math.degrees(v), 3) + 0.0 for v in q]
        print(f"[{name}]")
        print(f"joints_deg = [{', '.join(f'{v:.3f}' for v in q_deg)}]")
        note = "joint 2/4 first accelerations have Table III's signs" if not bad_sign else \
            "no attitude in the family gives Table III's joint 2/4 signs"
        print(f'note = "{note}"')
        print(f"targets = {{ plane_kg = {target[0]}, joint4_locked_kg = {target[1]} }}\n")


if __name__ == "__main__":
    main()
