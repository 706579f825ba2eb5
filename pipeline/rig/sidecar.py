"""The footage sidecar ``<clip>.toml``: what a test's footage needs beside its frames.

One reader (:func:`load_sidecar`), one writer (:func:`write_sidecar`), one rule for where it
is (:func:`sidecar_path`). The documented rules:

- ``capture_fps`` (1/s): the camera's capture rate, never the container's playback rate;
- ``frames``: the frame count of the clip (optional; checked against the decoded count);
- ``start_time_s``: time of frame 0 relative to the start of the push (optional, e.g. from
  the ESD release trigger; without it the push start is measured);
- ``layout``, ``camera``, ``model``: the rig files (optional; default: the project's
  ``markers/layout.toml``, ``markers/camera.toml``, ``model/manipulator.toml``);
- the attitude: ``attitude`` (a name in ``model/attitudes.toml``) and/or ``joints_deg``
  (q1..qn, deg); with both, ``joints_deg`` is the set-up attitude and the name labels it;
- ``frame_times``: a CSV of the camera's per-frame capture index and/or time (optional);
- ``uncertainty``: this test's parameter-uncertainty file (optional; default
  ``model/uncertainty.toml``), e.g. a lab's own measured spring rates;
- ``video``: the clip's file name (optional; default: the clip the sidecar sits beside);
- ``[truth]``, ``[render]``: how a rendered clip was made (for the record).

Every path is relative to the sidecar's folder and is followed only to a regular file of
bounded size (a test folder received from elsewhere is data: nothing in it is executed).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.common import DEG, PROJECT_ROOT, TomlTable, checked_file, read_toml
from pipeline.errors import InputError

__all__ = ["SIDECAR_UNITS", "Sidecar", "load_sidecar", "sidecar_path", "write_sidecar"]

SIDECAR_UNITS = ("paths relative to this file's folder; capture_fps 1/s; times s from the start "
                 "of the push; angles deg")

_DEFAULTS = {"layout": PROJECT_ROOT / "markers" / "layout.toml",
             "camera": PROJECT_ROOT / "markers" / "camera.toml",
             "model": PROJECT_ROOT / "model" / "manipulator.toml"}
#: Largest rig file a sidecar may point at (bytes); a frame_times CSV may be larger.
MAX_RIG_FILE = 16 * 1024 * 1024
MAX_FRAME_TIMES = 256 * 1024 * 1024


@dataclass(frozen=True)
class Sidecar:
    """What a clip's sidecar says (SI; file paths absolute; ``None`` where it is silent).

    - ``video``: the clip (a video file, or a folder of numbered frames);
    - ``capture_fps`` (1/s); ``frames``: declared frame count or None;
    - ``start_time`` (s): time of frame 0 relative to the push start, or None;
    - ``layout``, ``camera``, ``model``: rig files (the project defaults where not named);
    - ``attitude``: attitude name or None; ``joints``: q0 (rad) or None (then the name's);
    - ``true_damping`` (N m s/rad): the damping a rendered clip was simulated with, or None;
    - ``render``: the render settings as written; ``frame_times``: per-frame times CSV or None;
    - ``uncertainty``: the test's parameter-uncertainty file or None (the model's default);
    - ``source``: the sidecar's own path.
    """

    video: Path
    capture_fps: float
    frames: int | None
    start_time: float | None
    layout: Path
    camera: Path
    model: Path
    attitude: str | None
    joints: tuple[float, ...] | None
    true_damping: float | None = None
    render: dict | None = None
    source: str = ""
    frame_times: Path | None = None
    uncertainty: Path | None = None


def sidecar_path(video: str | Path) -> Path:
    """Where the sidecar of ``video`` is: ``NAME.toml`` beside a file ``NAME.ext`` or beside a
    frame folder ``NAME/``."""
    video = Path(video)
    return video.parent / f"{video.name}.toml" if video.is_dir() else video.with_suffix(".toml")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def write_sidecar(sidecar: Sidecar, path: str | Path) -> None:
    """Write ``sidecar`` to ``path`` in the format :func:`load_sidecar` reads; file paths are
    written relative to the sidecar's folder."""
    path = Path(path)
    folder = path.resolve().parent

    def rel(p: Path) -> str:
        return Path(os.path.relpath(Path(p).resolve(), folder)).as_posix()

    lines = [f"units = {_toml_value(SIDECAR_UNITS)}",
             f"video = {_toml_value(rel(sidecar.video))}",
             f"capture_fps = {_toml_value(float(sidecar.capture_fps))}"]
    if sidecar.frames is not None:
        lines.append(f"frames = {int(sidecar.frames)}")
    if sidecar.start_time is not None:
        lines.append(f"start_time_s = {_toml_value(float(sidecar.start_time))}")
    lines += [f"layout = {_toml_value(rel(sidecar.layout))}",
              f"camera = {_toml_value(rel(sidecar.camera))}",
              f"model = {_toml_value(rel(sidecar.model))}"]
    if sidecar.frame_times is not None:
        lines.append(f"frame_times = {_toml_value(rel(sidecar.frame_times))}")
    if sidecar.uncertainty is not None:
        lines.append(f"uncertainty = {_toml_value(rel(sidecar.uncertainty))}")
    if sidecar.attitude is not None:
        lines.append(f"attitude = {_toml_value(sidecar.attitude)}")
    if sidecar.joints is not None:
        lines.append(f"joints_deg = {_toml_value([round(math.degrees(q), 9) for q in sidecar.joints])}")
    lines.append("")
    lines.append("[truth]  # parameters simulated with where they differ from the model file")
    if sidecar.true_damping is not None:
        lines.append(f"damping_Nms_rad = {_toml_value(float(sidecar.true_damping))}")
    if sidecar.render:
        lines += ["", "[render]  # how the clip was made (for the record; not needed to track it)"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in sidecar.render.items()]
    path.write_text("\n".join(lines) + "\n")


def _file(top: TomlTable, key: str, folder: Path, max_bytes: int) -> Path:
    """The file a sidecar key names, relative to the sidecar's folder: a bounded regular file."""
    name = top.string(key)
    p = folder / name
    if not p.exists():
        raise InputError(top.path, key, f"{name!r} not found (paths are relative to the sidecar's folder)")
    return checked_file(p, max_bytes=max_bytes, what=f"{key} file", field="").resolve()


def _video(top: TomlTable, folder: Path, default: Path | None) -> Path:
    if "video" not in top.data:
        if default is None:
            raise InputError(top.path, "video", "missing key (no clip beside the sidecar to default to)")
        return Path(default).resolve()
    name = top.string("video")
    p = folder / name
    if not p.exists():
        raise InputError(top.path, "video", f"{name!r} not found (paths are relative to the sidecar's folder)")
    if not (p.is_dir() or p.is_file()):
        raise InputError(top.path, "video", f"{name!r} is neither a video file nor a folder of frames")
    return p.resolve()


def load_sidecar(path: str | Path, video: str | Path | None = None) -> Sidecar:
    """Read a clip's sidecar (see the module docstring for the rules). ``video`` is the clip
    the sidecar was found beside (used where the sidecar names none)."""
    path = Path(path)
    top = TomlTable(path, "", read_toml(path))
    top.check_keys({"capture_fps"}, {"units", "video", "frames", "start_time_s", "layout", "camera", "model",
                                     "attitude", "joints_deg", "frame_times", "uncertainty", "truth", "render",
                                     "note"})
    folder = path.resolve().parent
    clip = _video(top, folder, video)
    frames = top.integer("frames", minimum=1) if "frames" in top.data else None
    joints = None
    if "joints_deg" in top.data:
        joints = tuple(float(v) * DEG for v in top.vector("joints_deg"))
        if not joints:
            raise InputError(path, "joints_deg", "expected a list of joint angles (deg), got []")
    attitude = top.string("attitude") if "attitude" in top.data else None
    if attitude is None and joints is None:
        raise InputError(path, "attitude", "missing: give attitude = \"<name in model/attitudes.toml>\" "
                         "and/or joints_deg = [q1, ..., qn]")
    damping = None
    if "truth" in top.data:
        tr = top.sub("truth")
        tr.check_keys(set(), {"damping_Nms_rad"})
        if "damping_Nms_rad" in tr.data:
            damping = tr.number("damping_Nms_rad", nonnegative=True)
    render = dict(top.sub("render").data) if "render" in top.data else None
    rig = {k: (_file(top, k, folder, MAX_RIG_FILE) if k in top.data else v.resolve()) for k, v in _DEFAULTS.items()}
    frame_times = _file(top, "frame_times", folder, MAX_FRAME_TIMES) if "frame_times" in top.data else None
    uncertainty = _file(top, "uncertainty", folder, MAX_RIG_FILE) if "uncertainty" in top.data else None
    return Sidecar(clip, top.number("capture_fps", positive=True), frames,
                   top.number("start_time_s") if "start_time_s" in top.data else None,
                   rig["layout"], rig["camera"], rig["model"], attitude, joints, damping, render, str(path),
                   frame_times, uncertainty)
