"""``pipeline calibrate VIDEO...``: least-squares joint damping B over a test campaign.

Two objectives, both evaluated with the full simulation at damping B
(``simulate(dynamics.build(arm.with_damping(B)), q0)``):

- the paper's (Eqs. 43-44): J_v(B) = sum over attitudes of (v_sim(t_r; B) - mean of the
  measured ejection velocities of that attitude's trials)^2, on the grid B_p = B0 + p dB,
  p = 0..steps, then refined continuously (``scipy.optimize.minimize_scalar``, bounded, within
  one grid step of the grid minimum). The ejection velocity hardly depends on B (the joints
  have moved little by t_r), so this estimate is poorly determined.
- the joint-angle time series after separation: J_q(B) = sum over tests, samples after the
  measured t_r and plane joints of ((q_j(t; B) - q_j(0)) - measured change)^2. The measured
  time axis is aligned on the separation instant (t_r hardly depends on B either). Damping
  governs how fast the joints stop after separation, so this one is far more sensitive; it is
  the calibrated value ``B``.

The result is written to ``<out>/calibration-<timestamp>/``: calibration.json, objective.csv,
the J(B) figure, calibration.html/.pdf, a copy of the model file with the calibrated B
(``manipulator.calibrated.toml``; the input is never touched) and the test and campaign reports
regenerated with it (``reports/``).
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import report as rp
from pipeline.errors import InputError, PipelineError
from pipeline.model import dynamics
from pipeline.model import simulate as sim
from pipeline.model.data import load_manipulator
from pipeline.rig import sidecar_path
from pipeline.workflow import run as rn
from pipeline.workflow.atomic import atomic_folder
from pipeline.workflow.job import SIDECAR_HELP, Test
from pipeline.workflow.provenance import sha256

__all__ = ["ADEQUACY", "CalTest", "CalibrationResult", "DAMPING_KEY", "Objectives", "cal_test", "calibrate",
           "calibrate_core", "grid", "joint_coordinates", "refine", "summary", "write_calibrated_model"]

#: rms joint residual at the best B above this many times the tracker's joint uncertainty:
#: the model does not fit the tests (see calibrate_core)
ADEQUACY = 5.0

DAMPING_KEY = re.compile(r"^(\s*damping_Nms_rad\s*=\s*)([^#\n]*?)(\s*(#.*)?)$", re.M)


@dataclass(frozen=True)
class CalTest:
    """One test as the calibration sees it (SI): its attitude label and q0 (rad), the measured
    ejection velocity (m/s) and separation instant (s), and the measured joint changes after
    separation: ``t`` (K,) s and ``changes`` {joint: (K,) rad}."""

    name: str
    attitude: str
    q0: tuple[float, ...]
    velocity: float
    t_r: float
    t: np.ndarray
    changes: dict
    u_change: float = math.nan  # the tracker's standard uncertainty of a joint change (rad)


@dataclass(frozen=True)
class CalibrationResult:
    """Both estimates of B (N m s/rad), their grids and curves, and what was written."""

    B: float
    B_paper_objective: float
    B_grid_joints: float
    B_grid_paper: float
    B0: float
    dB: float
    curves: pd.DataFrame  # B_Nms_rad, J_velocity_mm2_s2, J_joints_deg2
    tests: tuple[str, ...]
    input_model: str
    calibrated_model: str | None = None
    folder: str | None = None
    reports: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)
    B_unc: float = math.nan  # standard uncertainty of B (N m s/rad), from the curvature of J_q

    def to_json(self) -> dict:
        return {"B_Nms_rad": self.B, "B_Nms_rad_unc": None if not math.isfinite(self.B_unc) else self.B_unc,
                "B_paper_objective_Nms_rad": self.B_paper_objective,
                "B_grid_joint_series_Nms_rad": self.B_grid_joints, "B_grid_paper_objective_Nms_rad": self.B_grid_paper,
                "B0_Nms_rad": self.B0, "dB_Nms_rad": self.dB,
                "grid_Nms_rad": [float(b) for b in self.curves["B_Nms_rad"]],
                "J_velocity_mm2_s2": [float(v) for v in self.curves["J_velocity_mm2_s2"]],
                "J_joints_deg2": [float(v) for v in self.curves["J_joints_deg2"]],
                "tests": list(self.tests), "input_model": self.input_model,
                "calibrated_model": self.calibrated_model, "folder": self.folder,
                "reports": list(self.reports), "notes": list(self.notes)}


# --------------------------------------------------------------------------------------------
# the core (pure: arm + tests -> objectives)


def cal_test(name: str, attitude: str, q0, measured: dict, signals: pd.DataFrame, joints) -> CalTest:
    """A CalTest from measured.json (edge units) and canonical signals (SI, run.read_signals)."""
    t_r = float(measured["ejection_time_s"])
    after = signals["t_s"] >= t_r
    changes = {j: signals.loc[after, f"joint{j}_change_rad"].to_numpy(float)
               for j in joints if f"joint{j}_change_rad" in signals}
    u = [v for v in (measured.get("joint_change_at_separation_deg_unc") or {}).values() if v is not None]
    return CalTest(name, attitude, tuple(q0), float(measured["ejection_velocity_mm_s"]) * 1e-3, t_r,
                   signals.loc[after, "t_s"].to_numpy(float), changes,
                   math.radians(float(np.mean(u))) if u else math.nan)


class Objectives:
    """J_v(B) and J_q(B) for one arm and campaign; simulations cached per (B, attitude)."""

    def __init__(self, arm, tests: list[CalTest], window: float | None = None):
        if not tests:
            raise PipelineError("calibrate: no tests")
        self.arm, self.tests, self.window = arm, tests, window
        self._cache: dict = {}
        self.evaluations = 0

    def _sim(self, B: float, q0: tuple) -> sim.Simulation:
        key = (round(float(B), 12), q0)
        if key not in self._cache:
            self._cache[key] = sim.simulate(dynamics.build(self.arm.with_damping(float(B))), np.array(q0))
            self.evaluations += 1
        return self._cache[key]

    def velocity(self, B: float) -> float:
        """The paper's J (m^2/s^2): attitudes' mean measured velocity against v_sim(t_r; B)."""
        groups: dict[str, list[CalTest]] = {}
        for t in self.tests:
            groups.setdefault(t.attitude, []).append(t)
        J = 0.0
        for trials in groups.values():
            v_pred = self._sim(B, trials[0].q0).characteristics.ejection_velocity
            J += (v_pred - np.mean([t.velocity for t in trials])) ** 2
        return float(J)

    def residuals(self, B: float) -> list[np.ndarray]:
        """Joint-change residuals model - measurement after separation (rad), one array per
        test and joint, in time order."""
        out = []
        for t in self.tests:
            s = self._sim(B, t.q0)
            keep = np.ones(len(t.t), bool) if self.window is None else (t.t <= t.t_r + self.window)
            times = t.t[keep] - t.t_r + s.separation_time
            q = joint_coordinates(s, times)
            am = s.am
            for j, meas in t.changes.items():
                out.append(q[:, am.joint_index(j)] - t.q0[j - 1] - meas[keep])
        return out

    def joints(self, B: float) -> float:
        """Sum of squared joint-change residuals after separation (rad^2)."""
        return float(sum(np.nansum(r * r) for r in self.residuals(B)))


def damping_uncertainty(obj: Objectives, B: float, h: float) -> float:
    """Standard uncertainty of the least-squares B (N m s/rad) from the curvature of J_q:
    u(B)^2 = 2 s^2 / J''(B), s^2 = J(B) / (n_eff - 1) the residual variance, n_eff the
    residual count reduced for their lag-1 autocorrelation rho (a densely sampled joint series
    is far from independent): n_eff = n (1 - rho) / (1 + rho). NaN where J is not convex."""
    r = obj.residuals(B)
    flat = np.concatenate([x[np.isfinite(x)] for x in r])
    n = flat.size
    rho = float(np.mean([np.corrcoef(x[np.isfinite(x)][:-1], x[np.isfinite(x)][1:])[0, 1]
                         for x in r if np.isfinite(x).sum() > 3]))
    rho = min(max(rho, 0.0), 0.999) if math.isfinite(rho) else 0.0
    n_eff = max(n * (1 - rho) / (1 + rho), 2.0)
    J0, Jm, Jp = obj.joints(B), obj.joints(B - h), obj.joints(B + h)
    curvature = (Jp - 2 * J0 + Jm) / h ** 2
    if not curvature > 0:
        return math.nan
    return math.sqrt(2 * (J0 / (n_eff - 1)) / curvature)


def joint_coordinates(s: sim.Simulation, times: np.ndarray) -> np.ndarray:
    """Coordinates (N, nv) of ``s`` at ``times`` (s >= 0) like ``Simulation.sample`` without the
    body poses it also computes (those dominate its cost and the objective needs none)."""
    t = np.asarray(times, float)
    if not hasattr(s, "segments") or not hasattr(s, "rigid"):
        return s.sample(t).q
    q = np.empty((len(t), s.am.nv))
    done = np.zeros(len(t), bool)
    before = t <= 0.0
    q[before] = dynamics.configuration(s.q0)
    done |= before
    for seg in s.segments:
        sel = ~done & (t <= seg.t1)
        if sel.any():
            y = np.asarray(seg.dense(np.clip(t[sel], seg.t0, seg.t1))).reshape(2 * s.am.nv, -1).T
            q[sel] = y[:, :s.am.nv]
            done |= sel
    if (~done).any():
        q[~done] = s.rigid.state(t[~done])[0]
    return q


def grid(B0: float, dB: float, steps: int) -> np.ndarray:
    """The paper's grid B_p = B0 + p dB, p = 0..steps (N m s/rad)."""
    if not (math.isfinite(B0) and B0 >= 0):
        raise InputError("--B0", "", f"expected a number >= 0, got {B0}")
    if not (math.isfinite(dB) and dB > 0):
        raise InputError("--dB", "", f"expected a positive number, got {dB}")
    if steps < 2:
        raise InputError("--steps", "", f"expected at least 2, got {steps}")
    return B0 + dB * np.arange(steps + 1)


def refine(f, Bs: np.ndarray, J: np.ndarray) -> tuple[float, float, bool]:
    """(grid minimum, bounded continuous minimum within one step of it, at the grid edge?)."""
    from scipy.optimize import minimize_scalar

    k = int(np.nanargmin(J))
    lo, hi = Bs[max(k - 1, 0)], Bs[min(k + 1, len(Bs) - 1)]
    res = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    best = float(res.x) if res.fun <= J[k] else float(Bs[k])
    return float(Bs[k]), best, k in (0, len(Bs) - 1)


def _grid_point(item) -> tuple[float, float]:
    """(J_v, J_q) at one grid value of B: one task of the calibration grid."""
    arm, tests, window, B = item
    obj = Objectives(arm, tests, window)
    return obj.velocity(B), obj.joints(B)


def calibrate_core(arm, tests: list[CalTest], *, B0=4.8, dB=0.2, steps=20, window=None,
                   progress=True, executor=None) -> tuple[dict, pd.DataFrame, list[str]]:
    """Both estimates on the grid and refined: ({"B", "B_unc", "B_paper_objective",
    "B_grid_joints", "B_grid_paper", "rms_joints_rad"}, curves, notes). ``executor`` (anything
    with an ordered ``map``, e.g. the run's Dask executor) evaluates the grid, one B per task;
    without it the grid runs here."""
    from tqdm import tqdm

    Bs = grid(B0, dB, steps)
    obj = Objectives(arm, tests, window)
    if executor is not None:
        J = executor.map(_grid_point, [(arm, tests, window, float(B)) for B in Bs])
    else:
        J = [(obj.velocity(B), obj.joints(B)) for B in tqdm(Bs, desc="calibrate: grid", disable=not progress,
                                                            leave=False)]
    Jv, Jq = np.array([j[0] for j in J]), np.array([j[1] for j in J])
    gq, bq, edge_q = refine(obj.joints, Bs, Jq)
    gv, bv, edge_v = refine(obj.velocity, Bs, Jv)
    notes = []
    if edge_q:
        notes.append(f"the joint-series minimum lies at the grid edge ({gq:g}); widen the grid (--B0, --dB, --steps)")
    if edge_v:
        notes.append(f"the paper objective's minimum lies at the grid edge ({gv:g}); widen the grid")
    # model adequacy: at the best B the joint residuals must be of the size of the tracker's
    # uncertainty; far above it, no B makes the model reproduce the tests and B is not measured
    n = sum(len(t.t) * len(t.changes) for t in tests)
    rms = math.sqrt(obj.joints(bq) / n) if n else math.nan
    u = float(np.nanmean([t.u_change for t in tests])) if any(math.isfinite(t.u_change) for t in tests) else math.nan
    if math.isfinite(u) and rms > ADEQUACY * u:
        notes.append(f"the model does not reproduce the joint series at any B: rms residual {math.degrees(rms):.3f} deg "
                     f"at B = {bq:.3f} is {rms / u:.0f} x the tracker's joint uncertainty; B is not identified by "
                     "these tests (check the attitude, friction and the tracking)")
    curves = pd.DataFrame({"B_Nms_rad": Bs, "J_velocity_mm2_s2": Jv * 1e6, "J_joints_deg2": Jq * (180 / math.pi) ** 2})
    u_B = damping_uncertainty(obj, bq, dB / 2)
    return (dict(B=bq, B_unc=u_B, B_paper_objective=bv, B_grid_joints=gq, B_grid_paper=gv, rms_joints_rad=rms),
            curves, notes)


# --------------------------------------------------------------------------------------------
# files


def _calibrate_on(arm, cal, *, uncertainty, **kw):
    """calibrate_core on the Dask executor the run's options describe (a local cluster by
    default), closed when done."""
    from pipeline.executor import Executor, ExecutorConfig

    config = uncertainty.executor_config() if uncertainty is not None else ExecutorConfig()
    with Executor(config) as ex:
        return calibrate_core(arm, cal, executor=ex, **kw)


def write_calibrated_model(source: Path, B: float, dest: Path) -> Path:
    """A copy of the model file ``source`` with ``damping_Nms_rad`` set to ``B``."""
    text = Path(source).read_text()
    new, n = DAMPING_KEY.subn(lambda m: f"{m.group(1)}{B:.4f}{m.group(3)}", text, count=1)
    if n != 1:
        raise InputError(source, "friction.damping_Nms_rad", "not found; cannot write a calibrated copy")
    new = (f"# Calibrated copy of {source}: damping_Nms_rad = {B:.4f} from pipeline calibrate "
           f"({time.strftime('%Y-%m-%d %H:%M:%S')}).\n") + new
    dest.write_text(new)
    arm = load_manipulator(dest)
    if abs(arm.friction.damping - round(B, 4)) > 1e-9:
        raise PipelineError(f"{dest}: calibrated copy reads damping {arm.friction.damping}, expected {B:.4f}")
    return dest


def _reusable_track(test: Test):
    """The track record of an existing report of this very footage (same hash), reopened, or None."""
    from pipeline.track.record import read_record

    prov = test.target / "provenance.json"
    if not prov.exists() or not (test.target / "signals.csv").exists():
        return None
    try:
        recorded = json.loads(prov.read_text())["inputs"]["video"]["sha256"]
    except (KeyError, ValueError, TypeError):
        return None
    if recorded != sha256(test.video):
        return None
    try:
        return read_record(test.target)
    except InputError:
        return None


def calibrate(videos, *, B0: float = 4.8, dB: float = 0.2, steps: int = 20, out=None, fps=None,
              model=None, window: float | None = None, progress: bool = True, regenerate: bool = True,
              reuse: bool = True, tracked: dict | None = None, argv=None, truth: float | None = None,
              uncertainty=None) -> CalibrationResult:
    """Track every video (or reuse an earlier report's track record of the same footage),
    estimate B both ways, write the calibration folder and regenerate the reports with B."""
    from tqdm import tqdm

    grid(B0, dB, steps)  # check the grid before any work
    tests, failures, _ = rn.prepare(videos, out=out, fps=fps, model=model, check_target=False)
    if failures:
        raise PipelineError(f"{failures[0].reason}")
    models = {str(t.model_path) for t in tests}
    if len(models) > 1:
        raise InputError(tests[0].video, "model", f"the tests name different model files ({', '.join(sorted(models))}); "
                         "calibrate one model at a time (--model)")
    model_path = tests[0].model_path
    arm = tests[0].arm
    out_root = Path(out) if out is not None else rn.DEFAULT_OUT
    results, cal = dict(tracked or {}), []
    for test in tqdm(tests, desc="calibrate: tests", disable=not progress or len(tests) < 2):
        key = str(test.video)
        if key not in results and reuse and (found := _reusable_track(test)) is not None:
            results[key] = found
        if key not in results:
            results[key] = rn.run_track(test, progress)
        tr = results[key]
        if test.attitude is None:
            raise InputError(test.video, "", "calibrate needs the test's attitude: "
                             + SIDECAR_HELP.format(toml=sidecar_path(test.video).name))
        cal.append(cal_test(test.stem, test.label, test.attitude.q, tr.measured, tr.signals, arm.plane_joints))
    est, curves, notes = _calibrate_on(arm, cal, B0=B0, dB=dB, steps=steps, window=window, progress=progress,
                                       uncertainty=uncertainty)
    name = time.strftime("calibration-%Y%m%d-%H%M%S")
    target = out_root / name
    reports: list[str] = []
    with atomic_folder(target, False) as folder:
        calibrated = write_calibrated_model(model_path, est["B"], folder / "manipulator.calibrated.toml")
        curves.to_csv(folder / "objective.csv", index=False)
        result = CalibrationResult(B=est["B"], B_unc=est["B_unc"], B_paper_objective=est["B_paper_objective"],
                                   B_grid_joints=est["B_grid_joints"], B_grid_paper=est["B_grid_paper"],
                                   B0=B0, dB=dB, curves=curves, tests=tuple(t.name for t in cal),
                                   input_model=str(model_path), notes=tuple(notes))
        if regenerate:
            options = uncertainty
            if options is not None and math.isfinite(est["B_unc"]):  # the calibrated B with its uncertainty
                options = replace(options, overrides=(("friction.damping", est["B"], est["B_unc"]),))
            outcome = rn.run([t.video for t in tests], out=folder / "reports", fps=fps, model=calibrated,
                             progress=progress, argv=argv, tracked=results, campaign_name="campaign",
                             print_summary=False, uncertainty=options)
            if outcome.failures:
                raise PipelineError(outcome.failures[0].reason)
            reports = [str(target / p.relative_to(folder)) for p in outcome.folders]
        result = CalibrationResult(**{**result.__dict__, "calibrated_model": str(target / calibrated.name),
                                      "folder": str(target), "reports": tuple(reports)})
        _write_page(folder, result, truth)
        (folder / "calibration.json").write_text(json.dumps(result.to_json(), indent=2))
    return result


def _write_page(folder: Path, result: CalibrationResult, truth: float | None) -> None:
    est = pd.DataFrame([
        {"estimate": "joint angles after separation (time series; the calibrated B)", "grid_Nms_rad": result.B_grid_joints,
         "refined_Nms_rad": result.B},
        {"estimate": "ejection velocity at separation (paper, Eqs. 43-44)", "grid_Nms_rad": result.B_grid_paper,
         "refined_Nms_rad": result.B_paper_objective},
        {"estimate": "paper's calibrated value (reference)", "grid_Nms_rad": 5.4, "refined_Nms_rad": math.nan}])
    tables = {"estimates": rp.Table("estimates", "Calibrated joint damping B (N m s/rad)", est, {"grid_Nms_rad": 2,
                                    "refined_Nms_rad": 4}, f"grid B0 = {result.B0:g}, dB = {result.dB:g}; written to "
                                    f"{result.calibrated_model}; input model {result.input_model} left untouched."),
              "objective": rp.Table("objective", "J(B) on the grid", result.curves,
                                    {"B_Nms_rad": 2, "J_velocity_mm2_s2": 3, "J_joints_deg2": 4})}
    fig = rp.save_figure(rp.fig_calibration(result.curves, {"joint series": result.B, "paper objective":
                                                            result.B_paper_objective}, truth), folder, "fig_objective")
    rp.write_page(folder, "calibration.html.j2", "calibration", title="Joint damping calibration",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), n_tests=len(result.tests), tables=tables,
                  figures=[(fig, "J(B) of both objectives, each divided by its largest grid value")],
                  notes=list(result.notes) + [f"regenerated reports: {r}" for r in result.reports])


def summary(result: CalibrationResult) -> str:
    from pipeline.common.console import fmt, table

    return table(["estimate", "grid", "refined", "std. uncertainty"],
                 [["joint series after t_r (calibrated B)", fmt(result.B_grid_joints, 2), fmt(result.B, 4),
                   fmt(result.B_unc, 3)],
                  ["ejection velocity (paper Eq. 43)", fmt(result.B_paper_objective and result.B_grid_paper, 2),
                   fmt(result.B_paper_objective, 4), "(poorly determined: see the objective's profile)"],
                  ["paper's B_s (reference)", "5.40", "-", "-"]],
                 title=f"pipeline calibrate: joint damping B (N m s/rad), {len(result.tests)} tests") + \
        f"\ncalibrated model: {result.calibrated_model}\nfolder: {result.folder}"
