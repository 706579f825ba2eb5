"""The track record's files: what the writer puts down the reader gives back (SI tables from
the mm/deg files), and the track command's own imports (the record is written without pandas,
the coding read without PyAV, for the speed target's start-up)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np

from pipeline.track import TrackResult
from pipeline.track.record import SIGNAL_FILE, SIGNALS_FILE, TRACK_FILE, TRACKS_FILE, read_record, write_record


def _result(rng) -> TrackResult:
    """Tables of 7 frames x 2 groups with a NaN pose and a filled one, signals of joints 2
    and 4 with a NaN rate, and the least measured.json the reader needs."""
    F, groups = 7, np.array(["base", "link2"], dtype=object)
    t = (np.arange(F) + rng.uniform(0, 1, F)) / 1000.0 - 0.03  # not on the files' decimals
    tracks = {"frame": np.repeat(np.arange(F), 2), "t_s": np.repeat(t, 2),
              "body": np.tile(groups, F), "x_m": rng.normal(0, 1, 2 * F), "z_m": rng.normal(0, 1, 2 * F),
              "heading_rad": rng.normal(0, 1, 2 * F), "markers": rng.integers(0, 4, 2 * F),
              "residual_m": rng.uniform(0, 1e-3, 2 * F), "filled": np.arange(2 * F) == 5}
    tracks["x_m"][3] = np.nan
    signals = {"t_s": t, "base_travel_m": rng.normal(0, 0.1, F),
               "base_velocity_m_s": rng.normal(0, 0.5, F)}
    for k in (2, 4):
        signals[f"joint{k}_rad"] = rng.normal(0, 1, F)
        signals[f"joint{k}_change_rad"] = rng.normal(0, 0.01, F)
        signals[f"joint{k}_rate_rad_s"] = rng.normal(0, 0.1, F)
    signals["joint4_rate_rad_s"][0] = np.nan
    return TrackResult(tracks, signals, {"frames": F, "findings": []}, (), F)


def test_record_round_trip(tmp_path):
    """Written (mm, deg, s, 6 decimals) and reopened, every SI value comes back to within half
    the files' last decimal (0.5 nm, 0.5 udeg, 0.5 us), names, counts and flags exactly, NaN as
    NaN; the file columns are the declared ones."""
    res = _result(np.random.default_rng(3))
    write_record(tmp_path, res)
    back = read_record(tmp_path)
    assert (tmp_path / TRACKS_FILE).read_text().splitlines()[0].split(",") == TRACK_FILE
    head = (tmp_path / SIGNALS_FILE).read_text().splitlines()[0].split(",")
    assert head[:3] == SIGNAL_FILE[:3] and "joint4_rate_deg_s" in head
    for got, want in ((back.tracks, res.track_columns), (back.signals, res.signal_columns)):
        assert list(got.columns) == list(want)
        for col, values in want.items():
            g = got[col].to_numpy()
            if values.dtype.kind == "f":
                tol = (5e-7 if col == "t_s" else 5e-10 if col.endswith(("_m", "_m_s")) else math.radians(5e-7)) * 1.001
                assert np.array_equal(np.isnan(g), np.isnan(values)), col
                assert np.nanmax(np.abs(g - values)) <= tol, col
            else:
                assert list(g) == list(values), col
    assert json.loads((tmp_path / "measured.json").read_text())["frames"] == 7


def test_tables_as_data_frames():
    """The result's DataFrames are its columns, in the columns' order."""
    res = _result(np.random.default_rng(4))
    assert list(res.tracks.columns) == list(res.track_columns)
    assert np.array_equal(res.signals["joint2_rad"].to_numpy(), res.signal_columns["joint2_rad"])


def test_track_command_loads_neither_pandas_nor_pyav(tmp_path):
    """``pipeline track`` on the committed sample writes its record without importing pandas
    (0.2 s) or PyAV (0.1 s): the command's start-up is half its cost over a decoding loop."""
    from pipeline.common import PROJECT_ROOT

    code = ("import sys; from pipeline import cli\n"
            f"try:\n    cli.main(['track', {str(PROJECT_ROOT / 'videos' / 'attitude1.mp4')!r}, '--out', "
            f"{str(tmp_path / 'rec')!r}])\n"
            "except SystemExit:\n    pass\n"
            "print('loaded', sorted(m for m in ('pandas', 'av') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert (tmp_path / "rec" / TRACKS_FILE).exists()
    assert "loaded []" in out
