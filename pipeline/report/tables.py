"""The test record: Table III / IV style tables, as tidy DataFrames.

Everything here is a pure function of plain data: a prediction dictionary (the ``pipeline model
--json`` contract), a measured dictionary (``measured.json``), tidy DataFrames of time series
and tracks. SI inside; the tables are the edge, so their columns carry units in their names
(``theory_mm_s``) or a ``unit`` column when one table mixes quantities.

Uncertainty of the theory (Table IV's "within" check): the paper's semi-analytic theory drops
terms a full multibody simulation keeps, so its own standard uncertainty is taken as the
theory-vs-simulation difference |theory - simulation| (a one-sigma estimate of model-form
error). The test's standard uncertainty is measured.json's ``..._unc``. A difference lies within
the combined uncertainty if |test - theory| <= k sqrt(u_test^2 + u_theory^2), k = 2.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

__all__ = ["COVERAGE_K", "MASS_SETS", "REPORT_JOINTS", "THEORY_UNCERTAINTY", "VV20_NOTE", "attitude_table",
           "campaign_table_iii", "campaign_table_iv", "mass_table", "measured_attitude_deg",
           "metadata_table", "orbit_table", "paper_iv_rows", "paper_table_iii", "paper_table_iv",
           "table_iii", "table_iv", "unc", "velocity_budget_table"]



COVERAGE_K = 2.0
REPORT_JOINTS = (2, 4)  # the joints the paper's Tables III/IV compare

VV20_NOTE = ("theory standard uncertainty u_theory = sqrt(u_num^2 + u_input^2) from the Monte Carlo input "
             "study; within means |test - theory| <= k u_val, u_val = sqrt(u_num^2 + u_input^2 + u_D^2) "
             f"(ASME V&V 20), k = {COVERAGE_K:g}")

THEORY_UNCERTAINTY = ("theory standard uncertainty u_theory = |theory - simulation| (the paper's "
                      "semi-analytic theory against the full multibody simulation, taken as the "
                      "model's own error); test standard uncertainty u_test from measured.json; "
                      f"within means |test - theory| <= k sqrt(u_test^2 + u_theory^2), k = {COVERAGE_K:g}")

MASS_SETS = (
    # key, our label, free joints, the paper's Table III column
    ("space", "space (all joints free)", "1-7", "Space"),
    ("plane", "plane (joints 2, 4, 6 free)", "2, 4, 6", "Plane"),
    ("joint4_locked", "joint 4 locked (joints 2 and 6 free, joint 4 locked)", "2, 6", "Joint 4 free"),
    ("joint4_only", "joint 4 only free (not in the paper)", "4", ""),
)


# --------------------------------------------------------------------------------------------
# inputs


def unc(measured: dict, key: str, joint: int | None = None) -> float:
    """Standard uncertainty of ``measured[key]`` (edge units): ``key + '_unc'``; NaN if absent."""
    u = measured.get(key + "_unc")
    if joint is not None and isinstance(u, dict):
        u = u.get(str(joint))
    return float(u) if isinstance(u, (int, float)) and not isinstance(u, bool) else math.nan


#: The lines of measured.json's ``ejection_velocity_mm_s_budget``, in the report's words.
_BUDGET_LINES = {
    "fit": "noise of the crossing fit (its residuals' scatter; in lossy video at least their keyframe intervals')",
    "codec": "offset of a lossy video's predicted frames from its keyframes",
    "window": "change of the value when the fit's window is widened by half",
    "tension": "disagreement of the travel with the model's acceleration jump at separation (the fits' "
               "difference with and without the model, weighted by how far they disagree)",
    "slow": "the tracker's slow error (the base's wander across the rail during the push, which the rail holds "
            "still), as it acts on the velocity's window",
    "stick": "where a joint sticks within the fit's window, the travel's kink there (fitted with the model's "
             "jump): change of the value when the stick's measured instant moves by its uncertainty",
    "unconfirmed": "captures that may have been lost unseen inside the fit's window",
    "timing": "the time-base decision's own spread at the places it examined inside the fit's window (an "
              "undecided lost capture or repeat)",
    "shake": "change of the value with the camera shake taken the other way (per frame or held)",
    "camera_file": "the camera file's stated uncertainty (calibration covariance, located centre) through the "
                   "travel's scale over the fit's window",
}


def velocity_budget_table(measured: dict) -> pd.DataFrame | None:
    """What the ejection velocity's standard uncertainty is made of: one row per line of
    measured.json's ``ejection_velocity_mm_s_budget`` (component, what it is, u_mm_s, share of
    the variance in percent) and the root sum square; None for a record without a budget."""
    budget = measured.get("ejection_velocity_mm_s_budget")
    if not budget:
        return None
    total2 = sum(float(u) ** 2 for u in budget.values())
    rows = [{"component": k, "what": _BUDGET_LINES.get(k, k), "u_mm_s": float(u),
             "share_pct": 100.0 * float(u) ** 2 / total2 if total2 > 0 else 0.0} for k, u in budget.items()]
    rows.append({"component": "total", "what": "root sum square (the u(v) of Table IV's test)",
                 "u_mm_s": math.sqrt(total2), "share_pct": 100.0 if total2 > 0 else 0.0})
    return pd.DataFrame(rows)


def measured_attitude_deg(measured: dict) -> dict[int, float]:
    """The attitude the tracker measured from the frames at rest: joint -> q (deg), from
    measured.json's ``attitude_from_frames_deg`` (all joints, in order)."""
    return {i + 1: float(v) for i, v in enumerate(measured.get("attitude_from_frames_deg") or []) if v is not None}


def paper_table_iv() -> dict:
    from pipeline.report import paper

    return paper.table_iv()


def paper_table_iii() -> dict:
    from pipeline.report import paper

    return paper.table_iii()


# --------------------------------------------------------------------------------------------
# tables (tidy DataFrames, edge units in the names)


def metadata_table(meta: dict) -> pd.DataFrame:
    return pd.DataFrame({"field": list(meta), "value": [str(v) for v in meta.values()]})


def attitude_table(commanded_deg: list[float], measured_deg: dict[int, float]) -> pd.DataFrame:
    """Joint angles from the sidecar beside those measured from the first frames."""
    rows = []
    for j, q in enumerate(commanded_deg, start=1):
        m = measured_deg.get(j, math.nan)
        d = (m - q + 180.0) % 360.0 - 180.0  # angles: -180 and 180 are the same attitude
        rows.append({"joint": j, "sidecar_deg": q, "measured_deg": m, "difference_deg": d})
    return pd.DataFrame(rows)


def mass_table(pred: dict, paper: dict | None = None) -> pd.DataFrame:
    rows = []
    for key, label, free, column in MASS_SETS:
        rows.append({"set": label, "free_joints": free, "paper_column": column,
                     "effective_mass_kg": pred["effective_mass_kg"][key]})
    return pd.DataFrame(rows)


def _characteristic_rows(th: dict, si: dict) -> list[tuple[str, str, str, float, float]]:
    """(key, label, unit, theory, simulation) in Table III order."""
    rows = [("t", "ejection time t_r", "s", th["ejection_time_s"], si["ejection_time_s"]),
            ("v", "ejection velocity", "mm/s", th["ejection_velocity_mm_s"], si["ejection_velocity_mm_s"]),
            ("w", "angular velocity", "deg/s", th["angular_velocity_deg_s"], si["angular_velocity_deg_s"])]
    for j in REPORT_JOINTS:
        rows.append((f"j{j}", f"joint {j} change at t_r", "deg",
                     _get(th["joint_change_at_separation_deg"], j), _get(si["joint_change_at_separation_deg"], j)))
    rows += [("ts", "stable instant t_s", "s", _num(th.get("stable_time_s")), _num(si.get("stable_time_s"))),
             ("vs", "stable velocity", "mm/s", _num(th.get("stable_velocity_mm_s")), _num(si.get("stable_velocity_mm_s")))]
    return rows


def table_iii(pred: dict, attitude: str | None = None) -> pd.DataFrame:
    """Table III style: theory and simulation, their difference, and (where the attitude is one
    of the paper's) the paper's theory and simulation as labelled references."""
    paper = paper_table_iii().get(attitude or "")
    out = []
    for key, label, u, t, s in _characteristic_rows(pred["theory"], pred["simulation"]):
        row = {"quantity": label, "unit": u, "theory": t, "simulation": s, "simulation_minus_theory": s - t}
        ref = paper.get(key) if paper else None
        if isinstance(ref, tuple):
            pt, ps = ref  # the paper's Table III holds (theory, simulation)
        elif isinstance(ref, (int, float)):
            pt, ps = math.nan, ref  # the paper gives one angular velocity; shown as its simulation
        else:
            pt = ps = math.nan
        row.update({"paper_theory": pt, "paper_simulation": ps,
                    "theory_minus_paper": t - pt, "simulation_minus_paper": s - ps})
        out.append(row)
    return pd.DataFrame(out)


def table_iv(pred: dict, measured: dict, k: float = COVERAGE_K, vv: pd.DataFrame | None = None) -> pd.DataFrame:
    """Table IV style: theory / test / error for the ejection velocity (error in percent of the
    theory, as the paper) and the joint 2 and 4 changes (error in degrees), with the check
    whether the difference lies within the uncertainty. With ``vv`` (the V&V 20 table of
    :func:`pipeline.validation.validation_table`) the uncertainty is the theory's validation
    uncertainty u_val (``basis`` "ASME V&V 20"); without it the stand-in u_theory =
    |theory - simulation| combined with u_test (``basis`` says so)."""
    th, si = pred["theory"], pred["simulation"]
    items = [("ejection velocity", "mm/s", "ejection_velocity_mm_s", th["ejection_velocity_mm_s"],
              si["ejection_velocity_mm_s"], measured["ejection_velocity_mm_s"], unc(measured, "ejection_velocity_mm_s"))]
    for j in REPORT_JOINTS:
        items.append((f"joint {j} change at t_r", "deg", f"joint{j}_change_at_separation_deg",
                      _get(th["joint_change_at_separation_deg"], j), _get(si["joint_change_at_separation_deg"], j),
                      _get(measured["joint_change_at_separation_deg"], j),
                      unc(measured, "joint_change_at_separation_deg", j)))
    theory_vv = {} if vv is None else {r.quantity: r for r in vv[vv["model"] == "theory"].itertuples()}
    rows = []
    for label, u, key, t, s, m, um in items:
        diff = m - t
        r = theory_vv.get(key)
        if r is not None:
            u_th, U, basis = math.hypot(r.u_num, r.u_input), k * r.u_val, "ASME V&V 20"
            within = not bool(r.disagrees)
        else:
            u_th = abs(t - s)
            U = k * math.hypot(um, u_th)
            basis = "stand-in: u_theory = |theory - simulation|"
            within = bool(abs(diff) <= U) if math.isfinite(U) else None
        if u == "mm/s":
            err, err_unit = 100.0 * abs(diff) / abs(t), "%"
        else:
            err, err_unit = abs(diff), "deg"
        rows.append({"quantity": label, "unit": u, "theory": t, "test": m, "test_minus_theory": diff,
                     "error": err, "error_unit": err_unit, "u_test": um, "u_theory": u_th,
                     "U_combined_k2": U, "within_uncertainty": within, "basis": basis})
    return pd.DataFrame(rows)


def paper_iv_rows(attitude: str | None) -> pd.DataFrame | None:
    """The paper's Table IV column for ``attitude`` (reference only), or None."""
    ref = paper_table_iv().get(attitude or "")
    if not ref:
        return None
    rows = []
    for key, label in (("ejection_velocity_mm_s", "ejection velocity"), ("joint2_change_deg", "joint 2 change at t_r"),
                       ("joint4_change_deg", "joint 4 change at t_r")):
        r = ref[key]
        rows.append({"quantity": label, "paper_theory": r["theory"], "paper_test": r["test"],
                     "paper_test_minus_theory": r["test"] - r["theory"], "note": r.get("note", "")})
    return pd.DataFrame(rows)


def campaign_table_iv(tests: list[dict]) -> pd.DataFrame:
    """Table IV across attitudes: ``tests`` are {"attitude", "prediction", "measured"}; repeated
    trials of one attitude give the mean and spread (sample standard deviation) of the test
    values, and the paper's values beside ours as labelled references."""
    paper = paper_table_iv()
    groups: dict[str, list[dict]] = {}
    for t in tests:
        groups.setdefault(t["attitude"], []).append(t)
    rows = []
    for name, trials in groups.items():
        pred = trials[0]["prediction"]
        quantities = [("ejection velocity", "mm/s", "ejection_velocity_mm_s", None),
                      ("joint 2 change at t_r", "deg", "joint_change_at_separation_deg", 2),
                      ("joint 4 change at t_r", "deg", "joint_change_at_separation_deg", 4)]
        pkeys = ("ejection_velocity_mm_s", "joint2_change_deg", "joint4_change_deg")
        for (label, u, key, j), pkey in zip(quantities, pkeys):
            get = (lambda d: d[key]) if j is None else (lambda d: _get(d[key], j))
            theory = get(pred["theory"])
            sim = get(pred["simulation"])
            values = np.array([get(t["measured"]) for t in trials], float)
            mean = float(values.mean())
            spread = float(values.std(ddof=1)) if len(values) > 1 else math.nan
            u_mean = math.sqrt(np.nanmean([(unc(t["measured"], key, j)) ** 2 for t in trials]) / len(values)
                               + (spread ** 2 / len(values) if len(values) > 1 else 0.0))
            U = COVERAGE_K * math.hypot(u_mean, abs(theory - sim))
            err = 100 * abs(mean - theory) / abs(theory) if j is None else abs(mean - theory)
            ref = paper.get(name, {}).get(pkey)
            rows.append({"attitude": name, "quantity": label, "unit": u, "trials": len(values),
                         "theory": theory, "test_mean": mean, "test_spread_sd": spread,
                         "error": err, "error_unit": "%" if j is None else "deg",
                         "U_combined_k2": U, "within_uncertainty": bool(abs(mean - theory) <= U) if math.isfinite(U) else None,
                         "paper_theory": ref["theory"] if ref else math.nan,
                         "paper_test": ref["test"] if ref else math.nan,
                         "theory_minus_paper_theory": theory - ref["theory"] if ref else math.nan,
                         "test_minus_paper_test": mean - ref["test"] if ref else math.nan})
    return pd.DataFrame(rows)


def campaign_table_iii(tests: list[dict]) -> pd.DataFrame:
    """Our Table III per attitude beside the paper's (reference) values."""
    seen, frames = set(), []
    for t in tests:
        if t["attitude"] in seen:
            continue
        seen.add(t["attitude"])
        df = table_iii(t["prediction"], t["attitude"])
        df.insert(0, "attitude", t["attitude"])
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


def _get(d: dict, j: int) -> float:
    v = d.get(str(j), d.get(j)) if d else None
    return math.nan if v is None else float(v)


def _num(v) -> float:
    return math.nan if v is None else float(v)




def orbit_table(space: dict, u: dict | None = None) -> pd.DataFrame:
    """The report's "prediction for orbit": the space-state theory and simulation (the
    ``pipeline model --state space --json`` contract) as rows quantity, unit, theory,
    simulation; vectors one row per world axis. ``u``: {model: {JSON key: standard
    uncertainty}} adds u_theory and u_simulation where known."""
    th, si = space["theory"], space["simulation"]
    rows = [("ejection time t_r", "s", th["ejection_time_s"], si["ejection_time_s"]),
            ("ejection velocity", "mm/s", th["ejection_velocity_mm_s"], si["ejection_velocity_mm_s"])]
    for key, label, unit in (("base_velocity_mm_s", "base velocity at t_r", "mm/s"),
                             ("spin_deg_s", "final spin", "deg/s"),
                             ("com_velocity_mm_s", "centre-of-mass velocity", "mm/s")):
        rows += [(f"{label} {axis}", unit, _num(th[key][i]), _num(si[key][i])) for i, axis in enumerate("xyz")]
    rows.append(("final spin magnitude", "deg/s", th["spin_magnitude_deg_s"], si["spin_magnitude_deg_s"]))
    rows.append(("stable instant", "s", _num(th["stable_time_s"]), _num(si["stable_time_s"])))
    for j in th["joint_change_at_separation_deg"]:
        rows.append((f"joint {j} change at t_r", "deg", th["joint_change_at_separation_deg"][j],
                     si["joint_change_at_separation_deg"][j]))
    out = pd.DataFrame(rows, columns=["quantity", "unit", "theory", "simulation"])
    if u is not None:
        key = {"ejection time t_r": "ejection_time_s", "ejection velocity": "ejection_velocity_mm_s",
               "final spin magnitude": "spin_magnitude_deg_s", "stable instant": "stable_time_s"}
        for model in ("theory", "simulation"):
            out[f"u_{model}"] = [u.get(model, {}).get(key.get(q), math.nan) for q in out["quantity"]]
    return out
