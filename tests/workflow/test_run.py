"""``run``: track -> model -> report, atomic report folders, bad input, the page as a user sees it.

The track stage is replaced by fakes.fake_track_outputs (the simulated motion written in the
track stage's file formats) and the theory by fakes.FakeTheory, so these tests exercise the
composition, the files and the failure paths, not tracking or theory accuracy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fakes
from pipeline import report as rp
from pipeline.workflow import run as rn
from pipeline.model import predict as prediction
from pipeline.model.data import load_manipulator
from pipeline.workflow.provenance import sha256


def _fake_track(test, progress):
    return fakes.fake_track_result(test.arm, test.attitude.q, duration=1.2)


@pytest.fixture(scope="module")
def patched():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rn, "run_track", _fake_track)
        mp.setattr(prediction, "theory", fakes.FAKE_THEORY)
        yield mp


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, patched):
    root = tmp_path_factory.mktemp("campaign")
    videos = [fakes.write_test_inputs(root / "videos", "a3_trial1", "attitude3"),
              fakes.write_test_inputs(root / "videos", "a3_trial2", "attitude3"),
              fakes.write_test_inputs(root / "videos", "a4", "attitude4")]
    outcome = rn.run(videos, out=root / "reports", progress=False, print_summary=False, uncertainty=None)
    assert outcome.ok
    return root, videos, list(outcome.folders)


def _tree(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_each_test_gets_a_complete_report_folder(campaign):
    root, videos, folders = campaign
    a3 = root / "reports" / "a3_trial1"
    assert folders[:3] == [root / "reports" / v.stem for v in videos]
    for name in ("report.html", "report.pdf", "measured.json", "theory.json", "provenance.json", "table_iii.csv",
                 "table_iv.csv", "effective_masses.csv", "attitude.csv", "metadata.csv", "orbit.csv", "fig_base_velocity.png",
                 "fig_joints.png", "fig_angular_velocity.png", "fig_tracking_quality.png", "fig_frame.png",
                 "velocity_budget.csv"):
        assert (a3 / name).is_file(), name
    assert "ejection velocity uncertainty is made of" in (a3 / "report.html").read_text()
    prov = json.loads((a3 / "provenance.json").read_text())
    assert prov["inputs"]["video"] == {"path": "a3_trial1.mp4", "sha256": sha256(videos[0])}
    assert prov["inputs"]["model"]["sha256"] == sha256(load_manipulator().source)
    for f in a3.iterdir():  # a report folder can be shared: no path of this machine in it
        if f.suffix in (".json", ".csv", ".html"):
            assert str(root) not in f.read_text() and "/tmp/" not in f.read_text(), f.name
    assert prov["model_parameters"]["friction"]["damping_Nms_rad"] == 5.4
    assert len(prov["model_parameters"]["bodies"]) == 8 and prov["software"]["numpy"]
    theory_json = json.loads((a3 / "theory.json").read_text())
    assert set(theory_json) == {"attitude", "joints_deg", "effective_mass_kg", "theory", "simulation"}
    assert not [p for p in (root / "reports").iterdir() if p.name.startswith(".")]  # no temp folders left


@pytest.mark.slow
def test_campaign_report_groups_repeated_trials_and_shows_the_paper(campaign):
    root, videos, folders = campaign
    camp = folders[-1]
    assert camp.name.startswith("campaign-") and (camp / "campaign.html").is_file() and (camp / "campaign.pdf").is_file()
    import pandas as pd

    iv = pd.read_csv(camp / "campaign_table_iv.csv")
    v3 = iv[(iv.attitude == "attitude3") & (iv.quantity == "ejection velocity")].iloc[0]
    assert v3.trials == 2 and v3.paper_theory == 562.5 and v3.paper_test == 534.3
    html = (camp / "campaign.html").read_text()
    assert 'href="../a3_trial1/report.html"' in html


@pytest.mark.slow
def test_existing_report_folder_is_refused_and_untouched(campaign):
    root, videos, _ = campaign
    before = _tree(root / "reports" / "a4")
    outcome = rn.run([videos[2]], out=root / "reports", progress=False, print_summary=False, uncertainty=None)
    (failure,) = outcome.failures
    assert "a4" in failure.reason and "report folder exists; pass --force" in failure.reason
    assert "\n" not in failure.reason
    assert _tree(root / "reports" / "a4") == before
    # --skip-existing resumes a campaign: the finished test is left as it is, no failure
    outcome = rn.run([videos[2]], out=root / "reports", progress=False, print_summary=False, uncertainty=None, skip_existing=True)
    assert outcome.ok and outcome.skipped == (root / "reports" / "a4",) and _tree(root / "reports" / "a4") == before


@pytest.mark.slow
def test_failed_or_interrupted_run_leaves_no_half_report(campaign, monkeypatch):
    root, videos, _ = campaign
    before = _tree(root / "reports" / "a4")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(rp, "write_page", boom)
    with pytest.raises(KeyboardInterrupt):
        rn.run([videos[2]], out=root / "reports", force=True, progress=False, print_summary=False, uncertainty=None)
    assert _tree(root / "reports" / "a4") == before  # --force, but the old report survives a failure
    out = root / "fresh"
    with pytest.raises(KeyboardInterrupt):
        rn.run([videos[2]], out=out, progress=False, print_summary=False, uncertainty=None)
    assert list(out.iterdir()) == []


@pytest.mark.slow
def test_force_replaces_a_report(campaign, tmp_path):
    root, videos, _ = campaign
    shutil.copytree(root / "reports" / "a4", tmp_path / "a4")
    (tmp_path / "a4" / "stale.txt").write_text("old")
    rn.run([videos[2]], out=tmp_path, force=True, progress=False, print_summary=False, uncertainty=None)
    assert not (tmp_path / "a4" / "stale.txt").exists() and (tmp_path / "a4" / "report.pdf").is_file()


# --------------------------------------------------------------------------------------------
# bad input: one line naming the file, nothing written


def _only_failure(videos, out, **kw) -> str:
    outcome = rn.run(videos, out=out, progress=False, print_summary=False, uncertainty=None, **kw)
    assert not outcome.results
    (failure,) = outcome.failures
    assert "\n" not in failure.reason
    return failure.reason


def test_missing_video(tmp_path):
    assert "nope.mp4: file not found" in _only_failure([tmp_path / "nope.mp4"], tmp_path / "r")
    assert not [p for p in (tmp_path / "r").glob("*") if p.name != ".probe"]


@pytest.mark.slow
def test_one_bad_video_does_not_stop_a_campaign(tmp_path, patched):
    good = [fakes.write_test_inputs(tmp_path / "v", n, "attitude3") for n in ("c1", "c2", "c4")]
    bad = tmp_path / "v" / "bad.mp4"
    bad.write_bytes(b"not a video")
    outcome = rn.run([good[0], good[1], bad, good[2]], out=tmp_path / "r", progress=False, print_summary=False, uncertainty=None)
    assert [r.test.stem for r in outcome.results] == ["c1", "c2", "c4"]
    (failure,) = outcome.failures
    assert failure.video == bad and "bad" in failure.reason
    campaign = outcome.folders[-1]
    assert "bad.mp4" in (campaign / "campaign.html").read_text()  # the campaign lists the failure
    assert "FAILED" in rn.summary(outcome)


@pytest.mark.slow
def test_model_option_is_used_by_every_stage(tmp_path, monkeypatch):
    """``--model X``: the prediction and the track stage's arm model are the same X."""
    seen = {}

    def spy(test, progress):
        seen["track_arm_base_mass"] = test.am.arm.bodies[0].mass
        return fakes.fake_track_result(test.arm, test.attitude.q, duration=1.2)

    monkeypatch.setattr(rn, "run_track", spy)
    monkeypatch.setattr(prediction, "theory", fakes.FAKE_THEORY)
    heavy = tmp_path / "heavy.toml"
    text = Path(load_manipulator().source).read_text()
    base_mass = load_manipulator().bodies[0].mass
    heavy.write_text(text.replace(f"mass_kg = {base_mass}", f"mass_kg = {base_mass * 2}", 1))
    video = fakes.write_test_inputs(tmp_path / "v", "m", "attitude3")
    outcome = rn.run([video], out=tmp_path / "r", model=heavy, progress=False, print_summary=False, uncertainty=None)
    assert outcome.ok
    assert seen["track_arm_base_mass"] == pytest.approx(2 * base_mass)
    prov = json.loads((tmp_path / "r" / "m" / "provenance.json").read_text())
    assert prov["model_parameters"]["bodies"][0]["mass_kg"] == pytest.approx(2 * base_mass)
    assert prov["inputs"]["model"]["sha256"] == sha256(heavy)


def test_video_without_sidecar_or_fps_says_how_to_write_one(tmp_path):
    fakes.write_video(tmp_path / "clip.mp4", 5)
    msg = _only_failure([tmp_path / "clip.mp4"], tmp_path / "r")
    assert "clip.mp4" in msg and "no sidecar clip.toml" in msg and "capture_fps" in msg and "--fps" in msg
    assert "\n" not in msg


def test_truncated_video(tmp_path):
    video = fakes.write_test_inputs(tmp_path, "cut", "attitude3", frames=60)
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])  # mp4v from OpenCV: the index (moov) is at the end
    reason = _only_failure([video], tmp_path / "r")
    assert "cut.mp4" in reason and ("cannot open" in reason or "no frame" in reason)


def test_video_whose_frames_do_not_decode(tmp_path):
    """A container that opens (its index is whole) but whose frame data is zeroed: refused in
    one line before any stage runs."""
    video = fakes.write_test_inputs(tmp_path, "zeroed", "attitude3", frames=5)
    data = bytearray(video.read_bytes())
    at = data.find(b"mdat")
    size = int.from_bytes(data[at - 4:at], "big")
    data[at + 4:at - 4 + size] = bytes(size - 8)
    video.write_bytes(bytes(data))
    reason = _only_failure([video], tmp_path / "r")
    assert "zeroed.mp4" in reason and "no frame could be decoded" in reason and "\n" not in reason


def test_broken_model_value(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text(load_manipulator().source and Path(load_manipulator().source).read_text()
                      .replace("damping_Nms_rad = 5.4", 'damping_Nms_rad = "five"'))
    video = fakes.write_test_inputs(tmp_path, "b", "attitude3", frames=5, model=broken)
    assert "broken.toml: friction.damping_Nms_rad: expected a number" in _only_failure([video], tmp_path / "r")


def test_command_line_error_is_one_line_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", str(tmp_path / "missing.mp4"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert r.stderr.strip() == ""
    assert f"FAILED {tmp_path / 'missing.mp4'}: {tmp_path / 'missing.mp4'}: file not found" in r.stdout


# --------------------------------------------------------------------------------------------
# checked as a user would


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)")
def test_report_renders_in_headless_chromium(campaign, tmp_path):
    root, _, _ = campaign
    page = root / "reports" / "a3_trial1" / "report.html"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           "--enable-logging=stderr", "--v=0", "--dump-dom", page.as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    dom = r.stdout
    for table in ("metadata", "attitude", "effective_masses", "table_iii", "table_iv"):
        assert f'id="table-{table}"' in dom, table
    assert dom.count('src="data:image/png;base64,') == 4 and dom.count('src="data:image/jpeg;base64,') == 1
    console = [l for l in r.stderr.splitlines() if "CONSOLE" in l or "Uncaught" in l]
    assert console == []
    shot = tmp_path / "shot.png"
    r = subprocess.run(cmd[:-2] + [f"--screenshot={shot}", "--window-size=1200,3000", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert shot.stat().st_size > 20000  # rendered, not a blank page


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="pdftotext (poppler-utils) not installed")
def test_pdf_has_every_table_and_figure(campaign):
    root, _, _ = campaign
    pdf = root / "reports" / "a3_trial1" / "report.pdf"
    text = subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, timeout=60).stdout
    for caption in ("Test metadata", "Initial attitude", "Effective mass along the rail", "Table III style",
                    "Table IV style", "Joint 4 free", "cf. paper Fig. 8", "cf. paper Fig. 10", "cf. paper Fig. 9",
                    "Tracking quality", "Annotated frame", "Prediction for orbit", "Data quality", "Verdict"):
        assert caption in text, caption
    info = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True, timeout=60).stdout
    assert int(next(l for l in info.splitlines() if l.startswith("Pages:")).split()[1]) >= 3
    images = subprocess.run(["pdfimages", "-list", str(pdf)], capture_output=True, text=True, timeout=60).stdout
    assert len(images.strip().splitlines()) - 2 >= 5


def _exact_but_B(tmp_path: Path, u_B: float) -> Path:
    """model/uncertainty.toml with every parameter exact but the damping B (u_B N m s/rad)."""
    import re

    from pipeline.model.uncertainty import DEFAULT_UNCERTAINTY

    text = re.sub(r"(?m)^u = [0-9.eE+-]+$", "u = 0.0", DEFAULT_UNCERTAINTY.read_text())
    text = text.replace("[friction.damping_Nms_rad]\nu = 0.0", f"[friction.damping_Nms_rad]\nu = {u_B!r}")
    path = tmp_path / "uncertainty.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("model_B, disagrees", [(4.8, True), (6.0, False)])
def test_vv20_verdict_is_honest_about_a_wrong_damping(tmp_path, monkeypatch, model_B, disagrees):
    """Footage of an arm with B = 6.0 (the simulated motion as the tracker would measure it);
    the model file says ``model_B`` and the uncertainties do not cover a wrong B: the report's
    V&V 20 table must say the simulation disagrees with the test, and with the true B agree."""
    from pipeline.workflow.stages import UncertaintyOptions

    monkeypatch.setattr(rn, "run_track", lambda test, progress: fakes.fake_track_result(
        test.arm, test.attitude.q, B=6.0, duration=1.2))
    model = tmp_path / "model.toml"
    model.write_text(Path(load_manipulator().source).read_text()
                     .replace("damping_Nms_rad = 5.4", f"damping_Nms_rad = {model_B}"))
    video = fakes.write_test_inputs(tmp_path / "v", "b", "attitude3", model=model)
    options = UncertaintyOptions(samples=20, workers=1, processes=False, file=_exact_but_B(tmp_path, 0.05))
    outcome = rn.run([video], out=tmp_path / "r", progress=False, print_summary=False, uncertainty=options)
    assert outcome.ok, outcome.failures
    import pandas as pd

    vv = pd.read_csv(tmp_path / "r" / "b" / "table_iv_vv20.csv")
    sim = vv[vv.model == "simulation"]
    assert bool(sim.disagrees.any()) == disagrees, sim
    iv = pd.read_csv(tmp_path / "r" / "b" / "table_iv.csv")
    assert (iv.basis == "ASME V&V 20").all()
    html = (tmp_path / "r" / "b" / "report.html").read_text()
    assert "simulation disagrees with the test" in html if disagrees else "simulation agrees with the test" in html
    # the prediction for orbit carries the same input uncertainty (here B's alone)
    orbit = pd.read_csv(tmp_path / "r" / "b" / "orbit.csv").set_index("quantity")
    assert orbit.loc["ejection velocity", "u_simulation"] > 0 and orbit.loc["stable instant", "u_simulation"] > 0


@pytest.mark.slow
def test_campaign_tests_run_one_per_task_on_the_executor(tmp_path, monkeypatch):
    """With the input uncertainty propagated, a campaign's tests are tracked and modelled one
    per task on the run's executor (threads here, so the fake track stage is seen), a bad test
    still stands alone, and every good one gets its V&V 20 table."""
    from pipeline.workflow.stages import UncertaintyOptions

    seen = []

    def fake(test, progress):
        import threading

        seen.append(threading.current_thread().name)
        return fakes.fake_track_result(test.arm, test.attitude.q, duration=1.2)

    monkeypatch.setattr(rn, "run_track", fake)
    videos = [fakes.write_test_inputs(tmp_path / "v", n, "attitude3") for n in ("c1", "c2")]
    bad = tmp_path / "v" / "bad.mp4"
    bad.write_bytes(b"not a video")
    options = UncertaintyOptions(samples=10, workers=2, processes=False, file=_exact_but_B(tmp_path, 0.05))
    outcome = rn.run([videos[0], bad, videos[1]], out=tmp_path / "r", progress=False, print_summary=False,
                     uncertainty=options)
    assert [r.test.stem for r in outcome.results] == ["c1", "c2"] and len(outcome.failures) == 1
    assert len(seen) == 2 and all(name != "MainThread" for name in seen)  # on the executor's workers
    assert all((tmp_path / "r" / n / "table_iv_vv20.csv").is_file() for n in ("c1", "c2"))


def test_a_sidecar_may_name_its_own_uncertainty_file(tmp_path):
    """A lab's own parameter uncertainties for one test: the sidecar's ``uncertainty`` file is
    used (the command line's wins over it, the model's default is the fallback)."""
    from pipeline.workflow.job import make_test
    from pipeline.workflow.stages import UncertaintyOptions, run_model, uncertainty_inputs

    own = _exact_but_B(tmp_path, 0.123)
    video = fakes.write_test_inputs(tmp_path / "v", "u", "attitude3")
    sc = video.with_suffix(".toml")
    sc.write_text(sc.read_text() + f'uncertainty = "{own}"\n')
    test = make_test(video, out=tmp_path / "r")
    assert test.sidecar.uncertainty == own.resolve() and test.files["uncertainty"] == own.resolve()
    m = run_model(test, {}, None)

    def u_of_B(options):
        inputs = uncertainty_inputs(test, m, {}, options)
        return next(p.u for p in inputs.parameters if p.name == "friction.damping")

    assert u_of_B(UncertaintyOptions()) == pytest.approx(0.123)
    (tmp_path / "cli").mkdir()
    assert u_of_B(UncertaintyOptions(file=_exact_but_B(tmp_path / "cli", 0.2))) == pytest.approx(0.2)
