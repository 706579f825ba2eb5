"""``pipeline run VIDEO...``: track -> model -> comparison -> report, one folder per test.

Each test's report goes to ``<out>/<video stem>/`` (``out`` defaults to ``reports/`` in the
working directory). Several videos also give a campaign report ``<out>/campaign-<timestamp>/``.
Every test stands alone: a test whose input is bad or whose run fails is listed with its
one-line reason, the others run, and the exit code says so. A report is written into a
temporary folder beside its target and renamed into place only when complete; an existing
report folder is replaced only with ``force`` (or left as it is with ``skip_existing``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import report as rp
from pipeline.errors import InputError, PipelineError
from pipeline.model.data import Attitude
from pipeline.workflow.atomic import atomic_folder, check_writable
from pipeline.workflow.job import SIDECAR_HELP, Test, clip_of, make_test, stem_of
from pipeline.workflow.provenance import provenance

__all__ = ["Failure", "Modelled", "RunOutcome", "TestResult", "model_series", "prepare", "run", "run_model",
           "run_track", "track_record", "write_test_report"]

DEFAULT_OUT = Path("reports")


# --------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True)
class Failure:
    """A test that could not be reported: its footage and the one-line reason."""

    video: Path
    reason: str


def prepare(videos, *, out=None, force=False, fps=None, model=None, skip_existing=False,
            check_target=True) -> tuple[list[Test], list[Failure], list[Path]]:
    """Resolve every test before any work: (tests to run, failures, existing reports skipped).
    A bad input fails its own test only; two videos sharing a report folder is a caller's
    mistake and raises."""
    out = Path(out) if out is not None else DEFAULT_OUT
    if not videos:
        raise PipelineError("no video given")
    tests, failures, skipped, seen = [], [], [], {}
    for v in videos:
        video = Path(v)
        target = out / stem_of(video)
        if target in seen:
            raise InputError(video, "", f"same report folder {target} as {seen[target]}; rename one")
        seen[target] = video
        if skip_existing and (target / "report.html").exists():
            skipped.append(target)
            continue
        try:
            if check_target:
                check_writable(target, force)
            tests.append(make_test(video, out=out, fps=fps, model=model))
        except PipelineError as exc:
            failures.append(Failure(video, str(exc)))
    return tests, failures, skipped


# --------------------------------------------------------------------------------------------
# stages


def run_track(test: Test, progress: bool):
    """The track stage on ``test`` (its frame source, rig and arm model): a TrackResult."""
    from pipeline import track as tr

    result = tr.track(test.source, clip_of(test), progress=progress)
    return result


@dataclass(frozen=True)
class Modelled:
    """The model stage's output: the Prediction, its JSON form, the arm and model used."""

    prediction: object
    json: dict
    arm: object
    am: object


def run_model(test: Test, measured: dict, damping: float | None = None) -> Modelled:
    """Theory and simulation at the test's attitude with the test's arm model (``damping``
    replaces the model file's B); without a sidecar attitude, at the attitude the tracker
    measured at rest."""
    from pipeline.model import dynamics
    from pipeline.model.predict import predict

    arm, am = test.arm, test.am
    if damping is not None:
        arm = arm.with_damping(damping)
        am = dynamics.build(arm)
    att = test.attitude
    if att is None:
        meas = measured.get("attitude_from_frames_deg")
        if not isinstance(meas, list) or len(meas) != arm.n_joints:
            raise InputError(test.video, "", "no sidecar attitude and the tracker measured no full attitude; "
                             + SIDECAR_HELP.format(toml=test.video.with_suffix(".toml").name))
        att = Attitude(None, tuple(math.radians(v) for v in meas))
    pred = predict(am, att)
    return Modelled(pred, pred.to_json(), arm, am)


def model_series(m: Modelled, times: np.ndarray) -> pd.DataFrame:
    """Theory and simulation time series (tidy, SI): t_s, source, base_velocity_m_s,
    joint<j>_change_rad, base_angular_velocity_rad_s, arm_angular_velocity_rad_s."""
    from pipeline.model import dynamics
    from pipeline.model.dynamics import IYAW, IZ

    pred, am = m.prediction, m.am
    q0 = np.asarray(pred.attitude.q)
    s = pred.simulation.sample(times)
    sim = {"t_s": times, "source": "simulation", "base_velocity_m_s": s.v[:, IZ],
           "base_angular_velocity_rad_s": s.v[:, IYAW]}
    for j in am.arm.plane_joints:
        sim[f"joint{j}_change_rad"] = s.q[:, am.joint_index(j)] - q0[j - 1]
    data = am.model.createData()
    omega = []
    for qi, vi in zip(s.q, s.v):
        c = dynamics.centroidal(am, qi, vi, data)
        omega.append(c.angular_momentum / c.inertia)
    sim["arm_angular_velocity_rad_s"] = np.where(times >= pred.simulation.separation_time, omega, np.nan)
    v, q = pred.theory.sample(times)
    th = {"t_s": times, "source": "theory", "base_velocity_m_s": v, "base_angular_velocity_rad_s": np.nan}
    for k, j in enumerate(pred.theory.plane_joints):
        th[f"joint{j}_change_rad"] = q[:, k] - q0[j - 1]
    ch = pred.theory.characteristics
    th["arm_angular_velocity_rad_s"] = np.where(times >= ch.ejection_time, ch.angular_velocity, np.nan)
    return pd.concat([pd.DataFrame(sim), pd.DataFrame(th)], ignore_index=True)




def predict_orbit(test: Test, m: Modelled) -> tuple[dict | None, str]:
    """The space-state prediction at the tested attitude with the arm and damping the report
    used (the flight file's supports removed): (its JSON form or None, a note)."""
    from pipeline.model import space
    from pipeline.model.flight import DEFAULT_FLIGHT, load_flight

    try:
        flight = load_flight(DEFAULT_FLIGHT, arm=m.arm)
        pred = space.predict_orbit(m.prediction.attitude, flight)
    except PipelineError as exc:
        return None, f"prediction for orbit unavailable: {exc}"
    return pred.to_json(), (f"Supports of {Path(flight.source).name} removed ({pred.support_mass:.1f} kg); no "
                            "physically plausible support set reproduces the paper's Space column "
                            "(tools/fit_supports.py), so these are estimates. Theory: the paper's Section 2.3 "
                            "with the configuration frozen after separation; simulation: pinocchio free flyer.")


def tracking_quality(tracks: pd.DataFrame) -> pd.DataFrame:
    """t_s, body, markers_seen, residual_mm per frame and group, from the SI tracks table."""
    return pd.DataFrame({"t_s": tracks["t_s"], "body": tracks["body"], "markers_seen": tracks["markers"],
                         "residual_mm": tracks["residual_m"] * 1e3})


def annotated_frame(test: Test, result, t: float | None) -> tuple[np.ndarray | None, str]:
    """The kept frame nearest ``t`` (s; the measured separation) with the tracked poses drawn:
    (RGB image or None, caption or the reason it is missing)."""
    from pipeline.report.frame import annotate, nearest_frame

    target = t if t is not None and math.isfinite(t) else float(result.tracks["t_s"].median())
    frame = nearest_frame(result.frames or {}, result.tracks, target)
    if frame is None:
        return None, "annotated frame unavailable: no frame was kept while tracking (a reopened record)"
    return annotate(result.frames[frame], frame, result.tracks, test.layout, test.camera, test.arm.esd.compression)


def contact_sheet(result) -> tuple[np.ndarray | None, str]:
    """Rest, push start, separation and end, annotated by the track stage's overlay: (RGB
    sheet or None, caption or the reason it is missing)."""
    import cv2

    from pipeline.track.overlay import contact_sheet as sheet

    if not result.frames or getattr(result, "markers", None) is None:
        return None, "contact sheet unavailable: no frames were kept while tracking (a reopened record)"
    try:
        bgr = sheet(result.frames, result)
    except PipelineError as exc:
        return None, f"contact sheet unavailable: {exc}"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), ("Contact sheet: rest, push start, separation and end, with the "
                                                   "detected markers (green), the fitted body frames (red u, blue w), "
                                                   "the chain (yellow) and the times")


# --------------------------------------------------------------------------------------------
# one test's report


@dataclass(frozen=True)
class TestResult:
    """One test's outcome (for the summary, the campaign, the calibration)."""

    test: Test
    folder: Path
    attitude: str
    prediction: dict
    measured: dict
    table_iv: pd.DataFrame
    findings: tuple
    seconds: dict = None  # wall time (s) per stage: track, model, report


def quality_lines(findings) -> list[dict]:
    """The data-quality box's rows: severity, code, message, frames."""
    return [{"severity": f.severity, "code": f.code, "message": f.message,
             "frames": "-" if f.frames is None else f"{f.frames[0]}..{f.frames[1]}"} for f in findings]


def verdict(table_iv: pd.DataFrame, findings) -> str:
    """One line: whether the test agrees with the theory within the combined uncertainty,
    and what in the data bears on that."""
    within = all(bool(x) for x in table_iv["within_uncertainty"])
    degraded = [f for f in findings if f.severity == "degraded"]
    warned = [f for f in findings if f.severity == "warning"]
    text = "within uncertainty (k=2)" if within else "NOT within uncertainty (k=2)"
    if degraded:
        text += f", but data were lost or invented ({', '.join(sorted({f.code for f in degraded}))}): " \
                "the comparison rests on degraded data"
    elif warned:
        text += f", with warnings ({', '.join(sorted({f.code for f in warned}))})"
    return text


def write_test_report(test: Test, tr, m: Modelled, folder: Path, *, argv=None, progress=True,
                      notes: tuple[str, ...] = ()) -> TestResult:
    """Everything of one test's report into ``folder`` (tables, figures, HTML, PDF, JSON,
    the track record)."""
    import json

    from tqdm import tqdm

    from pipeline.track.record import write_record

    bar = tqdm(total=5, desc=f"{test.stem}: report", disable=not progress, leave=False)
    pred, meas = m.json, tr.measured
    label = test.label
    sc = test.sidecar
    meta = {"video": test.video.name, "capture rate (frames/s)": test.fps,
            "frames (sidecar)": sc.frames if sc is not None and sc.frames else "-",
            "frames (decoded)": tr.n_frames,
            "layout": Path(test.layout.source).name, "camera": Path(test.camera.source).name,
            "model file": test.model_path.name, "attitude": label,
            "joints_deg (model input)": ", ".join(f"{v:g}" for v in pred["joints_deg"]),
            "joint damping B (N m s/rad)": m.arm.friction.damping}
    table_iv = rp.table_iv(pred, meas)
    tables = {
        "metadata": rp.Table("metadata", "Test metadata", rp.metadata_table(meta)),
        "attitude": rp.Table("attitude", "Initial attitude: sidecar (model input) and measured from the first frames",
                             rp.attitude_table(pred["joints_deg"], rp.measured_attitude_deg(meas)),
                             {"sidecar_deg": 3, "measured_deg": 3, "difference_deg": 3}),
        "effective_masses": rp.Table("effective_masses", "Effective mass along the rail", rp.mass_table(pred),
                                     {"effective_mass_kg": 2},
                                     "The paper's Table III column 'Joint 4 free' is read as joint 4 locked "
                                     "(joints 2 and 6 free): with only joint 4 free the mass cannot fall below "
                                     "69.8 kg, while the paper's values reach 53 kg."),
        "table_iii": rp.Table("table_iii", "Ejection characteristics, theory and simulation (Table III style)",
                              rp.table_iii(pred, label), {}, "paper_* columns: the paper's Table III (reference); "
                              "the paper's attitudes are not stated, ours were fitted to its effective masses; "
                              "the paper gives one angular velocity per attitude, shown as paper_simulation."),
        "table_iv": rp.Table("table_iv", "Theory against test at the zero-force separation instant (Table IV style)",
                             table_iv, {}, rp.THEORY_UNCERTAINTY + ". Velocity error in percent "
                             "of the theory, angle errors in degrees, as the paper."),
    }
    if tr.findings:
        tables["data_quality"] = rp.Table("data_quality", "Data quality: what the tracker noticed",
                                          pd.DataFrame(quality_lines(tr.findings)))
    orbit, orbit_note = predict_orbit(test, m)
    if orbit is not None:
        tables["orbit"] = rp.Table("orbit", "Prediction for orbit: the flight arm (air-float supports removed) at the "
                                   "tested attitude, with this report's joint damping B", rp.orbit_table(orbit), {},
                                   orbit_note)
    else:
        note_list_orbit = orbit_note
    piv = rp.paper_iv_rows(label)
    if piv is not None:
        tables["paper_table_iv"] = rp.Table("paper_table_iv", f"The paper's Table IV for {label} (reference only)", piv)
    rp.write_tables(folder, list(tables.values()))
    bar.update()

    t_end = float(tr.signals["t_s"].max()) if len(tr.signals) else 1.0
    times = np.linspace(0.0, max(t_end, 1.2 * pred["simulation"]["ejection_time_s"]), 600)
    series = model_series(m, times)
    test_series = tr.signals[["t_s", "base_velocity_m_s"] + [c for c in tr.signals.columns if c.endswith("_change_rad")]]
    series = pd.concat([series, test_series.assign(source="test")], ignore_index=True)
    series.to_csv(folder / "series.csv", index=False)
    t_r = pred["simulation"]["ejection_time_s"]
    figures = [(rp.save_figure(rp.fig_base_velocity(series, t_r), folder, "fig_base_velocity"),
                "Base velocity along the rail: theory, simulation, test (cf. paper Fig. 8)"),
               (rp.save_figure(rp.fig_joints(series, t_r), folder, "fig_joints"),
                "Joint 2 and 4 angle changes (cf. paper Fig. 10)"),
               (rp.save_figure(rp.fig_angular_velocity(series, t_r), folder, "fig_angular_velocity"),
                "Angular velocity of the arm about the table normal (cf. paper Fig. 9)")]
    quality = tracking_quality(tr.tracks)
    quality.to_csv(folder / "tracking_quality.csv", index=False)
    figures.append((rp.save_figure(rp.fig_tracking_quality(quality), folder, "fig_tracking_quality"),
                    "Tracking quality: markers seen per body and fit residual"))
    bar.update()
    note_list = list(notes)
    if orbit is None:
        note_list.append(note_list_orbit)
    image, caption = annotated_frame(test, tr, meas.get("ejection_time_s"))
    if image is not None:
        figures.append((rp.save_image(image, folder, "fig_frame"), "Annotated frame " + caption))
    else:
        note_list.append(caption)
    sheet, caption = contact_sheet(tr)
    if sheet is not None:
        figures.append((rp.save_image(sheet, folder, "fig_contact_sheet"), caption))
    else:
        note_list.append(caption)
    bar.update()
    rp.write_page(folder, "report.html.j2", "report", title=f"Ejection test {test.stem} ({label})",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), tables=tables, figures=figures, notes=note_list,
                  quality=quality_lines(tr.findings), verdict=verdict(table_iv, tr.findings))
    bar.update()
    write_record(folder, tr)
    (folder / "theory.json").write_text(json.dumps(pred, indent=2))
    base = Path(test.sidecar.source).parent if test.sidecar is not None else None
    prov = provenance(test.files, base, m.arm, m.prediction.attitude, argv,
                      {"theory_uncertainty": rp.THEORY_UNCERTAINTY})
    (folder / "provenance.json").write_text(json.dumps(prov, indent=2))
    bar.update()
    bar.close()
    return TestResult(test, test.target, label, pred, meas, table_iv, tuple(tr.findings))


def write_campaign(results: list[TestResult], folder: Path, rel: dict[str, str], failures=()) -> None:
    tests = [{"attitude": r.attitude, "prediction": r.prediction, "measured": r.measured} for r in results]
    tables = {"campaign_table_iv": rp.Table("campaign_table_iv", "Theory against test across attitudes "
                                            "(Table IV style; repeated trials: mean and sample standard deviation)",
                                            rp.campaign_table_iv(tests), {}, rp.THEORY_UNCERTAINTY + "; for repeated "
                                            "trials u_test of the mean combines the trials' u_test and their spread."),
              "campaign_table_iii": rp.Table("campaign_table_iii", "Theory and simulation per attitude beside the "
                                             "paper's Table III (reference)", rp.campaign_table_iii(tests))}
    rp.write_tables(folder, list(tables.values()))
    rp.write_page(folder, "campaign.html.j2", "campaign", title="Ejection test campaign",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), n_tests=len(results), tables=tables,
                  reports=[{"name": r.test.stem, "href": rel[r.test.stem], "verdict": verdict(r.table_iv, r.findings)}
                           for r in results],
                  failures=[{"video": f.video.name, "reason": f.reason} for f in failures],
                  notes=["The paper's Table IV joint 4 value for attitude 4 is +1.63 (theory); its Table III "
                         "gives -1.63: one is a sign typo."])


def summary_rows(results: list[TestResult]) -> str:
    from pipeline.common.console import fmt, table

    rows = []
    for r in results:
        iv = r.table_iv.set_index("quantity")
        v = iv.loc["ejection velocity"]
        j2, j4 = iv.loc["joint 2 change at t_r"], iv.loc["joint 4 change at t_r"]
        within = "yes" if all(bool(x) for x in r.table_iv["within_uncertainty"]) else "no"
        if any(f.severity == "degraded" for f in r.findings):
            within += " (degraded data)"
        rows.append([r.test.stem, r.attitude, fmt(v["theory"], 1), fmt(v["test"], 1), fmt(v["error"], 1) + "%",
                     fmt(j2["test_minus_theory"], 2), fmt(j4["test_minus_theory"], 2), within, str(r.folder)])
    return table(["test", "attitude", "v theory mm/s", "v test", "error", "dq2 test-th deg", "dq4 test-th deg",
                  "within U (k=2)", "report"], rows, title="pipeline run: theory against test")




# --------------------------------------------------------------------------------------------
# the command


@dataclass(frozen=True)
class RunOutcome:
    """What a run did: report folders written (tests, then the campaign), the results, the
    tests that failed (with their reasons) and the existing reports skipped."""

    folders: tuple[Path, ...]
    results: tuple[TestResult, ...]
    failures: tuple[Failure, ...]
    skipped: tuple[Path, ...]

    @property
    def ok(self) -> bool:
        return not self.failures


def _warm_report() -> None:
    """Load the report's libraries (matplotlib, WeasyPrint and its fonts) while tracking runs:
    the tracker's loops run in OpenCV with the interpreter released, so this costs tracking
    little and saves the report its start-up (about 1.5 s of a 4 s report here)."""
    from pipeline.report.pages import warm_up

    warm_up()


def _one(test: Test, *, force, progress, damping, argv, tracked) -> TestResult:
    import threading

    from tqdm import tqdm

    threading.Thread(target=_warm_report, name="pipeline-warm-report", daemon=True).start()
    with atomic_folder(test.target, force) as folder:
        t0 = time.perf_counter()
        tr = tracked[str(test.video)] if tracked and str(test.video) in tracked else run_track(test, progress)
        t1 = time.perf_counter()
        mbar = tqdm(total=1, desc=f"{test.stem}: model", disable=not progress, leave=False)
        m = run_model(test, tr.measured, damping)
        mbar.update()
        mbar.close()
        t2 = time.perf_counter()
        result = write_test_report(test, tr, m, folder, argv=argv, progress=progress)
        seconds = {"track": t1 - t0, "model": t2 - t1, "report": time.perf_counter() - t2}
        return replace(result, seconds=seconds)


def run(videos, *, out=None, force=False, fps=None, progress=True, model=None, damping=None,
        argv=None, tracked: dict | None = None, campaign_name: str | None = None,
        print_summary=True, skip_existing=False) -> RunOutcome:
    """Track, model and report every video; with several, also a campaign report (listing
    any test that failed, with its reason). ``tracked`` may map a video path to a TrackResult
    already made (reused instead of tracking again)."""
    from tqdm import tqdm

    tests, failures, skipped = prepare(videos, out=out, force=force, fps=fps, model=model,
                                       skip_existing=skip_existing)
    out_root = Path(out) if out is not None else DEFAULT_OUT
    results, folders = [], []
    for test in tqdm(tests, desc="tests", disable=not progress or len(tests) < 2):
        try:
            results.append(_one(test, force=force, progress=progress, damping=damping, argv=argv, tracked=tracked))
            folders.append(test.target)
        except PipelineError as exc:
            failures.append(Failure(test.video, str(exc)))
    if len(videos) > 1 and results:
        name = campaign_name or time.strftime("campaign-%Y%m%d-%H%M%S")
        target = out_root / name
        n = 1
        while target.exists() and campaign_name is None:
            n += 1
            target = out_root / f"{name}-{n}"
        with atomic_folder(target, force) as folder:
            write_campaign(results, folder, {r.test.stem: _rel(r.folder / "report.html", target) for r in results},
                           failures)
        folders.append(target)
    outcome = RunOutcome(tuple(folders), tuple(results), tuple(failures), tuple(skipped))
    if print_summary:
        print(summary(outcome))
    return outcome


def track_record(video, *, out=None, sidecar=None, fps=None, model=None, force=False, progress=True,
                 overlay=None):
    """``pipeline track``: track one footage and write its record (tracks.csv, signals.csv,
    measured.json) atomically to ``out`` (default ``reports/<stem>.track``); an existing
    record is replaced only with ``force``. With ``overlay`` (an .mp4 path) also the footage
    annotated by the track stage (markers, body frames, chain, event times). Returns
    (folder, TrackResult)."""
    from pipeline.track.record import write_record

    folder = Path(out) if out is not None else DEFAULT_OUT / f"{stem_of(Path(video))}.track"
    check_writable(folder, force, "track record folder")
    if overlay is not None:
        _check_overlay(Path(overlay), force)
    test = make_test(video, out=folder.parent, fps=fps, model=model, sidecar=sidecar)
    with atomic_folder(folder, force) as tmp:
        result = run_track(test, progress)
        write_record(tmp, result)
        if overlay is not None:
            _write_overlay(test, result, Path(overlay), progress)
    return folder, result


def _check_overlay(path: Path, force: bool) -> None:
    if path.suffix.lower() != ".mp4":
        raise InputError(path, "--overlay", "expected an .mp4 file name")
    if path.exists() and not force:
        raise InputError(path, "--overlay", "exists; pass --force to replace it")
    check_writable(path.parent / f".{path.name}.probe", True, "overlay")


def _write_overlay(test: Test, result, path: Path, progress: bool) -> None:
    """The annotated footage, written beside ``path`` and renamed into place when complete."""
    import os
    import tempfile

    from tqdm import tqdm

    from pipeline.track.overlay import write_overlay

    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=".mp4", dir=path.parent)
    os.close(fd)
    try:
        frames = tqdm(iter(test.source), total=result.n_frames, desc="overlay", unit="frame", disable=not progress,
                      leave=False)
        write_overlay(frames, result, tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the overlay is an ordinary output
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _rel(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(path, start)


def summary(outcome: RunOutcome) -> str:
    """The terminal summary: one row per test reported, then failures and skips."""
    lines = [summary_rows(list(outcome.results))] if outcome.results else []
    lines += [f"{r.test.stem}: track {r.seconds['track']:.1f} s, model {r.seconds['model']:.1f} s, report "
              f"{r.seconds['report']:.1f} s" for r in outcome.results if r.seconds]
    lines += [f"report: {f}" for f in outcome.folders]
    lines += [f"skipped (report exists): {p}" for p in outcome.skipped]
    lines += [f"FAILED {f.video}: {f.reason}" for f in outcome.failures]
    return "\n".join(lines)
