"""Track stage: footage of an ejection test -> marker tracks, group poses, signals and the
measured characteristics, all SI, in one typed :class:`TrackResult`.

``track(source, clip)`` takes a frame source (:mod:`pipeline.track.frames`) and a
:class:`Clip` (what the stage needs beside the frames, built by the workflow from the test's
sidecar and model) and returns the result in memory. The record files (``tracks.csv``,
``signals.csv``, ``measured.json``) have one writer and one reader, :mod:`pipeline.track.record`.

Modules: ``frames`` (video files and image folders), ``detect`` (ArUco + template fit),
``plane`` (undistortion, image -> table mapping), ``markers`` (the tracking loop, image ->
plane, group fits), ``poses`` (rigid fit, gaps), ``joints`` (model side: joint angles,
attitude, angular momentum), ``events`` (local fits, events), ``measure`` (the array core
from poses to a Measurement), ``record`` (the files).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.common import Finding
from pipeline.errors import InputError, PipelineError
from pipeline.track.frames import FrameSource, VideoFrames

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Clip", "MAX_GAP", "TrackResult", "track"]

#: Gaps up to this long (s) are interpolated and flagged; longer ones are reported.
MAX_GAP = 0.020
#: A push start measured further than this (frames, plus 4 sigma) from the sidecar's clock
#: origin is reported (the start fit is good to about 1.5 frames on rendered clips).
PUSH_CLOCK_FRAMES = 3.0
#: Frames kept in memory while tracking (every k-th), for the report's pictures (at most
#: k/2 frames from the instant they show) and the reference surround watch (which compares
#: frames 10 apart). Every kept frame is fresh memory: at 1.3 MB, 0.5 ms of page faults,
#: 0.03 s over the sample's 583 frames for k = 10 against k = 5.
KEEP_EVERY = 10


@dataclass(frozen=True)
class Clip:
    """What the track stage knows about a clip beside its frames: capture rate ``fps`` (Hz),
    ``start_time`` of frame 0 relative to the push start (s; None where unknown: the push
    start is then measured), the rig's ``layout`` and ``camera``, the arm model ``am`` (the
    same one the prediction uses), the set-up attitude ``q0`` (n,) rad or None, the frame
    count the sidecar declares or None, and ``name`` (the footage's path, for messages)."""

    fps: float
    start_time: float | None
    layout: object
    camera: object
    am: object
    q0: np.ndarray | None
    frames: int | None
    name: str
    mapping: str = "auto"  # image -> table: "auto", "camera model" or "homography" (markers.MAPPINGS)
    frame_times: object = None  # the sidecar's frame_times CSV (Path) or None (timing.decide)


@dataclass(frozen=True)
class TrackResult:
    """The track stage's output, SI.

    - ``track_columns``: per decoded frame and rigid group, SI column name -> (F*G,) array
      (:data:`record.TRACK_COLUMNS`): frame, t_s, body, x_m, z_m, heading_rad, markers,
      residual_m, filled; :attr:`tracks` is the same as a DataFrame;
    - ``signal_columns``: per capture (:data:`record.SIGNAL_COLUMNS`): t_s, base_travel_m,
      base_velocity_m_s and per plane joint k: joint<k>_rad, joint<k>_change_rad (from the
      rest value the tracker measured), joint<k>_rate_rad_s; :attr:`signals` as a DataFrame;
    - ``measured``: the characteristics in the ``measured.json`` schema (edge units);
    - ``findings``: what the stage noticed (also in ``measured["findings"]``);
    - ``n_frames``: frames decoded; ``measurement``: the SI Measurement (None when reopened
      from a record); ``frames``: the grey frames the record's pictures show (first, push start,
      separation, stable, last), decoded index -> (H, W)
      uint8 (empty when reopened).

    The tables are columns, not DataFrames, so that tracking and writing the record never
    load pandas (0.2 s of the command's start-up); the DataFrames are built on first use.
    """

    track_columns: dict
    signal_columns: dict
    measured: dict
    findings: tuple[Finding, ...]
    n_frames: int
    measurement: object = None
    frames: dict = None
    mapping: object = None  # markers.MappingInfo: which image -> table mapping, its accuracy at the arm
    markers: object = None  # markers.MarkerTracks: image corners per decoded frame (for the overlay)
    plane: object = None  # markers.PlanePoints: the mapping per decoded frame (for the overlay)

    @cached_property
    def tracks(self) -> pd.DataFrame:
        """``track_columns`` as a DataFrame (columns in :data:`record.TRACK_COLUMNS` order)."""
        import pandas as pd

        return pd.DataFrame(dict(self.track_columns))

    @cached_property
    def signals(self) -> pd.DataFrame:
        """``signal_columns`` as a DataFrame."""
        import pandas as pd

        return pd.DataFrame(dict(self.signal_columns))


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _check_reaches_stroke(t: np.ndarray, z: np.ndarray, am, q0, name: str) -> None:
    """A clip that ends before the base has travelled the spring stroke holds no separation:
    say so in one line, with how long to record (twice the spring's separation time
    pi/2 sqrt(m/k) for this arm, m the effective mass at the set-up attitude)."""
    from pipeline.model import dynamics

    ok = np.isfinite(z)
    if ok.sum() < 2:
        return
    travel = z - float(np.median(z[ok][:5]))
    stroke = am.arm.esd.compression
    reached = float(np.nanmax(travel))
    if reached >= stroke:
        return
    mass = (dynamics.effective_mass(am, q0, am.arm.plane_joints) if q0 is not None
            else sum(b.mass for b in am.arm.bodies))
    t_sep = 0.5 * math.pi * math.sqrt(mass / am.arm.esd.rail_stiffness)
    raise PipelineError(f"{name}: the clip ends at {float(t[ok][-1]):.2f} s before the base has travelled the "
                        f"{stroke * 1e3:.0f} mm stroke (it reached {max(reached, 0.0) * 1e3:.0f} mm); record at least "
                        f"{2 * t_sep:.2f} s from the push start (twice the {t_sep:.2f} s separation time expected for "
                        "this arm)")


class _Keep:
    """Iterate a frame source, keep every ``every``-th frame and the last, and check the first
    frame's size against the camera's (a half-size video must not be measured at full scale)."""

    def __init__(self, source, every: int, size: tuple[int, int] | None, name: str, camera_file: str):
        self.source, self.every, self.size, self.name, self.camera_file = source, every, size, name, camera_file
        self.kept: dict[int, np.ndarray] = {}

    def __iter__(self):
        last = None
        for i, frame in enumerate(self.source):
            if i == 0 and self.size is not None and (frame.shape[1], frame.shape[0]) != tuple(self.size):
                raise InputError(self.name, "", f"frames are {frame.shape[1]} x {frame.shape[0]} px, the camera file "
                                 f"{self.camera_file} says {self.size[0]} x {self.size[1]}: use the camera file of "
                                 "this footage (or calibrate one at this resolution)")
            if i == 0:
                shape = frame.shape
            elif frame.shape != shape:
                raise InputError(self.name, "", f"frame {i}{self._file(i)} is {frame.shape[1]} x {frame.shape[0]} px, "
                                 f"the first is {shape[1]} x {shape[0]}: every frame of a clip must have one size")
            if i % self.every == 0:
                self.kept[i] = frame
            last = (i, frame)
            yield frame
        if last is not None:
            self.kept[last[0]] = last[1]

    def _file(self, i: int) -> str:
        files = getattr(self.source, "files", None)
        try:
            return f" ({files()[i].name})" if files is not None else ""
        except (IndexError, TypeError, AttributeError):
            return ""


def track(source: FrameSource, clip: Clip, *, progress: bool = True) -> TrackResult:
    """Track a clip and measure its ejection (SI result, nothing written).

    Raises PipelineError (one line) on bad input; records a :class:`Finding` where the run
    can go on honestly: unknown marker ids, a container frame rate or count that disagrees
    with the capture or decoded ones, lost or repeated frames, gaps too long to fill.
    """
    from pipeline.track import markers as mk
    from pipeline.track import measure as ms
    from pipeline.track import timing as tm
    from pipeline.track.poses import fill_gaps

    name = clip.name
    if isinstance(source, VideoFrames):
        # the tracking loop keeps one core busy and decoding runs beside it in a thread: the
        # decoder gets the other cores (on two, one decoder thread: less CPU time than two
        # threads contending with the tracker for the same cores)
        source = replace(source, threads=max(1, _cores() - 1))
    am = clip.am
    findings: list[Finding] = []
    claimed_fps, claimed_n = source.claimed()
    if claimed_fps is not None and abs(claimed_fps / clip.fps - 1) > 1e-3:
        findings.append(Finding("rate_mismatch", f"the container says {claimed_fps:g} frames/s, the capture rate is "
                                f"{clip.fps:g} Hz (playback rate; the capture rate is used)", "info",
                                value=float(claimed_fps), unit="1/s"))
    kept = _Keep(source, KEEP_EVERY, getattr(clip.camera, "size", None), name, getattr(clip.camera, "source", ""))
    try:
        tracks = mk.track_markers(kept, clip.layout, progress=progress, total=claimed_n or clip.frames,
                                  camera=clip.camera, mapping=clip.mapping)
    except ValueError:
        raise InputError(name, "", "no frames could be decoded (empty, truncated or not a video)") from None
    n = tracks.n_frames
    if clip.frames is not None and n != clip.frames:
        if n > clip.frames:
            raise InputError(name, "frames", f"the sidecar declares {clip.frames} frames, the footage decodes "
                             f"to {n}: it does not describe this file")
        findings.append(Finding("truncated", f"decoded {n} frames, the sidecar declares {clip.frames} (truncated?); "
                                "measuring the frames there are", "degraded", (n, clip.frames - 1), float(n), "frames"))
    elif claimed_n is not None and n != claimed_n:
        findings.append(Finding("count_mismatch", f"the container claims {claimed_n} frames, {n} decoded (the "
                                "decoded count is used)", "info", value=float(n), unit="frames"))
    if tracks.unknown:
        findings.append(Finding("unknown_markers", f"marker ids {sorted(tracks.unknown)} are not in the layout "
                                f"{clip.layout.source} (ignored)", "info"))
    groups = tuple(am.arm.bodies[g[0]].name for g in am.arm.rigid_groups())
    base_cols = [tracks.ids.index(m.id) for m in clip.layout.on_body(groups[0])]
    if not base_cols or not np.isfinite(tracks.corners[:, base_cols]).any():
        raise InputError(name, "base markers", f"none of the base markers "
                         f"{[m.id for m in clip.layout.on_body(groups[0])]} was found in any of {n} frames")
    exclude, surround = _moving_surrounds(kept.kept, tracks, clip.layout, mk.choose_mapping(clip.camera, clip.mapping))
    findings += surround
    try:
        pp = mk.to_plane(tracks, clip.layout, clip.camera, mapping=clip.mapping, exclude=exclude)
    except ValueError as exc:
        raise InputError(name, "reference markers", str(exc)) from None
    mapping = mk.mapping_info(tracks, pp, clip.layout, clip.camera)
    findings.append(mapping.finding())
    if (misfit := mapping.misfit_finding()) is not None:
        findings.append(misfit)
    gp = mk.fit_groups(pp, clip.layout, groups)
    if gp.left_out:
        shown = ", ".join(f"{m} in {k} frame(s)" for m, k in sorted(gp.left_out.items()))
        findings.append(Finding("marker_outliers", f"markers left out of their group's fit where they lay off the "
                                f"others' rigid pose by over {mk.OUTLIER_RATIO:g} times the typical distance, in the "
                                f"frame or steadily over {2 * mk.OUTLIER_HALF + 1} frames (a glint, a partial "
                                f"occlusion), and in runs of up to {mk.OUTLIER_BRIDGE} frames between two such: "
                                f"{shown}", "info", value=float(sum(gp.left_out.values())), unit="frames"))
    coding = _coding(source)
    timing, timing_findings = tm.decide(n, clip.fps, gp.poses[:, 0, 1], tracks.change,
                                        source_times=getattr(source, "timestamps", lambda: None)(),
                                        frame_times=clip.frame_times, source=Path(name).name,
                                        lossy=coding is not None and coding.lossy)
    findings += timing_findings
    missing = getattr(source, "missing", lambda: [])()
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        findings.append(Finding("missing_frames", f"the frame folder lacks {shown} ({len(missing)} file(s)): "
                                "each is a lost capture, its time left empty", "warning", value=float(len(missing)),
                                unit="files"))
    capture, repeated = timing.capture, timing.left_out
    # analyse on the capture grid: lost captures and repeated frames are gaps
    K = int(capture[-1]) + 1
    poses = np.full((K, len(groups), 3), np.nan)
    poses[capture[~repeated]] = gp.poses[~repeated]
    t = (clip.start_time or 0.0) + np.arange(K) / clip.fps
    max_gap = max(1, int(round(MAX_GAP * clip.fps)))
    filled = np.zeros((K, len(groups)), bool)
    # a stale picture opening or ending the clip leaves its capture empty: nothing was lost there
    stale_end = set(capture[repeated].tolist()) - set(capture[~repeated].tolist())
    for g, group in enumerate(groups):
        vals = poses[:, g].copy()
        ok = np.isfinite(vals[:, 2])
        vals[ok, 2] = np.unwrap(vals[ok, 2])
        poses[:, g], filled[:, g], long_gaps = fill_gaps(vals, max_gap)
        for a, b in long_gaps:
            if (a == 0 or b == K - 1) and stale_end.issuperset(range(a, b + 1)):
                continue
            findings.append(Finding("group_gap", f"group {group} not seen at captures {a}..{b} "
                                    f"({(b - a + 1) / clip.fps * 1e3:.0f} ms; left empty)", "degraded",
                                    (int(a), int(b)), (b - a + 1) / clip.fps, "s"))
    _check_reaches_stroke(t, poses[:, 0, 1], am, clip.q0, name)
    rail_px = ms.rail_pixels(tracks.corners[:, base_cols].mean(axis=2), gp.poses[:, 0, 1], am.arm.esd.compression)
    keyframe_z = _keyframe_values(coding, n, capture, timing.repeated, gp.poses[:, 0, 1], K)
    keyframe_headings = None if keyframe_z is None else np.column_stack(
        [_keyframe_values(coding, n, capture, timing.repeated, gp.poses[:, g, 2], K) for g in range(len(groups))])
    try:
        # a sidecar start time puts the clock's zero at the push (a trigger): times count from
        # it; without one the push start is measured and times count from that
        m = ms.analyse(t, poses, am, clip.q0, push_clock=clip.start_time is not None, rail_px=rail_px,
                       keyframe_z=keyframe_z, keyframe_headings=keyframe_headings)
    except (ValueError, IndexError, np.linalg.LinAlgError) as exc:
        raise PipelineError(f"{name}: cannot measure the ejection: {exc}") from None
    findings += _correction_findings(m, source)
    t0, t0_unc = m.extra["push_start"]
    if clip.start_time is not None and abs(t0) > PUSH_CLOCK_FRAMES / clip.fps + 4 * t0_unc:
        findings.append(Finding("push_clock", f"the push starts {t0 * 1e3:+.1f} ms on the sidecar's clock, which "
                                f"should start at it (start_time_s {clip.start_time:g}); the times reported are on "
                                "that clock", "warning", value=float(t0), unit="s"))
    # the timing decision's own uncertainty between the clock's origin and t_r: its undecided
    # events, and the frames where the motion could not have shown a lost capture
    t_r = m.extra["separation"][0]
    t_a = -1.0 if clip.start_time is not None else t0 - t[0]
    u_timing = timing.u_between(t_a, t_r - t[0])
    blind, u_blind = tm.unconfirmed(timing, t_a, t_r - t[0])
    findings += blind
    # ... and those inside the velocity's fit window, which would bend the travel it fits
    half = m.extra["velocity_window"]
    late = tm.blind_frames(timing, t_r - t[0] - half, t_r - t[0] + half)
    # ... and the places the decision examined, whose own spread (an undecided lost capture
    # taken as the likelier reading, say) moves the velocity as a capture more or less there
    examined = tm.examined(timing, len(capture))
    rates = ms.lost_capture_rates(t, m.signals["travel"], am.arm.esd.compression, half,
                                  capture[np.concatenate([late, [e.frame for e in examined]]).astype(int)],
                                  m.extra["separation_jump"], m.extra["stick_knots"], m.extra.get("push_bend"))
    blind_v, u_blind_v = tm.unconfirmed_velocity(late, rates[:len(late)], m.characteristics.ejection_velocity)
    findings += blind_v
    u_decision_v = tm.decision_velocity(examined, rates[len(late):])
    # the camera shake taken the other way, where the footage could not say which is right
    u_shake = 0.0
    if pp.shake is not None:
        change = None
        if pp.other is not None:
            change = _shake_rate_change(pp, clip.layout, groups, gp, capture, repeated, t, m, am, half)
            u_shake = abs(change) if math.isfinite(change) else 0.0  # NaN: no crossing the other way
        findings.append(pp.shake.finding(change))
    # the camera file's own stated uncertainty, which the clip cannot show, carried to the arm
    cam_effect = None
    if pp.kind == "camera model":
        cam_effect = _camera_file_effect(tracks, clip.layout, clip.camera, groups, m, pp, gp, capture, t, half)
        findings.append(cam_effect.finding())
    elif clip.camera.intrinsics_cov is not None:
        findings.append(Finding("camera_file", "the camera file's stated uncertainty is not carried through the "
                                "homography, which uses only its distortion (the mapping finding says what the "
                                "homography implies)", "info"))
    unc = dict(m.uncertainty)
    # (a value it could not carry, NaN, is left out here: its finding says so)
    cam_scale = cam_effect.scale if cam_effect is not None and math.isfinite(cam_effect.scale) else 0.0
    u_cam_t = cam_scale * am.arm.esd.compression / abs(m.characteristics.ejection_velocity)  # the stroke's crossing
    unc["ejection_time"] = float(np.sqrt(unc["ejection_time"] ** 2 + u_timing**2 + u_blind**2 + u_cam_t**2))
    if cam_effect is not None:
        # the spin (the slope's, or the momentum's: both follow the headings' common turn) and
        # the stable velocity (the centre of mass's displacement over the flight)
        if cam_effect.spin is not None and math.isfinite(cam_effect.spin):
            unc["angular_velocity"] = float(math.hypot(unc["angular_velocity"], cam_effect.spin))
        if cam_effect.flight_scale is not None and math.isfinite(cam_effect.flight_scale):
            unc["stable_velocity"] = float(math.hypot(unc["stable_velocity"],
                                                      cam_effect.flight_scale * m.characteristics.stable_velocity))
        for key, extra in (("joint_change_at_separation", cam_effect.joints),
                           ("joint_change_at_stable", cam_effect.joints_stable)):
            if isinstance(unc.get(key), dict):
                unc[key] = {k: float(math.hypot(u, e if math.isfinite(e := extra.get(k, 0.0)) else 0.0))
                            for k, u in unc[key].items()}
    initial_unc = m.initial_measured_unc
    if cam_effect is not None and cam_effect.joints_rest:  # the rest attitude, the theory's input
        extra = np.array([cam_effect.joints_rest.get(k, 0.0) for k in m.joints])
        initial_unc = np.hypot(initial_unc, np.where(np.isfinite(extra), extra, 0.0))
    budget = {**m.extra["velocity_budget"], "unconfirmed": u_blind_v, "timing": u_decision_v, "shake": u_shake}
    if cam_effect is not None and cam_effect.stated:  # (a file stating nothing: its finding says so)
        budget["camera_file"] = cam_scale * abs(m.characteristics.ejection_velocity)
    unc["ejection_velocity"] = float(np.sqrt(sum(u**2 for u in budget.values())))  # the budget's root sum square
    m = replace(m, uncertainty=unc, initial_measured_unc=initial_unc, extra={**m.extra, "velocity_budget": budget})
    if clip.start_time is None:  # put the tables on the push clock too
        t = t - t0

    from pipeline.track import record

    track_cols = record.track_columns(t[capture], groups, poses[capture], gp.n_markers, gp.residual, filled[capture])
    signal_cols = record.signal_columns(t, m)
    measured = record.measured_json(m, clip.fps, n, findings)
    measured["timing"] = {**timing.to_json(), "u_t_r_timing_s": u_timing, "u_t_r_unconfirmed_s": u_blind,
                          "u_v_unconfirmed_m_s": u_blind_v}
    measured["mapping"] = {**mapping.to_json(), "camera_file": None if cam_effect is None else cam_effect.to_json()}
    frames = _pictures(kept.kept, t[capture], measured)
    return TrackResult(track_cols, signal_cols, measured, tuple(findings), n, m, frames, mapping, tracks, pp)


def _camera_file_effect(tracks, layout, camera, groups, m, pp, gp, capture, t, half, samples: int = 12):
    """:func:`camera_error.camera_file_effect` at this clip's moments: a frame at rest (20 ms
    before the push), the ends of the velocity's window about separation, separation, the
    stable time if there is one, the flight's (where the momentum's and the stable velocity's
    frames start, 2 HALF_SMOOTH after separation; where the spin's start: the stable time, or
    there; the last frame), and ``samples`` frames spread over the clip (decoded frames that
    see every group)."""
    from pipeline.track import camera_error as ce
    from pipeline.track import measure as ms

    seen = np.flatnonzero(np.all(np.isfinite(gp.poses[:, :, 2]), axis=1))
    if not len(seen):
        seen = np.arange(len(gp.poses))
    times = t[capture[seen]]
    t_r = m.extra["separation"][0]

    def near(when: float) -> int:
        return int(seen[np.argmin(np.abs(times - when))])

    frames = {"rest": near(m.extra["push_start"][0] - 0.02), "before": near(t_r - half), "after": near(t_r + half),
              "separation": near(t_r)}
    stable = m.characteristics.stable_time
    if stable is not None:
        origin = 0.0 if m.extra["push_clock"] else m.extra["push_start"][0]
        frames["stable"] = near(stable + origin)
    frames["flight"], frames["end"] = near(t_r + 2 * ms.HALF_SMOOTH), int(seen[-1])
    frames["spin"] = frames.get("stable", frames["flight"])
    spin_s = float(times[-1] - t[capture[frames["spin"]]])
    spread = seen[np.unique(np.linspace(0, len(seen) - 1, min(samples, len(seen))).round().astype(int))]
    return ce.camera_file_effect(tracks.corners, tracks.ids, layout, camera, groups, m.joints, frames, spread,
                                 pp.excluded, spin_s if spin_s > 0 and frames["end"] > frames["flight"] else None)


def _shake_rate_change(pp, layout, groups, gp, capture, repeated, t, m, am, half) -> float:
    """How far (m/s) the ejection velocity moves with the camera shake taken the other way
    (``pp.other``): the base's rail coordinate of both mappings on the capture grid, their
    difference (its value at rest taken out, as the travel's rest is) added to the travel; NaN
    where that reading has no crossing (:func:`measure.rate_change`)."""
    from pipeline.track import markers as mk
    from pipeline.track import measure as ms

    other = mk.fit_groups(replace(pp, points=pp.other, other=None), layout, groups[:1]).poses[:, 0, 1]  # the base
    K = len(t)
    delta = np.full(K, np.nan)
    delta[capture[~repeated]] = (other - gp.poses[:, 0, 1])[~repeated]
    ok = np.isfinite(delta)  # the base is seen the other way wherever it is seen this way
    delta = np.interp(np.arange(K), np.flatnonzero(ok), delta[ok])
    rest = t < m.extra["push_start"][0]
    delta -= float(np.mean(delta[rest])) if rest.any() else float(delta[0])
    return ms.rate_change(t, m.signals["travel"], delta, am.arm.esd.compression, half, m.extra["separation_jump"],
                          m.extra["stick_knots"], m.extra.get("push_bend"))


def _moving_surrounds(kept: dict, tracks, layout, kind: str) -> tuple[frozenset[int], list[Finding]]:
    """The references to leave out of the mapping because something moves beside them
    (:mod:`pipeline.track.surround`, on the frames ``kept`` while tracking), and the finding
    that says so. They are kept, with a warning, where too few references in view would remain
    (two for the camera model, three for the homography)."""
    from pipeline.track import surround as su

    refs = [r.id for r in layout.references if r.id in tracks.ids]
    cols = [tracks.ids.index(r) for r in refs]
    # the references in view (in at least half the frames): only they can stand in for others
    seen = np.all(np.isfinite(tracks.corners[:, cols]), axis=(2, 3)).mean(axis=0) >= 0.5 if cols else []
    refs, cols = [r for r, s in zip(refs, seen) if s], [c for c, s in zip(cols, seen) if s]
    if not refs or len(kept) < 3:
        return frozenset(), []
    step, since = su.surround_change(kept, tracks.corners[:, cols])
    moving, typical = su.changing(step, since)
    if not moving.any():
        return frozenset(), []
    ids = [r for r, m in zip(refs, moving) if m]
    worst = float(np.nanmax(since[:, moving]))
    text = (f"reference marker(s) {ids}: something moves beside them (their surround changes by up to "
            f"{worst:.0f} grey levels; {typical:.1f} between frames elsewhere), and a blur carries the surround "
            "into a marker's fitted edges")
    left = len(refs) - len(ids)
    if left < (2 if kind == "camera model" else 3):
        return frozenset(), [Finding("reference_surround", text + f"; kept, since only {left} other(s) would remain: "
                                     "fix references away from the arm's path", "warning", value=worst, unit="grey")]
    return frozenset(ids), [Finding("reference_surround", text + "; left out of the mapping", "info",
                                    value=worst, unit="grey")]


def _correction_findings(m, source) -> list[Finding]:
    """What the measurement corrected for or took from the model, as info findings: the rest
    level's pixel-locking error, a held joint's rest angle from the push, the acceleration jump
    at separation in the velocity fit, a velocity read from the keyframes alone, and a lossy
    video's offset of predicted frames (measured, or allowed for) in the travel and in the
    links' headings."""
    from pipeline.track import measure as ms

    out = []
    lock, head, off = (m.extra.get(k) for k in ("pixel_locking", "heading_locking", "codec_offset"))
    rail = m.extra.get("rail_heading")
    if lock is not None and lock.axes:
        heading = ("" if rail is not None else f" and base heading at rest by {-math.degrees(head.at_zero) * 1e3:+.1f} mdeg")
        out.append(Finding("pixel_locking", f"rest level corrected by {-lock.at_zero * 1e3:+.3f} mm "
                           f"(+- {lock.at_zero_unc * 1e3:.3f}){heading} for the tracker's pixel locking "
                           f"(periodic error of amplitude {lock.amplitude * 1e3:.3f} mm, fitted over the push)",
                           "info", value=float(-lock.at_zero), unit="m"))
    if rail is not None:
        out.append(Finding("rail_heading", f"base heading at rest taken from the push, where the rail holds it: "
                           f"{-math.degrees(rail[0]) * 1e3:+.1f} +- {math.degrees(rail[1]) * 1e3:.1f} mdeg from the frames "
                           "at rest, which share one draw of the tracker's error on the base markers", "info",
                           value=float(-math.degrees(rail[0])), unit="deg"))
    through = m.extra.get("held_through", {})
    for k, (shift, unc, scatter) in sorted(m.extra.get("held_rest", {}).items()):
        # (a joint held through separation has its change from a line instead: see below)
        scattered = ("" if k in through else f"; its readings while held scatter by {math.degrees(scatter) * 1e3:.1f} "
                     "mdeg rms, which its change's uncertainty holds")
        out.append(Finding("held_rest", f"joint {k} stays held by friction into the push: its rest angle is taken "
                           f"from those frames, where its links move across the pixels ({math.degrees(shift) * 1e3:+.1f} "
                           f"+- {math.degrees(unc) * 1e3:.1f} mdeg from the frames at rest, which share one draw of the "
                           f"tracker's and the codec's error){scattered}", "info",
                           value=float(math.degrees(shift)), unit="deg"))
    for k, (change, unc, until, weight, span) in sorted(through.items()):
        how = ("off a straight line over all the frames it is held for, not a local fit at separation" if weight >= 1
               else f"{weight:.2f} off a straight line over all the frames it is held for and {1 - weight:.2f} off a "
                    "local fit at separation (held that little after separation)")
        out.append(Finding("held_through", f"joint {k} stays held by friction from the push start through separation "
                           f"(within {math.degrees(span):.2g} deg for {(until - m.t0) * 1e3:.0f} ms): its change at "
                           f"separation, {math.degrees(change) * 1e3:+.1f} +- {math.degrees(unc) * 1e3:.1f} mdeg, is read "
                           + how, "info", value=float(math.degrees(change)), unit="deg"))
    jump, own = m.extra.get("separation_jump"), m.extra.get("separation_jump_samples")
    if jump is not None:
        z, u_v = m.extra.get("separation_jump_tension", (0.0, 0.0))
        text = (f"ejection velocity fitted with the arm model's jump of the base acceleration at separation, "
                f"{jump[0]:+.3f} +- {jump[1]:.3f} m/s^2 (the rail letting go of x and yaw); the travel alone gives "
                f"{own[0]:+.3f} +- {own[1]:.3f} m/s^2")
        weight = m.extra["velocity_fit"].weight
        if weight > 0:
            lo, hi = ms.JUMP_TENSION
            text += (f", {z:+.1f} standard deviations off: something the fit does not model may act near "
                     f"separation (a joint sticking just before it, a slow error in the positions); weighing that "
                     f"at {weight:.2f} (0 up to {lo:g} deviations, 1 from {hi:g}), u(v) holds that share of the "
                     f"two fits' difference, {u_v * 1e3:.2f} mm/s")
        # a warning where the travel more likely than not disagrees with the model (the weight's
        # midpoint), information below
        out.append(Finding("separation_jump", text, "warning" if weight >= 0.5 else "info", value=float(jump[0]),
                           unit="m/s^2"))
    for k in m.extra.get("stick_knots", ()):
        t_r = m.extra["separation"][0]
        out.append(Finding("velocity_stick_kink", f"joint {k.joint} sticks {(k.at - t_r) * 1e3:+.1f} +- "
                           f"{k.at_unc * 1e3:.1f} ms from separation, inside the velocity's fit window: the travel is "
                           f"fitted with a further kink there, the arm model's jump of the base acceleration "
                           f"{k.jump:+.3f} +- {k.jump_unc:.3f} m/s^2 as its prior; u(v) holds the change when the "
                           "instant moves by its uncertainty", "info", value=float(k.at - t_r), unit="s"))
    vel = m.extra.get("velocity_fit")
    slow = m.extra.get("slow_wander", 0.0)
    if vel is not None and not math.isfinite(slow):
        out.append(Finding("velocity_slow_error", "the push is too short to read the tracker's slow error from the "
                           f"base's wander across the rail (it takes {ms.slow_push_min():.2f} s from the push start): "
                           "u(v) holds no allowance for it", "warning"))
    elif vel is not None and slow > 0:
        out.append(Finding("velocity_slow_error", f"the base wanders {slow * 1e6:.0f} um (rms, slow part) across the "
                           "rail during the push, where the rail holds it still: the tracker's slow error, which a "
                           f"fit of the travel cannot average; u(v) holds {vel.budget['slow'] * 1e3:.2f} mm/s for it "
                           "along the rail", "info", value=float(slow), unit="m"))
    if vel is not None and vel.other is not None:
        other = vel.other
        out.append(Finding("velocity_keyframes", f"ejection velocity read from {vel.frames} within "
                           f"+-{vel.half * 1e3:.0f} ms of separation (each coded on its own: errors independent), "
                           f"u {vel.unc * 1e3:.2f} mm/s; all frames read {other.fit.rate * 1e3:.1f} mm/s at u "
                           f"{other.unc * 1e3:.2f} mm/s, their predicted frames' errors shared within each keyframe "
                           "interval", "info", value=float(vel.fit.rate), unit="m/s"))
    if off is not None:
        name = Path(getattr(source, "path", "")).name
        if off.n:
            text = (f"lossy video {name}: its predicted frames show the moving base {off.value * 1e3:+.3f} mm "
                    f"(+- {off.unc * 1e3:.3f}, mean) from its {off.n} keyframe(s) in motion; the predicted frames "
                    "are put on the keyframes' footing (following the offset's drift where keyframes are dense; "
                    "where they are not, u(v) allows for a drift through them)")
        else:
            text = (f"lossy video {name}: no keyframe known while the base moves (or the coding unreadable), so "
                    f"the codec's offset of predicted frames is not measured; u(t_r) allows {off.unc * 1e3:.3f} mm for "
                    "it (a keyframe every 12-50 frames, or lossless footage, measures or avoids it)")
        out.append(Finding("codec_offset", text, "info", value=float(off.value), unit="m"))
    heads = m.extra.get("heading_offsets") or {}
    if heads:
        shown = ", ".join(f"joint {k} {math.degrees(o.value) * 1e3:+.1f} +- {math.degrees(o.unc) * 1e3:.1f} mdeg "
                          f"({o.n} keyframes)" for k, o in sorted(heads.items()))
        out.append(Finding("codec_heading_offset", f"lossy video: its predicted frames show the moving links' relative "
                           f"headings off where its keyframes do ({shown}); they are put on the keyframes' footing, "
                           "and each joint change's u holds its offset's", "info",
                           value=float(max(abs(o.value) for o in heads.values())), unit="rad"))
    return out


def _coding(source):
    """The :class:`~pipeline.track.codec.Coding` of a video ``source``, one whose coding
    cannot be read taken as lossy with no keyframe known (so that a codec's offset is allowed
    for, not ignored); None for footage whose every frame stands on its own (image sequences,
    camera files)."""
    from pipeline.track import codec
    from pipeline.track.frames import AVFrames

    if not isinstance(source, (VideoFrames, AVFrames)):
        return None
    return codec.coding(source.path) or codec.Coding("unknown", True, None)


def _keyframe_values(coding, n: int, capture: np.ndarray, repeated: np.ndarray, y: np.ndarray,
                     K: int) -> np.ndarray | None:
    """The values ``y`` (n,) per decoded frame at the keyframes of a lossy inter-frame video
    (its ``coding``, see :func:`_coding`), on the capture grid (K,), NaN elsewhere (a
    keyframe's position stands apart from its neighbours', which is what measures the codec's
    offset, so it is kept here even where the frame-time decision left it out as a spike).
    None for footage whose every frame stands on its own (image sequences, camera files,
    lossless or intra-only video). Where no keyframe is known (or the packets do not match
    the decoded frames): all NaN, so that its offset is allowed for, not ignored."""
    if coding is None or not coding.lossy:
        return None
    out = np.full(K, np.nan)
    if coding.keyframe is None or len(coding.keyframe) != n:
        return out
    key = coding.keyframe & ~repeated
    out[capture[key]] = y[key]
    return out


def _pictures(kept: dict, t: np.ndarray, measured: dict) -> dict:
    """Of the frames kept while tracking, those the record's pictures show: the first and the
    last, and the nearest to the push start, the separation and the stable instant (times
    ``t`` (F,) s per decoded frame, on the tables' clock)."""
    if not kept:
        return {}
    have = np.array(sorted(kept))
    wanted = {int(have[0]), int(have[-1])}
    for key in ("push_start_s", "ejection_time_s", "stable_time_s"):
        te = measured.get(key)
        if key == "push_start_s" and te is not None and abs(te) >= 0.01:
            te = 0.0  # the tables were put on the push clock
        if te is not None and np.isfinite(te):
            wanted.add(int(have[int(np.nanargmin(np.abs(t[np.minimum(have, len(t) - 1)] - te)))]))
    return {i: kept[i] for i in sorted(wanted)}
