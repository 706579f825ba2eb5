"""One executor for the project's embarrassingly parallel work, on Dask.

Monte Carlo samples, campaign videos and the damping-calibration grid are all "apply one
pure function to many items". :class:`Executor` does that with ``dask.distributed``:

- by default on a :class:`distributed.LocalCluster` of this machine's cores (one
  single-threaded worker process per core; the model code is pinocchio + numpy, which does
  not release the GIL for long, so processes and not threads);
- with ``scheduler="tcp://host:8786"`` on an existing cluster (a one-line
  :class:`~pipeline.errors.PipelineError` if it cannot be reached, before anything is run);
- ``processes=False`` runs the workers as threads of this process (quick to start; tests).

:meth:`Executor.map` returns the results in the order of the items, whatever the number of
workers and whichever worker ran what, so a deterministic function gives identical results on
1, 2 or 4 workers. Items may be grouped into chunks (``chunk_size``) to keep the per-task
overhead (about a millisecond) small against the work.

The function and the items must be picklable (module-level functions, plain data). Nothing
starts at import time; a cluster lives from ``with Executor(...)`` to the end of the block.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from pipeline.errors import PipelineError

__all__ = ["Executor", "ExecutorConfig", "default_workers"]

#: Address schemes of a Dask scheduler.
SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")
#: Seconds to wait for a remote scheduler before giving up.
CONNECT_TIMEOUT_S = 5.0


def default_workers() -> int:
    """The number of cores this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ExecutorConfig:
    """How to run: ``scheduler`` (address of a running Dask scheduler, or None for a local
    cluster), ``workers`` (local worker count; None = every core), ``processes`` (local
    workers as processes, else threads of this process), ``connect_timeout`` (s)."""

    scheduler: str | None = None
    workers: int | None = None
    processes: bool = True
    connect_timeout: float = CONNECT_TIMEOUT_S

    def __post_init__(self):
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise PipelineError(f"--workers: expected a whole number >= 1, got {self.workers!r}")
        if self.scheduler is not None and not str(self.scheduler).strip():
            raise PipelineError("--scheduler: expected an address such as tcp://host:8786, got an empty string")
        if self.scheduler is not None and self.workers is not None:
            raise PipelineError("--workers sets the local cluster's size; a --scheduler's cluster has its own workers")
        if not (self.connect_timeout > 0 and math.isfinite(self.connect_timeout)):
            raise PipelineError(f"executor: connect_timeout must be a positive number of seconds, "
                                f"got {self.connect_timeout}")


def _quiet_logs() -> None:
    """Dask's own loggers at ERROR: its INFO/WARNING chatter (worker start/stop, closing
    comms at shutdown) is not the user's business."""
    for name in ("distributed", "distributed.worker", "distributed.scheduler", "distributed.nanny",
                 "distributed.core", "distributed.comm", "distributed.batched", "distributed.client",
                 "distributed.http.proxy", "distributed.diskutils", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _apply_chunk(fn: Callable, chunk: Sequence) -> list:
    """Run ``fn`` on every item of ``chunk`` (on a worker), in order."""
    return [fn(item) for item in chunk]


class Executor:
    """A Dask client and, for local work, the cluster it owns. Use as a context manager::

        with Executor(ExecutorConfig(workers=2)) as ex:
            results = ex.map(fn, items)
    """

    def __init__(self, config: ExecutorConfig | None = None, **kwargs):
        self.config = config if config is not None else ExecutorConfig(**kwargs)
        self._client = None
        self._cluster = None

    # -- lifetime -----------------------------------------------------------------------------

    def __enter__(self) -> "Executor":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        """Start the local cluster or connect to the scheduler (PipelineError if unreachable)."""
        if self._client is not None:
            return
        _quiet_logs()
        from distributed import Client, LocalCluster

        cfg = self.config
        if cfg.scheduler is not None:
            scheme = cfg.scheduler.split("://", 1)[0] if "://" in cfg.scheduler else "tcp"
            if scheme not in SCHEMES:
                raise PipelineError(f"--scheduler {cfg.scheduler}: unknown address scheme {scheme!r} "
                                    f"(expected {', '.join(SCHEMES)}, e.g. tcp://host:8786)")
            reason = None
            try:
                self._client = Client(cfg.scheduler, timeout=f"{cfg.connect_timeout}s", set_as_default=False)
            except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError, bad scheme...
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if reason is not None:
                # finalise the half-built Client now: left to the garbage collector, its __del__
                # can run inside a later cluster's start and deadlock on distributed's loop lock
                import gc

                gc.collect()
                raise PipelineError(f"--scheduler {cfg.scheduler}: cannot reach the Dask scheduler ({reason})")
            return
        n = cfg.workers if cfg.workers is not None else default_workers()
        # no dashboard, and the scheduler's HTTP endpoint on a free port (a busy 8787 would
        # warn); one thread per worker; Dask's logs at ERROR
        self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=cfg.processes,
                                     dashboard_address=None, silence_logs=logging.ERROR,
                                     scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"})
        self._client = Client(self._cluster, set_as_default=False)

    def close(self) -> None:
        """Close the client and the cluster it started (idempotent)."""
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    # -- work -----------------------------------------------------------------------------------

    @property
    def n_workers(self) -> int:
        """Workers currently connected."""
        self._require()
        return len(self._client.scheduler_info(n_workers=-1)["workers"])

    @property
    def address(self) -> str:
        """The scheduler's address."""
        self._require()
        return self._client.scheduler.address

    def map(self, fn: Callable[[Any], Any], items: Iterable, *, chunk_size: int = 1) -> list:
        """``[fn(item) for item in items]``, computed on the workers, in the order of ``items``.

        ``chunk_size`` items go to a worker as one task. An exception raised by ``fn`` is
        raised here (the first one in item order)."""
        self._require()
        items = list(items)
        if not items:
            return []
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise PipelineError(f"executor: chunk_size must be a whole number >= 1, got {chunk_size!r}")
        chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
        futures = self._client.map(_apply_chunk, [fn] * len(chunks), chunks, pure=False)
        try:
            results = self._client.gather(futures)
        finally:
            for f in futures:
                f.release()
        return [r for chunk in results for r in chunk]

    def on_every_worker(self, fn: Callable[[], Any]) -> list:
        """Run ``fn()`` once on every connected worker (e.g. to import heavy modules before a
        timed run); the results, in the workers' address order."""
        self._require()
        results = self._client.run(fn)
        return [results[k] for k in sorted(results)]

    def _require(self) -> None:
        if self._client is None:
            raise PipelineError("executor: not started (use `with Executor(...) as ex:`)")
