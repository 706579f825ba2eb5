"""One test, resolved once: the footage, its sidecar, the arm model (loaded once, the same for
every stage), the rig files, the attitude and the target folder.

:func:`make_test` does every check a test needs before work starts (files exist, sidecar and
model read, attitude resolved, footage opens); every stage of the test then takes what it
needs from the :class:`Test`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import rig
from pipeline.errors import InputError
from pipeline.model import dynamics
from pipeline.model.data import (DEFAULT_ATTITUDES, DEFAULT_MODEL, Attitude, Manipulator, load_manipulator,
                                 resolve_attitude)

__all__ = ["SIDECAR_HELP", "Test", "clip_of", "make_test", "stem_of"]

SIDECAR_HELP = ('write a sidecar {toml} beside it with capture_fps = <Hz> and attitude = "<name>" and/or '
                'joints_deg = [q1, ..., q7] (optional: frames, start_time_s, layout, camera, model; see README), '
                'or pass --fps')


@dataclass(frozen=True)
class Test:
    """A test ready to run (everything resolved; SI).

    ``video`` the footage; ``sidecar`` what its sidecar says (None without one: then ``fps``
    came from ``--fps`` and the project's default rig files are used); ``fps`` the capture
    rate (Hz); ``model_path``/``arm``/``am`` the arm model (``--model`` or the sidecar's, read
    once); ``layout``/``camera`` the rig; ``attitude`` the set-up attitude (None without a
    sidecar: the attitude measured from the first frames is used); ``target`` the report
    folder; ``source`` the frame source."""

    video: Path
    sidecar: rig.Sidecar | None
    fps: float
    model_path: Path
    arm: Manipulator
    am: dynamics.ArmModel
    layout: rig.Layout
    camera: rig.Camera
    attitude: Attitude | None
    target: Path
    source: object

    @property
    def stem(self) -> str:
        return stem_of(self.video)

    @property
    def label(self) -> str:
        """The attitude's name, else the footage's stem."""
        return (self.attitude.name if self.attitude is not None and self.attitude.name else None) or self.stem

    @property
    def files(self) -> dict[str, Path]:
        """The input files of the record (for provenance)."""
        out = {"video": self.video, "model": self.model_path, "layout": Path(self.layout.source),
               "camera": Path(self.camera.source)}
        if self.sidecar is not None:
            out["sidecar"] = Path(self.sidecar.source)
            if self.sidecar.joints is None:
                out["attitudes"] = DEFAULT_ATTITUDES
            if self.sidecar.frame_times is not None:
                out["frame_times"] = self.sidecar.frame_times
            if self.sidecar.uncertainty is not None:
                out["uncertainty"] = self.sidecar.uncertainty
        return out


def stem_of(video: Path) -> str:
    video = Path(video)
    return video.name if video.is_dir() else video.stem


def _fps(fps) -> float | None:
    if fps is None:
        return None
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise InputError("--fps", "", f"expected a positive capture rate in Hz, got {fps!r}")
    return float(fps)


def make_test(video, *, out: Path, fps=None, model=None, sidecar=None) -> Test:
    """Resolve one test: the sidecar beside ``video`` (or ``sidecar``), the model file
    (``model`` wins over the sidecar's), the rig files, the attitude; the report folder
    ``out/<stem>``. Raises InputError (one line) on any bad input."""
    from pipeline.track.frames import open_frames

    video = Path(video)
    if not video.exists():
        raise InputError(video, "", "file not found")
    fps = _fps(fps)
    path = Path(sidecar) if sidecar is not None else rig.sidecar_path(video)
    if path.exists():
        sc = rig.load_sidecar(path, video)
        rate = fps if fps is not None else sc.capture_fps
        layout_path, camera_path, model_path = sc.layout, sc.camera, sc.model
    elif sidecar is not None:
        raise InputError(path, "", "file not found")
    elif fps is None:
        raise InputError(video, "", f"no sidecar {path.name} and no --fps; " + SIDECAR_HELP.format(toml=path.name))
    else:
        sc, rate = None, fps
        layout_path, camera_path, model_path = rig.DEFAULT_LAYOUT, rig.DEFAULT_CAMERA, DEFAULT_MODEL
    if model is not None:
        model_path = Path(model)
    arm = load_manipulator(model_path)
    layout = rig.load_layout(layout_path)
    unknown = sorted({m.body for m in layout.markers} - {arm.bodies[g[0]].name for g in arm.rigid_groups()})
    if unknown:
        raise InputError(layout.source, "marker.body", f"{unknown[0]!r} is not a rigid group of the arm in "
                         f"{model_path} (known: {', '.join(arm.bodies[g[0]].name for g in arm.rigid_groups())})")
    attitude = None
    if sc is not None:
        attitude = resolve_attitude(sc.attitude, sc.joints, arm, path)
    source = open_frames(video)
    _check_opens(source, video)
    return Test(video, sc, rate, Path(model_path), arm, dynamics.build(arm), layout, rig.load_camera(camera_path),
                attitude, Path(out) / stem_of(video), source)


def _check_opens(source, video: Path) -> None:
    """The footage must open and yield its first frame (a truncated container often does not)."""
    if hasattr(source, "first_decodes"):  # a video: two opens, not four
        if not source.first_decodes():
            raise InputError(video, "", "no frame could be decoded (empty or truncated video)")
        return
    source.claimed()
    it = iter(source)
    try:
        first = next(it, None)
    finally:
        close = getattr(it, "close", None)
        if close is not None:
            close()
    if first is None:
        raise InputError(video, "", "no frame could be decoded (empty or truncated video)")


def clip_of(test: Test):
    """The track stage's input for ``test`` (the same arm model the prediction uses)."""
    from pipeline.track import Clip

    q0 = None
    if test.attitude is not None:
        q0 = np.asarray(test.attitude.q, float)
    start = test.sidecar.start_time if test.sidecar is not None else None
    frames = test.sidecar.frames if test.sidecar is not None else None
    frame_times = test.sidecar.frame_times if test.sidecar is not None else None
    return Clip(test.fps, start, test.layout, test.camera, test.am, q0, frames, str(test.video),
                frame_times=frame_times)
