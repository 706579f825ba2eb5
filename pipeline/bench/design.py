"""``pipeline bench design``: a full design run with the default design file, timed.

Target (issue 13): screening 10,000 attitudes and simulating the best 200 within 5 minutes on
this 2-core machine. Also prints how well the screening (frictionless rail response) ranks
the attitudes the simulation then measures: Spearman's rank correlation of each screened
objective with its simulated value over the simulated attitudes.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["bench", "bench_design"]


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a))
    rb = np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1]) if len(a) > 2 else math.nan


def bench_design(out: str | Path | None = None, workers: int | None = None) -> dict:
    """Run the default design, write its outputs under ``out`` (a temporary folder by
    default), print timings and the screening's rank correlations; return the figures."""
    from pipeline import design
    from pipeline.common.console import table

    t0 = time.perf_counter()
    spec, fl = design.load_design()
    res = design.run_design(spec, fl, workers=workers)
    folder = design.write_outputs(res, Path(out) if out else Path(tempfile.mkdtemp(prefix="pipeline-bench-design-")))
    total = time.perf_counter() - t0
    print(table(design.HEADERS, design.ranked_rows(res, 10),
                title=f"design: {len(res.screened.Q)} screened, {int(res.screened.feasible.sum())} feasible, "
                      f"{len(res.candidates)} simulated, {len(res.front)} on the Pareto front"))
    sims = [c for c in res.candidates]
    corr = {}
    for name, key, f in (("ejection velocity", "velocity", lambda c: c.velocity),
                         ("spin", "spin", lambda c: c.spin),
                         ("joint change (screened at separation, simulated at t_s)", "joint_change",
                          lambda c: c.joint_change)):
        corr[key] = _spearman(np.array([c.screened[key] for c in sims]), np.array([f(c) for c in sims]))
        print(f"screening vs simulation, Spearman rank correlation, {name}: {corr[key]:+.2f}")
    t = res.timings
    print(f"\ntimings: screening {t['screen_s']:.1f} s, {len(res.candidates)} simulations "
          f"{t['simulate_s']:.1f} s ({t['workers']} processes), test plan {t['plan_s']:.1f} s, "
          f"with outputs {total:.1f} s (target 300 s); outputs in {folder}")
    return dict(t, with_outputs_s=total, correlation=corr, front=len(res.front))


def bench() -> dict:
    return bench_design()


if __name__ == "__main__":
    bench_design()
