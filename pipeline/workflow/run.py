"""``pipeline run VIDEO...``: track -> model -> comparison -> report, one folder per test.

Each test's report goes to ``<out>/<video stem>/`` (``out`` defaults to ``reports/`` in the
working directory). Several videos also give a campaign report ``<out>/campaign-<timestamp>/``.
Every test stands alone: a test whose input is bad or whose run fails is listed with its
one-line reason, the others run, and the exit code says so. A report is written into a
temporary folder beside its target and renamed into place only when complete; an existing
report folder is replaced only with ``force`` (or left as it is with ``skip_existing``).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path


from pipeline.errors import InputError, PipelineError
from pipeline.workflow.atomic import atomic_folder, check_writable
from pipeline.workflow.job import Test, make_test, stem_of
from pipeline.workflow.stages import (Modelled, UncertaintyOptions, orbit_uncertainty, propagate, run_model,
                                      run_track, uncertainty_inputs)

__all__ = ["Failure", "RunOutcome", "prepare", "run", "summary", "track_record"]

DEFAULT_OUT = Path("reports")


# --------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True)
class Failure:
    """A test that could not be reported: its footage and the one-line reason."""

    video: Path
    reason: str


def prepare(videos, *, out=None, force=False, fps=None, model=None, skip_existing=False,
            check_target=True) -> tuple[list[Test], list[Failure], list[Path]]:
    """Resolve every test before any work: (tests to run, failures, existing reports skipped).
    A bad input fails its own test only; two videos sharing a report folder is a caller's
    mistake and raises."""
    out = Path(out) if out is not None else DEFAULT_OUT
    if not videos:
        raise PipelineError("no video given")
    tests, failures, skipped, seen = [], [], [], {}
    for v in videos:
        video = Path(v)
        target = out / stem_of(video)
        if target in seen:
            raise InputError(video, "", f"same report folder {target} as {seen[target]}; rename one")
        seen[target] = video
        if skip_existing and (target / "report.html").exists():
            skipped.append(target)
            continue
        try:
            if check_target:
                check_writable(target, force)
            tests.append(make_test(video, out=out, fps=fps, model=model))
        except PipelineError as exc:
            failures.append(Failure(video, str(exc)))
    return tests, failures, skipped


# --------------------------------------------------------------------------------------------
# the command


@dataclass(frozen=True)
class RunOutcome:
    """What a run did: report folders written (tests, then the campaign), the results, the
    tests that failed (with their reasons) and the existing reports skipped."""

    folders: tuple[Path, ...]
    results: tuple  # of pipeline.workflow.document.TestResult
    failures: tuple[Failure, ...]
    skipped: tuple[Path, ...]

    @property
    def ok(self) -> bool:
        return not self.failures


def _warm_report() -> None:
    """Load the report's libraries (matplotlib, WeasyPrint and its fonts) while tracking runs:
    the tracker's loops run in OpenCV with the interpreter released, so this costs tracking
    little and saves the report its start-up (about 1.5 s of a 4 s report here)."""
    from pipeline.report.pages import warm_up

    warm_up()


@dataclass(frozen=True)
class _Staged:
    """A test's track and model results made on a worker (a campaign's first phase)."""

    tracked: object
    modelled: Modelled
    seconds: dict


def _track_and_model(test: Test, *, progress, damping, tracked) -> _Staged:
    """The track stage (or a result already made) and the model stage of one test."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    tr = tracked[str(test.video)] if tracked and str(test.video) in tracked else run_track(test, progress)
    t1 = time.perf_counter()
    mbar = tqdm(total=1, desc=f"{test.stem}: model", disable=not progress, leave=False)
    m = run_model(test, tr.measured, damping)
    mbar.update()
    mbar.close()
    return _Staged(tr, m, {"track": t1 - t0, "model": time.perf_counter() - t1})


def _stage_task(item) -> _Staged | Failure:
    """One test of a campaign on a Dask worker: its track and model results, or its failure."""
    test, damping, tracked = item
    try:
        return _track_and_model(test, progress=False, damping=damping, tracked=tracked)
    except PipelineError as exc:
        return Failure(test.video, str(exc))


def _stage_campaign(tests, executor, damping, tracked, progress: bool) -> list:
    """The first phase of a campaign, one test per task on the executor (in test order)."""
    if progress:
        print(f"tracking and modelling {len(tests)} tests on {executor.n_workers} workers", file=sys.stderr)
    items = [(t, damping, {str(t.video): tracked[str(t.video)]} if tracked and str(t.video) in tracked else None)
             for t in tests]
    return executor.map(_stage_task, items)


def _one(test: Test, *, force, progress, damping, argv, tracked, uncertainty, executor, staged=None):
    """One test's report (a TestResult), from its staged track and model results if given."""
    import threading

    from pipeline.workflow.document import write_test_report

    threading.Thread(target=_warm_report, name="pipeline-warm-report", daemon=True).start()
    with atomic_folder(test.target, force) as folder:
        if staged is None:
            staged = _track_and_model(test, progress=progress, damping=damping, tracked=tracked)
        tr, m = staged.tracked, staged.modelled
        t2 = time.perf_counter()
        study = inputs = orbit_u = None
        if uncertainty is not None:
            inputs = uncertainty_inputs(test, m, tr.measured, uncertainty)
            study = propagate(inputs, executor(), uncertainty)
            orbit_u = orbit_uncertainty(inputs, executor(), seed=uncertainty.seed)
        t3 = time.perf_counter()
        result = write_test_report(test, tr, m, folder, argv=argv, progress=progress, study=study, inputs=inputs,
                                   orbit_u=orbit_u)
        seconds = dict(staged.seconds)
        if uncertainty is not None:
            seconds["uncertainty"] = t3 - t2
        seconds["report"] = time.perf_counter() - t3
        return replace(result, seconds=seconds)


class _LazyExecutor:
    """The Dask executor, started at the first test that needs it and closed at the end."""

    def __init__(self, options: UncertaintyOptions | None):
        self.options, self.executor = options, None

    def __call__(self):
        if self.executor is None:
            from pipeline.executor import Executor

            self.executor = Executor(self.options.executor_config()).__enter__()
        return self.executor

    def close(self) -> None:
        if self.executor is not None:
            self.executor.close()
            self.executor = None


def run(videos, *, out=None, force=False, fps=None, progress=True, model=None, damping=None,
        argv=None, tracked: dict | None = None, campaign_name: str | None = None,
        print_summary=True, skip_existing=False,
        uncertainty: UncertaintyOptions | None = UncertaintyOptions()) -> RunOutcome:
    """Track, model and report every video; with several, also a campaign report (listing
    any test that failed, with its reason). ``tracked`` may map a video path to a TrackResult
    already made (reused instead of tracking again). ``uncertainty``: how the input
    uncertainty is propagated for Table IV in V&V 20 form (None: not propagated, and the
    report says so)."""
    from tqdm import tqdm

    if uncertainty is not None:  # a bad --workers, --scheduler or --samples fails before any work
        uncertainty.executor_config()
        uncertainty.settings()
    tests, failures, skipped = prepare(videos, out=out, force=force, fps=fps, model=model,
                                       skip_existing=skip_existing)
    if uncertainty is not None:
        _check_uncertainty_file(uncertainty, tests)
    out_root = Path(out) if out is not None else DEFAULT_OUT
    results, folders = [], []
    executor = _LazyExecutor(uncertainty)
    if uncertainty is not None and uncertainty.scheduler is not None and tests:
        executor()  # a scheduler that cannot be reached: one line before any work, nothing written
    try:
        # a campaign's tests are tracked and modelled one per task on the run's executor (the
        # one the Monte Carlo samples run on); their studies and reports follow in order
        staged = (_stage_campaign(tests, executor(), damping, tracked, progress) if uncertainty is not None and len(tests) > 1
                  else [None] * len(tests))
        for test, st in tqdm(list(zip(tests, staged)), desc="tests", disable=not progress or len(tests) < 2):
            if isinstance(st, Failure):
                failures.append(st)
                continue
            try:
                results.append(_one(test, force=force, progress=progress, damping=damping, argv=argv,
                                    tracked=tracked, uncertainty=uncertainty, executor=executor, staged=st))
                folders.append(test.target)
            except PipelineError as exc:
                failures.append(Failure(test.video, str(exc)))
    finally:
        executor.close()
    if len(videos) > 1 and results:
        name = campaign_name or time.strftime("campaign-%Y%m%d-%H%M%S")
        target = out_root / name
        n = 1
        while target.exists() and campaign_name is None:
            n += 1
            target = out_root / f"{name}-{n}"
        from pipeline.workflow.document import write_campaign

        with atomic_folder(target, force) as folder:
            write_campaign(results, folder, {r.test.stem: _rel(r.folder / "report.html", target) for r in results},
                           failures)
        folders.append(target)
    outcome = RunOutcome(tuple(folders), tuple(results), tuple(failures), tuple(skipped))
    if print_summary:
        print(summary(outcome))
    return outcome


def _check_uncertainty_file(options: UncertaintyOptions, tests) -> None:
    """Read the parameter-uncertainty file once before any work (one line if it is bad)."""
    from pipeline.model import uncertainty as unc

    if tests:
        t = tests[0]
        q0 = t.attitude.q if t.attitude is not None else [0.0] * t.arm.n_joints
        unc.load_uncertainties(t.arm, q0, options.file if options.file is not None else unc.DEFAULT_UNCERTAINTY)


def track_record(video, *, out=None, sidecar=None, fps=None, model=None, force=False, progress=True,
                 overlay=None):
    """``pipeline track``: track one footage and write its record (tracks.csv, signals.csv,
    measured.json) atomically to ``out`` (default ``reports/<stem>.track``); an existing
    record is replaced only with ``force``. With ``overlay`` (an .mp4 path) also the footage
    annotated by the track stage (markers, body frames, chain, event times). Returns
    (folder, TrackResult)."""
    folder = Path(out) if out is not None else DEFAULT_OUT / f"{stem_of(Path(video))}.track"
    check_writable(folder, force, "track record folder")
    if overlay is not None:
        _check_overlay(Path(overlay), force)
    test = make_test(video, out=folder.parent, fps=fps, model=model, sidecar=sidecar)
    with atomic_folder(folder, force) as tmp:
        result = run_track(test, progress)
        from pipeline.track.record import write_record

        write_record(tmp, result)
        if overlay is not None:
            _write_overlay(test, result, Path(overlay), progress)
    return folder, result


def _check_overlay(path: Path, force: bool) -> None:
    if path.suffix.lower() != ".mp4":
        raise InputError(path, "--overlay", "expected an .mp4 file name")
    if path.exists() and not force:
        raise InputError(path, "--overlay", "exists; pass --force to replace it")
    check_writable(path.parent / f".{path.name}.probe", True, "overlay")


def _write_overlay(test: Test, result, path: Path, progress: bool) -> None:
    """The annotated footage, written beside ``path`` and renamed into place when complete."""
    import os
    import tempfile

    from tqdm import tqdm

    from pipeline.track.overlay import write_overlay

    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=".mp4", dir=path.parent)
    os.close(fd)
    try:
        frames = tqdm(iter(test.source), total=result.n_frames, desc="overlay", unit="frame", disable=not progress,
                      leave=False)
        write_overlay(frames, result, tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the overlay is an ordinary output
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _rel(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(path, start)


def summary(outcome: RunOutcome) -> str:
    """The terminal summary: one row per test reported, then failures and skips."""
    from pipeline.workflow.document import summary_rows

    lines = [summary_rows(list(outcome.results))] if outcome.results else []
    lines += [f"{r.test.stem}: " + ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items())
              for r in outcome.results if r.seconds]
    lines += [f"report: {f}" for f in outcome.folders]
    lines += [f"skipped (report exists): {p}" for p in outcome.skipped]
    lines += [f"FAILED {f.video}: {f.reason}" for f in outcome.failures]
    return "\n".join(lines)
