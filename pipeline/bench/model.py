"""``pipeline bench model``: effective-mass throughput, theory against simulation for the five
attitudes, simulation time, and the space-state figures."""

from __future__ import annotations

import math
import time

import numpy as np

from pipeline.common.console import fmt, table

__all__ = ["bench"]


def bench() -> dict:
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
    from pipeline.model import space

    print("\nspace state (flight arm, free-flyer after separation):")
    space_figures = space.bench()
    return dict(rate=rate, worst=worst, sim_time=max(sim_times), space=space_figures)
