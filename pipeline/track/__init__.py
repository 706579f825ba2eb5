"""Track stage: footage of an ejection test -> marker tracks, group poses, signals and the
measured characteristics.

``track(video_or_folder, sidecar=..., fps=..., out_dir=...)`` writes three files when
``out_dir`` is given:

- ``tracks.csv``: per frame and group: t_s, x_mm, z_mm, angle_deg, markers (used),
  residual_mm (rms of the rigid fit), filled (gap interpolated);
- ``signals.csv``: t_s, base_travel_mm, base_velocity_mm_s, joint<k>_deg, joint<k>_rate_deg_s;
- ``measured.json``: the characteristics in the truth schema, each with ``..._unc`` (standard
  uncertainty) beside it, and the initial attitude (sidecar's and measured).

Modules: ``frames`` (video files and image folders), ``detect`` (ArUco + template fit),
``plane`` (undistortion, homography from the reference markers), ``markers`` (the tracking
loop, image -> plane, group fits), ``poses`` (rigid fit, gaps), ``joints`` (model side: joint
angles, attitude, angular momentum), ``events`` (local fits, events), ``measure`` (the array
core from poses to a Measurement).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import InputError, PipelineError
from pipeline.track.frames import VideoFrames, open_frames

#: Gaps up to this long (s) are interpolated and flagged; longer ones are reported.
MAX_GAP = 0.020
#: A push start measured further than this (frames, plus 4 sigma) from the sidecar's clock
#: origin is reported (the start fit is good to about 1.5 frames on rendered clips).
PUSH_CLOCK_FRAMES = 3.0

TRACK_COLUMNS = ["frame", "t_s", "body", "x_mm", "z_mm", "angle_deg", "markers", "residual_mm", "filled"]


class TrackWarning(UserWarning):
    """Something in the input is off but the run can go on honestly."""


@dataclass(frozen=True)
class Clip:
    """What the track stage knows about a clip beside its frames: capture rate (Hz), time of
    frame 0 relative to the push start (s; the sidecar's start_time; None where unknown: the
    times then run from frame 0 and the push start is measured), layout, camera, arm
    model, the sidecar's attitude (n,) rad or None, the frame count it declares or None, and
    the sidecar's path."""

    fps: float
    start_time: float | None
    layout: object
    camera: object
    am: object
    q0: np.ndarray | None
    frames: int | None
    sidecar: str | None


@dataclass(frozen=True)
class TrackResult:
    """The track stage's output: ``tracks`` and ``signals`` DataFrames (columns above),
    ``measured`` (the JSON dictionary), the SI :class:`~pipeline.track.measure.Measurement`,
    the clip info, the number of frames decoded and the warnings raised."""

    tracks: pd.DataFrame
    signals: pd.DataFrame
    measured: dict
    measurement: object
    clip: Clip
    n_frames: int
    warnings: tuple[str, ...]


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _warn(message: str) -> None:
    warnings.warn(message, TrackWarning, stacklevel=3)


def resolve_clip(video_path: Path, sidecar: str | Path | None, fps: float | None) -> Clip:
    """Capture rate, rig files and attitude for ``video_path``: from ``sidecar`` (default: the
    .toml beside the video, if there) and ``fps`` (wins over the sidecar's, with a warning if
    they differ). Raises InputError if neither gives a capture rate."""
    from pipeline import rig
    from pipeline.model import dynamics
    from pipeline.model.data import DEFAULT_MODEL, check_joints, load_manipulator

    if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError("--fps", "", f"expected a positive capture rate in Hz, got {fps!r}")
    if sidecar is None:
        guess = video_path.with_suffix(".toml") if not video_path.is_dir() else video_path.with_name(video_path.name + ".toml")
        sidecar = guess if guess.exists() else None
    if sidecar is None:
        if fps is None:
            raise InputError(video_path, "--fps", "no sidecar (expected "
                             f"{video_path.with_suffix('.toml').name} beside it) and no --fps: the capture rate is unknown")
        return Clip(float(fps), None, rig.load_layout(), rig.load_camera(), dynamics.build(load_manipulator(DEFAULT_MODEL)),
                    None, None, None)
    sc = rig.load_sidecar(sidecar)
    if fps is not None and abs(fps / sc.capture_fps - 1) > 1e-9:
        _warn(f"{video_path}: --fps {fps:g} overrides the sidecar's capture rate {sc.capture_fps:g} Hz")
    arm = load_manipulator(sc.model)
    q0 = np.asarray(sc.joints, float)
    check_joints(q0, arm, sidecar, "joints_deg")
    return Clip(float(fps if fps is not None else sc.capture_fps), sc.start_time, rig.load_layout(sc.layout),
                rig.load_camera(sc.camera), dynamics.build(arm), q0, sc.frames, str(sidecar))


def track(video_path, *, sidecar=None, fps=None, out_dir=None, progress=True) -> TrackResult:
    """Track a clip (video file or folder of frames) and measure its ejection.

    Raises PipelineError (one line) on bad input; warns (TrackWarning) where the run can go
    on honestly: unknown marker ids, a container frame rate or count that disagrees with the
    capture or decoded ones, gaps too long to fill.
    """
    from pipeline.track import markers as mk
    from pipeline.track import measure as ms
    from pipeline.track.events import frame_schedule
    from pipeline.track.poses import fill_gaps

    video_path = Path(video_path)
    source = open_frames(video_path)
    if isinstance(source, VideoFrames):
        # the tracking loop keeps one core busy and decoding runs beside it in a thread: the
        # decoder gets the other cores (on two, one decoder thread: less CPU time than two
        # threads contending with the tracker for the same cores)
        source = replace(source, threads=max(1, _cores() - 1))
    clip = resolve_clip(video_path, sidecar, fps)
    am = clip.am
    claimed_fps, claimed_n = source.claimed()
    with warnings.catch_warnings(record=True) as log:
        warnings.simplefilter("always", TrackWarning)
        if claimed_fps is not None and abs(claimed_fps / clip.fps - 1) > 1e-3:
            _warn(f"{video_path}: the container says {claimed_fps:g} frames/s, the capture rate is "
                  f"{clip.fps:g} Hz (playback rate; the capture rate is used)")
        try:
            tracks = mk.track_markers(source, clip.layout, progress=progress, total=claimed_n or clip.frames,
                                      camera=clip.camera)
        except ValueError:
            raise InputError(video_path, "", "no frames could be decoded (empty, truncated or not a video)") from None
        n = tracks.n_frames
        if clip.frames is not None and n != clip.frames:
            if n > clip.frames:
                raise InputError(clip.sidecar, "frames", f"the sidecar declares {clip.frames} frames, "
                                 f"{video_path.name} decodes to {n}: it does not describe this file")
            _warn(f"{video_path}: decoded {n} frames, the sidecar declares {clip.frames} (truncated?); "
                  "measuring the frames there are")
        elif claimed_n is not None and n != claimed_n:
            _warn(f"{video_path}: the container claims {claimed_n} frames, {n} decoded (the decoded count is used)")
        if tracks.unknown:
            _warn(f"{video_path}: marker ids {sorted(tracks.unknown)} are not in the layout "
                  f"{clip.layout.source} (ignored)")
        groups = tuple(am.arm.bodies[g[0]].name for g in am.arm.rigid_groups())
        base_cols = [tracks.ids.index(m.id) for m in clip.layout.on_body(groups[0])]
        if not base_cols or not np.isfinite(tracks.corners[:, base_cols]).any():
            raise InputError(video_path, "base markers", f"none of the base markers "
                             f"{[m.id for m in clip.layout.on_body(groups[0])]} was found in any of {n} frames")
        try:
            pp = mk.to_plane(tracks, clip.layout, clip.camera)
        except ValueError as exc:
            raise InputError(video_path, "reference markers", str(exc)) from None
        gp = mk.fit_groups(pp, clip.layout, groups)
        capture, repeated = frame_schedule(gp.poses[:, 0, 1], tracks.change)
        if repeated.any() or capture[-1] != n - 1:
            _warn(f"{video_path}: the recorder repeated {int(repeated.sum())} frame(s) (left out) and lost "
                  f"{int(capture[-1] - (n - 1))} (times shifted after them)")
        # analyse on the capture grid: lost captures and repeated frames are gaps
        K = int(capture[-1]) + 1
        poses = np.full((K, len(groups), 3), np.nan)
        poses[capture[~repeated]] = gp.poses[~repeated]
        t = (clip.start_time or 0.0) + np.arange(K) / clip.fps
        max_gap = max(1, int(round(MAX_GAP * clip.fps)))
        filled = np.zeros((K, len(groups)), bool)
        for g, name in enumerate(groups):
            vals = poses[:, g].copy()
            ok = np.isfinite(vals[:, 2])
            vals[ok, 2] = np.unwrap(vals[ok, 2])
            poses[:, g], filled[:, g], long_gaps = fill_gaps(vals, max_gap)
            for a, b in long_gaps:
                _warn(f"{video_path}: group {name} not seen at captures {a}..{b} "
                      f"({(b - a + 1) / clip.fps * 1e3:.0f} ms; left empty)")
        try:
            # a sidecar start time puts the clock's zero at the push (a trigger): times count from
            # it; without one the push start is measured and times count from that
            m = ms.analyse(t, poses, am, clip.q0, push_clock=clip.start_time is not None)
        except (ValueError, IndexError, np.linalg.LinAlgError) as exc:
            raise PipelineError(f"{video_path}: cannot measure the ejection: {exc}") from None
        t0, t0_unc = m.extra["push_start"]
        if clip.start_time is not None and abs(t0) > PUSH_CLOCK_FRAMES / clip.fps + 4 * t0_unc:
            _warn(f"{video_path}: the push starts {t0 * 1e3:+.1f} ms on the sidecar's clock, which should "
                  f"start at it (start_time_s {clip.start_time:g}); the times reported are on that clock")
        if clip.start_time is None:  # put the tables on the push clock too
            t = t - t0
    caught = [str(w.message) for w in log if issubclass(w.category, TrackWarning)]
    for w in log:  # re-raised for the caller, ours from here, any other where it arose
        if issubclass(w.category, TrackWarning):
            warnings.warn(str(w.message), TrackWarning, stacklevel=2)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

    tracks_df = tracks_frame(t[capture], groups, poses[capture], gp, filled[capture])
    signals_df = signals_frame(t, m)
    measured = measured_json(m, clip, n)
    if out_dir is not None:
        write_outputs(Path(out_dir), tracks_df, signals_df, measured)
    return TrackResult(tracks_df, signals_df, measured, m, clip, n, tuple(caught))


# --------------------------------------------------------------------------------------------
# outputs


def tracks_frame(t, groups, poses, gp, filled) -> pd.DataFrame:
    """Tidy per frame and group table (TRACK_COLUMNS), mm and deg."""
    n, G = len(t), len(groups)
    return pd.DataFrame({
        "frame": np.repeat(np.arange(n), G),
        "t_s": np.repeat(t, G),
        "body": np.tile(np.array(groups, dtype=object), n),
        "x_mm": poses[:, :, 0].ravel() * 1e3,
        "z_mm": poses[:, :, 1].ravel() * 1e3,
        "angle_deg": np.degrees(poses[:, :, 2]).ravel(),
        "markers": gp.n_markers.ravel(),
        "residual_mm": gp.residual.ravel() * 1e3,
        "filled": filled.ravel(),
    }, columns=TRACK_COLUMNS)


def signals_frame(t, m) -> pd.DataFrame:
    """Per frame signals: base travel and velocity, plane joint angles and rates (mm, deg)."""
    cols = {"t_s": t, "base_travel_mm": m.signals["travel"] * 1e3, "base_velocity_mm_s": m.signals["velocity"] * 1e3}
    for k in m.joints:
        cols[f"joint{k}_deg"] = np.degrees(m.signals[f"joint{k}"])
        cols[f"joint{k}_rate_deg_s"] = np.degrees(m.signals[f"joint{k}_rate"])
    return pd.DataFrame(cols)


def measured_json(m, clip: Clip, n_frames: int) -> dict:
    """The characteristics (truth schema) with ``..._unc`` beside each, and the attitude."""
    ch = m.characteristics.to_json()
    u = m.uncertainty
    scale = {"ejection_time_s": 1.0, "ejection_velocity_mm_s": 1e3, "stable_time_s": 1.0,
             "stable_velocity_mm_s": 1e3, "angular_velocity_deg_s": math.degrees(1.0)}
    names = {"ejection_time_s": "ejection_time", "ejection_velocity_mm_s": "ejection_velocity",
             "joint_change_at_separation_deg": "joint_change_at_separation", "stable_time_s": "stable_time",
             "joint_change_at_stable_deg": "joint_change_at_stable", "stable_velocity_mm_s": "stable_velocity",
             "angular_velocity_deg_s": "angular_velocity"}
    out = {}
    for key, value in ch.items():
        out[key] = value
        unc = u[names[key]]
        if isinstance(unc, dict):
            out[key + "_unc"] = {str(j): math.degrees(v) for j, v in sorted(unc.items())}
        else:
            out[key + "_unc"] = None if unc is None else unc * scale[key]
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
    out["capture_rate_hz"] = clip.fps
    out["frames"] = n_frames
    return out


def write_outputs(out_dir: Path, tracks: pd.DataFrame, signals: pd.DataFrame, measured: dict) -> None:
    """Write tracks.csv, signals.csv and measured.json into ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tracks.to_csv(out_dir / "tracks.csv", index=False, float_format="%.6f")
    signals.to_csv(out_dir / "signals.csv", index=False, float_format="%.6f")
    (out_dir / "measured.json").write_text(json.dumps(measured, indent=2) + "\n")
