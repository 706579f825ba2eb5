"""The support-mass fit study: can air-float supports reproduce Table III's Space column?

Table II (``model/manipulator.toml``) includes the air-float supports; the paper gives neither
their masses nor where they sit, yet its Space column (supports excluded, all seven joints
free) is 34-45 % below the Plane column. This study takes the supports out of the arm (see
:mod:`pipeline.model.flight`) at a few physically plausible layouts, each one support per
rigid group of the plane state, and fits the support masses (bounded: each at most its carrier
body's mass less 0.05 kg, inertias kept positive definite) by least squares on the relative
error of the space effective mass at the five attitudes of ``model/attitudes.toml``. The
attitudes were chosen with the supports included, so the fit leaves the plane masses as they are.

Layouts (positions in the carrier body's frame, mm; the support is a point mass):

- ``centroids``: under the centroid of the heaviest body of each rigid group
  (base-link1: link1, link2-link3: link2, link4-link5: link5, link6-link7: link6);
- ``every body``: under the centroid of every body (eight masses, the most a centroid
  layout can do);
- ``joints``: under the base origin, the elbow (joint 4 axis), the wrist (joint 6 axis) and
  the end of link 7 (280 mm along x7, Table I's a_6);

    python tools/fit_supports.py            # prints the study
    python tools/fit_supports.py --toml     # the [[support]] tables of the best layout

Prints each layout's masses, total support mass and the residuals against Table III's Space
column, with the plane masses (unchanged) for reference.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from scipy.optimize import least_squares

from pipeline.common import MM, PROJECT_ROOT, read_toml
from pipeline.errors import InputError
from pipeline.model import dynamics as dy
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.model.flight import MIN_BODY_MASS, Support, remove_supports

ALL = (1, 2, 3, 4, 5, 6, 7)
#: A support heavier than this fraction of the body it carries is not plausible: the link's
#: own structure, motor and gearbox outweigh the air foot under it.
PLAUSIBLE_FRACTION = 0.5


def layouts(arm):
    """name -> list of (carrier body index, position (m, body frame), free axis or None)."""
    c = [b.centroid for b in arm.bodies]
    return {
        "centroids": [(1, c[1], None), (2, c[2], None), (5, c[5], None), (6, c[6], None)],
        "every body": [(b, c[b], None) for b in range(len(arm.bodies))],
        "joints": [(0, np.zeros(3), None), (4, np.zeros(3), None), (6, np.zeros(3), None),
                   (7, np.array([280.0, 0.0, 0.0]) * MM, None)],
    }


def supports_for(arm, layout, x):
    """Supports of ``layout`` at parameters ``x`` (masses kg, then positions m along axes)."""
    out, k = [], len(layout)
    for i, (body, pos, axis) in enumerate(layout):
        p = np.array(pos, float)
        if axis is not None:
            p = axis[0] * x[k]
            k += 1
        out.append(Support(f"support_{arm.bodies[body].name}", body, float(x[i]), p, np.zeros((3, 3))))
    return out


def space_masses(arm, supports, attitudes):
    am = dy.build(remove_supports(arm, supports))
    return np.array([dy.effective_mass(am, a.q, ALL) for a in attitudes.values()])


def feasible_mass(arm, body, position) -> float:
    """Largest point mass (kg) at ``position`` (m) that ``body`` can shed and keep at least
    MIN_BODY_MASS and a positive definite inertia (bisection, 0.1 % of the body's mass)."""
    lo, hi = 0.0, arm.bodies[body].mass - 2 * MIN_BODY_MASS
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        try:
            remove_supports(arm, [Support("s", body, mid, position, np.zeros((3, 3)))])
            lo = mid
        except InputError:
            hi = mid
    return 0.98 * lo


def fit(arm, layout, attitudes, targets, cap=1.0):
    """Least-squares support masses (and free positions) of ``layout``; each mass at most
    ``cap`` times its carrier body's mass."""
    n = len(layout)
    lo = [0.0] * n + [ax[1] for *_, ax in layout if ax is not None]
    # a free position moves the support along the axis: bound its mass at the worst position
    hi = [min(feasible_mass(arm, b, ax[0] * t if ax is not None else p)
              for t in ((ax[1], 0.5 * (ax[1] + ax[2]), ax[2]) if ax is not None else (0,)))
          for b, p, ax in layout] + [ax[2] for *_, ax in layout if ax is not None]
    hi[:n] = [min(h, cap * arm.bodies[b].mass) for h, (b, *_) in zip(hi[:n], layout)]
    x0 = [0.5 * h for h in hi[:n]] + [0.5 * (a + b) for a, b in zip(lo[n:], hi[n:])]

    def residual(x):
        try:
            return space_masses(arm, supports_for(arm, layout, x), attitudes) / targets - 1
        except InputError:
            return np.full(len(targets), 10.0)

    best = None
    rng = np.random.default_rng(1)
    for trial in range(6):
        start = x0 if trial == 0 else rng.uniform(np.array(lo) + 1e-3, np.array(hi) - 1e-3)
        sol = least_squares(residual, start, bounds=(lo, hi), x_scale="jac")
        if best is None or sol.cost < best.cost:
            best = sol
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--toml", action="store_true", help="print the best layout's [[support]] tables")
    args = ap.parse_args(argv)
    arm = load_manipulator()
    attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
    paper = read_toml(PROJECT_ROOT / "model" / "paper.toml")["table_iii"]
    targets = np.array([paper[name]["mass_kg"]["space"] for name in attitudes])
    am = dy.build(arm)
    kept = np.array([dy.effective_mass(am, a.q, ALL) for a in attitudes.values()])
    plane = np.array([dy.effective_mass(am, a.q, arm.plane_joints) for a in attitudes.values()])
    results = {}
    for name, layout in layouts(arm).items():
        for cap in (1.0, PLAUSIBLE_FRACTION):
            sol = fit(arm, layout, attitudes, targets, cap)
            sup = supports_for(arm, layout, sol.x)
            label = name if cap == 1.0 else f"{name}, each support <= {cap:.0%} of its body"
            results[label] = (sol, sup, space_masses(arm, sup, attitudes))
    plausible = [k for k in results if "<=" in k]
    best = min(plausible, key=lambda k: results[k][0].cost)
    if args.toml:
        for s in results[best][1]:
            p = s.position / MM
            print(f'[[support]]\nname = "{s.name}"\nbody = "{arm.bodies[s.body].name}"\n'
                  f"mass_kg = {s.mass:.3f}\nposition_mm = [{p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}]\n")
        return 0
    print(f"arm total {arm.total_mass:.3f} kg (Table II, supports included)")
    print("attitude      plane   all free, supports kept   Table III Space")
    for name, p, k, t in zip(attitudes, plane, kept, targets):
        print(f"{name:10s} {p:8.2f} {k:12.2f} {t:22.2f}")
    for name, (sol, sup, m) in results.items():
        rel = 100 * (m / targets - 1)
        print(f"\nlayout {name}: supports {sum(s.mass for s in sup):.2f} kg, "
              f"flight arm {arm.total_mass - sum(s.mass for s in sup):.2f} kg; "
              f"rms {math.sqrt(np.mean(rel ** 2)):.2f} %, worst {np.max(np.abs(rel)):.2f} %")
        for s in sup:
            p = s.position / MM
            print(f"  {s.name:18s} {s.mass:7.3f} kg of {arm.bodies[s.body].mass:7.3f} at "
                  f"[{p[0]:8.1f} {p[1]:8.1f} {p[2]:8.1f}] mm")
        print("  space mass " + "  ".join(f"{v:6.2f} ({r:+.1f} %)" for v, r in zip(m, rel)))
    print(f"\nbest plausible layout: {best}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
