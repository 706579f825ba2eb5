"""The command line: one-line errors, exit codes, the JSON contract."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.cli import main
from pipeline.model.data import DEFAULT_MODEL


def _error_line(capsys):
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


def test_missing_model_file(capsys, tmp_path):
    assert main(["model", "--model", str(tmp_path / "x.toml"), "--attitude", "attitude1"]) == 2
    assert "x.toml: file not found" in _error_line(capsys)


def test_broken_model_value(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_MODEL.read_text().replace("mass_kg = 34.83", "mass_kg = 0"))
    assert main(["model", "--model", str(bad), "--attitude", "attitude1"]) == 2
    assert "body[2].mass_kg: expected a positive number, got 0" in _error_line(capsys)


def test_unknown_attitude_and_bad_joints(capsys):
    assert main(["model", "--attitude", "attitude9"]) == 2
    line = _error_line(capsys)
    assert "attitude 'attitude9' is not in model/attitudes.toml (known: attitude1" in line
    assert main(["model", "--joints", "0,0,0,45,0,0,0"]) == 2
    assert "joint 4 = 45.000 deg is outside its range" in _error_line(capsys)


def test_bad_damping(capsys):
    assert main(["model", "--attitude", "attitude1", "--B", "-1"]) == 2
    assert "damping" in _error_line(capsys)


def test_console_script_prints_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "model", "--model",
                           str(tmp_path / "none.toml"), "--attitude", "attitude1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_model_json_contract(capsys, tmp_path):
    urdf = tmp_path / "arm.urdf"
    assert main(["model", "--attitude", "attitude4", "--json", "--urdf", str(urdf)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d) == {"attitude", "joints_deg", "effective_mass_kg", "theory", "simulation"}
    assert d["attitude"] == "attitude4" and len(d["joints_deg"]) == 7
    assert set(d["effective_mass_kg"]) == {"space", "plane", "joint4_locked", "joint4_only"}
    keys = {"ejection_time_s", "ejection_velocity_mm_s", "joint_change_at_separation_deg",
            "stable_time_s", "joint_change_at_stable_deg", "stable_velocity_mm_s", "angular_velocity_deg_s"}
    for part in ("theory", "simulation"):
        assert set(d[part]) == keys
        assert set(d[part]["joint_change_at_separation_deg"]) == {"2", "4", "6"}
    assert urdf.read_text().startswith("<robot")


def test_model_table_with_joints_and_damping(capsys):
    assert main(["model", "--joints", "0,-78.439,180,-20.184,0,67.171,0", "--B", "6.0"]) == 0
    out = capsys.readouterr().out
    assert "joint 4 locked (2, 6 free; paper: 'Joint 4 free')" in out and "simulation" in out


@pytest.mark.slow
def test_track_command_prints_the_measurement(capsys, tmp_path):
    from pipeline.common import PROJECT_ROOT

    video = PROJECT_ROOT / "videos" / "attitude1.mp4"
    assert main(["track", str(video), "--out", str(tmp_path / "t")]) == 0
    out = capsys.readouterr().out
    assert "ejection velocity (mm/s)" in out and "std. uncertainty" in out
    assert {p.name for p in (tmp_path / "t").iterdir()} >= {"tracks.csv", "signals.csv", "measured.json"}


def test_negative_damping_blames_the_option(capsys):
    assert main(["model", "--attitude", "attitude1", "--B", "-5"]) == 2
    assert _error_line(capsys) == "pipeline model: error: --B: expected a joint damping >= 0 (N m s/rad), got -5"


def test_singular_camera_matrix_names_the_camera_file(tmp_path):
    from pipeline.errors import InputError
    from pipeline.rig import load_camera

    cam = tmp_path / "camera.toml"
    text = (DEFAULT_MODEL.parents[1] / "markers" / "camera.toml").read_text()
    cam.write_text("\n".join("fx_px = 1e-300" if l.startswith("fx_px") else l for l in text.splitlines()))
    with pytest.raises(InputError, match=r"camera.toml: intrinsics.fx_px: 1e-300 px makes a singular camera matrix"):
        load_camera(cam)


def test_a_camera_file_s_uncertainty_reads_back_and_bad_ones_are_one_line(tmp_path):
    """The [uncertainty] table round-trips; a covariance that is no 9 x 9 symmetric positive
    semi-definite matrix, or a negative centre uncertainty, names the file and the field."""
    from dataclasses import replace

    import numpy as np

    from pipeline.errors import InputError
    from pipeline.rig import load_camera, write_camera

    base = load_camera(DEFAULT_MODEL.parents[1] / "markers" / "camera.toml")
    assert base.intrinsics_cov is None and base.centre_unc is None
    A = np.random.default_rng(3).normal(size=(9, 9))
    cov = A @ A.T * 1e-4
    good = tmp_path / "good.toml"
    write_camera(replace(base, intrinsics_cov=cov, centre_unc=np.array([1e-3, 2e-4, 3e-3])), good)
    back = load_camera(good)
    np.testing.assert_allclose(back.intrinsics_cov, cov, rtol=1e-12)
    np.testing.assert_allclose(back.centre_unc, [1e-3, 2e-4, 3e-3], rtol=1e-12)
    np.testing.assert_allclose(back.intrinsics, base.intrinsics)
    text = good.read_text()
    cases = {"lopsided": (text.replace(repr(float(cov[0, 1])), repr(float(cov[0, 1]) + 1.0), 1),
                          r"lopsided.toml: uncertainty.intrinsics_covariance: expected a symmetric positive semi-definite"),
             "short": (text.replace("intrinsics_covariance = [\n", "intrinsics_covariance = [\n  [1, 2],\n"),
                       r"short.toml: uncertainty.intrinsics_covariance: expected a symmetric"),
             "negative": (text.replace("centre_mm = [1.0", "centre_mm = [-1.0"),
                          r"negative.toml: uncertainty.centre_mm: expected three standard uncertainties >= 0 mm"),
             "unknown": (text.replace("centre_mm =", "centre_m ="), r"unknown.toml: .*centre_m")}
    for name, (body, message) in cases.items():
        (tmp_path / f"{name}.toml").write_text(body)
        with pytest.raises(InputError, match=message):
            load_camera(tmp_path / f"{name}.toml")


def test_a_stop_message_starts_its_own_line_after_an_open_progress_bar(capsys):
    """A progress bar a stop left open (Ctrl-C or SIGTERM mid-stage) is closed before the
    message, which then stands on a line of its own."""
    from tqdm import tqdm

    from pipeline import cli

    bar = tqdm(total=3, desc="tracking", leave=False, file=sys.stderr)
    bar.update(1)
    cli._say("pipeline run: terminated; nothing half-written was left")
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == "pipeline run: terminated; nothing half-written was left"
    assert bar not in getattr(tqdm, "_instances", ())
