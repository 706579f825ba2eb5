"""``pipeline bench calibrate``: the damping-calibration acceptance campaign."""

from __future__ import annotations

import time

from pipeline.common.console import fmt, table

__all__ = ["bench"]


def bench(true_B: float = 6.0, model_B: float = 4.8, folder: str | None = None) -> dict:
    """The calibration acceptance run: the five attitudes rendered with joint damping
    ``true_B`` (seeds 101-105), tracked, and calibrated against a model file that says
    ``model_B``. Prints both estimates and their errors. Takes a few minutes (rendering)."""
    import re
    import tempfile
    from pathlib import Path

    from pipeline import render
    from pipeline.workflow import damping as calibrate
    from pipeline.model.data import DEFAULT_ATTITUDES, DEFAULT_MODEL, load_attitudes, load_manipulator

    root = Path(folder or tempfile.mkdtemp(prefix="pipeline-bench-calibrate-"))
    root.mkdir(parents=True, exist_ok=True)
    model = root / "model.toml"
    model.write_text(re.sub(r"(?m)^damping_Nms_rad = .*$", f"damping_Nms_rad = {model_B!r}", DEFAULT_MODEL.read_text()))
    videos = []
    names = list(load_attitudes(DEFAULT_ATTITUDES, load_manipulator()))
    for i, name in enumerate(names, start=1):
        video = root / f"{name}.mp4"
        if not video.exists():
            render.render(name, DEFAULT_MODEL, video, seed=100 + i, true_B=true_B)
        videos.append(video)
    t0 = time.perf_counter()
    result = calibrate.calibrate(videos, B0=model_B, dB=0.2, model=model, out=root / "reports", truth=true_B)
    seconds = time.perf_counter() - t0
    rows = [["joint series after separation", fmt(result.B, 3), f"{100 * (result.B / true_B - 1):+.2f}%"],
            ["paper's objective (Eq. 43, ejection velocity)", fmt(result.B_paper_objective, 3),
             f"{100 * (result.B_paper_objective / true_B - 1):+.2f}%"]]
    print(table(["estimate", "B (N m s/rad)", "error"], rows,
                title=f"calibration: {len(videos)} rendered tests, true B {true_B}, model B {model_B}"))
    print(f"calibration (tracking included) took {seconds:.1f} s; clips and reports in {root}")
    return dict(B=result.B, B_paper=result.B_paper_objective, seconds=seconds)
