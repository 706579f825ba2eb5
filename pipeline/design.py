"""``pipeline design``: search the joint space for ejection attitudes of the flight arm.

The space state (:mod:`pipeline.model.space`): the flight arm, all seven joints free, pushed
along the rail and then floating free. Objectives (``model/design.toml``), minimised: the
final spin magnitude, the largest joint change at the stable instant, optionally the negative
ejection velocity; constraint: the ejection velocity at or above a floor; feasibility: the joint
ranges, a keep-out box for the spacecraft and self-collision of the links (capsules from the
link lengths), all at the start attitude.

Two stages:

1. **Screening** by effective mass: the frictionless rail response with velocity terms
   neglected (the paper's approximation; :func:`pipeline.model.dynamics.rail_response_batch`),
   vectorised over thousands of attitudes: ejection velocity v = l sqrt(K / m_eff) (spring
   energy into the equivalent mass), joint change at separation -H^-1 h l, spin at separation
   (Eq. 41 at the start inertia) for that v. The attitudes come from scipy's differential
   evolution (vectorised) on Chebyshev scalarisations of the screened objectives, one run per
   weight vector, every evaluated attitude archived; infeasible attitudes get a penalty.
2. **Refinement** by simulation: the archived feasible attitudes best by Pareto rank of the
   screened objectives (ties: the weighted sum) are simulated
   (:func:`pipeline.model.space.simulate_space`, friction and stick/slip) and ranked by Pareto
   rank of the simulated objectives, the floor applied to the simulated velocity.

Outputs (:func:`write_outputs`): ``design.csv`` (ranked table), ``pareto.png``,
``best_attitudes.png``, ``test_plan.toml`` (planar counterparts of the best attitudes for the
air table, with the plane-state predictions, in the format of ``model/attitudes.toml``) and
``design.json``.

SI inside (m, rad, s); mm, deg, mm/s only in files and names.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.common import DEG, MM, PROJECT_ROOT, TomlTable, read_toml
from pipeline.errors import InputError, PipelineError
from pipeline.model import dynamics as dy

__all__ = ["DEFAULT_DESIGN", "OBJECTIVES", "Box", "Candidate", "DesignResult", "DesignSpec",
           "Screen", "box_clearance", "capsules", "load_design", "pareto_rank",
           "planar_counterpart", "run_design", "screen", "self_clearance", "write_outputs",
           "segment_distance", "PlanEntry", "HEADERS", "ranked_rows"]

DEFAULT_DESIGN = PROJECT_ROOT / "model" / "design.toml"
#: objective name -> what it measures (all minimised; ejection_velocity is negated)
OBJECTIVES = {"spin": "final spin magnitude (deg/s)",
              "joint_change": "largest joint change at the stable instant (deg)",
              "ejection_velocity": "ejection velocity (mm/s), maximised"}
#: what the screening computes for each objective (frictionless, velocity terms neglected)
_SCREENED = {"spin": "spin at separation (deg/s)", "joint_change": "largest joint change at separation (deg)",
             "ejection_velocity": "-ejection velocity (mm/s)"}
#: spacing of the points checked along a capsule against the keep-out box (m)
_BOX_STEP = 0.04
_MIN_SEGMENT = 1e-3


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world frame: corners ``lo``, ``hi`` (m, (3,))."""

    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True)
class DesignSpec:
    """A design run (SI): the flight file, the keep-out ``box``, capsule ``radius`` per body
    (m), the end effector ``tool`` (m, frame 7), ``objectives`` (names of :data:`OBJECTIVES`),
    the ejection velocity ``floor`` (m/s), ``n_screen`` / ``n_simulate`` attitudes, ``seed``,
    joint bounds ``lower`` / ``upper`` (rad), ``n_plan`` attitudes in the test plan."""

    flight: Path
    box: Box
    radius: np.ndarray
    tool: np.ndarray
    objectives: tuple[str, ...]
    floor: float
    n_screen: int
    n_simulate: int
    seed: int
    lower: np.ndarray
    upper: np.ndarray
    n_plan: int = 3
    source: str = ""


def load_design(path: str | Path = DEFAULT_DESIGN, *, flight=None) -> tuple[DesignSpec, object]:
    """Read a design file and its flight file; return (spec, :class:`FlightArm`). Checks the
    keep-out box against the arm's start pose (the base and the segment to joint 1, which no
    joint moves) and the capsules against the straight arm."""
    from pipeline.model.flight import load_flight

    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"flight", "keep_out", "capsules", "objectives", "search"}, {"units"})
    flight_path = path.parent / top.string("flight")
    fl = flight if flight is not None else load_flight(flight_path)
    arm = fl.space
    n = arm.n_joints
    ko = top.sub("keep_out")
    ko.check_keys({"min_mm", "max_mm"})
    lo, hi = ko.vector("min_mm", 3) * MM, ko.vector("max_mm", 3) * MM
    if not np.all(lo < hi):
        raise InputError(path, "keep_out.max_mm", "expected every component above min_mm")
    caps = top.sub("capsules")
    caps.check_keys({"radius_mm", "tool_mm"})
    radius = caps.vector("radius_mm", n + 1) * MM
    if np.any(radius <= 0):
        raise InputError(path, "capsules.radius_mm", "expected positive radii")
    tool = caps.vector("tool_mm", 3) * MM
    ob = top.sub("objectives")
    ob.check_keys({"minimise", "ejection_velocity_floor_mm_s"})
    names = ob.data["minimise"]
    if (not isinstance(names, list) or not names or len(set(names)) != len(names)
            or not all(isinstance(x, str) and x in OBJECTIVES for x in names)):
        raise InputError(path, "objectives.minimise",
                         f"expected a list of distinct names among {', '.join(OBJECTIVES)}, got {names!r}")
    floor = ob.number("ejection_velocity_floor_mm_s", nonnegative=True) * MM
    se = top.sub("search")
    se.check_keys({"screen", "simulate", "seed"}, {"joint_range_deg", "test_plan"})
    n_screen = se.integer("screen", minimum=10)
    n_sim = se.integer("simulate", minimum=1)
    if n_sim > n_screen:
        raise InputError(path, "search.simulate", f"expected at most screen ({n_screen}), got {n_sim}")
    lower = np.array([j.lower for j in arm.joints])
    upper = np.array([j.upper for j in arm.joints])
    if "joint_range_deg" in se.data:
        rng = se.data["joint_range_deg"]
        if not isinstance(rng, list) or len(rng) != n:
            raise InputError(path, "search.joint_range_deg", f"expected {n} [lower, upper] pairs")
        for k, pair in enumerate(rng):
            t = TomlTable(path, f"search.joint_range_deg[{k}]", {"r": pair})
            a, b = t.vector("r", 2) * DEG
            if not (lower[k] - 1e-9 <= a < b <= upper[k] + 1e-9):
                raise InputError(path, f"search.joint_range_deg[{k}]",
                                 f"expected lower < upper within joint {k + 1}'s range "
                                 f"[{math.degrees(lower[k]):g}, {math.degrees(upper[k]):g}] deg")
            lower[k], upper[k] = a, b
    n_plan = se.integer("test_plan", minimum=0) if "test_plan" in se.data else 3
    spec = DesignSpec(flight_path, Box(lo, hi), radius, tool, tuple(names), floor, n_screen, n_sim,
                      se.integer("seed", minimum=0), lower, upper, n_plan, str(path))
    _check_start_pose(spec, fl, path)
    return spec, fl


def _check_start_pose(spec: DesignSpec, fl, path) -> None:
    am = dy.build(fl.space)
    q_mid = np.clip(np.zeros(fl.space.n_joints), spec.lower, spec.upper)[None]
    A, B, r = capsules(am, spec, q_mid)
    # the base segment (base origin to joint 1) does not move with any joint
    if box_clearance(spec.box, A[:, :1], B[:, :1], r[:1])[0] <= 0:
        raise InputError(path, "keep_out", "the box contains the arm's start pose (the base and "
                         "the segment to joint 1, which no joint moves): no attitude can be feasible")
    if self_clearance(A, B, r)[0] <= 0:
        raise InputError(path, "capsules.radius_mm", "capsules overlap on the straight arm: radii "
                         "too large for the link lengths")


# --------------------------------------------------------------------------------------------
# geometry: capsules, keep-out box, self-collision (vectorised over attitudes)


def capsules(am: dy.ArmModel, spec: DesignSpec, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsule segments at attitudes ``Q`` (N, n): start points A and end points B (N, S, 3)
    (m, world), radii r (S,) m. Segment k runs from frame k's origin to frame k + 1's (body k
    carries it); the last from frame n's origin to the tool point. Segments under 1 mm are
    dropped (the same ones for every attitude: they depend on Table I only)."""
    Rs, ps = dy.chain_poses_batch(am, Q)
    n = len(ps) - 1
    tip = ps[n] + np.einsum("ikn,k->in", Rs[n], spec.tool)
    pts = ps + [tip]
    A, B, r = [], [], []
    for k in range(n + 1):
        length = float(np.linalg.norm(pts[k + 1][:, 0] - pts[k][:, 0]))
        if length >= _MIN_SEGMENT:
            A.append(pts[k].T)
            B.append(pts[k + 1].T)
            r.append(spec.radius[k])
    return np.stack(A, 1), np.stack(B, 1), np.array(r)


def box_clearance(box: Box, A: np.ndarray, B: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Smallest clearance (m) between the capsules (A, B, r as from :func:`capsules`) and the
    box, per attitude (N,); <= 0 means a capsule enters it. Points every 40 mm along each
    segment (clearance accurate to about 1 mm for the radii used)."""
    out = np.full(A.shape[0], np.inf)
    for s in range(A.shape[1]):
        length = float(np.max(np.linalg.norm(B[:, s] - A[:, s], axis=1)))
        m = max(int(math.ceil(length / _BOX_STEP)), 1)
        u = np.linspace(0.0, 1.0, m + 1)
        P = A[:, s, None] + u[None, :, None] * (B[:, s] - A[:, s])[:, None]
        d_out = np.linalg.norm(np.maximum(np.maximum(box.lo - P, P - box.hi), 0.0), axis=2)
        d_in = np.min(np.minimum(P - box.lo, box.hi - P), axis=2)
        dist = np.where(d_out > 0, d_out, -np.maximum(d_in, 0.0))
        out = np.minimum(out, dist.min(axis=1) - r[s])
    return out


def segment_distance(P1, Q1, P2, Q2) -> np.ndarray:
    """Closest distance between segments P1Q1 and P2Q2 (arrays (N, 3)), vectorised
    (Ericson, Real-Time Collision Detection, 5.1.9)."""
    d1, d2, r = Q1 - P1, Q2 - P2, P1 - P2
    a = np.einsum("ni,ni->n", d1, d1)
    e = np.einsum("ni,ni->n", d2, d2)
    f = np.einsum("ni,ni->n", d2, r)
    c = np.einsum("ni,ni->n", d1, r)
    b = np.einsum("ni,ni->n", d1, d2)
    denom = a * e - b * b
    eps = 1e-15
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
    low, high = t < 0.0, t > 1.0
    t = np.clip(t, 0.0, 1.0)
    s = np.where(low, np.clip(-c / np.where(a > eps, a, 1.0), 0.0, 1.0), s)
    s = np.where(high, np.clip((b - c) / np.where(a > eps, a, 1.0), 0.0, 1.0), s)
    C1 = P1 + s[:, None] * d1
    C2 = P2 + t[:, None] * d2
    return np.linalg.norm(C1 - C2, axis=1)


def self_clearance(A: np.ndarray, B: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Smallest clearance (m) between capsules that are not neighbours in the chain, per
    attitude (N,); <= 0 means two links touch."""
    S = A.shape[1]
    out = np.full(A.shape[0], np.inf)
    for i in range(S):
        for j in range(i + 2, S):
            d = segment_distance(A[:, i], B[:, i], A[:, j], B[:, j]) - r[i] - r[j]
            out = np.minimum(out, d)
    return out


# --------------------------------------------------------------------------------------------
# screening


@dataclass(frozen=True)
class Screen:
    """Screened attitudes (arrays over N, SI): ``Q`` (N, n) rad, effective mass (kg),
    ``velocity`` (m/s), ``spin`` (rad/s, magnitude), ``joint_change`` (rad, largest at
    separation), ``clearance`` (m, of the capsules the joints move to the keep-out box),
    ``self_clearance`` (m, between links
    that are not neighbours; near a short link such as the 150 mm elbow offset it is bounded
    by that link's length less the two radii), ``feasible``."""

    Q: np.ndarray
    effective_mass: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray
    joint_change: np.ndarray
    clearance: np.ndarray
    self_clearance: np.ndarray
    feasible: np.ndarray

    def objectives(self, names) -> np.ndarray:
        """(N, k) objective matrix in edge units (deg/s, deg, -mm/s), minimised."""
        cols = {"spin": np.degrees(self.spin), "joint_change": np.degrees(self.joint_change),
                "ejection_velocity": -self.velocity / MM}
        return np.column_stack([cols[k] for k in names])


def screen(am: dy.ArmModel, spec: DesignSpec, Q: np.ndarray) -> Screen:
    """Screen attitudes ``Q`` (N, n) rad on the flight arm model ``am`` (all joints free)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    esd = am.arm.esd
    resp = dy.rail_response_batch(am, Q, range(1, am.arm.n_joints + 1))
    v = esd.compression * np.sqrt(esd.rail_stiffness / resp.effective_mass)
    A, B, r = capsules(am, spec, Q)
    # the base segment does not move with the joints; load_design checked it against the box
    clear = box_clearance(spec.box, A[:, 1:], B[:, 1:], r[1:])
    own = self_clearance(A, B, r)
    inside = np.all((Q >= spec.lower - 1e-12) & (Q <= spec.upper + 1e-12), axis=1)
    return Screen(Q, resp.effective_mass, v, np.linalg.norm(resp.spin, axis=1) * v,
                  np.max(np.abs(resp.joint_rate), axis=1) * esd.compression, clear, own,
                  inside & (clear > 0) & (own > 0))


def _concat(parts: list[Screen]) -> Screen:
    return Screen(*[np.concatenate([getattr(p, f) for p in parts]) for f in Screen.__dataclass_fields__])


def pareto_rank(F: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Pareto rank (minimisation) of the rows of ``F`` (N, k): 1 + the number of rows that
    dominate it (Fonseca-Fleming); rank 1 is the non-dominated front."""
    F = np.asarray(F, float)
    rank = np.ones(len(F), int)
    for s in range(0, len(F), chunk):
        block = F[s:s + chunk, None, :]
        dominated = np.all(F[None] <= block, axis=2) & np.any(F[None] < block, axis=2)
        rank[s:s + chunk] += dominated.sum(axis=1)
    return rank


def _screen_search(am, spec: DesignSpec, progress=None) -> Screen:
    """Differential evolution (vectorised) on Chebyshev scalarisations of the screened
    objectives; every evaluated attitude is archived until ``spec.n_screen`` are screened."""
    from scipy.optimize import differential_evolution

    k = len(spec.objectives)
    n = am.arm.n_joints
    rng = np.random.default_rng(spec.seed)
    weights = [np.eye(k)[i] for i in range(k)] + [np.full(k, 1.0 / k)]
    weights += [w / w.sum() for w in rng.dirichlet(np.ones(k), size=max(0, 6 - len(weights)))]
    archive: list[Screen] = []
    count = [0]
    budget = spec.n_screen
    popsize = 15
    per_run = budget // len(weights)
    # reference scales from a first random sample (also archived)
    first = screen(am, spec, rng.uniform(spec.lower, spec.upper, (min(1000, budget // 4), n)))
    archive.append(first)
    count[0] += len(first.Q)
    F0 = first.objectives(spec.objectives)
    ok = first.feasible & (first.velocity >= spec.floor)
    scale = np.maximum(np.median(np.abs(F0[ok] if ok.any() else F0), axis=0), 1e-9)
    ideal = (F0[ok] if ok.any() else F0).min(axis=0)

    class Budget(Exception):
        pass

    for w in weights:
        if count[0] >= budget:
            break

        def cost(X, w=w):
            Xt = np.atleast_2d(np.asarray(X).T)
            left = budget - count[0]
            if left <= 0:
                raise Budget()
            Xt = Xt[:left]
            sc = screen(am, spec, Xt)
            archive.append(sc)
            count[0] += len(Xt)
            F = (sc.objectives(spec.objectives) - ideal) / scale
            c = np.max(w * F, axis=1) + 1e-3 * np.sum(w * F, axis=1)
            c = c + 10.0 * np.maximum(spec.floor - sc.velocity, 0.0) / max(spec.floor, 1e-9)
            worst = np.maximum(np.maximum(-sc.clearance, -sc.self_clearance), 0.0)
            c = c + np.where(sc.feasible, 0.0, 100.0 + 100.0 * worst)
            out = np.full(np.asarray(X).shape[1], 1e9)
            out[:len(c)] = c
            return out

        maxiter = max(per_run // (popsize * n) - 1, 1)
        try:
            differential_evolution(cost, list(zip(spec.lower, spec.upper)), popsize=popsize,
                                   maxiter=maxiter, tol=0, seed=int(rng.integers(2**31)),
                                   vectorized=True, updating="deferred", polish=False, init="latinhypercube")
        except Budget:
            pass
        if progress:
            progress(f"screened {count[0]} attitudes")
    if count[0] < budget:  # the runs converged early: fill the budget at random
        archive.append(screen(am, spec, rng.uniform(spec.lower, spec.upper, (budget - count[0], n))))
    return _concat(archive)


# --------------------------------------------------------------------------------------------
# refinement by simulation


@dataclass(frozen=True)
class Candidate:
    """One simulated attitude (SI): joint variables ``q`` (rad), the simulated ejection
    velocity (m/s), final spin magnitude (rad/s), largest joint change at the stable instant
    (rad; at the end of the run if no stable instant), stable time (s or None), its screened
    values, the keep-out clearance (m), Pareto ``rank`` (0: below the velocity floor) and
    overall ``order`` (1 = best)."""

    q: np.ndarray
    velocity: float
    spin: float
    joint_change: float
    stable_time: float | None
    effective_mass: float
    screened: dict
    clearance: float
    rank: int = 0
    order: int = 0

    def objective(self, name: str) -> float:
        return {"spin": math.degrees(self.spin), "joint_change": math.degrees(self.joint_change),
                "ejection_velocity": -self.velocity / MM}[name]


_WORKER: dict = {}


def _simulate_one(args):
    flight_path, q = args
    from pipeline.model import space
    from pipeline.model.flight import load_flight

    if _WORKER.get("path") != flight_path:
        _WORKER.update(path=flight_path, sm=space.build_space(load_flight(flight_path).space))
    sim = space.simulate_space(_WORKER["sm"], q)
    ch = sim.characteristics
    changes = ch.joint_change_at_stable or {j: float(sim.sample([sim.t_end])[0][0, _WORKER["sm"].joint_q(j)] - q[j - 1])
                                            for j in ch.joint_change_at_separation}
    return (ch.ejection_velocity, float(np.linalg.norm(ch.spin)), float(max(abs(v) for v in changes.values())),
            ch.stable_time)


@dataclass(frozen=True)
class DesignResult:
    """A design run: the spec, the screened archive, the simulated candidates in ranked order,
    the test plan entries and timings (s)."""

    spec: DesignSpec
    screened: Screen
    candidates: tuple[Candidate, ...]
    plan: tuple = ()
    timings: dict = field(default_factory=dict)

    @property
    def front(self) -> tuple[Candidate, ...]:
        return tuple(c for c in self.candidates if c.rank == 1 and c.velocity >= self.spec.floor)


def run_design(spec: DesignSpec, fl, *, workers: int | None = None, progress=None) -> DesignResult:
    """Screen ``spec.n_screen`` attitudes, simulate the best ``spec.n_simulate``, rank them,
    and build the air-table test plan. ``fl`` is the :class:`FlightArm`; ``workers`` processes
    for the simulations (default: up to 2, the machine's cores)."""
    t0 = time.perf_counter()
    am = dy.build(fl.space)
    sc = _screen_search(am, spec, progress)
    t_screen = time.perf_counter() - t0
    ok = sc.feasible & (sc.velocity >= spec.floor)
    if not ok.any():
        best = float(np.max(sc.velocity[sc.feasible])) / MM if sc.feasible.any() else math.nan
        why = ("no screened attitude clears the keep-out box and the links' capsules"
               if not sc.feasible.any() else
               f"no feasible attitude reaches ejection_velocity_floor_mm_s = {spec.floor / MM:g} "
               f"(best screened: {best:.1f} mm/s)")
        raise InputError(spec.source, "objectives", why)
    idx = np.flatnonzero(ok)
    F = sc.objectives(spec.objectives)[idx]
    rank = pareto_rank(F)
    norm = (F - F.min(axis=0)) / np.maximum(np.ptp(F, axis=0), 1e-12)
    order = np.lexsort((norm.sum(axis=1), rank))
    # distinct attitudes only (the optimiser revisits points)
    picked, seen = [], set()
    for k in order:
        key = tuple(np.round(sc.Q[idx[k]], 6))
        if key not in seen:
            seen.add(key)
            picked.append(idx[k])
        if len(picked) >= spec.n_simulate:
            break
    if progress:
        progress(f"simulating {len(picked)} attitudes")
    t1 = time.perf_counter()
    jobs = [(str(spec.flight), sc.Q[i]) for i in picked]
    workers = workers or min(2, os.cpu_count() or 1)
    if workers > 1 and len(jobs) > 4:
        # the project's one executor (Dask), as for the Monte Carlo samples and campaigns
        from pipeline.executor import Executor, ExecutorConfig

        with Executor(ExecutorConfig(workers=workers)) as ex:
            results = ex.map(_simulate_one, jobs, chunk_size=max(1, len(jobs) // (4 * workers)))
    else:
        results = [_simulate_one(j) for j in jobs]
    t_sim = time.perf_counter() - t1
    cands = [Candidate(sc.Q[i].copy(), v, w, dq, ts, float(sc.effective_mass[i]),
                       {"velocity": float(sc.velocity[i]), "spin": float(sc.spin[i]),
                        "joint_change": float(sc.joint_change[i])}, float(sc.clearance[i]))
             for i, (v, w, dq, ts) in zip(picked, results)]
    good = [c for c in cands if c.velocity >= spec.floor]
    if not good:
        raise InputError(spec.source, "objectives",
                         f"no simulated attitude reaches ejection_velocity_floor_mm_s = {spec.floor / MM:g} "
                         f"(best simulated: {max(c.velocity for c in cands) / MM:.1f} mm/s)")
    Fs = np.array([[c.objective(k) for k in spec.objectives] for c in good])
    r = pareto_rank(Fs)
    normed = (Fs - Fs.min(axis=0)) / np.maximum(np.ptp(Fs, axis=0), 1e-12)
    ordering = np.lexsort((normed.sum(axis=1), r))
    ranked = [_with(good[k], int(r[k]), n + 1) for n, k in enumerate(ordering)]
    below = [_with(c, 0, len(ranked) + m + 1) for m, c in enumerate(c for c in cands if c.velocity < spec.floor)]
    t2 = time.perf_counter()
    plan = tuple(planar_counterpart(fl, c.q) for c in ranked[:spec.n_plan])
    t_plan = time.perf_counter() - t2
    return DesignResult(spec, sc, tuple(ranked + below), plan,
                        dict(screen_s=t_screen, simulate_s=t_sim, plan_s=t_plan,
                             total_s=time.perf_counter() - t0, workers=workers))


def _with(c: Candidate, rank: int, order: int) -> Candidate:
    from dataclasses import replace

    return replace(c, rank=rank, order=order)


# --------------------------------------------------------------------------------------------
# the air-table test plan


@dataclass(frozen=True)
class PlanEntry:
    """A planar attitude for the air table: ``q`` (rad), the space attitude it stands for
    (rad), and the plane-state predictions of :func:`pipeline.model.simulate.simulate` with the
    supports (:class:`pipeline.model.results.Characteristics`), or None with ``note`` saying
    why it cannot be run."""

    q: np.ndarray
    space_q: np.ndarray
    prediction: object
    note: str


def planar_counterpart(fl, q_space) -> PlanEntry:
    """The air-table attitude nearest ``q_space``: joints outside the plane set at the nearer
    of 0 and 180 deg (the axes lying in the table), plane joints kept (clipped to range);
    predicted by the plane simulation with the supports."""
    from pipeline.model import simulate

    arm = fl.plane
    q = np.array(q_space, float)
    for j in range(1, arm.n_joints + 1):
        jt = arm.joints[j - 1]
        if j not in arm.plane_joints:
            options = [v for v in (0.0, math.pi, -math.pi) if jt.lower - 1e-9 <= v <= jt.upper + 1e-9]
            target = 0.0 if math.cos(q[j - 1]) >= 0 else math.pi  # the nearer of 0 and 180 deg
            same = [v for v in options if abs(math.cos(v) - math.cos(target)) < 1e-9]
            q[j - 1] = same[0] if same else options[0]
        q[j - 1] = min(max(q[j - 1], jt.lower), jt.upper)
    am = dy.build(arm)
    try:
        pred = simulate.simulate(am, q).characteristics
        note = "plane state, supports on, joints 2, 4, 6 free"
    except PipelineError as exc:
        pred, note = None, f"not run: {exc}"
    return PlanEntry(q, np.array(q_space, float), pred, note)


# --------------------------------------------------------------------------------------------
# outputs


def ranked_rows(result: DesignResult, top: int | None = None) -> list[list]:
    """Rows of the ranked table (edge units)."""
    rows = []
    for c in result.candidates[:top]:
        rows.append([c.order, c.rank, " ".join(f"{math.degrees(v):.1f}" for v in c.q),
                     f"{c.velocity / MM:.1f}", f"{math.degrees(c.spin):.2f}",
                     f"{math.degrees(c.joint_change):.2f}",
                     "-" if c.stable_time is None else f"{c.stable_time:.2f}",
                     f"{c.effective_mass:.2f}", f"{c.clearance / MM:.0f}"])
    return rows


HEADERS = ["order", "pareto rank", "joints (deg)", "v (mm/s)", "spin (deg/s)", "max |dq| (deg)",
           "t_s (s)", "m_eff (kg)", "box clearance (mm)"]


def write_outputs(result: DesignResult, out: str | Path) -> Path:
    """Write design.csv, pareto.png, best_attitudes.png, test_plan.toml and design.json
    under ``out`` (created). Returns the folder."""
    import csv
    import json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "design.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["order", "pareto_rank"] + [f"q{j}_deg" for j in range(1, 8)]
                   + ["ejection_velocity_mm_s", "spin_deg_s", "max_joint_change_deg", "stable_time_s",
                      "effective_mass_kg", "clearance_mm", "screened_velocity_mm_s", "screened_spin_deg_s",
                      "screened_joint_change_deg"])
        for c in result.candidates:
            w.writerow([c.order, c.rank] + [f"{math.degrees(v):.4f}" for v in c.q]
                       + [f"{c.velocity / MM:.3f}", f"{math.degrees(c.spin):.4f}", f"{math.degrees(c.joint_change):.4f}",
                          "" if c.stable_time is None else f"{c.stable_time:.4f}", f"{c.effective_mass:.4f}",
                          f"{c.clearance / MM:.1f}", f"{c.screened['velocity'] / MM:.3f}",
                          f"{math.degrees(c.screened['spin']):.4f}", f"{math.degrees(c.screened['joint_change']):.4f}"])
    _pareto_figure(result, out / "pareto.png")
    _attitude_figure(result, out / "best_attitudes.png")
    (out / "test_plan.toml").write_text(_plan_toml(result))
    summary = {
        "design": result.spec.source, "objectives": list(result.spec.objectives),
        "ejection_velocity_floor_mm_s": result.spec.floor / MM,
        "screened": len(result.screened.Q), "feasible": int(result.screened.feasible.sum()),
        "simulated": len(result.candidates), "front": len(result.front),
        "timings_s": result.timings,
        "best": [{"order": c.order, "pareto_rank": c.rank, "joints_deg": [math.degrees(v) for v in c.q],
                  "ejection_velocity_mm_s": c.velocity / MM, "spin_deg_s": math.degrees(c.spin),
                  "max_joint_change_deg": math.degrees(c.joint_change), "stable_time_s": c.stable_time}
                 for c in result.candidates[:10]],
    }
    (out / "design.json").write_text(json.dumps(summary, indent=2) + "\n")
    return out


def _plan_toml(result: DesignResult) -> str:
    lines = ["# Air-table test plan proposed by `pipeline design` (format of model/attitudes.toml).",
             "# Each attitude is the planar counterpart of a best space attitude: joints 1, 3, 5, 7 at",
             "# 0 or 180 deg (their axes in the table), joints 2, 4, 6 as designed; targets are the",
             "# plane-state predictions (supports on) the test should reproduce before orbit.",
             'units = "deg; targets in mm/s, deg, deg/s, s"', ""]
    for k, e in enumerate(result.plan, start=1):
        lines.append(f"[design{k}]")
        lines.append("joints_deg = [" + ", ".join(f"{math.degrees(v):.3f}" for v in e.q) + "]")
        lines.append(f'note = "for space attitude [{", ".join(f"{math.degrees(v):.1f}" for v in e.space_q)}] deg; {e.note}"')
        p = e.prediction
        if p is not None:
            ch = ", ".join(f"j{j} = {math.degrees(v):.3f}" for j, v in sorted(p.joint_change_at_separation.items()))
            lines.append(f"targets = {{ ejection_velocity_mm_s = {p.ejection_velocity / MM:.2f}, "
                         f"ejection_time_s = {p.ejection_time:.4f}, angular_velocity_deg_s = "
                         f"{math.degrees(p.angular_velocity):.3f}, joint_change_at_separation_deg = {{ {ch} }} }}")
        lines.append("")
    return "\n".join(lines)


def _pareto_figure(result: DesignResult, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = result.spec.objectives
    i, j = (0, 1) if len(names) > 1 else (0, 0)
    sc = result.screened
    ok = sc.feasible & (sc.velocity >= result.spec.floor)
    Fs = sc.objectives(names)
    fig = Figure(figsize=(11, 4.6))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.scatter(Fs[ok, i], Fs[ok, j], s=3, c="0.7", label="screened, feasible (frictionless proxy)")
    ax1.set_xlabel(f"screened: {_SCREENED[names[i]]}")
    ax1.set_ylabel(f"screened: {_SCREENED[names[j]]}")
    ax1.set_title(f"screening: {len(sc.Q)} attitudes, {int(ok.sum())} feasible above the floor")
    ax1.legend(loc="upper right", fontsize=8)
    good = [c for c in result.candidates if c.rank > 0]
    F = np.array([[c.objective(k) for k in names] for c in good])
    front = np.array([c.rank == 1 for c in good])
    v = np.array([c.velocity / MM for c in good])
    s = ax2.scatter(F[:, i], F[:, j], c=v, s=14, cmap="viridis")
    ax2.scatter(F[front, i], F[front, j], facecolors="none", edgecolors="red", s=60, label="Pareto front")
    for c in good[:5]:
        ax2.annotate(str(c.order), (c.objective(names[i]), c.objective(names[j])), fontsize=8)
    ax2.set_xlabel(f"simulated {OBJECTIVES[names[i]]}")
    ax2.set_ylabel(f"simulated {OBJECTIVES[names[j]]}")
    ax2.set_title(f"simulated: {len(result.candidates)} attitudes")
    ax2.legend(loc="upper right", fontsize=8)
    fig.colorbar(s, ax=ax2, label="ejection velocity (mm/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _attitude_figure(result: DesignResult, path: Path, top: int = 3) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pipeline.model.flight import load_flight

    best = [c for c in result.candidates if c.rank > 0][:top]
    am = dy.build(load_flight(result.spec.flight).space)
    fig = Figure(figsize=(4.2 * max(len(best), 1), 4.4))
    FigureCanvasAgg(fig)
    box = result.spec.box
    for k, c in enumerate(best):
        ax = fig.add_subplot(1, max(len(best), 1), k + 1, projection="3d")
        A, B, r = capsules(am, result.spec, c.q[None])
        for s in range(A.shape[1]):
            xs = [A[0, s, 0], B[0, s, 0]]
            ys = [A[0, s, 1], B[0, s, 1]]
            zs = [A[0, s, 2], B[0, s, 2]]
            ax.plot(xs, zs, ys, lw=3 + 20 * r[s], solid_capstyle="round")
        # the keep-out box's face toward the arm (clipped to the view), and its depth edges
        x0, x1 = max(box.lo[0], -2.5), min(box.hi[0], 2.5)
        y0, y1 = max(box.lo[1], -2.5), min(box.hi[1], 2.5)
        zf, zb = box.hi[2], max(box.lo[2], -1.0)
        ax.plot([x0, x1, x1, x0, x0], [zf] * 5, [y0, y0, y1, y1, y0], c="0.4", lw=1)
        for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
            ax.plot([x, x], [zb, zf], [y, y], c="0.6", lw=0.8)
        ax.plot([0, 0], [0, 0.6], [0, 0], c="k", lw=1)  # rail direction
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z: rail (m)")
        ax.set_zlabel("y (m)")
        ax.set_title(f"#{c.order}: v {c.velocity / MM:.0f} mm/s, spin {math.degrees(c.spin):.1f} deg/s,\n"
                     f"max |dq| {math.degrees(c.joint_change):.1f} deg", fontsize=9)
        ax.set_xlim(-2.5, 2.5)
        ax.set_ylim(-1.0, 4.5)
        ax.set_zlim(-2.5, 2.5)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
