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

__all__ = ["Modelled", "predict_orbit", "run_model", "run_track"]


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
