"""The track bench's account of timing misses (pipeline.bench.track._timing_misses): where the
tracker's time base steps differently from the truth file's, with what the motion showed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd

from pipeline.bench.track import _timing_misses

FPS = 1000.0


def _case(tmp_path, truth_capture, got_capture, events):
    """A truth file with ``truth_capture`` per decoded frame, and a tracker result whose
    tables put the decoded frames at captures ``got_capture``."""
    sidecar = tmp_path / "clip.toml"
    pd.DataFrame({"frame": np.arange(len(truth_capture)), "capture_index": truth_capture}).to_csv(
        sidecar.with_suffix(".truth.csv"), index=False)
    tracks = pd.DataFrame({"frame": np.arange(len(got_capture)), "t_s": np.asarray(got_capture) / FPS - 0.03})
    measured = {"capture_rate_hz": FPS, "timing": {"events": events}}
    return sidecar, SimpleNamespace(tracks=tracks, measured=measured)


def _event(frame, step, unc, decided):
    return {"frame": frame, "kind": "gap", "decision": "none", "shift": 0, "step_frames": step,
            "step_unc": unc, "decided": decided, "u_frames": 0.0}


def test_a_missed_lost_capture_and_a_missed_inserted_repeat(tmp_path):
    truth = np.r_[np.arange(50), np.arange(51, 80), 79, np.arange(80, 100)]  # lost 50; 79 inserted again
    got = np.arange(100)  # neither seen: frames as they come, the repeat in its own slot (replaced)
    sidecar, result = _case(tmp_path, truth, got, [_event(50, 0.9, 0.8, True), _event(79, -1.1, 0.6, False)])
    lines = _timing_misses(sidecar, result)
    assert lines[0] == "frames 49->50 2 capture(s) apart, taken as 1: step +0.90 +- 0.80 (decided)"
    assert lines[1] == "frames 78->80 1 capture(s) apart, taken as 2: step -1.10 +- 0.60 (undecided)"
    assert "< 0.23 frame" in lines[2] and "< 0.48, in lossy video 0.34" in lines[2] and len(lines) == 3


def test_the_right_schedule_has_no_misses(tmp_path):
    truth = np.r_[np.arange(50), np.arange(51, 100)]
    sidecar, result = _case(tmp_path, truth, truth, [_event(50, 1.0, 0.1, True)])
    assert _timing_misses(sidecar, result) == []
