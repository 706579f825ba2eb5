"""The record never claims more than it can back: outputs never half-written or silently
replaced, findings in the record, bad input and operating-system failures as one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import fakes
import numpy as np
import pytest

from pipeline import rig
from pipeline.common import Finding
from pipeline.errors import InputError, PipelineError
from pipeline.model import predict as prediction
from pipeline.workflow import document
from pipeline.workflow import run as rn
from pipeline.workflow.atomic import STALE_AFTER_S, atomic_folder, remove_stale
from pipeline.workflow.job import make_test

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "videos" / "attitude1.mp4"


@pytest.fixture()
def patched(monkeypatch):
    monkeypatch.setattr(rn, "run_track", lambda test, progress: fakes.fake_track_result(test.arm, test.attitude.q))
    monkeypatch.setattr(prediction, "theory", fakes.FAKE_THEORY)


def _frames_folder(folder: Path, sizes) -> Path:
    folder.mkdir(parents=True)
    for i, (w, h) in enumerate(sizes):
        cv2.imwrite(str(folder / f"frame_{i:05d}.png"), np.full((h, w), 128, np.uint8))
    return folder


# --------------------------------------------------------------------------------------------
# silently wrong or lost


def test_track_refuses_an_existing_record_and_writes_atomically(tmp_path, patched):
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    out = tmp_path / "record"
    folder, _ = rn.track_record(video, out=out, progress=False)
    assert folder == out and {p.name for p in out.iterdir()} == {"tracks.csv", "signals.csv", "measured.json"}
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    (out / "report.html").write_text("a finished report")
    with pytest.raises(InputError, match="track record folder exists; pass --force"):
        rn.track_record(video, out=out, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != "report.html"} == before
    rn.track_record(video, out=out, force=True, progress=False)
    assert not (out / "report.html").exists()  # replaced whole, not written into
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_findings_reach_measured_json_the_report_box_and_the_verdict():
    t4 = __import__("pandas").DataFrame({"within_uncertainty": [True, True, True]})
    lost = Finding("lost_captures", "the recorder lost 3 capture(s)", "degraded", (100, 130), 3.0, "captures")
    assert document.verdict(t4, ()) == "theory against test: within uncertainty (k=2)"
    v = document.verdict(t4, (lost,))
    assert v.startswith("theory against test: within uncertainty (k=2), but data were lost") and "lost_captures" in v
    assert document.quality_lines((lost,)) == [{"severity": "degraded", "code": "lost_captures",
                                          "message": "the recorder lost 3 capture(s)", "frames": "100..130"}]
    from pipeline import report as rp

    df = __import__("pandas").DataFrame({"a": [1.0]})
    tables = {k: rp.Table(k, k, df) for k in ("metadata", "attitude", "effective_masses", "table_iii", "table_iv")}
    html = rp.render_html("report.html.j2", title="t", generated="now", tables=tables, figures=[], notes=[],
                          quality=document.quality_lines((lost,)), verdict=v)
    box = html[html.index('id="data-quality"'):]
    assert "the recorder lost 3 capture(s)" in box[:box.index("</div>")]
    assert html.index('id="verdict"') < html.index("<h2>")  # at the top of the report


def test_findings_are_written_to_measured_json(tmp_path, patched, monkeypatch):
    lost = Finding("group_gap", "group link6 not seen for 152 ms", "degraded", (10, 162), 0.152, "s")
    monkeypatch.setattr(rn, "run_track", lambda test, progress: fakes.fake_track_result(
        test.arm, test.attitude.q, findings=(lost,)))
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    rn.track_record(video, out=tmp_path / "r", progress=False)
    saved = json.loads((tmp_path / "r" / "measured.json").read_text())["findings"]
    assert saved == [lost.to_json()] and Finding.from_json(saved[0]) == lost


def test_footage_resolution_must_match_the_camera_file(tmp_path):
    w, h = rig.load_camera().size
    folder = _frames_folder(tmp_path / "half", [(w // 2, h // 2)] * 3)
    test = make_test(folder, out=tmp_path, fps=1000.0)
    with pytest.raises(InputError, match=rf"frames are {w // 2} x {h // 2} px, the camera file .*camera.toml says "
                                         rf"{w} x {h}") as e:
        rn.run_track(test, progress=False)
    assert "\n" not in str(e.value)


def test_mixed_frame_sizes_name_the_first_odd_frame(tmp_path):
    w, h = rig.load_camera().size
    folder = _frames_folder(tmp_path / "mixed", [(w, h), (w, h), (w, h - 2), (w, h)])
    test = make_test(folder, out=tmp_path, fps=1000.0)
    with pytest.raises(InputError, match=r"frame 2 \(frame_00002.png\) is \d+ x \d+ px, the first is"):
        rn.run_track(test, progress=False)


def test_layout_marker_on_an_unknown_body_is_refused(tmp_path):
    layout = tmp_path / "layout.toml"
    layout.write_text((ROOT / "markers" / "layout.toml").read_text().replace('body = "base"', 'body = "basee"', 1))
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    sc = video.with_suffix(".toml")
    sc.write_text(sc.read_text().replace('layout = "layout.toml"', f'layout = "{layout}"'))
    with pytest.raises(InputError, match=r"layout.toml: marker.body: 'basee' is not a rigid group of the arm"):
        make_test(video, out=tmp_path)


def test_reports_go_under_the_working_directory(tmp_path, monkeypatch):
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    monkeypatch.chdir(tmp_path)
    tests, failures, _ = rn.prepare([video])
    assert not failures and tests[0].target == Path("reports") / "t"
    assert (Path.cwd() / tests[0].target).parent == tmp_path / "reports"


# --------------------------------------------------------------------------------------------
# faults


def test_a_killed_runs_temporary_folders_are_removed_by_the_next(tmp_path):
    stale = tmp_path / ".attitude1.tmp-abc123"
    stale.mkdir()
    (stale / "report.html").write_text("half")
    old = time.time() - 2 * STALE_AFTER_S
    os.utime(stale, (old, old))
    fresh = tmp_path / ".other.tmp-running"  # a run still going on beside us is left alone
    fresh.mkdir()
    with atomic_folder(tmp_path / "attitude1", force=False) as folder:
        (folder / "x").write_text("x")
    assert not stale.exists() and fresh.exists() and (tmp_path / "attitude1" / "x").is_file()
    assert remove_stale(tmp_path / "missing") == []


def test_force_onto_a_file_target_leaves_nothing(tmp_path, patched):
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "t").write_text("a file, not a report folder")
    outcome = rn.run([video], out=tmp_path / "r", force=True, progress=False, print_summary=False, uncertainty=None)
    (failure,) = outcome.failures
    assert "t: exists and is a file" in failure.reason
    assert (tmp_path / "r" / "t").read_text() == "a file, not a report folder"
    assert [p.name for p in (tmp_path / "r").iterdir()] == ["t"]


def test_out_is_a_file_or_unwritable_is_one_line_before_tracking(tmp_path, monkeypatch):
    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    calls = []
    monkeypatch.setattr(rn, "run_track", lambda *a: calls.append(a))
    (tmp_path / "file").write_text("x")
    outcome = rn.run([video], out=tmp_path / "file", progress=False, print_summary=False, uncertainty=None)
    assert "is a file, not a folder" in outcome.failures[0].reason
    outcome = rn.run([video], out=Path("/proc/pipeline-cannot-write-here"), progress=False, print_summary=False, uncertainty=None)
    assert "cannot write here" in outcome.failures[0].reason
    assert calls == []  # refused before any tracking


def test_disk_full_is_one_line_and_leaves_nothing(tmp_path, monkeypatch):
    import errno

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "rename", full)
    with pytest.raises(PipelineError, match="no space left on the device; nothing was written"):
        with atomic_folder(tmp_path / "r", force=False) as folder:
            (folder / "x").write_text("x")
    assert list(tmp_path.iterdir()) == []


def _cli(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kw)


def test_corrupt_video_messages_are_our_own_lines(tmp_path):
    data = SAMPLE.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 3])
    cut.with_suffix(".toml").write_text(SAMPLE.with_suffix(".toml").read_text()
                                        .replace('video = "attitude1.mp4"', 'video = "cut.mp4"')
                                        .replace("../", str(ROOT) + "/"))
    r = _cli("track", cut, "--out", tmp_path / "out")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pipeline track: error: ") and "cut.mp4" in lines[0]
    assert "moov" not in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("after_s", [0.0, 3.0])  # in tracking; in the uncertainty study (Dask starting/working)
def test_sigterm_is_handled_like_ctrl_c(tmp_path, after_s):
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "run", str(SAMPLE), "--out", str(tmp_path),
                             "--samples", "200"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not list(tmp_path.glob(".attitude1.tmp-*")) and time.time() < deadline:
        time.sleep(0.02)  # until the run has started writing its report folder
    time.sleep(after_s)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err[-500:]
    assert err.strip().splitlines()[-1] == "pipeline run: terminated; nothing half-written was left"
    assert list(tmp_path.iterdir()) == []


def test_clip_that_ends_before_separation_says_how_long_to_record(tmp_path, am, attitudes):
    from pipeline.track import _check_reaches_stroke

    t = np.arange(0, 0.29, 0.001)
    z = np.where(t > 0.03, 0.05 * (1 - np.cos(5 * (t - 0.03))), 0.0)
    with pytest.raises(PipelineError, match=r"clip.mp4: the clip ends at 0.29 s before the base has travelled the "
                                            r"86 mm stroke \(it reached \d+ mm\); record at least [\d.]+ s"):
        _check_reaches_stroke(t, z, am, np.array(attitudes["attitude1"].q), "clip.mp4")


# --------------------------------------------------------------------------------------------
# security: a sidecar path is followed only to a bounded regular file


@pytest.mark.parametrize("target", ["/dev/zero", "dir", "fifo", "huge"])
def test_sidecar_paths_lead_only_to_bounded_regular_files(tmp_path, target):
    (tmp_path / "dir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    with open(tmp_path / "huge", "wb") as fh:  # sparse: no disk used
        fh.truncate(rig.sidecar.MAX_RIG_FILE + 1)
    video = fakes.write_test_inputs(tmp_path, "t", "attitude3")
    sc = video.with_suffix(".toml")
    path = target if target.startswith("/") else str(tmp_path / target)
    sc.write_text(sc.read_text().replace('layout = "layout.toml"', f'layout = "{path}"'))
    with pytest.raises(InputError, match="expected a|larger than") as e:
        rig.load_sidecar(sc)
    assert "\n" not in str(e.value)


def test_a_frame_folder_with_a_missing_number_names_the_missing_frame(tmp_path):
    from pipeline.track.frames import open_frames

    folder = _frames_folder(tmp_path / "seq", [(8, 8)] * 6)
    (folder / "frame_00003.png").unlink()
    src = open_frames(folder)
    assert src.missing() == ["frame_00003.png"]
    assert list(src.timestamps().capture) == [0, 1, 2, 4, 5]  # the gap is a lost capture
    assert open_frames(_frames_folder(tmp_path / "plain", [(8, 8)] * 3)).missing() == []


def test_vv_compares_only_what_the_test_and_the_model_define_alike():
    """A clip that ends before the stable instant measures the spin at its last configuration,
    not at the stable one: the stable-instant quantities and the spin are left out of V&V."""
    from types import SimpleNamespace

    names = ["ejection_time", "ejection_velocity", "joint2_change_at_separation", "stable_time",
             "joint2_change_at_stable", "stable_velocity", "angular_velocity"]
    study = SimpleNamespace(numerical=SimpleNamespace(quantities=[SimpleNamespace(name=n) for n in names]))
    short = document.vv_quantities(study, {"stable_time_s": None})
    assert short == ["ejection_time", "ejection_velocity", "joint2_change_at_separation", "stable_velocity"]
    assert document.vv_quantities(study, {"stable_time_s": 2.3}) == names


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, patched):
    from pipeline.workflow.stages import UncertaintyOptions

    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    with pytest.raises(PipelineError, match=r"--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler") as e:
        rn.run([video], out=tmp_path / "r" / "deeper", progress=False, print_summary=False,
               uncertainty=UncertaintyOptions(scheduler="tcp://127.0.0.1:9"))
    assert "\n" not in str(e.value) and not (tmp_path / "r").exists()


def test_bad_monte_carlo_options_fail_before_any_work(tmp_path, patched):
    from pipeline.workflow.stages import UncertaintyOptions

    video = fakes.write_test_inputs(tmp_path / "v", "t", "attitude3")
    for options, message in ((UncertaintyOptions(samples=1), "--samples"), (UncertaintyOptions(workers=0), "--workers")):
        with pytest.raises(PipelineError, match=message):
            rn.run([video], out=tmp_path / "r", progress=False, print_summary=False, uncertainty=options)
    assert not (tmp_path / "r").exists()
