"""ASME V&V 20 comparison: arithmetic, table, verdict logic on synthetic numbers."""

from __future__ import annotations

import math

import pytest

from pipeline.model.uncertainty import Quantity
from pipeline.validation import compare, compare_models, measurement_from_json, validation_table, verdict

V = Quantity("ejection_velocity", "mm/s", 1e3, "ejection_velocity_mm_s")
J2 = Quantity("joint2_change_at_separation", "deg", 180 / math.pi, "joint_change_at_separation_deg", 2)


def test_comparison_arithmetic():
    c = compare(V, "theory", S=0.500, D=0.490, u_num=0.001, u_input=0.002, u_D=0.002)
    assert c.E == pytest.approx(0.010)
    assert c.u_val == pytest.approx(math.sqrt(0.001**2 + 0.002**2 + 0.002**2))
    assert c.u_val == pytest.approx(0.003)
    lo, hi = c.interval
    assert (lo, hi) == (pytest.approx(0.004), pytest.approx(0.016))
    assert c.disagrees                     # |E| = 10 mm/s > 2 * 3 mm/s
    assert not compare(V, "theory", 0.500, 0.495, 0.001, 0.002, 0.002).disagrees   # 5 <= 6


def test_table_in_edge_units_and_tidy():
    rows = [compare(V, "theory", 0.500, 0.490, 0.001, 0.002, 0.002),
            compare(V, "simulation", 0.505, 0.490, 0.0, 0.002, 0.002)]
    df = validation_table(rows)
    assert list(df["model"]) == ["theory", "simulation"]
    assert set(df["quantity"]) == {"ejection_velocity_mm_s"} and set(df["unit"]) == {"mm/s"}
    r = df.iloc[0]
    assert r["S"] == pytest.approx(500.0) and r["E"] == pytest.approx(10.0)
    assert r["u_val"] == pytest.approx(3.0)
    assert (r["model_error_low"], r["model_error_high"]) == (pytest.approx(4.0), pytest.approx(16.0))
    assert {"S", "D", "E", "u_num", "u_input", "u_D", "u_val", "disagrees"} <= set(df.columns)


def test_verdict_damping_mismatch_flags_the_simulation_only():
    """The issue's case: footage rendered with B = 6.0 against a model at B = 4.8. The
    simulation (the footage's own physics, wrong B) is off by far more than its uncertainty;
    the theory happens to sit close to the test; theory and simulation differ beyond their
    numerical and (correlated) input uncertainties."""
    D, u_D = 0.5200, 0.0010
    th = compare(V, "theory", 0.5210, D, 0.0002, 0.0010, u_D)
    si = compare(V, "simulation", 0.5400, D, 1e-9, 0.0010, u_D)
    pair = compare_models(V, 0.5210, 0.5400, 0.0002, 1e-9, 0.0003)
    text = verdict([th, si], [pair])
    assert si.disagrees and not th.disagrees and pair.disagrees
    first = text.splitlines()[0]
    assert first.startswith("ejection_velocity:")
    assert "simulation disagrees with the test" in first and "theory agrees with the test" in first
    assert "theory and simulation disagree" in first
    assert "simulation vs test on ejection_velocity" in text.splitlines()[-1]
    assert "theory vs test" not in text.splitlines()[-1]


def test_verdict_all_agree_says_unresolved():
    rows = [compare(J2, "theory", 0.010, 0.011, 1e-5, 0.001, 0.001),
            compare(J2, "simulation", 0.0105, 0.011, 1e-9, 0.001, 0.001)]
    text = verdict(rows, [compare_models(J2, 0.010, 0.0105, 1e-5, 1e-9, 0.0005)])
    assert "agree within the validation uncertainties" in text
    assert "disagree" not in text.splitlines()[0]


@pytest.mark.parametrize("kw", [dict(u_D=-0.1), dict(u_input=math.nan), dict(S=math.inf)])
def test_bad_numbers_are_refused(kw):
    args = dict(S=1.0, D=1.0, u_num=0.0, u_input=0.1, u_D=0.1) | kw
    with pytest.raises(ValueError):
        compare(V, "theory", **args)


def test_measurement_from_json():
    measured = {"ejection_velocity_mm_s": 480.0, "ejection_velocity_mm_s_unc": 1.5,
                "joint_change_at_separation_deg": {"2": -2.0, "4": 1.0},
                "joint_change_at_separation_deg_unc": {"2": 0.05, "4": None}}
    J4 = Quantity("joint4_change_at_separation", "deg", 180 / math.pi, "joint_change_at_separation_deg", 4)
    got = measurement_from_json(measured, [V, J2, J4])
    assert got["ejection_velocity"] == (pytest.approx(0.480), pytest.approx(0.0015))
    assert got["joint2_change_at_separation"][0] == pytest.approx(math.radians(-2.0))
    assert "joint4_change_at_separation" not in got          # no uncertainty, not compared
