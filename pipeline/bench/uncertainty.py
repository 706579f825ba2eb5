"""``pipeline bench uncertainty``: the Monte Carlo's speed on Dask and its independence of the
number of workers.

One attitude, theory + simulation, a fixed number of Latin hypercube samples (1000 by
default) run on local clusters of 1, 2 and 4 single-threaded worker processes. Prints, per
run, the wall time, samples per second (total and per worker), the speed-up over one worker
and whether the outputs are bit-identical to the one-worker run; then the propagated
standard uncertainties of the Table IV quantities. Nothing is written.

Run as ``pipeline bench uncertainty`` or ``python -m pipeline.bench.uncertainty [--samples N
--workers 1,2,4 --attitude NAME --seed N]``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.executor import Executor, ExecutorConfig
from pipeline.model import uncertainty as unc
from pipeline.model.data import DEFAULT_ATTITUDES, DEFAULT_MODEL, load_attitudes, load_manipulator

__all__ = ["BenchRun", "bench", "measure", "main", "runs_table"]


@dataclass(frozen=True)
class BenchRun:
    """One timed Monte Carlo: ``workers``, ``samples``, ``wall_s`` (s, sampling + evaluation +
    gathering; cluster start and the workers' imports excluded), ``startup_s`` (s, those),
    ``cpu_s`` (s, CPU time the worker processes used during the run: on a shared machine
    wall_s depends on the other load, cpu_s much less), ``outputs``
    (samples, models, quantities; SI)."""

    workers: int
    samples: int
    wall_s: float
    startup_s: float
    outputs: np.ndarray
    cpu_s: float = float("nan")


def _warm_up() -> int:
    """On a worker: import the model stage (pinocchio, scipy) before the clock starts."""
    import os

    import pipeline.model.uncertainty  # noqa: F401

    return os.getpid()


def _cpu_time() -> float:
    """On a worker: CPU seconds its process has used."""
    return time.process_time()


def _timed(inputs, workers: int, settings: unc.MCSettings) -> tuple[BenchRun, unc.MonteCarloResult]:
    t0 = time.perf_counter()
    with Executor(ExecutorConfig(workers=workers)) as ex:
        ex.on_every_worker(_warm_up)                       # workers up, the model imported
        cpu0 = sum(ex.on_every_worker(_cpu_time))
        t1 = time.perf_counter()
        mc = unc.monte_carlo(inputs, ex, settings)
        t2 = time.perf_counter()
        cpu = sum(ex.on_every_worker(_cpu_time)) - cpu0
    return BenchRun(workers, mc.n, t2 - t1, t1 - t0, mc.outputs, cpu), mc


def measure(attitude: str = "attitude1", samples: int = 1000, workers: tuple[int, ...] = (1, 2, 4),
            seed: int = 0, model: str = DEFAULT_MODEL) -> tuple[list[BenchRun], unc.MonteCarloResult]:
    """Time the ``samples``-sample Monte Carlo of ``attitude`` on each worker count; returns
    the runs and the first run's result."""
    arm = load_manipulator(model)
    q0 = load_attitudes(DEFAULT_ATTITUDES, arm)[attitude].q
    inputs = unc.load_uncertainties(arm, q0)
    settings = unc.MCSettings(seed=seed, samples=samples, batch_size=min(samples, 250), chunk_size=10)
    runs, first = [], None
    for w in workers:
        run, mc = _timed(inputs, w, settings)
        runs.append(run)
        first = first or mc
    return runs, first


def runs_table(runs: list[BenchRun]) -> pd.DataFrame:
    """Per run: workers, samples, wall_s, samples_per_s, samples_per_s_per_worker,
    speedup (over the first run), worker_cpu_s, cpu_s_per_sample, cpu_share (worker CPU over
    wall time x workers: below 1 the workers waited, for the scheduler or for other programs
    on the machine), identical (bit for bit to the first run's outputs)."""
    ref = runs[0]
    rows = []
    for r in runs:
        rate = r.samples / r.wall_s
        rows.append({"workers": r.workers, "samples": r.samples, "startup_s": round(r.startup_s, 2),
                     "wall_s": round(r.wall_s, 2), "samples_per_s": round(rate, 1),
                     "samples_per_s_per_worker": round(rate / r.workers, 1),
                     "speedup": round(ref.wall_s / r.wall_s, 2),
                     "worker_cpu_s": round(r.cpu_s, 1),
                     "cpu_s_per_sample": round(r.cpu_s / r.samples, 4),
                     "cpu_share": round(r.cpu_s / (r.wall_s * r.workers), 2),
                     "identical": bool(np.array_equal(r.outputs, ref.outputs, equal_nan=True))})
    return pd.DataFrame(rows)


def bench(attitude: str = "attitude1", samples: int = 1000, workers: tuple[int, ...] = (1, 2, 4),
          seed: int = 0) -> dict:
    """Run, print the tables, return the figures: per worker count wall_s, samples_per_s,
    samples_per_s_per_worker, speedup, identical; and the propagated u (edge units)."""
    runs, mc = measure(attitude, samples, workers, seed)
    print(f"Monte Carlo of {attitude}: theory + simulation, {samples} Latin hypercube samples, "
          f"{len(mc.inputs.active)} uncertain parameters, seed {seed}")
    table = runs_table(runs)
    print(table.to_string(index=False))
    u = mc.u()
    rows = [{"quantity": q.label, "u_input_theory": u[0, k] * q.scale, "u_input_simulation": u[1, k] * q.scale}
            for k, q in enumerate(mc.quantities)]
    print("\nPropagated standard uncertainties (plain Monte Carlo estimates):")
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    if mc.failures:
        print(f"\n{len(mc.failures)} samples refused by the model, first: {mc.failures[0]}")
    return {"runs": table.to_dict(orient="records"), "u_input": rows, "refused": len(mc.failures)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.bench.uncertainty", description=__doc__.splitlines()[0])
    ap.add_argument("--attitude", default="attitude1")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--workers", default="1,2,4", help="comma-separated worker counts (default 1,2,4)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    bench(args.attitude, args.samples, tuple(int(w) for w in args.workers.split(",")), args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
