"""A proposal, not adopted: attitudes chosen by their simulated ejection (tools/attitudes.proposed.toml).

model/attitudes.toml comes from tools/fit_attitudes.py. This script picks, within the same
mass-matched families, the attitudes whose simulated joint changes and spin best match Table
III. It was not adopted: its gain is modest (rows 2-5 match every sign either way; row 1's
joint 4 change has the wrong sign in the whole family), it sets joints 1 and 7 to 180 deg
(links turned over on the table, which the marker layout and the air-float supports do not
allow for), and turning joint 1 by 180 deg mirrors the planar motion exactly, so the paper's
sign of the angular velocity cannot be told from the fit.


The paper does not state its attitudes. For each Table III row this searches the planar
attitudes (joints 1, 3, 5, 7 at 0 or 180 deg; joint 2 in [-90, 90], joint 4 in [-180, 0],
joint 6 in [-90, 90] deg) whose plane effective mass (joints 2, 4, 6 free) matches the row's
Plane column and whose joint-4-locked mass (joints 2 and 6 free) its "Joint 4 free" column.
Two equations in three joints: for every flip combination the matches form curves in
(q2, q4, q6), the row's one-parameter family. Within it the attitude is chosen whose
*simulated* ejection (pipeline.model.simulate, t_max = 10 s) best matches the row's
simulation columns of Table III:

- first, the fewest sign disagreements among joint 2's and joint 4's changes at separation and
  the final angular velocity;
- then the least  (dq2 / 1 deg)^2 + (dq4 / 1 deg)^2 + (omega / 3 deg/s)^2  of the differences.

Search: a 4 deg grid of both masses over (q2, q4, q6) for each flip combination; grid cells
where both mass residuals change sign seed scipy least_squares, which puts them on the curves;
a spread-out (farthest-point) subset of the curve points is simulated; the best few are refined
by a bounded scalar minimisation along the curve (one joint as the parameter, the other two
solved for the masses). Deterministic (seeded numpy default_rng, fixed grids).

Symmetry used: flipping joint 1 by 180 deg turns the whole arm about the rail axis, i.e.
mirrors the planar motion; the joint changes are identical and the angular velocity changes
sign exactly (checked at the end on the chosen attitudes). So only joint 1 = 0 is searched,
and joint 1 = 180 is scored with the angular velocity negated. A consequence: the sign
convention of the paper's angular velocity (ours: about world +y, the table normal) cannot be
told from the fit when joint 1 may flip; the two conventions give identical best costs with
joint 1 swapped between 0 and 180. The convention is therefore chosen as the one that fits
better with joint 1 held at 0, and joint 1 = 180 is used only where it fits strictly better.

    python tools/fit_attitudes_by_simulation.py > tools/attitudes.proposed.toml

A comparison with the attitudes of model/attitudes.toml goes to stderr.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares, minimize_scalar

from pipeline.errors import PipelineError
from pipeline.model import dynamics as dy
from pipeline.model import simulate
from pipeline.model.data import load_manipulator

ROOT = Path(__file__).resolve().parents[1]
CURRENT = ROOT / "model" / "attitudes.toml"

# Table III: plane mass, "joint 4 free" (read: joint 4 locked) mass (kg); simulation columns:
# joint 2 change, joint 4 change at separation (deg), final angular velocity (deg/s).
TABLE_III = {
    "attitude1": (48.73, 53.47, -0.67, -4.20, -9.45),
    "attitude2": (33.05, 83.74, -4.36, -6.61, 4.95),
    "attitude3": (33.76, 53.45, -2.63, -4.39, -4.82),
    "attitude4": (44.95, 56.47, 1.41, -1.73, -13.4),
    "attitude5": (84.87, 85.91, 0.14, 0.16, -0.72),
}
SCALE = np.array([1.0, 1.0, 3.0])      # deg, deg, deg/s
PLANE_TOL, LOCKED_TOL = 0.003, 0.007   # relative mass tolerances of the chosen attitudes
LO = np.radians([-90.0, -180.0, -90.0])  # joints 2, 4, 6
HI = np.radians([90.0, 0.0, 90.0])
GRID_STEP_DEG = 4.0
N_SEEDS = 160          # grid seeds polished per row and flip combination
N_CANDIDATES = 60      # curve points simulated per row and flip combination
N_REFINE = 3           # candidates refined per row and angular-velocity sign
T_MAX = 10.0
SIGN_PENALTY = 1e4     # per sign disagreement, in the refinement's scalar cost

# flips of joints 3, 5, 7 (joint 1 by symmetry, see the module docstring)
FLIPS = list(itertools.product((0, 1), repeat=3))


def full_q(flip1: int, flips: tuple, x: np.ndarray) -> np.ndarray:
    f3, f5, f7 = (math.pi * f for f in flips)
    return np.array([math.pi * flip1, x[0], f3, x[1], f5, x[2], f7])


class Masses:
    """Plane and joint-4-locked effective masses from one CRBA (same Schur complements as
    dynamics.effective_mass; the chosen attitudes are re-checked with that function)."""

    def __init__(self, am):
        self.am = am
        self.data = am.model.createData()
        self.plane = [am.joint_index(j) for j in (2, 4, 6)]
        self.locked = [am.joint_index(j) for j in (2, 6)]
        self.q = np.zeros(am.nv)

    def __call__(self, qj: np.ndarray) -> tuple[float, float]:
        self.q[dy.N_BASE:] = qj
        M = pin.crba(self.am.model, self.data, self.q)
        M = np.triu(M) + np.triu(M, 1).T
        out = []
        for idx in (self.plane, self.locked):
            h = M[dy.IZ, idx]
            out.append(M[dy.IZ, dy.IZ] - h @ np.linalg.solve(M[np.ix_(idx, idx)], h))
        return out[0], out[1]


def grids(masses: Masses) -> tuple[list[np.ndarray], dict]:
    """Both masses on the (q2, q4, q6) grid for every flip combination."""
    axes = [np.radians(np.arange(math.degrees(a), math.degrees(b) + 1e-9, GRID_STEP_DEG))
            for a, b in zip(LO, HI)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    shape = tuple(len(a) for a in axes)
    out = {}
    for flips in FLIPS:
        m = np.array([masses(full_q(0, flips, x)) for x in pts])
        out[flips] = m.reshape(*shape, 2)
    return axes, out


def crossing_cells(r: np.ndarray) -> np.ndarray:
    """Boolean (n-1, n-1, n-1): grid cells whose 8 corners straddle r = 0."""
    corners = np.stack([r[i:r.shape[0] - 1 + i, j:r.shape[1] - 1 + j, k:r.shape[2] - 1 + k]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return (corners.min(0) < 0) & (corners.max(0) > 0)


def farthest_points(pts: np.ndarray, n: int, rng) -> np.ndarray:
    """Indices of n mutually far points (greedy farthest-point sampling)."""
    if len(pts) <= n:
        return np.arange(len(pts))
    chosen = [int(rng.integers(len(pts)))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(n - 1):
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(pts - pts[k], axis=1))
    return np.array(chosen)


def residual_fn(masses: Masses, flips: tuple, plane_t: float, locked_t: float):
    def residual(x):
        mp, ml = masses(full_q(0, flips, x))
        return np.array([mp / plane_t - 1.0, ml / locked_t - 1.0])
    return residual


def curve_points(masses, axes, grid, flips, plane_t, locked_t, rng) -> np.ndarray:
    """Points (q2, q4, q6) on the family's curves for one flip combination."""
    cells = crossing_cells(grid[..., 0] / plane_t - 1) & crossing_cells(grid[..., 1] / locked_t - 1)
    idx = np.argwhere(cells)
    if not len(idx):
        return np.empty((0, 3))
    step = np.radians(GRID_STEP_DEG)
    centres = np.array([[axes[d][i[d]] + step / 2 for d in range(3)] for i in idx])
    residual = residual_fn(masses, flips, plane_t, locked_t)
    pts = []
    for k in farthest_points(centres, N_SEEDS, rng):
        sol = least_squares(residual, centres[k], bounds=(LO, HI), xtol=1e-12, ftol=1e-12)
        if np.max(np.abs(sol.fun)) < 1e-7:
            pts.append(sol.x)
    return np.array(pts) if pts else np.empty((0, 3))


def simulate_deg(am, q) -> np.ndarray | None:
    """(dq2, dq4 at separation in deg, final angular velocity in deg/s) or None on failure."""
    try:
        c = simulate.simulate(am, q, t_max=T_MAX).characteristics
    except PipelineError:
        return None
    ch = c.joint_change_at_separation
    return np.array([math.degrees(ch[2]), math.degrees(ch[4]), math.degrees(c.angular_velocity)])


def score(sim: np.ndarray | None, target: np.ndarray) -> tuple[int, float]:
    """(sign disagreements, weighted squared misfit) of a simulation against a target."""
    if sim is None:
        return 99, 1e6
    bad = int(np.sum(np.sign(sim) != np.sign(target)))
    return bad, float(np.sum(((sim - target) / SCALE) ** 2))


def scalar(s: tuple[int, float]) -> float:
    return SIGN_PENALTY * s[0] + s[1]


def refine(am, masses, flips, x0, plane_t, locked_t, target):
    """Minimise the misfit along the curve through x0: the joint along which the curve runs
    most steeply is the parameter, the other two are solved for both masses."""
    residual = residual_fn(masses, flips, plane_t, locked_t)
    J = least_squares(residual, x0, bounds=(LO, HI)).jac
    tangent = np.cross(J[0], J[1])
    k = int(np.argmax(np.abs(tangent)))
    others = [i for i in range(3) if i != k]
    cache = {}

    def point(s):
        def r2(y):
            x = np.empty(3)
            x[k], x[others] = s, y
            return residual(x)
        sol = least_squares(r2, x0[others], bounds=(LO[others], HI[others]), xtol=1e-13, ftol=1e-13)
        x = np.empty(3)
        x[k], x[others] = s, sol.x
        return x, np.max(np.abs(sol.fun)) < 1e-8

    def cost(s):
        key = round(float(s), 12)
        if key not in cache:
            x, ok = point(s)
            sim = simulate_deg(am, full_q(0, flips, x)) if ok else None
            cache[key] = (score(sim, target), x, sim)
        return scalar(cache[key][0])

    half = np.radians(3.0)
    a, b = max(LO[k], x0[k] - half), min(HI[k], x0[k] + half)
    cost(x0[k])
    minimize_scalar(cost, bounds=(a, b), method="bounded",
                    options={"xatol": np.radians(0.005), "maxiter": 30})
    return min(cache.values(), key=lambda v: (v[0][0], v[0][1]))


def search_row(am, masses, axes, grids_, row, rng, log):
    """Candidates of one row (joint 1 = 0): list of (flips, x, sim)."""
    plane_t, locked_t = row[:2]
    cands = []
    for flips in FLIPS:
        pts = curve_points(masses, axes, grids_[flips], flips, plane_t, locked_t, rng)
        if not len(pts):
            continue
        for k in farthest_points(pts, N_CANDIDATES, rng):
            sim = simulate_deg(am, full_q(0, flips, pts[k]))
            if sim is not None:
                cands.append((flips, pts[k], sim))
        log(f"    flips(3,5,7)={flips}: {len(pts)} curve points")
    return cands


def best_for_sign(am, masses, cands, row, sign, log):
    """Best attitude (joint 1 = 0) against the row with the paper's omega times ``sign``."""
    plane_t, locked_t = row[:2]
    target = np.array([row[2], row[3], sign * row[4]])
    ranked = sorted(cands, key=lambda c: score(c[2], target))
    picked, best = [], None
    for flips, x, sim in ranked:  # the best few, well apart
        if any(f == flips and np.linalg.norm(x - y) < np.radians(6) for f, y in picked):
            continue
        picked.append((flips, x))
        sc, xr, simr = refine(am, masses, flips, x, plane_t, locked_t, target)
        if best is None or sc < best[0]:
            best = (sc, flips, xr, simr)
        if len(picked) == N_REFINE:
            break
    return best


def old_attitudes():
    if not CURRENT.exists():
        return {}
    data = tomllib.loads(CURRENT.read_text())
    return {k: np.radians(v["joints_deg"]) for k, v in data.items() if isinstance(v, dict)}


def describe(am, q) -> tuple[float, float, np.ndarray]:
    return (dy.effective_mass(am, q, [2, 4, 6]), dy.effective_mass(am, q, [2, 6]),
            simulate_deg(am, q))


def main():
    t_start = time.time()

    def log(msg):
        print(f"[{time.time() - t_start:6.1f} s] {msg}", file=sys.stderr, flush=True)

    arm = load_manipulator()
    am = dy.build(arm)
    masses = Masses(am)
    rng = np.random.default_rng(20261213)
    axes, grids_ = grids(masses)
    log("mass grids done")

    best = {}  # (row, sign) -> (score, flips, x, sim), joint 1 = 0
    for name, row in TABLE_III.items():
        log(f"{name}: searching")
        cands = search_row(am, masses, axes, grids_, row, rng, log)
        for sign in (+1, -1):
            best[name, sign] = best_for_sign(am, masses, cands, row, sign, log)
            sc = best[name, sign][0]
            log(f"  omega sign {sign:+d}: {sc[0]} sign misses, misfit {sc[1]:.3f}")

    totals = {s: (sum(best[n, s][0][0] for n in TABLE_III), sum(best[n, s][0][1] for n in TABLE_III))
              for s in (+1, -1)}
    conv = +1 if totals[+1] <= totals[-1] else -1
    log(f"joint 1 = 0 held: convention +1 (paper omega about our +y): {totals[1]}; "
        f"convention -1: {totals[-1]}; chosen {conv:+d}")

    old = old_attitudes()
    print("# Five named planar attitudes of the air-float test (joint variables q_i, deg).")
    print("# The paper does not state them: each was chosen by tools/fit_attitudes.py within the")
    print("# family whose plane effective mass matches Table III's Plane column (within 0.3 %) and")
    print("# whose joint-4-locked mass (joints 2 and 6 free) its \"Joint 4 free\" column (within 0.7 %),")
    print("# as the one whose simulated joint 2 / joint 4 changes at separation and final angular")
    print("# velocity best match Table III's simulation columns (signs first, then")
    print("# (dq/1 deg)^2 + (omega/3 deg/s)^2).")
    sign_text = "the same as ours (about world +y)" if conv > 0 else "opposite to ours (about world -y)"
    print(f"# Paper angular velocity taken as {sign_text}; with joint 1 free the two conventions")
    print("# fit equally (joint 1 = 180 mirrors the motion), joint 1 = 0 held the chosen one fits better.")
    print("# targets: the Table III values the attitude was chosen for (references, kg).")
    print('units = "deg; targets in kg"\n')
    report = []
    for name, row in TABLE_III.items():
        target = np.array([row[2], row[3], conv * row[4]])
        same, mirrored = best[name, conv], best[name, -conv]
        flip1 = 1 if (mirrored[0][0], mirrored[0][1]) < (same[0][0], same[0][1]) else 0
        _, flips, x, _ = mirrored if flip1 else same
        q = full_q(flip1, flips, x)
        q_deg = np.array([round(math.degrees(v), 3) + 0.0 for v in q])
        q_r = np.radians(q_deg)
        mp, ml, sim = describe(am, q_r)
        ok = abs(mp / row[0] - 1) <= PLANE_TOL and abs(ml / row[1] - 1) <= LOCKED_TOL
        if not ok:
            raise SystemExit(f"{name}: rounded attitude leaves the mass tolerances ({mp}, {ml})")
        misses, misfit = score(sim, target)
        # the mirror symmetry, checked: the other joint-1 choice gives the same joint changes
        q_m = q_r.copy()
        q_m[0] = math.pi * (1 - flip1)
        sim_m = simulate_deg(am, q_m)
        if not (np.allclose(sim_m[:2], sim[:2], atol=1e-6) and abs(sim_m[2] + sim[2]) < 1e-6):
            log(f"{name}: WARNING joint-1 mirror symmetry off: {sim} vs {sim_m}")
        paper = f"{row[2]:.2f}, {row[3]:.2f}, {row[4]:.2f}"
        note = (f"chosen by simulated ejection vs Table III: dq2, dq4 (deg), omega (deg/s) = "
                f"{sim[0]:.2f}, {sim[1]:.2f}, {sim[2]:.2f} (paper {paper}"
                f"{'' if conv > 0 else ', omega sign reversed'}); sign disagreements {misses}"
                f"{' (the least in the family searched)' if misses else ''}, misfit {misfit:.2f}")
        print(f"[{name}]")
        print(f"joints_deg = [{', '.join(f'{v:.3f}' for v in q_deg)}]")
        print(f'note = "{note}"')
        print(f"targets = {{ plane_kg = {row[0]}, joint4_locked_kg = {row[1]} }}\n")
        report.append((name, row, "new", q_deg, mp, ml, sim, misses, misfit))
        if name in old:
            mo, lo_, so = describe(am, old[name])
            sco = score(so, target)
            report.append((name, row, "old", np.degrees(old[name]), mo, lo_, so, *sco))

    log("comparison (masses kg; dq2, dq4 deg; omega deg/s)")
    for name, row, which, qd, mp, ml, sim, misses, misfit in report:
        log(f"  {name} {which}: q = [{', '.join(f'{v:.3f}' for v in qd)}]  "
            f"plane {mp:.3f} ({row[0]})  locked {ml:.3f} ({row[1]})  "
            f"dq2 {sim[0]:+.2f} ({row[2]:+.2f})  dq4 {sim[1]:+.2f} ({row[3]:+.2f})  "
            f"omega {sim[2]:+.2f} ({row[4]:+.2f})  misses {misses} misfit {misfit:.2f}")
    for s in (+1, -1):
        log(f"  convention {s:+d}, joint 1 = 0: per row "
            + ", ".join(f"{n}: {best[n, s][0][0]}/{best[n, s][0][1]:.2f}" for n in TABLE_III))
    log("done")


if __name__ == "__main__":
    main()
