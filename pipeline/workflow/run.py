"""``pipeline run VIDEO...``: track -> model -> comparison -> report, one folder per test.

Each test's report goes to ``<out>/<video stem>/`` (``out`` defaults to ``reports/``). Several
videos also give a campaign report ``<out>/campaign-<timestamp>/``. A report is written into a
temporary folder beside its target and renamed into place only when complete, so a failed or
interrupted run leaves no half-written report; an existing report folder is replaced only with
``force=True``. Every input is checked before any work starts.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import report as rp
from pipeline.errors import InputError, PipelineError
from pipeline.common import PROJECT_ROOT
from pipeline.model.data import (DEFAULT_ATTITUDES, DEFAULT_MODEL, Attitude,
                                 check_joints, load_attitudes, load_manipulator)

DEFAULT_OUT = PROJECT_ROOT / "reports"
SIDECAR_HELP = ('write a sidecar {toml} beside it with video = "<file>", capture_fps = <Hz>, frames = <n>, '
                'start_time_s = <s>, layout = "<markers/layout.toml>", camera = "<markers/camera.toml>", '
                'model = "<model/manipulator.toml>", joints_deg = [q1, ..., q7] (optional attitude = "<name>"), '
                'or pass --fps')


# --------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True)
class Sidecar:
    """What the footage's sidecar TOML says (paths resolved; ``None`` where it is silent)."""

    path: Path | None
    capture_fps: float | None
    frames: int | None
    layout: Path | None
    camera: Path | None
    model: Path
    attitude: str | None
    joints_deg: tuple[float, ...] | None
    raw: dict = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class Job:
    """One test to report: the footage, its sidecar, the model and attitude, the target folder."""

    video: Path
    sidecar: Sidecar
    model: Path
    attitude: Attitude
    target: Path

    @property
    def stem(self) -> str:
        return self.video.stem if self.video.is_file() else self.video.name


def sidecar_path(video: Path) -> Path:
    return video.with_suffix(".toml") if video.is_file() else video.parent / f"{video.name}.toml"


def _resolve(base: Path, value) -> Path:
    p = Path(value)
    if p.is_absolute():
        return p
    for root in (base, PROJECT_ROOT):
        if (root / p).exists():
            return root / p
    return base / p


def load_sidecar(video: Path, fps: float | None) -> Sidecar:
    """The sidecar beside ``video`` (``<stem>.toml``, read by :func:`pipeline.rig.load_sidecar`);
    without one, ``fps`` must be given (the default layout, camera and model are then used)."""
    from pipeline import rig

    path = sidecar_path(video)
    if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError("--fps", "", f"expected a positive capture rate in Hz, got {fps!r}")
    if not path.exists():
        if fps is None:
            raise InputError(video, "", f"no sidecar {path.name} and no --fps; "
                             + SIDECAR_HELP.format(toml=path.name).replace("\n", "; ").replace(";   ", "; "))
        return Sidecar(None, float(fps), None, rig.DEFAULT_LAYOUT, rig.DEFAULT_CAMERA, DEFAULT_MODEL, None, None,
                       {"fps_override": float(fps)})
    sc = rig.load_sidecar(path)
    return Sidecar(path, float(fps) if fps is not None else sc.capture_fps, sc.frames, sc.layout, sc.camera,
                   sc.model, sc.attitude, tuple(math.degrees(v) for v in sc.joints),
                   {"fps_override": fps, "start_time_s": sc.start_time, "true_damping_Nms_rad": sc.true_damping})


def attitude_of(sidecar: Sidecar, arm, measured_deg: dict | None = None) -> Attitude:
    """The attitude the test was set up in: the sidecar's joints_deg, else its named attitude."""
    where = sidecar.path or "<sidecar>"
    if sidecar.joints_deg is not None:
        q = tuple(math.radians(v) for v in sidecar.joints_deg)
        check_joints(q, arm, where, "joints_deg")
        return Attitude(sidecar.attitude, q)
    if sidecar.attitude is not None:
        attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
        if sidecar.attitude not in attitudes:
            raise InputError(where, "attitude", f"unknown attitude {sidecar.attitude!r}; expected one of "
                             f"{', '.join(attitudes)} (or give joints_deg)")
        return attitudes[sidecar.attitude]
    return None  # no sidecar: the attitude measured from the first frames is used


def _check_openable(video: Path) -> None:
    """A video file must open and yield its first frame (a truncated container often does not)."""
    from pipeline.track.frames import open_frames

    src = open_frames(video)
    src.claimed()
    if next(iter(src), None) is None:
        raise InputError(video, "", "no frame could be decoded (empty or truncated video)")


def prepare(videos, *, out=None, force=False, fps=None, model=None, check_target=True) -> list[Job]:
    """Check every input before any work: files exist, sidecars and model files read, the
    target folders are free (or ``force``), no two videos share a report folder."""
    out = Path(out) if out is not None else DEFAULT_OUT
    if not videos:
        raise PipelineError("no video given")
    jobs, seen = [], {}
    for v in videos:
        video = Path(v)
        if not video.exists():
            raise InputError(video, "", "file not found")
        sc = load_sidecar(video, fps)
        _check_openable(video)
        model_path = Path(model) if model is not None else sc.model
        arm = load_manipulator(model_path)
        att = attitude_of(sc, arm)
        job = Job(video, sc, model_path, att, out / (video.stem if video.is_file() else video.name))
        if job.target in seen:
            raise InputError(video, "", f"same report folder {job.target} as {seen[job.target]}; rename one")
        seen[job.target] = video
        if check_target and job.target.exists() and not force:
            raise InputError(job.target, "", "report folder exists; pass --force to replace it or --out DIR "
                             "for a new one")
        jobs.append(job)
    return jobs


# --------------------------------------------------------------------------------------------
# stages


@dataclass(frozen=True)
class Tracked:
    """The track stage's output for one test: its folder and what it wrote."""

    folder: Path
    measured: dict
    signals: pd.DataFrame  # canonical SI columns, see read_signals
    tracks: pd.DataFrame | None


def run_track(job: Job, work: Path, progress: bool) -> Tracked:
    from pipeline import track as tr

    work.mkdir(parents=True, exist_ok=True)
    fps = job.sidecar.raw.get("fps_override")
    tr.track(job.video, sidecar=job.sidecar.path, fps=fps, out_dir=work, progress=progress)
    return load_tracked(work, job)


def load_tracked(folder: Path, job: Job | None = None) -> Tracked:
    measured = rp.check_measured(rp.load_json(folder / "measured.json"), folder / "measured.json")
    signals = read_signals(folder / "signals.csv")
    tracks = pd.read_csv(folder / "tracks.csv") if (folder / "tracks.csv").exists() else None
    if job is not None and job.sidecar.frames:
        seen = _frames_seen(measured, tracks)
        if seen is not None and seen < job.sidecar.frames:
            raise InputError(job.video, "", f"truncated: {seen} frames decoded, the sidecar says {job.sidecar.frames}")
    return Tracked(folder, measured, signals, tracks)


def _frames_seen(measured: dict, tracks: pd.DataFrame | None) -> int | None:
    for key in ("frames_decoded", "frames"):
        if isinstance(measured.get(key), int):
            return measured[key]
    if tracks is not None and "frame" in tracks:
        return int(tracks["frame"].max()) + 1
    return None


_UNIT = re.compile(r"_(mm_s|m_s|deg_s|rad_s|mm|m|deg|rad|s|px)$")
_SCALE = {"mm_s": 1e-3, "m_s": 1.0, "deg_s": math.pi / 180, "rad_s": 1.0, "mm": 1e-3, "m": 1.0,
          "deg": math.pi / 180, "rad": 1.0, "s": 1.0, "px": 1.0}


def _si_columns(df: pd.DataFrame) -> dict[str, tuple[str, str, float]]:
    """column -> (name without unit, unit, factor to SI)."""
    out = {}
    for c in df.columns:
        m = _UNIT.search(str(c))
        if m:
            out[c] = (str(c)[:m.start()], m.group(1), _SCALE[m.group(1)])
    return out


def read_signals(path: Path) -> pd.DataFrame:
    """signals.csv in canonical SI columns: ``t_s``, ``base_velocity_m_s``, ``joint<j>_change_rad``
    (q - q(0)) and, when present, ``base_angular_velocity_rad_s``. Columns are recognised by
    name and unit suffix (``_mm_s``, ``_deg``, ...)."""
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(path, "", "file not found") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(path, "", f"not a readable CSV ({exc})") from None
    cols = _si_columns(df)
    out = {}
    for c, (name, unit, f) in cols.items():
        n = name.lower()
        if unit == "s" and n in ("t", "time"):
            out["t_s"] = df[c] * f
        elif "velocity" in n and "angular" not in n and unit in ("mm_s", "m_s") and ("base" in n or "rail" in n or n == "velocity"):
            out.setdefault("base_velocity_m_s", df[c] * f)
        elif ("angular" in n or "yaw_rate" in n or "omega" in n) and unit in ("deg_s", "rad_s"):
            out.setdefault("base_angular_velocity_rad_s", df[c] * f)
        else:
            m = re.fullmatch(r"(?:joint|q)_?(\d+)(_change|_angle)?", n)
            if m and unit in ("deg", "rad"):
                v = df[c] * f
                if m.group(2) != "_change":
                    v = v - v.dropna().iloc[0] if v.notna().any() else v
                out[f"joint{int(m.group(1))}_change_rad"] = v
    if "t_s" not in out:
        raise InputError(path, "t_s", "missing time column (t_s)")
    return pd.DataFrame(out)


@dataclass(frozen=True)
class Modelled:
    """The model stage's output: the Prediction object, its JSON form, the arm used."""

    prediction: object
    json: dict
    arm: object
    am: object


def run_model(job: Job, measured: dict, damping: float | None = None) -> Modelled:
    from pipeline.model import dynamics
    from pipeline.model.predict import predict

    arm = load_manipulator(job.model)
    if damping is not None:
        arm = arm.with_damping(damping)
    att = job.attitude
    if att is None:  # no sidecar: the measured initial attitude
        meas = rp.measured_attitude_deg(measured)
        if len(meas) != arm.n_joints:
            raise InputError(job.video, "", "no sidecar attitude and measured.json holds no full initial "
                             "attitude; " + SIDECAR_HELP.format(toml=sidecar_path(job.video).name).replace("\n", "; "))
        att = Attitude(None, tuple(math.radians(meas[j]) for j in range(1, arm.n_joints + 1)))
    am = dynamics.build(arm)
    pred = predict(am, att)
    return Modelled(pred, pred.to_json(), arm, am)


def model_series(m: Modelled, times: np.ndarray) -> pd.DataFrame:
    """Theory and simulation time series (tidy, SI): t_s, source, base_velocity_m_s,
    joint<j>_change_rad, base_angular_velocity_rad_s, arm_angular_velocity_rad_s."""
    from pipeline.model import dynamics
    from pipeline.model.dynamics import IYAW, IZ

    pred, am = m.prediction, m.am
    q0 = np.asarray(pred.attitude.q)
    s = pred.simulation.sample(times)
    sim = {"t_s": times, "source": "simulation", "base_velocity_m_s": s.v[:, IZ],
           "base_angular_velocity_rad_s": s.v[:, IYAW]}
    for j in am.arm.plane_joints:
        sim[f"joint{j}_change_rad"] = s.q[:, am.joint_index(j)] - q0[j - 1]
    data = am.model.createData()
    omega = []
    for qi, vi in zip(s.q, s.v):
        c = dynamics.centroidal(am, qi, vi, data)
        omega.append(c.angular_momentum / c.inertia)
    sim["arm_angular_velocity_rad_s"] = np.where(times >= pred.simulation.separation_time, omega, np.nan)
    v, q = pred.theory.sample(times)
    th = {"t_s": times, "source": "theory", "base_velocity_m_s": v, "base_angular_velocity_rad_s": np.nan}
    for k, j in enumerate(pred.theory.plane_joints):
        th[f"joint{j}_change_rad"] = q[:, k] - q0[j - 1]
    ch = pred.theory.characteristics
    th["arm_angular_velocity_rad_s"] = np.where(times >= ch.ejection_time, ch.angular_velocity, np.nan)
    return pd.concat([pd.DataFrame(sim), pd.DataFrame(th)], ignore_index=True)


def tracking_quality(tracks: pd.DataFrame) -> pd.DataFrame | None:
    """t_s, body, markers_seen, residual_px from tracks.csv (columns recognised by name)."""
    if tracks is None or "body" not in tracks:
        return None
    t = next((c for c in ("t_s", "time_s") if c in tracks), None)
    n = next((c for c in tracks.columns if "marker" in c.lower() and ("seen" in c or c.startswith("n_") or c == "markers")), None)
    r = next((c for c in tracks.columns if "resid" in c.lower() or "rms" in c.lower()), None)
    if t is None or n is None:
        return None
    out = pd.DataFrame({"t_s": tracks[t], "body": tracks["body"], "markers_seen": tracks[n]})
    if r is not None:
        unit = _UNIT.search(r)
        out[f"residual_{unit.group(1) if unit else 'px'}"] = tracks[r]
    return out


def annotated_frame(job: Job, tracks: pd.DataFrame | None, t_r: float | None, arm) -> tuple[np.ndarray | None, str]:
    """One frame near separation with the tracked poses projected with the camera: the layout's
    markers on each tracked body, the bodies' chain, the rail and the world axes. Returns
    (RGB image or None, a caption or the reason it is missing)."""
    import cv2

    from pipeline.rig import load_camera, load_layout, planar_to_world

    sc = job.sidecar
    if sc.camera is None or sc.layout is None or tracks is None:
        return None, "annotated frame unavailable: the sidecar names no camera/layout file or tracks.csv is missing"
    tcol = next((c for c in ("t_s", "time_s") if c in tracks), None)
    need = {"body", "frame"}
    pose_cols = _pose_columns(tracks)
    if tcol is None or not need <= set(tracks.columns) or pose_cols is None:
        return None, "annotated frame unavailable: tracks.csv has no frame/t_s/body/pose columns"
    camera, layout = load_camera(sc.camera), load_layout(sc.layout)
    target_t = t_r if t_r is not None and math.isfinite(t_r) else float(tracks[tcol].median())
    frame_no = int(tracks.loc[(tracks[tcol] - target_t).abs().idxmin(), "frame"])
    image = _read_frame(job.video, frame_no)
    if image is None:
        return None, f"annotated frame unavailable: frame {frame_no} could not be read"
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    y = layout.plane_height

    def px(xz, height=y):
        xz = np.atleast_2d(xz)
        return camera.project(np.column_stack([xz[:, 0], np.full(len(xz), height), xz[:, 1]]))

    lw = max(1, img.shape[1] // 500)
    rows = tracks[tracks["frame"] == frame_no]
    origins = []
    xc, zc, hc, f = pose_cols
    for _, r in rows.iterrows():
        pose = np.array([r[xc] * f[0], r[zc] * f[1], r[hc] * f[2]])
        if not np.all(np.isfinite(pose)):
            continue
        origins.append(pose[:2])
        for mk in layout.on_body(str(r["body"])):
            h = layout.side / 2
            ca, sa = math.cos(mk.angle), math.sin(mk.angle)
            sq = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
            sq = sq @ np.array([[ca, sa], [-sa, ca]]).T + np.array(mk.position)
            cv2.polylines(img, [px(planar_to_world(pose, sq)).astype(np.int32)], True, (0, 200, 0), lw)
        cv2.putText(img, str(r["body"]), tuple(px(pose[:2])[0].astype(int) + 5), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * lw, (255, 140, 0), lw)
    if len(origins) > 1:
        cv2.polylines(img, [px(np.array(origins)).astype(np.int32)], False, (255, 140, 0), lw + 1)
    for ref in layout.references:
        c = px(np.array(ref.position))[0].astype(int)
        cv2.circle(img, tuple(c), 4 * lw, (255, 220, 0), lw)
    rail = np.array([[0.0, -0.15], [0.0, arm.esd.compression + 0.15]])
    cv2.line(img, *[tuple(p) for p in px(rail, 0.0).astype(int)], (220, 0, 0), lw + 1)
    o, ax_x, ax_z = px(np.array([[0, 0], [0.1, 0], [0, 0.1]]), 0.0).astype(int)
    cv2.arrowedLine(img, tuple(o), tuple(ax_x), (255, 0, 0), lw + 1)
    cv2.arrowedLine(img, tuple(o), tuple(ax_z), (0, 0, 255), lw + 1)
    cv2.putText(img, "x", tuple(ax_x + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * lw, (255, 0, 0), lw)
    cv2.putText(img, "z (rail)", tuple(ax_z + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * lw, (0, 0, 255), lw)
    return img, (f"frame {frame_no} (t = {float(rows[tcol].iloc[0]) if len(rows) else target_t:.3f} s): "
                 "layout markers at the tracked body poses (green), body chain (orange), reference markers "
                 "(yellow), rail (red), world x (red) and z (blue) axes, projected with the camera")


def _pose_columns(tracks: pd.DataFrame):
    cols = _si_columns(tracks)
    pick = {}
    for c, (name, unit, f) in cols.items():
        n = name.lower()
        if n in ("x", "pose_x", "body_x") and unit in ("m", "mm"):
            pick["x"] = (c, f)
        elif n in ("z", "pose_z", "body_z") and unit in ("m", "mm"):
            pick["z"] = (c, f)
        elif n in ("heading", "phi", "angle", "yaw", "pose_heading") and unit in ("rad", "deg"):
            pick["h"] = (c, f)
    if len(pick) < 3:
        return None
    return pick["x"][0], pick["z"][0], pick["h"][0], (pick["x"][1], pick["z"][1], pick["h"][1])


def _read_frame(video: Path, index: int):
    """Frame ``index`` (grey) of a video or frame folder, decoded in order (seeking in mp4 is
    not frame-exact), or None if the clip is shorter."""
    from itertools import islice

    from pipeline.track.frames import open_frames

    return next(islice(iter(open_frames(video)), index, None), None)


# --------------------------------------------------------------------------------------------
# provenance


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def software_versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("pipeline", "numpy", "scipy", "pandas", "pin", "opencv-python-headless", "matplotlib",
                "jinja2", "weasyprint", "tqdm"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    try:
        import subprocess

        out["pipeline_git_commit"] = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"],
                                                    capture_output=True, text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        out["pipeline_git_commit"] = None
    return out


def model_parameters(arm, attitude: Attitude) -> dict:
    """Every model parameter used, SI (names carry the units)."""
    def arr(a):
        return np.asarray(a).tolist()

    return {
        "name": arm.name, "source": arm.source, "products_of_inertia": arm.products_of_inertia,
        "joints": [{"name": j.name, "alpha_prev_rad": j.alpha_prev, "a_prev_m": j.a_prev, "d_m": j.d,
                    "offset_rad": j.offset, "lower_rad": j.lower, "upper_rad": j.upper} for j in arm.joints],
        "bodies": [{"name": b.name, "mass_kg": b.mass, "centroid_m": arr(b.centroid), "inertia_kg_m2": arr(b.inertia)}
                   for b in arm.bodies],
        "esd": {"springs": arm.esd.springs, "stiffness_per_spring_N_m": arm.esd.stiffness,
                "compression_m": arm.esd.compression},
        "friction": {"static_Nm": arm.friction.static, "coulomb_Nm": arm.friction.coulomb,
                     "damping_Nms_rad": arm.friction.damping,
                     "damping_before_calibration_Nms_rad": arm.friction.damping_initial},
        "joint_sets": {k: list(v) for k, v in arm.joint_sets.items()},
        "attitude": {"name": attitude.name, "q_rad": list(attitude.q)},
    }


def provenance(job: Job, m: Modelled, argv: list[str] | None) -> dict:
    files = {"video": job.video, "sidecar": job.sidecar.path, "model": job.model,
             "layout": job.sidecar.layout, "camera": job.sidecar.camera}
    if job.sidecar.joints_deg is None and job.sidecar.attitude is not None:
        files["attitudes"] = DEFAULT_ATTITUDES
    return {
        "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command_line": list(argv if argv is not None else sys.argv),
        "working_directory": os.getcwd(),
        "inputs": {k: {"path": str(p), "sha256": sha256(p)} for k, p in files.items() if p is not None},
        "software": software_versions(),
        "model_parameters": model_parameters(m.arm, m.prediction.attitude),
        "theory_uncertainty": rp.THEORY_UNCERTAINTY,
    }


# --------------------------------------------------------------------------------------------
# atomic folders


@contextmanager
def atomic_folder(target: Path, force: bool):
    """Yield a temporary folder beside ``target``; on success rename it to ``target`` (an
    existing ``target`` only with ``force``); on any failure or interrupt remove it."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        yield tmp
        if target.exists():
            if not force:
                raise InputError(target, "", "report folder exists; pass --force to replace it or --out DIR for a new one")
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            old.rmdir()
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(target, 0o777 & ~umask)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# --------------------------------------------------------------------------------------------
# one test's report


@dataclass(frozen=True)
class TestResult:
    """One test's outcome (for the summary, the campaign, the calibration)."""

    job: Job
    folder: Path
    attitude: str
    prediction: dict
    measured: dict
    table_iv: pd.DataFrame


def _attitude_label(job: Job) -> str:
    return job.sidecar.attitude or (job.attitude.name if job.attitude else None) or job.stem


def write_test_report(job: Job, tracked: Tracked, m: Modelled, folder: Path, *, argv=None,
                      progress=True, notes: tuple[str, ...] = ()) -> TestResult:
    """Everything of one test's report into ``folder`` (tables, figures, HTML, PDF, JSON)."""
    from tqdm import tqdm

    steps = ["tables", "figures", "frame", "html+pdf", "json"]
    bar = tqdm(total=len(steps), desc=f"{job.stem}: report", disable=not progress, leave=False)
    pred, meas = m.json, tracked.measured
    label = _attitude_label(job)
    sc = job.sidecar
    meta = {"video": str(job.video), "capture rate (frames/s)": sc.capture_fps,
            "frames (sidecar)": sc.frames if sc.frames else "-",
            "frames (tracked)": _frames_seen(meas, tracked.tracks) or "-",
            "layout": str(sc.layout) if sc.layout else "-", "camera": str(sc.camera) if sc.camera else "-",
            "model file": str(job.model), "attitude": label,
            "joints_deg (model input)": ", ".join(f"{v:g}" for v in pred["joints_deg"]),
            "joint damping B (N m s/rad)": m.arm.friction.damping}
    commanded = pred["joints_deg"]
    tables = {
        "metadata": rp.Table("metadata", "Test metadata", rp.metadata_table(meta)),
        "attitude": rp.Table("attitude", "Initial attitude: sidecar (model input) and measured from the first frames",
                             rp.attitude_table(commanded, rp.measured_attitude_deg(meas)),
                             {"sidecar_deg": 3, "measured_deg": 3, "difference_deg": 3}),
        "effective_masses": rp.Table("effective_masses", "Effective mass along the rail", rp.mass_table(pred),
                                     {"effective_mass_kg": 2},
                                     "The paper's Table III column 'Joint 4 free' is read as joint 4 locked "
                                     "(joints 2 and 6 free): with only joint 4 free the mass cannot fall below "
                                     "69.8 kg, while the paper's values reach 53 kg."),
        "table_iii": rp.Table("table_iii", "Ejection characteristics, theory and simulation (Table III style)",
                              rp.table_iii(pred, label), {}, "paper_* columns: the paper's Table III (reference); "
                              "the paper's attitudes are not stated, ours were fitted to its effective masses; "
                              "the paper gives one angular velocity per attitude, shown as paper_simulation."),
        "table_iv": rp.Table("table_iv", "Theory against test at the zero-force separation instant (Table IV style)",
                             rp.table_iv(pred, meas), {}, rp.THEORY_UNCERTAINTY + ". Velocity error in percent "
                             "of the theory, angle errors in degrees, as the paper."),
    }
    piv = rp.paper_iv_rows(label)
    if piv is not None:
        tables["paper_table_iv"] = rp.Table("paper_table_iv", f"The paper's Table IV for {label} (reference only)", piv)
    rp.write_tables(folder, list(tables.values()))
    bar.update()

    t_end = float(tracked.signals["t_s"].max()) if len(tracked.signals) else 1.0
    times = np.linspace(0.0, max(t_end, 1.2 * pred["simulation"]["ejection_time_s"]), 600)
    series = model_series(m, times)
    test = tracked.signals.copy()
    test["source"] = "test"
    series = pd.concat([series, test], ignore_index=True)
    series.to_csv(folder / "series.csv", index=False)
    t_r = pred["simulation"]["ejection_time_s"]
    figures = [(rp.save_figure(rp.fig_base_velocity(series, t_r), folder, "fig_base_velocity"),
                "Base velocity along the rail: theory, simulation, test (cf. paper Fig. 8)"),
               (rp.save_figure(rp.fig_joints(series, t_r), folder, "fig_joints"),
                "Joint 2 and 4 angle changes (cf. paper Fig. 10)"),
               (rp.save_figure(rp.fig_angular_velocity(series, t_r), folder, "fig_angular_velocity"),
                "Angular velocity of the arm about the table normal (cf. paper Fig. 9)")]
    quality = tracking_quality(tracked.tracks)
    note_list = list(notes)
    if quality is not None:
        quality.to_csv(folder / "tracking_quality.csv", index=False)
        figures.append((rp.save_figure(rp.fig_tracking_quality(quality), folder, "fig_tracking_quality"),
                        "Tracking quality: markers seen per body and fit residual"))
    else:
        note_list.append("tracking quality figure unavailable: tracks.csv has no body/t_s/markers columns")
    bar.update()
    meas_t_r = meas.get("ejection_time_s")
    image, caption = annotated_frame(job, tracked.tracks, meas_t_r, m.arm)
    if image is not None:
        figures.append((rp.save_figure(rp.fig_image(image, caption.split(":")[0]), folder, "fig_frame"),
                        "Annotated frame " + caption))
    else:
        note_list.append(caption)
    bar.update()
    rp.write_page(folder, "report.html.j2", "report", title=f"Ejection test {job.stem} ({label})",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), tables=tables, figures=figures, notes=note_list)
    bar.update()
    (folder / "measured.json").write_text(json.dumps(meas, indent=2))
    (folder / "theory.json").write_text(json.dumps(pred, indent=2))
    (folder / "provenance.json").write_text(json.dumps(provenance(job, m, argv), indent=2))
    for name in ("signals.csv", "tracks.csv"):
        if (tracked.folder / name).exists():
            shutil.copy2(tracked.folder / name, folder / name)
    bar.update()
    bar.close()
    return TestResult(job, job.target, label, pred, meas, tables["table_iv"].frame)


def write_campaign(results: list[TestResult], folder: Path, rel: dict[str, str]) -> None:
    tests = [{"attitude": r.attitude, "prediction": r.prediction, "measured": r.measured} for r in results]
    tables = {"campaign_table_iv": rp.Table("campaign_table_iv", "Theory against test across attitudes "
                                            "(Table IV style; repeated trials: mean and sample standard deviation)",
                                            rp.campaign_table_iv(tests), {}, rp.THEORY_UNCERTAINTY + "; for repeated "
                                            "trials u_test of the mean combines the trials' u_test and their spread."),
              "campaign_table_iii": rp.Table("campaign_table_iii", "Theory and simulation per attitude beside the "
                                             "paper's Table III (reference)", rp.campaign_table_iii(tests))}
    rp.write_tables(folder, list(tables.values()))
    rp.write_page(folder, "campaign.html.j2", "campaign", title="Ejection test campaign",
                  generated=time.strftime("%Y-%m-%d %H:%M:%S"), n_tests=len(results), tables=tables,
                  reports=[{"name": r.job.stem, "href": rel[r.job.stem]} for r in results],
                  notes=["The paper's Table IV joint 4 value for attitude 4 is +1.63 (theory); its Table III "
                         "gives -1.63: one is a sign typo."])


def summary_rows(results: list[TestResult]) -> str:
    from pipeline.common.console import fmt, table

    rows = []
    for r in results:
        iv = r.table_iv.set_index("quantity")
        v = iv.loc["ejection velocity"]
        j2, j4 = iv.loc["joint 2 change at t_r"], iv.loc["joint 4 change at t_r"]
        within = "yes" if all(bool(x) for x in r.table_iv["within_uncertainty"]) else "no"
        rows.append([r.job.stem, r.attitude, fmt(v["theory"], 1), fmt(v["test"], 1), fmt(v["error"], 1) + "%",
                     fmt(j2["test_minus_theory"], 2), fmt(j4["test_minus_theory"], 2), within, str(r.folder)])
    return table(["test", "attitude", "v theory mm/s", "v test", "error", "dq2 test-th deg", "dq4 test-th deg",
                  "within U (k=2)", "report"], rows, title="pipeline run: theory against test")


# --------------------------------------------------------------------------------------------
# the command


def run(videos, *, out=None, force=False, fps=None, progress=True, model=None, damping=None,
        argv=None, tracked: dict | None = None, campaign_name: str | None = None,
        print_summary=True) -> list[Path]:
    """Track, model and report every video; with several, also a campaign report. Returns the
    report folders written (per test, then the campaign). ``tracked`` may map a video path to
    an existing track-stage output folder (reused instead of tracking again)."""
    from tqdm import tqdm

    jobs = prepare(videos, out=out, force=force, fps=fps, model=model)
    out_root = Path(out) if out is not None else DEFAULT_OUT
    results, folders = [], []
    with tempfile.TemporaryDirectory(prefix="pipeline-track-") as scratch:
        for job in tqdm(jobs, desc="tests", disable=not progress or len(jobs) < 2):
            with atomic_folder(job.target, force) as folder:
                if tracked and str(job.video) in tracked:
                    tr = load_tracked(Path(tracked[str(job.video)]), job)
                else:
                    tr = run_track(job, Path(scratch) / job.stem, progress)
                mbar = tqdm(total=1, desc=f"{job.stem}: model", disable=not progress, leave=False)
                m = run_model(job, tr.measured, damping)
                mbar.update()
                mbar.close()
                results.append(write_test_report(job, tr, m, folder, argv=argv, progress=progress))
            folders.append(job.target)
    if len(jobs) > 1:
        name = campaign_name or time.strftime("campaign-%Y%m%d-%H%M%S")
        target = out_root / name
        while target.exists() and campaign_name is None:
            target = out_root / (name + f"-{os.getpid()}")
            name = target.name
        with atomic_folder(target, force) as folder:
            write_campaign(results, folder, {r.job.stem: os.path.relpath(r.folder / "report.html", target)
                                             for r in results})
        folders.append(target)
    if print_summary:
        print(summary_rows(results))
        print("\n".join(f"report: {f}" for f in folders))
    return folders
