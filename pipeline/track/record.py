"""The track stage's record: the in-memory tables (SI) and the three files (edge units), each
with one declared schema, one writer and one reader.

Files (in a record folder, written by :func:`write_record`, reopened by :func:`read_record`):

- ``tracks.csv``: per decoded frame and rigid group, columns :data:`TRACK_FILE`;
- ``signals.csv``: per capture, columns :data:`SIGNAL_FILE` (``<k>`` = each plane joint);
- ``measured.json``: the measured characteristics (the truth schema, ``..._unc`` standard
  uncertainty beside each value), the initial attitude, the capture rate, the frames decoded
  and ``findings`` (a list of :class:`~pipeline.common.Finding`).

In memory the same tables are SI columns (:data:`TRACK_COLUMNS`, :data:`SIGNAL_COLUMNS`),
column name -> 1-D array: the file column is the SI column with its unit suffix replaced,
values scaled by the factor. The writer needs no pandas (the track command's start-up would
carry it); the reader uses it.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np

from pipeline.common import Finding
from pipeline.errors import InputError

__all__ = ["MEASURED_FILE", "SIGNAL_COLUMNS", "SIGNAL_FILE", "SIGNALS_FILE", "TRACKS_FILE", "TRACK_COLUMNS",
           "TRACK_FILE", "measured_json", "read_record", "signal_columns", "track_columns", "write_record"]

TRACKS_FILE, SIGNALS_FILE, MEASURED_FILE = "tracks.csv", "signals.csv", "measured.json"

_MM, _DEG = 1e3, 180.0 / math.pi

#: tracks: (SI column, file column, SI -> file factor, meaning)
TRACK_SCHEMA = (
    ("frame", "frame", None, "decoded frame index (0-based)"),
    ("t_s", "t_s", 1.0, "capture time, s from the push start"),
    ("body", "body", None, "rigid group (its first body's name)"),
    ("x_m", "x_mm", _MM, "group frame origin, world x"),
    ("z_m", "z_mm", _MM, "group frame origin, world z (along the rail)"),
    ("heading_rad", "heading_deg", _DEG, "group heading about +y"),
    ("markers", "markers", None, "markers used in the rigid fit"),
    ("residual_m", "residual_mm", _MM, "rms residual of the rigid fit"),
    ("filled", "filled", None, "pose interpolated across a short gap"),
)
TRACK_COLUMNS = [c[0] for c in TRACK_SCHEMA]
TRACK_FILE = [c[1] for c in TRACK_SCHEMA]

#: signals: fixed columns, then per plane joint k the JOINT columns with <k> filled in
SIGNAL_FIXED = (
    ("t_s", "t_s", 1.0, "capture time, s from the push start"),
    ("base_travel_m", "base_travel_mm", _MM, "base travel along the rail from rest"),
    ("base_velocity_m_s", "base_velocity_mm_s", _MM, "base velocity along the rail"),
)
SIGNAL_JOINT = (
    ("joint<k>_rad", "joint<k>_deg", _DEG, "joint angle q_k"),
    ("joint<k>_change_rad", "joint<k>_change_deg", _DEG, "q_k minus its rest value measured by the tracker"),
    ("joint<k>_rate_rad_s", "joint<k>_rate_deg_s", _DEG, "joint rate"),
)
SIGNAL_COLUMNS = [c[0] for c in SIGNAL_FIXED + SIGNAL_JOINT]
SIGNAL_FILE = [c[1] for c in SIGNAL_FIXED + SIGNAL_JOINT]


def _signal_schema(joints) -> tuple:
    per = tuple((a.replace("<k>", str(k)), b.replace("<k>", str(k)), f, d) for k in joints for a, b, f, d in SIGNAL_JOINT)
    return SIGNAL_FIXED + per


# --------------------------------------------------------------------------------------------
# the in-memory tables (SI)


def track_columns(t: np.ndarray, groups, poses: np.ndarray, n_markers: np.ndarray, residual: np.ndarray,
                  filled: np.ndarray) -> dict[str, np.ndarray]:
    """Tidy per frame and group table (:data:`TRACK_COLUMNS`, SI; each column (F*G,)) from
    times (F,) s, group names (G,), poses (F, G, 3) (m, m, rad), markers used (F, G),
    residuals (F, G) m and the filled flags (F, G)."""
    n, G = len(t), len(groups)
    return {
        "frame": np.repeat(np.arange(n), G),
        "t_s": np.repeat(t, G),
        "body": np.tile(np.array(groups, dtype=object), n),
        "x_m": poses[:, :, 0].ravel(),
        "z_m": poses[:, :, 1].ravel(),
        "heading_rad": poses[:, :, 2].ravel(),
        "markers": np.asarray(n_markers).ravel(),
        "residual_m": np.asarray(residual).ravel(),
        "filled": np.asarray(filled, bool).ravel(),
    }


def signal_columns(t: np.ndarray, m) -> dict[str, np.ndarray]:
    """Per capture signals (SI; each column (K,)) from a Measurement: base travel and
    velocity, each plane joint's angle, change from its measured rest value, and rate."""
    cols = {"t_s": t, "base_travel_m": m.signals["travel"], "base_velocity_m_s": m.signals["velocity"]}
    for k in m.joints:
        cols[f"joint{k}_rad"] = m.signals[f"joint{k}"]
        cols[f"joint{k}_change_rad"] = m.signals[f"joint{k}_change"]
        cols[f"joint{k}_rate_rad_s"] = m.signals[f"joint{k}_rate"]
    return {k: np.asarray(v) for k, v in cols.items()}


_NAMES = {"ejection_time_s": ("ejection_time", 1.0), "ejection_velocity_mm_s": ("ejection_velocity", 1e3),
          "joint_change_at_separation_deg": ("joint_change_at_separation", _DEG),
          "stable_time_s": ("stable_time", 1.0), "joint_change_at_stable_deg": ("joint_change_at_stable", _DEG),
          "stable_velocity_mm_s": ("stable_velocity", 1e3), "angular_velocity_deg_s": ("angular_velocity", _DEG)}


def measured_json(m, fps: float, n_frames: int, findings=()) -> dict:
    """The ``measured.json`` content: the characteristics (truth schema) with ``..._unc``
    beside each, the secondary estimates, the initial attitude, rate, frames and findings."""
    ch = m.characteristics.to_json()
    u = m.uncertainty
    out = {}
    for key, value in ch.items():
        out[key] = value
        unc = u[_NAMES[key][0]]
        if isinstance(unc, dict):
            out[key + "_unc"] = {str(j): math.degrees(v) for j, v in sorted(unc.items())}
        else:
            out[key + "_unc"] = None if unc is None else unc * _NAMES[key][1]
    # what the velocity's uncertainty is made of (standard uncertainties, root-sum-squared)
    out["ejection_velocity_mm_s_budget"] = {k: 1e3 * v for k, v in m.extra["velocity_budget"].items()}
    wm, wm_u = m.extra["angular_velocity_momentum"]
    ws, ws_u = m.extra["angular_velocity_slope"]
    out["angular_velocity_momentum_deg_s"] = math.degrees(wm)
    out["angular_velocity_momentum_deg_s_unc"] = math.degrees(wm_u)
    out["angular_velocity_slope_deg_s"] = None if ws is None else math.degrees(ws)
    out["angular_velocity_slope_deg_s_unc"] = None if ws_u is None else math.degrees(ws_u)
    out["push_start_s"], out["push_start_s_unc"] = m.extra["push_start"]
    joints = [str(k) for k in m.joints]
    out["initial_joints_sidecar_deg"] = (None if m.initial_sidecar is None
                                         else dict(zip(joints, np.degrees(m.initial_sidecar).tolist())))
    out["initial_joints_measured_deg"] = dict(zip(joints, np.degrees(m.initial_measured).tolist()))
    out["initial_joints_measured_deg_unc"] = dict(zip(joints, np.degrees(m.initial_measured_unc).tolist()))
    out["attitude_from_frames_deg"] = np.degrees(m.extra["attitude_from_frames"]).tolist()
    out["capture_rate_hz"] = fps
    out["frames"] = n_frames
    out["findings"] = [f.to_json() for f in findings]
    return out


# --------------------------------------------------------------------------------------------
# the files


def _to_file(cols, schema) -> dict[str, np.ndarray]:
    return {col: np.asarray(cols[si]) * f if f not in (None, 1.0) else np.asarray(cols[si]) for si, col, f, _ in schema}


def _from_file(df, schema, path: Path) -> dict[str, np.ndarray]:
    missing = [col for _, col, _, _ in schema if col not in df.columns]
    if missing:
        raise InputError(path, missing[0], "missing column (this is not a track record of this version)")
    return {si: (df[col] / f if f not in (None, 1.0) else df[col]).to_numpy() for si, col, f, _ in schema}


def _text(values: np.ndarray) -> np.ndarray:
    """A column's cells as the CSV holds them: floats with 6 decimals (the files' units are mm
    and deg: 1 nm, 1 udeg), NaN empty, flags True/False, the rest as written."""
    if values.dtype.kind == "f":
        out = np.char.mod("%.6f", values).astype(object)
        out[np.isnan(values)] = ""
        return out
    if values.dtype.kind == "b":
        return np.where(values, "True", "False")
    return values.astype(str)


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh, lineterminator="\n")
        out.writerow(list(cols))
        out.writerows(zip(*(_text(v) for v in cols.values())))


def write_record(folder: Path, result) -> None:
    """Write ``result``'s tracks.csv, signals.csv and measured.json into ``folder`` (which the
    caller made; see :func:`pipeline.workflow.atomic.atomic_folder`)."""
    folder = Path(folder)
    joints = _joints(result.signal_columns)
    _write_csv(folder / TRACKS_FILE, _to_file(result.track_columns, TRACK_SCHEMA))
    _write_csv(folder / SIGNALS_FILE, _to_file(result.signal_columns, _signal_schema(joints)))
    (folder / MEASURED_FILE).write_text(json.dumps(result.measured, indent=2) + "\n")


def _joints(signal_cols) -> list[int]:
    return [int(m.group(1)) for c in signal_cols if (m := re.fullmatch(r"joint(\d+)_rad", c))]


def read_record(folder: Path):
    """Reopen a record folder written by :func:`write_record`: a TrackResult with the SI
    tables, measured.json and its findings (no Measurement, no frames)."""
    import pandas as pd

    from pipeline.track import TrackResult

    folder = Path(folder)
    path = folder / MEASURED_FILE
    try:
        measured = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "", "file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"not valid JSON ({exc})") from None
    if not isinstance(measured, dict) or "frames" not in measured:
        raise InputError(path, "frames", "missing key (this is not a track record of this version)")
    tables = {}
    for name in (TRACKS_FILE, SIGNALS_FILE):
        try:
            tables[name] = pd.read_csv(folder / name)
        except FileNotFoundError:
            raise InputError(folder / name, "", "file not found") from None
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise InputError(folder / name, "", f"not a readable CSV ({exc})") from None
    joints = [int(m.group(1)) for c in tables[SIGNALS_FILE].columns if (m := re.fullmatch(r"joint(\d+)_deg", c))]
    tracks = _from_file(tables[TRACKS_FILE], TRACK_SCHEMA, folder / TRACKS_FILE)
    signals = _from_file(tables[SIGNALS_FILE], _signal_schema(joints), folder / SIGNALS_FILE)
    findings = tuple(Finding.from_json(f) for f in measured.get("findings", []))
    return TrackResult(tracks, signals, measured, findings, int(measured["frames"]))
