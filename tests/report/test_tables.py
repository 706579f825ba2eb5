"""Report tables and pages: pure functions on small hand-made inputs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline import report as rp


def _pred(v_th=478.1, v_si=463.1, j2=(-0.75, -0.67), j4=(-4.36, -4.20)):
    def ch(v, a, b, t):
        return {"ejection_time_s": t, "ejection_velocity_mm_s": v,
                "joint_change_at_separation_deg": {"2": a, "4": b, "6": 0.0}, "stable_time_s": None,
                "joint_change_at_stable_deg": None, "stable_velocity_mm_s": 200.0, "angular_velocity_deg_s": -9.45}
    return {"attitude": "attitude1", "joints_deg": [0, -48.6, 0, -101.7, 0, -38.9, 0],
            "effective_mass_kg": {"space": 26.9, "plane": 48.7, "joint4_locked": 53.5, "joint4_only": 70.1},
            "theory": ch(v_th, j2[0], j4[0], 0.272), "simulation": ch(v_si, j2[1], j4[1], 0.275)}


def _measured(v=446.8, j2=-0.92, j4=-3.81, uv=2.0, uj=0.05):
    return {"ejection_time_s": 0.27, "ejection_velocity_mm_s": v, "ejection_velocity_mm_s_unc": uv,
            "joint_change_at_separation_deg": {"2": j2, "4": j4, "6": 0.0},
            "joint_change_at_separation_deg_unc": {"2": uj, "4": uj, "6": uj}}


def test_table_iv_errors_follow_the_papers_definition():
    """Fed the paper's own attitude 1 theory/test values, our errors are its 6.5 %, 0.17, 0.55."""
    iv = rp.table_iv(_pred(), _measured()).set_index("quantity")
    assert iv.loc["ejection velocity", "error"] == pytest.approx(6.5, abs=0.05)
    assert iv.loc["joint 2 change at t_r", "error"] == pytest.approx(0.17, abs=1e-9)
    assert iv.loc["joint 4 change at t_r", "error"] == pytest.approx(0.55, abs=1e-9)
    assert iv.loc["ejection velocity", "test_minus_theory"] == pytest.approx(446.8 - 478.1)


def test_within_uncertainty_uses_k2_combined_theory_and_test():
    # velocity: u_theory = |478.1 - 463.1| = 15, u_test = 2 -> U = 2 * hypot(15, 2) = 30.27
    iv = rp.table_iv(_pred(), _measured(v=478.1 - 30.0)).set_index("quantity")
    assert iv.loc["ejection velocity", "U_combined_k2"] == pytest.approx(2 * math.hypot(15.0, 2.0))
    assert iv.loc["ejection velocity", "within_uncertainty"]
    iv = rp.table_iv(_pred(), _measured(v=478.1 - 30.6)).set_index("quantity")
    assert not iv.loc["ejection velocity", "within_uncertainty"]
    # a missing test uncertainty gives no verdict rather than a false one
    m = _measured()
    del m["ejection_velocity_mm_s_unc"]
    assert rp.table_iv(_pred(), m).set_index("quantity").loc["ejection velocity", "within_uncertainty"] is None


def test_table_iii_has_paper_references_beside_ours_with_the_difference():
    t3 = rp.table_iii(_pred(v_th=480.0), "attitude1").set_index("quantity")
    assert t3.loc["ejection velocity", "paper_theory"] == 478.1
    assert t3.loc["ejection velocity", "theory_minus_paper"] == pytest.approx(1.9)
    # the paper prints joints as simulation, theory; model/paper.toml holds (theory, simulation)
    assert t3.loc["joint 2 change at t_r", "paper_theory"] == -0.75
    assert t3.loc["joint 2 change at t_r", "paper_simulation"] == -0.67
    assert rp.table_iii(_pred(), "my-own-attitude")["paper_theory"].isna().all()


def test_mass_table_labels_joint4_locked_as_the_papers_joint4_free_column():
    mt = rp.mass_table(_pred()).set_index("paper_column")
    assert "joint 4 locked" in mt.loc["Joint 4 free", "set"]
    assert mt.loc["Joint 4 free", "free_joints"] == "2, 6"
    assert mt.loc["Joint 4 free", "effective_mass_kg"] == 53.5


def test_campaign_table_iv_mean_and_spread_of_repeated_trials():
    tests = [{"attitude": "attitude1", "prediction": _pred(), "measured": _measured(v=v)} for v in (440.0, 450.0, 460.0)]
    tests.append({"attitude": "attitude2", "prediction": _pred(), "measured": _measured()})
    df = rp.campaign_table_iv(tests)
    row = df[(df.attitude == "attitude1") & (df.quantity == "ejection velocity")].iloc[0]
    assert row.trials == 3 and row.test_mean == pytest.approx(450.0) and row.test_spread_sd == pytest.approx(10.0)
    assert row.paper_test == 446.8 and row.test_minus_paper_test == pytest.approx(450.0 - 446.8)
    single = df[(df.attitude == "attitude2") & (df.quantity == "ejection velocity")].iloc[0]
    assert single.trials == 1 and math.isnan(single.test_spread_sd)
    j4 = df[(df.attitude == "attitude2") & (df.quantity == "joint 4 change at t_r")].iloc[0]
    assert j4.paper_theory == -6.75 and j4.paper_test == -7.53


def test_paper_table_iv_file_holds_the_papers_values():
    p = rp.paper_table_iv()
    assert [p[f"attitude{i}"]["ejection_velocity_mm_s"]["test"] for i in range(1, 6)] == [446.8, 540.6, 534.3, 456.2, 364.2]
    assert p["attitude4"]["joint4_change_deg"]["theory"] == 1.63  # as printed in Table IV (sign typo noted)


def test_measured_attitude_reads_the_one_declared_key():
    assert rp.measured_attitude_deg({"attitude_from_frames_deg": [1.0, 2.0]}) == {1: 1.0, 2: 2.0}
    assert rp.measured_attitude_deg({"initial_joints_measured_deg": {"2": -48.0}}) == {}  # no guessing
    assert rp.measured_attitude_deg({}) == {}


def test_html_table_cells_and_template(tmp_path):
    t = rp.Table("x", "caption <b>", pd.DataFrame({"a": [1.23456, math.nan], "ok": [True, None]}), {"a": 2})
    assert t.rows() == [["1.23", "yes"], ["-", "-"]]
    html = rp.render_html("campaign.html.j2", title="t", generated="now", n_tests=1,
                          tables={"campaign_table_iv": t, "campaign_table_iii": t}, reports=[], notes=[])
    assert "caption &lt;b&gt;" in html and html.count("<table") == 2


def test_figures_draw_every_source():
    t = np.linspace(0, 1, 50)
    series = pd.concat([pd.DataFrame({"t_s": t, "source": s, "base_velocity_m_s": 0.4 * t, "joint2_change_rad": -t,
                                      "joint4_change_rad": t, "base_angular_velocity_rad_s": 0.1})
                        for s in ("theory", "simulation", "test")])
    fig = rp.fig_base_velocity(series, 0.3)
    assert len(fig.axes[0].lines) == 4  # three sources + the t_r marker
    assert {l.get_label() for l in fig.axes[0].lines} >= {"T (theory)", "S (simulation)", "test (tracked)"}
    assert len(rp.fig_joints(series).axes) == 2


def test_attitude_difference_wraps_angles():
    df = rp.attitude_table([180.0, -78.439], {1: -180.0, 2: -78.445}).set_index("joint")
    assert df.loc[1, "difference_deg"] == pytest.approx(0.0)
    assert df.loc[2, "difference_deg"] == pytest.approx(-0.006)


def test_the_velocity_budget_table_adds_up():
    """One row per line of measured.json's budget with its share of the variance, and the root
    sum square, which is the velocity's stated u; none for a record without a budget."""
    m = {**_measured(uv=0.5), "ejection_velocity_mm_s_budget": {"fit": 0.3, "codec": 0.0, "window": 0.4,
                                                                 "tension": 0.0, "unconfirmed": 0.0}}
    t = rp.velocity_budget_table(m)
    assert list(t["component"]) == ["fit", "codec", "window", "tension", "unconfirmed", "total"]
    total = t.set_index("component").loc["total"]
    assert total["u_mm_s"] == pytest.approx(m["ejection_velocity_mm_s_unc"])
    shares = t.set_index("component")["share_pct"]
    assert shares["fit"] == pytest.approx(36.0) and shares["window"] == pytest.approx(64.0)
    assert shares.drop("total").sum() == pytest.approx(100.0)
    assert rp.velocity_budget_table(_measured()) is None
