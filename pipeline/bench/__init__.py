"""Benchmarks that print measured figures: ``pipeline bench model|render|track``.

Tolerances asserted in tests are justified by the figures printed here.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pipeline.common.console import fmt, table

def bench_model() -> dict:
    """Effective-mass throughput, theory vs simulation for the five attitudes, timing."""
    from pipeline.model import dynamics, simulate, theory
    from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator

    from pipeline.report import paper

    arm = load_manipulator()
    am = dynamics.build(arm)
    attitudes = load_attitudes(DEFAULT_ATTITUDES, arm)
    table_iii = paper.table_iii()

    Q = np.random.default_rng(0).uniform(-math.pi / 2, 0, (20000, arm.n_joints))
    t0 = time.perf_counter()
    dynamics.effective_masses(am, Q, arm.plane_joints)
    rate = len(Q) / (time.perf_counter() - t0)
    print(f"effective mass: {rate:,.0f} evaluations/s (batched, {len(Q)} configurations, plane set)\n")

    rows, worst = [], dict(t=0.0, v=0.0, j=0.0)
    sim_times = []
    for name, att in attitudes.items():
        t0 = time.perf_counter()
        th = theory.predict(am, att.q).characteristics
        t_theory = time.perf_counter() - t0
        t0 = time.perf_counter()
        si = simulate.simulate(am, att.q).characteristics
        t_sim = time.perf_counter() - t0
        sim_times.append(t_sim)
        dt = th.ejection_time / si.ejection_time - 1
        dv = th.ejection_velocity / si.ejection_velocity - 1
        dj = max(abs(th.joint_change_at_separation[j] - si.joint_change_at_separation[j])
                 for j in si.joint_change_at_separation)
        worst = dict(t=max(worst["t"], abs(dt)), v=max(worst["v"], abs(dv)), j=max(worst["j"], math.degrees(dj)))
        ref = table_iii.get(name)
        rows.append([name, fmt(th.ejection_time, 4), fmt(si.ejection_time, 4), f"{100 * dt:+.2f}%",
                     fmt(th.ejection_velocity * 1e3, 1), fmt(si.ejection_velocity * 1e3, 1), f"{100 * dv:+.2f}%",
                     " ".join(fmt(math.degrees(th.joint_change_at_separation[j]), 2) for j in sorted(th.joint_change_at_separation)),
                     " ".join(fmt(math.degrees(si.joint_change_at_separation[j]), 2) for j in sorted(si.joint_change_at_separation)),
                     fmt(math.degrees(dj), 3),
                     fmt(math.degrees(th.angular_velocity), 2), fmt(math.degrees(si.angular_velocity), 2),
                     fmt(si.stable_time, 3),
                     f"{ref['t'][0]}/{ref['t'][1]}  {ref['v'][0]}/{ref['v'][1]}  {ref['w']}" if ref else "",
                     f"{t_theory:.2f}/{t_sim:.2f}"])
    print(table(["attitude", "t_r th", "t_r sim", "diff", "v th", "v sim", "diff",
                 "dq 2/4/6 th (deg)", "dq 2/4/6 sim", "max |d|", "w th", "w sim", "t_s sim",
                 "paper t th/sim  v th/sim  w", "time th/sim s"], rows,
                title="theory (paper's semi-analytic method) vs simulation, B from the model file"))
    print(f"\nworst theory-simulation difference: t_r {100 * worst['t']:.2f} % (target 0.5 %), "
          f"velocity {100 * worst['v']:.2f} % (target 1 %), joint change {worst['j']:.3f} deg (target 0.1)")
    print(f"simulation time per attitude: max {max(sim_times):.2f} s (target 2 s)")
    return dict(rate=rate, worst=worst, sim_time=max(sim_times))


def bench_calibrate(true_B: float = 6.0, model_B: float = 4.8, folder: str | None = None) -> dict:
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


def bench_render() -> dict:
    from pipeline.bench import render

    return render.bench()


def bench_track() -> dict:
    from pipeline import track

    return track.bench()


def bench_geometry() -> dict:
    from pipeline.bench import geometry

    return geometry.bench()
