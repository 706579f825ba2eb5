"""Joint damping calibration: the core recovers a known B from simulated "measured" signals;
the command writes a calibrated copy of the model and regenerates the reports with it.

"Measured" here is the simulation with the true B written in the track stage's formats, with
noise (fakes.fake_track_outputs); the full render -> track acceptance is a benchmark.
"""

from __future__ import annotations

import json
from pathlib import Path

import fakes
import pytest

from pipeline.errors import InputError
from pipeline.model import predict as prediction
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.workflow import damping as cal
from pipeline.workflow import run as rn

TRUE_B = 6.0


@pytest.fixture(scope="module")
def model_48(tmp_path_factory):
    """A copy of the model file that says B = 4.8."""
    path = tmp_path_factory.mktemp("model") / "manipulator.toml"
    path.write_text(Path(load_manipulator().source).read_text().replace("damping_Nms_rad = 5.4", "damping_Nms_rad = 4.8"))
    return path


def _tests(arm, names, noise_deg=0.05, velocity_noise=2.0, tmp=None):
    atts = load_attitudes(DEFAULT_ATTITUDES, arm)
    out = []
    for k, n in enumerate(names):
        r = fakes.fake_track_result(arm, atts[n].q, B=TRUE_B, noise_deg=noise_deg, duration=1.0,
                                    seed=k, velocity_noise_mm_s=velocity_noise)
        out.append(cal.cal_test(n, n, atts[n].q, r.measured, r.signals, arm.plane_joints))
    return out


@pytest.mark.slow
def test_core_recovers_true_damping_from_joint_series(model_48, tmp_path):
    arm = load_manipulator(model_48)
    assert arm.friction.damping == 4.8
    tests = _tests(arm, ["attitude3", "attitude4"], tmp=tmp_path)
    est, curves, notes = cal.calibrate_core(arm, tests, B0=4.8, dB=0.4, steps=6, progress=False)
    assert abs(est["B"] / TRUE_B - 1) < 0.05, est
    # the stated uncertainty of B covers its error, and is not absurdly wide
    assert abs(est["B"] - TRUE_B) < 2 * est["B_unc"] < 0.1, est  # covers the error, and is informative
    assert list(curves["B_Nms_rad"]) == pytest.approx([4.8, 5.2, 5.6, 6.0, 6.4, 6.8, 7.2])
    assert est["B_grid_joints"] == pytest.approx(6.0)
    assert notes == []
    # the joint series is far more sensitive to B than the ejection velocity: relative change of
    # J from the grid minimum to the grid's first point
    jq = curves["J_joints_deg2"].to_numpy()
    o = cal.Objectives(arm, tests)
    v48 = [o._sim(4.8, t.q0).characteristics.ejection_velocity for t in tests]
    v60 = [o._sim(6.0, t.q0).characteristics.ejection_velocity for t in tests]
    assert max(abs(a - b) for a, b in zip(v48, v60)) < 5e-3  # < 5 mm/s over 1.2 N m s/rad
    assert jq[0] / jq.min() > 3


@pytest.mark.slow
def test_joint_series_no_damping_can_explain_is_rejected(model_48, tmp_path):
    """The case the fit must reject: joint motion 1.6 times what the arm does at any damping
    (e.g. a wrong attitude or friction). The fit still returns its best B, but says the model
    does not reproduce the tests, instead of reporting a calibrated B."""
    from dataclasses import replace

    arm = load_manipulator(model_48)
    good = _tests(arm, ["attitude4"], tmp=tmp_path)
    bad = [replace(t, changes={j: 1.6 * v for j, v in t.changes.items()}) for t in good]
    _, _, notes_good = cal.calibrate_core(arm, good, B0=4.8, dB=0.4, steps=6, progress=False)
    est, _, notes_bad = cal.calibrate_core(arm, bad, B0=4.8, dB=0.4, steps=6, progress=False)
    assert not any("does not reproduce" in n for n in notes_good)
    assert any("does not reproduce the joint series at any B" in n for n in notes_bad), notes_bad
    assert est["rms_joints_rad"] > cal.ADEQUACY * bad[0].u_change


def test_grid_edge_is_reported(model_48, tmp_path):
    arm = load_manipulator(model_48)
    tests = _tests(arm, ["attitude4"], tmp=tmp_path)
    est, curves, notes = cal.calibrate_core(arm, tests, B0=4.0, dB=0.2, steps=3, progress=False)
    assert est["B_grid_joints"] == pytest.approx(4.6) and any("grid edge" in n for n in notes)


def test_bad_grid_is_input_error():
    with pytest.raises(InputError, match="--dB: expected a positive number"):
        cal.grid(4.8, 0.0, 10)
    with pytest.raises(InputError, match="--B0"):
        cal.grid(float("nan"), 0.2, 10)


def test_calibrated_model_is_a_copy_with_the_new_damping(model_48, tmp_path):
    before = model_48.read_text()
    dest = cal.write_calibrated_model(model_48, 6.01234, tmp_path / "m.toml")
    assert model_48.read_text() == before
    arm = load_manipulator(dest)
    assert arm.friction.damping == pytest.approx(6.0123) and arm.friction.damping_initial == 4.8
    assert [b.mass for b in arm.bodies] == [b.mass for b in load_manipulator(model_48).bodies]


@pytest.mark.slow
def test_calibrate_command_end_to_end(model_48, tmp_path, monkeypatch):
    def track_with_true_b(test, progress):
        return fakes.fake_track_result(test.arm, test.attitude.q, B=TRUE_B, duration=1.0, noise_deg=0.05)

    monkeypatch.setattr(rn, "run_track", track_with_true_b)
    monkeypatch.setattr(prediction, "theory", fakes.FAKE_THEORY)
    videos = [fakes.write_test_inputs(tmp_path / "videos", n, n, frames=250, model=model_48)
              for n in ("attitude3", "attitude4")]
    res = cal.calibrate(videos, B0=4.8, dB=0.4, steps=5, out=tmp_path / "reports", progress=False)
    d = res.to_json()
    assert abs(d["B_Nms_rad"] / TRUE_B - 1) < 0.05 and "B_paper_objective_Nms_rad" in d
    folder = Path(res.folder)
    for name in ("calibration.json", "objective.csv", "fig_objective.png", "calibration.html", "calibration.pdf",
                 "manipulator.calibrated.toml"):
        assert (folder / name).is_file(), name
    assert json.loads((folder / "calibration.json").read_text())["B_Nms_rad"] == d["B_Nms_rad"]
    assert load_manipulator(folder / "manipulator.calibrated.toml").friction.damping == pytest.approx(res.B, abs=1e-4)
    assert load_manipulator(model_48).friction.damping == 4.8  # input untouched
    # the regenerated reports use the calibrated B
    prov = json.loads((folder / "reports" / "attitude3" / "provenance.json").read_text())
    assert prov["model_parameters"]["friction"]["damping_Nms_rad"] == pytest.approx(res.B, abs=1e-4)
    assert (folder / "reports" / "campaign" / "campaign.html").is_file()
    assert sorted(Path(r).name for r in res.reports) == ["attitude3", "attitude4", "campaign"]


@pytest.mark.slow
def test_grid_on_the_executor_equals_the_grid_here(model_48, tmp_path):
    from pipeline.executor import Executor, ExecutorConfig

    arm = load_manipulator(model_48)
    tests = _tests(arm, ["attitude4"], tmp=tmp_path)
    here = cal.calibrate_core(arm, tests, B0=5.6, dB=0.4, steps=3, progress=False)
    with Executor(ExecutorConfig(workers=2, processes=False)) as ex:
        there = cal.calibrate_core(arm, tests, B0=5.6, dB=0.4, steps=3, progress=False, executor=ex)
    assert here[0] == there[0] and here[1].equals(there[1])
