"""One test's report and a campaign's, composed from typed results: the tables, the figures,
the pictures, the pages and the record files, into a folder the caller made."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import report as rp
from pipeline.errors import PipelineError
from pipeline.model import uncertainty as unc
from pipeline.validation import validate
from pipeline.workflow.job import Test
from pipeline.workflow.provenance import provenance
from pipeline.workflow.stages import Modelled, predict_orbit

__all__ = ["TestResult", "annotated_frame", "contact_sheet", "model_series", "quality_lines", "summary_rows",
           "tracking_quality", "verdict", "vv_quantities", "write_campaign", "write_test_report"]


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
    seconds: dict = None  # wall time (s) per stage: track, model, uncertainty, report


def quality_lines(findings) -> list[dict]:
    """The data-quality box's rows: severity, code, message, frames."""
    return [{"severity": f.severity, "code": f.code, "message": f.message,
             "frames": "-" if f.frames is None else f"{f.frames[0]}..{f.frames[1]}"} for f in findings]


def verdict(table_iv: pd.DataFrame, findings) -> str:
    """One line: whether the test agrees with the theory within the uncertainty (the V&V 20
    validation uncertainty where the input uncertainty was propagated, else the stand-in, said
    so), and what in the data bears on that."""
    within = all(bool(x) for x in table_iv["within_uncertainty"])
    degraded = [f for f in findings if f.severity == "degraded"]
    warned = [f for f in findings if f.severity == "warning"]
    text = "theory against test: " + ("within uncertainty (k=2)" if within else "NOT within uncertainty (k=2)")
    if "basis" in table_iv and not (table_iv["basis"] == "ASME V&V 20").all():
        text += " [stand-in u_theory = |theory - simulation|: the input uncertainty was not propagated]"
    if degraded:
        text += f", but data were lost or invented ({', '.join(sorted({f.code for f in degraded}))}): " \
                "the comparison rests on degraded data"
    elif warned:
        text += f", with warnings ({', '.join(sorted({f.code for f in warned}))})"
    return text


def vv_quantities(study, measured: dict) -> list[str]:
    """The characteristics the V&V comparison takes: those defined alike for the test and the
    model. The separation ones and the flight's centre-of-mass speed always; the stable-instant
    ones and the spin (angular momentum over the locked inertia *at the stable configuration*)
    only where the clip reached the stable instant: before it, the test's spin is taken at the
    clip's last configuration, a different quantity. B, poorly seen at separation, shows in the
    stable-instant ones."""
    stable_seen = measured.get("stable_time_s") is not None
    late = ("stable_time", "_change_at_stable", "angular_velocity")
    return [q.name for q in study.numerical.quantities if stable_seen or not any(k in q.name for k in late)]


#: the predictions whose sensitivity the report draws
SENSITIVITY_SHOWN = ("ejection_time", "ejection_velocity", "joint2_change_at_separation", "joint4_change_at_separation")


def _uncertainty_tables(vv: pd.DataFrame, study, inputs) -> dict:
    """Table IV in V&V 20 form, the predictions' uncertainty, the sensitivity, the inputs."""
    mc = study.monte_carlo
    out = {"table_iv_vv20": rp.Table("table_iv_vv20", "Table IV in ASME V&V 20 form: comparison error E = S - D, "
                                     "validation uncertainty u_val, the model error's interval E -+ k u_val", vv, {},
                                     f"u_input by Monte Carlo (JCGM 101; {mc.n} samples, {mc.settings.method} seed "
                                     f"{mc.settings.seed}, " + ("adaptive stop: stable to 2 significant digits"
                                                                if mc.settings.samples is None and mc.converged else
                                                                "fixed count" if mc.settings.samples is not None else
                                                                "NOT converged to 2 digits at the sample limit")
                                     + "); u_num from a solver-tolerance study; u_D the tracker's standard "
                                     "uncertainty."),
           "prediction_uncertainty": rp.Table("prediction_uncertainty", "Predictions with their input uncertainty",
                                              unc.prediction_table(study)),
           "inputs": rp.Table("inputs", "Parameter uncertainties propagated, by group, with the assumptions "
                              "behind them (every parameter: inputs_full.csv)", inputs_summary(inputs)),
           "inputs_full": rp.Table("inputs_full", "Every parameter propagated", _shareable(unc.input_table(inputs)))}
    if study.sensitivity is not None:
        full = study.sensitivity.table()
        out["sensitivity_full"] = rp.Table("sensitivity_full", "Sensitivity of every prediction to every parameter",
                                           full)
        out["sensitivity"] = rp.Table("sensitivity", "What drives each prediction: the three parameter groups with "
                                      "the largest share of its input variance (every parameter: sensitivity_full.csv)",
                                      top_groups(full), {"share": 3})
    return out


def _shareable(table: pd.DataFrame) -> pd.DataFrame:
    """The inputs table with its ``source`` as file name and key (no path of this machine)."""
    out = table.copy()
    out["source"] = [Path(str(v).split(": ", 1)[0]).name + (": " + str(v).split(": ", 1)[1] if ": " in str(v) else "")
                     for v in out["source"]]
    return out


def inputs_summary(inputs) -> pd.DataFrame:
    """The propagated parameters by group (edge units): group, parameters, unit, u (the range
    over the group's parameters), distribution, assumption."""
    t = _shareable(unc.input_table(inputs))
    t = t[t["u"] > 0]
    rows = []
    for group, g in t.groupby("group", sort=False):
        lo, hi = float(g["u"].min()), float(g["u"].max())
        rows.append({"group": group, "parameters": len(g), "unit": ", ".join(dict.fromkeys(g["unit"])),
                     "u": f"{lo:.3g}" if lo == hi else f"{lo:.3g}-{hi:.3g}",
                     "distribution": ", ".join(dict.fromkeys(g["distribution"])),
                     "assumption": " / ".join(dict.fromkeys(g["assumption"]))})
    return pd.DataFrame(rows)


def top_groups(sensitivity: pd.DataFrame, n: int = 3, shown=None) -> pd.DataFrame:
    """The ``n`` parameter groups with the largest variance share per model and prediction
    (the predictions SENSITIVITY_SHOWN by default): model, quantity, group, share."""
    shown = SENSITIVITY_SHOWN if shown is None else shown
    keep = sensitivity[sensitivity["quantity"].str.replace(r"_(s|mm_s|deg|deg_s)$", "", regex=True).isin(shown)]
    g = keep.groupby(["model", "quantity", "group"], sort=False)["share"].sum().reset_index()
    g = g.sort_values(["model", "quantity", "share"], ascending=[True, True, False], kind="stable")
    return g.groupby(["model", "quantity"], sort=False).head(n).reset_index(drop=True)


def write_test_report(test: Test, tr, m: Modelled, folder: Path, *, argv=None, progress=True,
                      notes: tuple[str, ...] = (), study=None, inputs=None, orbit_u=None) -> TestResult:
    """Everything of one test's report into ``folder`` (tables, figures, HTML, PDF, JSON,
    the track record). ``study``/``inputs``: the input-uncertainty study of the prediction
    (:func:`pipeline.workflow.stages.propagate`) and its inputs, for Table IV in V&V 20 form;
    ``orbit_u`` the orbit prediction's input uncertainty (:func:`~pipeline.workflow.stages.orbit_uncertainty`)."""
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
    vv, vv_verdict = (None, None) if study is None else validate(study, meas, names=vv_quantities(study, meas))
    table_iv = rp.table_iv(pred, meas, vv=vv)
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
                             table_iv, {}, (rp.VV20_NOTE if vv is not None else rp.THEORY_UNCERTAINTY)
                             + ". Velocity error in percent of the theory, angle errors in degrees, as the paper."),
    }
    budget = rp.velocity_budget_table(meas)
    if budget is not None:
        tables["velocity_budget"] = rp.Table("velocity_budget", "What the test's ejection velocity uncertainty is made of",
                                             budget, {"u_mm_s": 3, "share_pct": 1})
    if vv is not None:
        tables.update(_uncertainty_tables(vv, study, inputs))
    if tr.findings:
        tables["data_quality"] = rp.Table("data_quality", "Data quality: what the tracker noticed",
                                          pd.DataFrame(quality_lines(tr.findings)))
    orbit, orbit_note = predict_orbit(test, m)
    if orbit is not None:
        tables["orbit"] = rp.Table("orbit", "Prediction for orbit: the flight arm (air-float supports removed) at the "
                                   "tested attitude, with this report's joint damping B", rp.orbit_table(orbit, orbit_u),
                                   {}, orbit_note + ("" if orbit_u is None else
                                                     f" u_theory, u_simulation: the test's input uncertainty "
                                                     f"propagated by Monte Carlo ({orbit_u['samples']} samples, "
                                                     f"{orbit_u['failed']} failed; the u are good to about 10 %)."))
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
    note_list = list(notes) + ([orbit_note] if orbit is None else [])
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
    if study is not None and study.sensitivity is not None:
        shown = [q.name for q in study.numerical.quantities if q.name in SENSITIVITY_SHOWN]
        figures.append((rp.save_figure(unc.sensitivity_figure(study.sensitivity.table(), value="share",
                                                              quantities_shown=shown), folder, "fig_sensitivity"),
                        "What drives each prediction: share of the input variance by parameter group "
                        "(first-order sensitivity coefficients)"))
    rp.write_page(folder, "report.html.j2", "report", title=f"Ejection test {test.stem} ({label})",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), tables=tables, figures=figures, notes=note_list,
                  quality=quality_lines(tr.findings), verdict=verdict(table_iv, tr.findings),
                  vv_verdict=vv_verdict.splitlines() if vv_verdict else [])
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
