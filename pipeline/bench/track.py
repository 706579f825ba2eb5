"""Track-stage benchmark: accuracy against the render stage's truth, and speed against
decoding alone, on the committed sample and on 49 freshly rendered clips (cached in CACHE;
delete it after renderer changes).

The clips cover every writer of :mod:`pipeline.render.writer` (mp4v, H.264 and mpeg4 at
keyframe intervals 12, 20, 25, 30, 60 and 250, H.264 with B-frames, lossless FFV1, PNG and TIFF
sequences, cine, mraw), capture rates of 500, 1000 and 2000 frames/s, recorder
faults of every kind (lost captures, replaced and inserted repeats, with and without a
frame_times file), the five attitudes, and degraded clips (noise x2, shake, a marker hidden
50 ms) with faults, and a second camera (turned 25 deg about its axis, so that the rail
runs diagonally across the pixel grid). Eight more are footage no writer of the render stage
makes (:data:`TRANSCODES`): a lossless render re-encoded through PyAV as HEVC, VP9, AV1,
Motion JPEG, ProRes (10-bit 4:2:2), MPEG-2 with B-frames, colour H.264 in a QuickTime file
and 10-bit H.264, some at a playback rate of 30 frames/s.

``pipeline bench track`` prints one row per clip: the separation instant (error in frames,
the tracker's uncertainty in brackets), the base ejection velocity (error in %), the joint
changes at separation (error in deg), the angular velocity (error against the truth at the
clip's end, see below), the timing decision (method, lost captures, repeats, its extra
uncertainty), whether its capture index per shown frame is the truth's ("schedule"), the time
of tracking / decoding alone (same file; the minimum of ``repeats`` runs on the sample) and
|error| / uncertainty; for the sample also the same ratio start-up included (fresh processes:
``pipeline track`` against one that only decodes, :func:`measure_startup`); then per value the
fraction of clips with |error| < 2u and the worst errors, clean and degraded.

Angular velocity. The truth file's value is the simulation's L / I at its *final* state (the
stable instant, or its t_max when the joints are still sliding then). A clip that ends while
joints still slide cannot see that configuration, so the tracker reports L / I at the last
configuration it sees (or at the stable instant when the clip reaches it); the benchmark
compares it with the simulation's L / I at the same instant ("w truth@end") and prints the
truth file's value beside it.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.bench.geometry import TARGETS as GEOMETRY_TARGETS
from pipeline.common import PROJECT_ROOT

SAMPLE = PROJECT_ROOT / "videos" / "attitude1.mp4"
CACHE = Path(tempfile.gettempdir()) / "pipeline-track-bench"

#: The degraded case of the issue: sensor noise doubled (scene default 1.5 grey), one base
#: marker hidden for 50 ms around separation, camera shake 1.5 px.
DEGRADED = dict(noise=3.0, occlusions=("12:0.24:0.29",), shake_px=1.5)

#: Accuracy bounds the tests hold rendered clips to (degraded ones: twice these).
TARGETS = dict(t_frames=1.0, v_pct=0.5, dq_deg=0.05, w_deg_s=0.1)
#: Accuracy targets of issue 10 for clean clips; clips with drops, repeats or degradation
#: get the second figure (the bench's "targets" column).
ISSUE_TARGETS = dict(t_frames=(0.5, 1.0), v_pct=(0.2, 0.4), dq_deg=(0.02, 0.04), w_deg_s=(0.1, 0.2))
#: What flicker, vignetting and defocus may cost in each error (issue 14; the geometry bench's
#: figure): the harsh-rig clips' targets are the others' times this.
RIG_FACTOR = GEOMETRY_TARGETS["realism_factor"]
#: Options that make a clip "degraded" for the targets.
_DEGRADING = ("noise", "occlusions", "shake_px", "lost", "replaced", "inserted", "drop_frames")


@dataclass(frozen=True)
class Case:
    """One benchmark clip: attitude, seed, and render options (writer, keyframe interval,
    recorder faults, degradation; empty: the scene's defaults)."""

    attitude: str
    seed: int
    options: dict

    @property
    def degraded(self) -> bool:
        return any(k in self.options for k in _DEGRADING)

    @property
    def allowance(self) -> float:
        """The factor on the targets: a harder rig's effects may cost up to RIG_FACTOR (issue 14)."""
        return RIG_FACTOR if "rig" in self.options else 1.0

    def name(self) -> str:
        o = self.options
        parts = [self.attitude, f"s{self.seed}"] + ([f"cam{o['turned_deg']:g}"] if "turned_deg" in o else []) + \
            ([o["rig"]] if "rig" in o else []) + [o.get("transcode") or o.get("writer", "mp4v")]
        if "keyframe_interval" in o:
            parts.append(f"k{o['keyframe_interval']}")
        if "quality" in o:
            parts.append(f"q{o['quality']:g}")
        if "bframes" in o:
            parts.append(f"b{o['bframes']}")
        if "fps" in o:
            parts.append(f"{o['fps']:g}fps")
        for k in ("lost", "replaced", "inserted", "drop_frames"):
            if o.get(k):
                parts.append(f"{k[:3]}{o[k]}")
        if o.get("frame_times"):
            parts.append("ft")
        if "noise" in o:
            parts.append("degraded")
        return "-".join(parts)


#: Re-encodings of a lossless render through codecs the render stage does not write, as lab
#: software exports footage: name -> (PyAV codec, container suffix, pixel format, playback rate
#: frames/s (the container's; the sidecar keeps the capture rate), codec options, colour: the
#: grey frames tinted into RGB first, as a colour camera's).
TRANSCODES = {
    "hevc": ("libx265", "mp4", "yuv420p", 1000, {"crf": "23", "x265-params": "log-level=error"}, False),
    "vp9": ("libvpx-vp9", "webm", "yuv420p", 1000, {"crf": "30", "b": "0", "row-mt": "1", "cpu-used": "4"}, False),
    "av1": ("libsvtav1", "mkv", "yuv420p", 30, {"crf": "35", "preset": "10"}, False),
    "mjpeg": ("mjpeg", "avi", "yuvj420p", 1000, {"qscale": "3"}, False),
    "prores": ("prores_ks", "mov", "yuv422p10le", 1000, {"profile": "3"}, False),
    "mpeg2": ("mpeg2video", "mkv", "yuv420p", 30, {"qscale": "4", "bframes": "2", "gop": "15"}, False),
    "h264-colour": ("libx264", "mov", "yuv420p", 1000, {"crf": "20", "preset": "slow", "bframes": "3", "gop": "60"},
                    True),
    "h264-10bit": ("libx264", "mkv", "yuv420p10le", 1000, {"crf": "20", "gop": "120"}, False),
}


def transcode(sidecar: Path, name: str) -> Path:
    """The clip of ``sidecar`` (lossless) re-encoded as :data:`TRANSCODES` ``name`` beside it,
    with its sidecar and truth files; returns the new sidecar (made once, reused)."""
    import shutil
    from dataclasses import replace

    import av
    import cv2

    from pipeline import rig

    codec, suffix, pix_fmt, rate, options, colour = TRANSCODES[name]
    sc = rig.load_sidecar(sidecar)
    stem = sidecar.with_suffix("").name.replace("-ffv1", "") + f"-{name}"
    out = sidecar.with_name(f"{stem}.{suffix}")
    new = out.with_suffix(".toml")
    if new.exists():
        return new
    # the generic options go to the codec context, the rest to the encoder
    generic = {k: options[k] for k in ("qscale", "bframes", "gop", "b") if k in options}
    box = av.open(str(out.with_name("tmp-" + out.name)), "w")
    stream = box.add_stream(codec, rate=rate, options={k: v for k, v in options.items() if k not in generic})
    cap = cv2.VideoCapture(str(sc.video))
    first = True
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if first:
            stream.width, stream.height, stream.pix_fmt = frame.shape[1], frame.shape[0], pix_fmt
            ctx = stream.codec_context
            if "qscale" in generic:
                ctx.qmin = ctx.qmax = int(generic["qscale"])
            if "bframes" in generic:
                ctx.max_b_frames = int(generic["bframes"])
            if "gop" in generic:
                ctx.gop_size = int(generic["gop"])
            if "b" in generic:
                ctx.bit_rate = int(generic["b"])
            first = False
        if colour:
            tinted = np.clip(frame[..., ::-1].astype(np.float32) * np.float32([1.06, 1.0, 0.92]), 0, 255)
            picture = av.VideoFrame.from_ndarray(tinted.astype(np.uint8), format="rgb24")
        else:
            picture = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame[..., 0]), format="gray")
        for packet in stream.encode(picture):
            box.mux(packet)
    for packet in stream.encode():
        box.mux(packet)
    box.close()
    cap.release()
    out.with_name("tmp-" + out.name).rename(out)
    for ext in (".truth.json", ".truth.csv"):
        shutil.copy(sidecar.with_suffix(ext), new.with_suffix(ext))
    rig.write_sidecar(replace(sc, video=out), new)
    return new


def default_cases() -> list[Case]:
    """49 clips: every writer (mp4v, h264 and mpeg4 at keyframe intervals 12 and 250, lossless
    ffv1, PNG and TIFF sequences, cine, mraw) clean; lost captures, replaced and inserted
    repeats with and without time stamps; degraded clips with faults (one of them twice, at
    H.264's default quality and at crf 18); attitudes 1-5; and four clips through another
    camera (turned 25 deg about its axis: the rail diagonal in the image); two on the geometry
    bench's harsh rig and one with its defocus alone; four H.264 clips with B-frames, one at a
    keyframe every 25 frames, and two at other capture rates (500 and 2000 frames/s); four H.264
    clips at keyframe intervals of 20, 30 (one with B-frames) and 60 frames; eight clips through
    codecs the render stage does not write (:data:`TRANSCODES`)."""
    c = Case
    return [c("attitude2", 12, dict(writer="mp4v", keyframe_interval=250)),
            c("attitude3", 13, dict(writer="h264", keyframe_interval=12)),
            c("attitude4", 14, dict(writer="h264", keyframe_interval=250)),
            c("attitude5", 15, dict(writer="mpeg4", keyframe_interval=12)),
            c("attitude1", 16, dict(writer="ffv1")),
            c("attitude2", 17, dict(writer="png")),
            c("attitude3", 18, dict(writer="cine")),
            c("attitude4", 19, dict(writer="mraw")),
            c("attitude5", 20, dict(writer="tiff")),
            c("attitude2", 21, dict(writer="h264", keyframe_interval=12, lost=2)),
            c("attitude3", 22, dict(writer="h264", keyframe_interval=12, inserted=2)),
            c("attitude4", 23, dict(writer="h264", keyframe_interval=12, replaced=2)),
            c("attitude5", 24, dict(writer="mp4v", keyframe_interval=12, lost=1, replaced=1, inserted=1)),
            c("attitude1", 25, dict(writer="mpeg4", keyframe_interval=250, inserted=2)),
            c("attitude2", 26, dict(writer="h264", keyframe_interval=250, lost=2, inserted=1, frame_times=True)),
            c("attitude3", 27, dict(writer="png", lost=2, replaced=1)),
            c("attitude4", 28, dict(writer="cine", lost=2, inserted=1)),
            c("attitude5", 29, dict(writer="mp4v", keyframe_interval=12, inserted=1, frame_times=True)),
            c("attitude1", 30, dict(writer="h264", keyframe_interval=12, drop_frames=2, **DEGRADED)),
            # the same at crf 18: no codec repeats, whose undecided timing widened u(t_r) above
            c("attitude1", 30, dict(writer="h264", keyframe_interval=12, quality=18, drop_frames=2, **DEGRADED)),
            c("attitude3", 31, dict(writer="mp4v", keyframe_interval=250, **DEGRADED)),
            c("attitude4", 32, dict(writer="h264", keyframe_interval=12, lost=1, inserted=1, **DEGRADED)),
            c("attitude5", 33, dict(writer="ffv1", replaced=1, **DEGRADED)),
            # another camera: the rig camera turned 25 deg about its axis (the rail runs
            # diagonally across the pixel grid)
            c("attitude1", 51, dict(turned_deg=25.0, writer="ffv1")),
            c("attitude4", 52, dict(turned_deg=25.0, writer="h264", keyframe_interval=12)),
            c("attitude5", 53, dict(turned_deg=25.0, writer="mp4v")),
            c("attitude2", 54, dict(turned_deg=25.0, writer="mpeg4", keyframe_interval=12)),
            # a real rig's harder geometry (issue 14): the geometry bench's tilted camera, four
            # references of which two are clustered, flicker, vignetting, defocus and a glint
            c("attitude3", 34, dict(rig="harsh", writer="mpeg4", keyframe_interval=12)),
            c("attitude5", 35, dict(rig="harsh", writer="h264", keyframe_interval=250)),
            # ... defocus alone through H.264 with few keyframes: the codec's slow errors on soft
            # markers, which u(v) does not hold (session 9: +0.30 % at 2.8 u)
            c("attitude1", 39, dict(rig="defocus", writer="h264", keyframe_interval=250)),
            # H.264 as FFmpeg writes it by default: three B-frames between reference frames
            c("attitude2", 55, dict(writer="h264", keyframe_interval=250, bframes=3)),
            c("attitude4", 56, dict(writer="h264", keyframe_interval=12, bframes=3)),
            # session 10: more keyframe intervals and B-frames (where the keyframes alone may
            # read the velocity), and other capture rates
            c("attitude3", 57, dict(writer="h264", keyframe_interval=12, bframes=2)),
            c("attitude1", 58, dict(writer="h264", keyframe_interval=12, bframes=3)),
            c("attitude2", 59, dict(writer="h264", keyframe_interval=25)),
            c("attitude5", 60, dict(writer="mp4v", fps=500.0)),
            c("attitude3", 61, dict(writer="mpeg4", keyframe_interval=12, fps=2000.0)),
            # session 11: H.264 at keyframe intervals of 20-60 frames (too few keyframes in the
            # velocity's window for their own fit or the intervals' covariance), where the
            # tracker's slow error dominates u(v) (measure.SLOW_FACTOR)
            c("attitude1", 71, dict(writer="h264", keyframe_interval=30, bframes=3)),
            c("attitude4", 78, dict(writer="h264", keyframe_interval=30)),
            c("attitude3", 82, dict(writer="h264", keyframe_interval=60)),
            c("attitude4", 84, dict(writer="h264", keyframe_interval=20)),
            # session 19: footage from writers the render stage does not have (TRANSCODES)
            c("attitude1", 91, dict(transcode="hevc")),
            c("attitude2", 92, dict(transcode="vp9")),
            c("attitude3", 93, dict(transcode="av1")),
            c("attitude4", 94, dict(transcode="mjpeg")),
            c("attitude5", 95, dict(transcode="prores")),
            c("attitude1", 96, dict(transcode="mpeg2")),
            c("attitude2", 97, dict(transcode="h264-colour")),
            c("attitude3", 98, dict(transcode="h264-10bit"))]


def render_case(case: Case, folder: Path = CACHE) -> Path:
    """The clip's sidecar for ``case`` (rendered once into ``folder``, reused afterwards)."""
    from pipeline import render

    folder.mkdir(parents=True, exist_ok=True)
    if "transcode" in case.options:
        options = {k: v for k, v in case.options.items() if k != "transcode"}
        source = render_case(Case(case.attitude, case.seed, {**options, "writer": "ffv1"}), folder)
        return transcode(source, case.options["transcode"])
    out = folder / f"{case.name()}.mp4"
    if not (out.with_suffix(".toml").exists() and out.with_suffix(".truth.json").exists()):
        options = dict(case.options)
        if "turned_deg" in options:
            options["camera_path"] = turned_camera(options.pop("turned_deg"), folder)
        if "rig" in options:
            from pipeline.bench import geometry

            files = geometry.write_rig(folder)
            options.update(realism=geometry.realism_of(options.pop("rig")), layout_path=files["sparse"],
                           camera_path=files["camera"])
        render.render(case.attitude, out_path=out, seed=case.seed, progress=False, **options)
    return out.with_suffix(".toml")


def turned_camera(angle_deg: float, folder: Path) -> Path:
    """A camera file in ``folder``: the rig camera (markers/camera.toml) turned by
    ``angle_deg`` (deg) about its optical axis, centre, intrinsics and distortion kept."""
    import cv2

    from pipeline.rig import Camera, load_camera, write_camera

    cam = load_camera()
    a = math.radians(angle_deg)
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    R = turn @ cv2.Rodrigues(cam.rvec)[0]
    path = folder / f"camera-turned{angle_deg:g}.toml"
    write_camera(Camera(cam.K, cam.dist, cam.size, cv2.Rodrigues(R)[0].ravel(), -R @ cam.centre, ""), path,
                 note=f"rig camera turned {angle_deg:g} deg about its optical axis (bench track)")
    return path


def truth_at_end(video: Path) -> float:
    """The simulation's L / I (rad/s) at the time of the clip's last frame."""
    from pipeline import rig
    from pipeline.model import dynamics, simulate
    from pipeline.model.data import load_manipulator

    sc = rig.load_sidecar(video.with_suffix(".toml"))  # the clip's sidecar (or the sidecar itself)
    arm = load_manipulator(sc.model)
    if sc.true_damping is not None:
        arm = arm.with_damping(sc.true_damping)
    am = dynamics.build(arm)
    sim = simulate.simulate(am, np.array(sc.joints))
    t_end = sc.start_time + (sc.frames - 1) / sc.capture_fps
    st = sim.characteristics.stable_time
    t = min(t_end, st) if st is not None else t_end
    s = sim.sample(np.array([t]))
    c = dynamics.centroidal(am, s.q[0], s.v[0])
    return c.angular_momentum / dynamics.centroidal(am, s.q[0], np.zeros(am.nv)).inertia


def _track(sidecar: Path):
    """Track the clip a sidecar describes, as ``pipeline track`` does (frame_times included)."""
    from dataclasses import replace

    from pipeline import track
    from pipeline.workflow.job import clip_of, make_test

    test = make_test(_video_of(sidecar), out=Path(tempfile.gettempdir()), sidecar=sidecar)
    clip = replace(clip_of(test), frame_times=test.sidecar.frame_times if test.sidecar else None)
    return test, track.track(test.source, clip, progress=False)


def _video_of(sidecar: Path) -> Path:
    from pipeline import rig

    return rig.load_sidecar(sidecar).video


def measure(sidecar: Path, repeats: int = 2) -> dict:
    """Track the clip of ``sidecar``; its errors against its truth files and the timing (min
    of ``repeats`` runs of decoding alone and of tracking, alternated)."""
    from pipeline.track.frames import decode_only

    truth = json.loads(sidecar.with_suffix(".truth.json").read_text())
    t_dec, t_trk, result = [], [], None
    for _ in range(repeats):
        video = _video_of(sidecar)
        t0 = time.perf_counter()
        decode_only(video)
        t_dec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        test, result = _track(sidecar)
        t_trk.append(time.perf_counter() - t0)
    m = result.measured
    fps = test.fps
    dq = {j: m["joint_change_at_separation_deg"][j] - truth["joint_change_at_separation_deg"][j]
          for j in truth["joint_change_at_separation_deg"]}
    w_end = math.degrees(truth_at_end(sidecar))
    timing = m.get("timing", {})
    return dict(
        t=m["ejection_time_s"], t_truth=truth["ejection_time_s"],
        t_err_frames=(m["ejection_time_s"] - truth["ejection_time_s"]) * fps,
        t_unc_frames=m["ejection_time_s_unc"] * fps,
        v=m["ejection_velocity_mm_s"], v_truth=truth["ejection_velocity_mm_s"],
        v_err_pct=100 * (m["ejection_velocity_mm_s"] / truth["ejection_velocity_mm_s"] - 1),
        v_unc_pct=100 * m["ejection_velocity_mm_s_unc"] / truth["ejection_velocity_mm_s"],
        dq_err=dq, dq_unc=m["joint_change_at_separation_deg_unc"],
        w=m["angular_velocity_deg_s"], w_unc=m["angular_velocity_deg_s_unc"], w_end=w_end,
        w_truth=truth["angular_velocity_deg_s"], w_err=m["angular_velocity_deg_s"] - w_end,
        stable=m["stable_time_s"], stable_truth=truth["stable_time_s"],
        decode_s=min(t_dec), track_s=min(t_trk), ratio=min(t_trk) / min(t_dec),
        frames=result.n_frames, timing=timing, timing_ok=_timing_ok(sidecar, result),
        timing_misses=_timing_misses(sidecar, result),
        findings=[f.code for f in result.findings])


#: The baseline: the ordinary decode loop of a video in a fresh process, nothing but OpenCV.
DECODE_LOOP = "import sys, cv2\ncap = cv2.VideoCapture(sys.argv[1])\nwhile cap.read()[0]:\n    pass\n"


def measure_startup(video: Path = SAMPLE, repeats: int = 3) -> dict:
    """Wall times (s; min of ``repeats``, alternated) of ``pipeline track VIDEO`` as a fresh
    process (start-up, imports and writing the record included) and of a fresh process that
    only decodes the same file (OpenCV's ``VideoCapture.read`` loop; a frame folder or camera
    file: :func:`pipeline.track.frames.decode_only`), and their ratio: issue 10's speed target,
    "measured in one run, start-up included".

    The package's bytecode is compiled first, as an installed package has it: an editable
    install under ``PYTHONDONTWRITEBYTECODE`` would otherwise compile every module of the
    package at every start (about 0.06 s on the sample's command)."""
    import compileall
    import subprocess
    import sys

    import pipeline

    compileall.compile_dir(Path(pipeline.__file__).parent, quiet=1)
    script = Path(sys.executable).with_name("pipeline")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "pipeline.cli"]
    if Path(video).suffix.lower() in (".mp4", ".mkv", ".avi", ".mov"):
        decode = [sys.executable, "-c", DECODE_LOOP, str(video)]
    else:
        decode = [sys.executable, "-c", f"from pipeline.track.frames import decode_only; decode_only({str(video)!r})"]
    t_dec, t_trk = [], []
    with tempfile.TemporaryDirectory() as tmp:
        track = command + ["track", str(video), "--out", str(Path(tmp) / "record"), "--force"]
        for _ in range(repeats):
            for cmd, times in ((decode, t_dec), (track, t_trk)):
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                times.append(time.perf_counter() - t0)
    return dict(decode_s=min(t_dec), track_s=min(t_trk), ratio=min(t_trk) / min(t_dec))


def _timing_ok(sidecar: Path, result) -> str:
    """Whether the tracker's capture index per decoded frame is the truth file's."""
    import pandas as pd

    truth = pd.read_csv(sidecar.with_suffix(".truth.csv"), usecols=["capture_index"])["capture_index"].to_numpy()
    got = result.tracks.drop_duplicates("frame")["t_s"].to_numpy()
    idx = np.rint((got - got[0]) * result.measured["capture_rate_hz"]).astype(int)
    if len(idx) != len(truth):
        return "len?"
    shown = np.r_[True, np.diff(truth) != 0]  # a repeated picture is left out whatever its index
    wrong = int(np.sum((idx != truth - truth[0]) & shown))
    return "ok" if wrong == 0 else f"{wrong} off"


def _timing_misses(sidecar: Path, result) -> list[str]:
    """Where the tracker's time base steps differently from the truth's (decoded frames), each
    with what the decision saw there: the truth's fault, the step the motion showed (frames,
    with its standard uncertainty) and whether it was decided; and the uncertainty a decision
    would have needed (the evidence-limited misses are those whose step uncertainty exceeds
    it)."""
    import pandas as pd

    from pipeline.track import timing as tmg

    truth = pd.read_csv(sidecar.with_suffix(".truth.csv"), usecols=["capture_index"])["capture_index"].to_numpy()
    got = result.tracks.drop_duplicates("frame")["t_s"].to_numpy()
    idx = np.rint((got - got[0]) * result.measured["capture_rate_hz"]).astype(int)
    if len(idx) != len(truth):
        return []
    events = {e["frame"]: e for e in result.measured.get("timing", {}).get("events", [])}
    # a step to a repeated picture is its original's: compare the steps between shown frames
    shown = np.flatnonzero(np.r_[True, np.diff(truth) != 0])
    d_truth, d_got = np.diff(truth[shown]), np.diff(idx[shown])
    out = []
    for k in np.flatnonzero(d_truth != d_got):
        a, f = int(shown[k]), int(shown[k + 1])
        ev = events.get(f - 1 if f - a > 1 else f)  # the repeat before f, or the gap to it
        if ev is None or ev["step_frames"] is None:
            seen = "not examined" if ev is None else "no motion to judge"
        else:
            seen = f"step {ev['step_frames']:+.2f} +- {ev['step_unc']:.2f} ({'decided' if ev['decided'] else 'undecided'})"
        out.append(f"frames {a}->{f} {d_truth[k]} capture(s) apart, taken as {d_got[k]}: {seen}")
    if out:
        out.append(f"(a lost capture is taken at step uncertainty < {tmg.lost_shown_below():.2f} frame, "
                   f"an inserted repeat at < {tmg.inserted_shown_below():.2f}, in lossy video "
                   f"{tmg.inserted_shown_below(lossy=True):.2f})")
    return out


def bench(cases: list[Case] | None = None, sample: Path | None = SAMPLE, repeats: int = 2) -> dict:
    """Print the accuracy and speed table, the fraction of clips whose error lies within twice
    the stated uncertainty per value, and the worst errors; returns {clip name: figures}."""
    from pipeline.common.console import table

    clips: list[tuple[str, Path, bool, float]] = []
    if sample is not None:
        if not Path(sample).exists():
            print(f"(no committed sample at {sample}; rendering attitude1 seed 0 instead)")
            clips.append(("sample attitude1 (rendered)", render_case(Case("attitude1", 0, {})), False, 1.0))
        else:
            clips.append(("sample " + Path(sample).stem, Path(sample).with_suffix(".toml"), False, 1.0))
    for case in cases if cases is not None else default_cases():
        clips.append((case.name(), render_case(case), case.degraded, case.allowance))
    rows, out = [], {}
    for name, path, degraded, allowance in clips:
        r = measure(path, repeats if name.startswith("sample") else 1)
        if name.startswith("sample"):
            r["startup"] = measure_startup(_video_of(path), max(repeats, 5))
        r["degraded"] = degraded
        out[name] = r
        k = 1 if degraded else 0
        worst_dq = max(abs(v) for v in r["dq_err"].values())
        t = ISSUE_TARGETS
        a = allowance
        ok = (abs(r["t_err_frames"]) <= a * t["t_frames"][k] and abs(r["v_err_pct"]) <= a * t["v_pct"][k]
              and worst_dq <= a * t["dq_deg"][k] and abs(r["w_err"]) <= a * t["w_deg_s"][k])
        tm = r["timing"]
        rows.append([name, f"{r['t_err_frames']:+.2f} ({r['t_unc_frames']:.2f})",
                     f"{r['v_err_pct']:+.3f} ({r['v_unc_pct']:.3f})",
                     " ".join(f"{r['dq_err'][j]:+.4f}" for j in sorted(r["dq_err"])),
                     f"{r['w_err']:+.3f} ({r['w_unc']:.3f})",
                     f"{tm.get('method', '?')} L{tm.get('lost', '?')} R{tm.get('repeated', '?')} "
                     f"u{1e3 * tm.get('u_t_extra_s', 0.0):.2f}ms", r["timing_ok"],
                     f"{r['decode_s']:.2f}", f"{r['track_s']:.2f}", f"{r['ratio']:.2f}",
                     _z_cell(r), ("ok" if ok else "MISS") + (" (deg)" if degraded else "")
                     + (f" (x{allowance:g})" if allowance != 1.0 else "")])
    print(table(["clip", "t_r err fr (unc)", "v err % (unc)", "dq 2/4/6 err deg", "w err (unc)", "timing",
                 "schedule", "decode s", "track s", "ratio", "|err|/u t v dq w", "targets"], rows,
                title="track stage against truth (errors: measured - truth; unc: the tracker's standard uncertainty)"))
    misses = {name: r["timing_misses"] for name, r in out.items() if r["timing_misses"]}
    if misses:
        print("\ntime base steps the decision got wrong (truth's fault, what the motion showed there):")
        for name, lines in misses.items():
            print(f"  {name}: " + "; ".join(lines))
    _summary(out)
    return out


def _summary(out: dict) -> None:
    """Per value: the fraction of clips with |error| < 2u, and the worst error, clean and
    degraded."""
    from pipeline.common.console import table

    values = [("separation instant", "t_err_frames", "t_unc_frames", "frames"),
              ("ejection velocity", "v_err_pct", "v_unc_pct", "%"),
              ("joint change at separation", "dq", None, "deg"), ("angular velocity", "w_err", "w_unc", "deg/s")]
    rows = []
    for label, e_key, u_key, unit in values:
        inside, worst = [], {False: 0.0, True: 0.0}
        for r in out.values():
            pairs = ([(r["dq_err"][j], r["dq_unc"][j]) for j in r["dq_err"]] if e_key == "dq"
                     else [(r[e_key], r[u_key])])
            for e, u in pairs:
                inside.append(abs(e) < 2 * u)
                worst[r["degraded"]] = max(worst[r["degraded"]], abs(e))
        rows.append([label, f"{sum(inside)}/{len(inside)} = {100 * sum(inside) / len(inside):.0f} %",
                     f"{worst[False]:.3f}", f"{worst[True]:.3f}", unit])
    print(table(["value", "|err| < 2u", "worst clean", "worst degraded", "unit"], rows,
                title=f"uncertainty coverage and accuracy over {len(out)} clips (target: 95 % within 2u)"))
    t = ISSUE_TARGETS
    print(f"\ntargets: clean t_r {t['t_frames'][0]:g} frame, v {t['v_pct'][0]:g} %, joint changes {t['dq_deg'][0]:g} "
          f"deg; with drops, repeats or degradation ({DEGRADED}) t_r {t['t_frames'][1]:g} frame, v {t['v_pct'][1]:g} %, "
          f"{t['dq_deg'][1]:g} deg; on the harsh rig x{RIG_FACTOR:g} (issue 14); track / decode-only time at most 1.5 "
          "on the sample")
    sample = [r for n, r in out.items() if n.startswith("sample")]
    if sample:
        r = sample[0]
        print(f"sample: track {r['track_s']:.2f} s / decode only {r['decode_s']:.2f} s = {r['ratio']:.2f} in one "
              "process", end="")
        st = r.get("startup")
        if st:
            print(f"; start-up included (fresh processes: pipeline track / decoding only) {st['track_s']:.2f} s / "
                  f"{st['decode_s']:.2f} s = {st['ratio']:.2f}", end="")
        print()


def _z_cell(r: dict) -> str:
    """Normalised errors |err| / unc of t_r, v, the worst joint change and w (honest
    uncertainties keep them mostly below 2)."""
    zt = abs(r["t_err_frames"]) / r["t_unc_frames"]
    zv = abs(r["v_err_pct"]) / r["v_unc_pct"]
    zq = max(abs(r["dq_err"][j]) / r["dq_unc"][j] for j in r["dq_err"])
    zw = abs(r["w_err"]) / r["w_unc"]
    return f"{zt:.1f} {zv:.1f} {zq:.1f} {zw:.1f}"


def bench_corners(frames: int = 5, seed: int = 0) -> dict:
    """Corner accuracy on synthetic frames (pipeline.track.synth: 25-45 px markers, blur
    0.8 px, noise 1.5 grey): the detector's refinements alone, OpenCV's ECC on top, and the
    batched template fit the tracker uses. Prints rms corner error (px) and time per marker."""
    from pipeline.common.console import table
    from pipeline.render import quads as synth
    from pipeline.track import detect

    rng = np.random.default_rng(seed)
    shape = (480, 640)
    errs: dict[str, list] = {k: [] for k in ("none", "subpix", "contour", "contour + cv2 ECC", "contour + batched fit")}
    times: dict[str, float] = {k: 0.0 for k in errs}
    count = 0
    templates = detect.Templates("DICT_4X4_50", px_per_cell=8)
    for _ in range(frames):
        quads = synth.random_quads(rng, 12, shape)
        img = synth.draw_markers(shape, quads, "DICT_4X4_50", rng)
        for name in ("none", "subpix", "contour"):
            det = detect.detector("DICT_4X4_50", name)
            t0 = time.perf_counter()
            got = detect.detect(img, det)
            times[name] += time.perf_counter() - t0
            errs[name] += [got[i] - quads[i] for i in got if i in quads]
        ids = [i for i in got if i in quads]
        count += len(ids)
        t0 = time.perf_counter()
        for i in ids:
            r = detect.refine_ecc(img, got[i], templates.get(i))
            if r is not None:
                errs["contour + cv2 ECC"].append(r - quads[i])
        times["contour + cv2 ECC"] += time.perf_counter() - t0
        st = detect.stack([detect.pattern("DICT_4X4_50", i) for i in ids])
        t0 = time.perf_counter()
        out, _ = detect.fit_batch(img, np.stack([got[i] for i in ids]), st, iterations=6)
        times["contour + batched fit"] += time.perf_counter() - t0
        errs["contour + batched fit"] += [out[k] - quads[i] for k, i in enumerate(ids)]
    rows, res = [], {}
    for name, e in errs.items():
        rms = float(np.sqrt(np.mean(np.concatenate([x.ravel() for x in e]) ** 2)))
        res[name] = rms
        extra = "" if name in ("none", "subpix", "contour") else " (on top of the detector)"
        rows.append([name, f"{rms:.4f}", f"{1e3 * times[name] / count:.3f}{extra}"])
    print(table(["corners", "rms error px", "ms per marker"], rows,
                title=f"corner accuracy on {frames} synthetic frames, {count} markers (25-45 px, blur 0.8 px, noise 1.5 grey)"))
    return res


if __name__ == "__main__":
    import sys

    bench_corners() if sys.argv[1:] == ["corners"] else bench()
