"""The stages of one test, called with what the :class:`~pipeline.workflow.job.Test` resolved:
the track stage on its frame source and rig, the model at its attitude with its arm model, and
the space-state prediction for orbit with the same arm and damping."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import InputError, PipelineError
from pipeline.model.data import Attitude
from pipeline.workflow.job import SIDECAR_HELP, Test, clip_of

__all__ = ["ORBIT_QUANTITIES", "ORBIT_SAMPLES", "Modelled", "UncertaintyOptions", "orbit_uncertainty", "predict_orbit",
           "propagate", "run_model", "run_track", "uncertainty_inputs"]


def run_track(test: Test, progress: bool):
    """The track stage on ``test`` (its frame source, rig and arm model): a TrackResult."""
    from pipeline import track as tr

    result = tr.track(test.source, clip_of(test), progress=progress)
    return result


@dataclass(frozen=True)
class Modelled:
    """The model stage's output: the Prediction, its JSON form, the arm and model used."""

    prediction: object
    json: dict
    arm: object
    am: object


def run_model(test: Test, measured: dict, damping: float | None = None) -> Modelled:
    """Theory and simulation at the test's attitude with the test's arm model (``damping``
    replaces the model file's B); without a sidecar attitude, at the attitude the tracker
    measured at rest."""
    from pipeline.model import dynamics
    from pipeline.model.predict import predict

    arm, am = test.arm, test.am
    if damping is not None:
        arm = arm.with_damping(damping)
        am = dynamics.build(arm)
    att = test.attitude
    if att is None:
        meas = measured.get("attitude_from_frames_deg")
        if not isinstance(meas, list) or len(meas) != arm.n_joints:
            raise InputError(test.video, "", "no sidecar attitude and the tracker measured no full attitude; "
                             + SIDECAR_HELP.format(toml=test.video.with_suffix(".toml").name))
        att = Attitude(None, tuple(math.radians(v) for v in meas))
    pred = predict(am, att)
    return Modelled(pred, pred.to_json(), arm, am)


def predict_orbit(test: Test, m: Modelled) -> tuple[dict | None, str]:
    """The space-state prediction at the tested attitude with the arm and damping the report
    used (the flight file's supports removed): (its JSON form or None, a note)."""
    from pipeline.model import space
    from pipeline.model.flight import DEFAULT_FLIGHT, load_flight

    try:
        flight = load_flight(DEFAULT_FLIGHT, arm=m.arm)
        pred = space.predict_orbit(m.prediction.attitude, flight)
    except PipelineError as exc:
        return None, f"prediction for orbit unavailable: {exc}"
    return pred.to_json(), (f"Supports of {Path(flight.source).name} removed ({pred.support_mass:.1f} kg); no "
                            "physically plausible support set reproduces the paper's Space column "
                            "(tools/fit_supports.py), so these are estimates. Theory: the paper's Section 2.3 "
                            "with the configuration frozen after separation; simulation: pinocchio free flyer.")


@dataclass(frozen=True)
class UncertaintyOptions:
    """How ``pipeline run`` propagates the input uncertainty (JCGM 101 Monte Carlo on Dask):
    ``samples`` a fixed count or None (adaptive: stop when the standard uncertainties are
    stable to 2 significant digits), ``seed``, ``scheduler`` (a Dask scheduler's address, or
    None for a local cluster of ``workers`` processes), ``file`` (the parameter uncertainties;
    None: ``model/uncertainty.toml``), ``processes`` (local workers as processes),
    ``overrides`` (parameter name, value, standard uncertainty; SI), e.g. B from calibrate."""

    samples: int | None = None
    seed: int = 0
    scheduler: str | None = None
    workers: int | None = None
    file: Path | None = None
    processes: bool = True
    overrides: tuple = ()  # (parameter, value SI, standard uncertainty SI), e.g. a calibrated B

    def settings(self):
        from pipeline.model import uncertainty as unc

        return unc.MCSettings(seed=self.seed, samples=self.samples)

    def executor_config(self):
        from pipeline.executor import ExecutorConfig

        return ExecutorConfig(scheduler=self.scheduler, workers=self.workers, processes=self.processes)


def uncertainty_inputs(test: Test, m: Modelled, measured: dict, options: UncertaintyOptions):
    """The uncertain inputs of the test's prediction: the parameter file's, the initial joint
    angles' from the tracker's measured attitude (read before any cluster starts)."""
    from pipeline.model import uncertainty as unc

    # the command line's file, else the test's own (its sidecar's), else the model's default
    sidecar_file = test.sidecar.uncertainty if test.sidecar is not None else None
    path = options.file or sidecar_file or unc.DEFAULT_UNCERTAINTY
    return unc.load_uncertainties(m.arm, m.prediction.attitude.q, path,
                                  joints_unc=unc.joints_unc_from_measured(measured),
                                  overrides={name: (value, u) for name, value, u in options.overrides} or None)


def propagate(inputs, executor, options: UncertaintyOptions):
    """The input-uncertainty study of one test on ``executor`` (u_num, sensitivity, Monte Carlo)."""
    from pipeline.model import uncertainty as unc

    return unc.propagate(inputs, executor, settings=options.settings(), sensitivity=True)


#: Monte Carlo samples of the orbit prediction's input uncertainty (its standard uncertainty
#: is then itself good to about 1/sqrt(2 n) = 9 %)
ORBIT_SAMPLES = 64
#: the orbit quantities given with their uncertainty: (JSON key, unit)
ORBIT_QUANTITIES = (("ejection_time_s", "s"), ("ejection_velocity_mm_s", "mm/s"),
                    ("spin_magnitude_deg_s", "deg/s"), ("stable_time_s", "s"))


def _orbit_sample(item) -> dict:
    """One Monte Carlo sample of the orbit prediction: {model: {key: value}} (NaN where the
    perturbed arm cannot be built or simulated)."""
    inputs, values = item
    from pipeline.model import space
    from pipeline.model.flight import DEFAULT_FLIGHT, load_flight

    try:
        arm, q0 = inputs.apply(values)
        pred = space.predict_orbit(Attitude(None, tuple(q0)), load_flight(DEFAULT_FLIGHT, arm=arm)).to_json()
    except PipelineError:
        return {m: {k: math.nan for k, _ in ORBIT_QUANTITIES} for m in ("theory", "simulation")}
    return {m: {k: (math.nan if pred[m][k] is None else float(pred[m][k])) for k, _ in ORBIT_QUANTITIES}
            for m in ("theory", "simulation")}


def orbit_uncertainty(inputs, executor, *, samples: int = ORBIT_SAMPLES, seed: int = 0) -> dict:
    """Standard uncertainty of the orbit prediction from the test's input uncertainty (the
    same parameters and distributions as the air-table prediction, the supports fixed):
    {model: {key: u}} in the JSON units, and "samples" / "failed" counts."""
    import numpy as np

    from pipeline.model import uncertainty as unc

    values = unc.sample_values(inputs, samples, seed, batch=1000)
    out = executor.map(_orbit_sample, [(inputs, v) for v in values])
    result = {"samples": samples, "failed": sum(1 for o in out if not np.isfinite(o["simulation"]["ejection_time_s"]))}
    for m in ("theory", "simulation"):
        result[m] = {k: float(np.nanstd([o[m][k] for o in out], ddof=1)) for k, _ in ORBIT_QUANTITIES}
    return result
