"""``pipeline bench render``: rendering speed and the exactness of the drawn marker centres."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from pipeline import rig
from pipeline.model import dynamics as dy
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.render import build_scene, centre_errors, load_look, render, still_frame

__all__ = ["bench"]


def bench(frames: int = 600, attitude: str = "attitude1", out_dir: str | Path | None = None,
          progress: bool = True) -> dict:
    """Measure the renderer: frames per second rendering a ``frames``-frame clip of
    ``attitude`` with the default camera realism, and the centre exactness (px; worst and RMS
    over every marker in view) of a noiseless still frame at the start of the clip. Prints and
    returns {"frames", "seconds", "fps", "centre_max_px", "centre_rms_px", "markers"}."""
    arm = load_manipulator()
    am = dy.build(arm)
    att = load_attitudes(DEFAULT_ATTITUDES, arm)[attitude]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out_dir or tmp) / "bench.mp4"
        res = render(att, out_path=out, duration=frames / 1000.0, progress=progress)
    scene = build_scene(am, att.q, rig.load_camera(), rig.load_layout(), load_look())
    axes = dy.reference_axes(am, att.q)
    P = dy.body_poses(am, dy.configuration(att.q), axes)[[g.body for g in scene.groups]]
    errs = centre_errors(scene, P, still_frame(scene, P))
    e = np.array(list(errs.values()))
    out = {"frames": res.frames, "seconds": res.seconds, "fps": res.fps,
           "centre_max_px": float(e.max()), "centre_rms_px": float(np.sqrt(np.mean(e ** 2))), "markers": len(e)}
    print(f"render: {res.frames} frames in {res.seconds:.1f} s = {res.fps:.1f} frames/s; "
          f"marker centres: worst {out['centre_max_px']:.4f} px, rms {out['centre_rms_px']:.4f} px "
          f"over {len(e)} markers")
    return out
