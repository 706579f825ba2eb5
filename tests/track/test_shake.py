"""The per-frame shake fit of the camera model (plane.fit_shake): the shake it recovers, what
it does below NO_SHAKE_BELOW, its covariance. Synthetic points, fast."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.track import plane as pl


def _scene(omega: np.ndarray, noise: float = 0.0, seed: int = 0):
    """A camera 7 m above 24 points on the table, and their normalised images under the shake
    ``omega`` (3,) rad (plus Gaussian noise of ``noise`` normalised units)."""
    rng = np.random.default_rng(seed)
    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # looking down
    pose = pl.CameraPose(R, -R @ np.array([0.0, 7.0, 1.5]), 1020.0)
    world = np.column_stack([rng.uniform(-3, 3, 24), rng.uniform(0.1, 0.4, 24), rng.uniform(-1, 4, 24)])
    S = cv2.Rodrigues(omega.reshape(3, 1))[0]
    P = (world @ pose.R.T + pose.t) @ S.T
    obs = P[:, :2] / P[:, 2:] + noise * rng.standard_normal((24, 2))
    return pose, world, obs


@pytest.mark.parametrize("omega", [[2e-3, -1e-3, 5e-4], [3e-5, 1e-5, -2e-5]])
def test_fit_shake_recovers_the_shake(omega):
    pose, world, obs = _scene(np.array(omega))
    got, rms_px, cov = pl.fit_shake(pose, world, obs)
    assert np.allclose(got, omega, rtol=0, atol=1e-13)
    assert rms_px < 1e-6 and cov.shape == (3, 3)


def test_shakes_below_the_threshold_are_fitted_as_none(monkeypatch):
    pose, world, obs = _scene(np.array([4e-6, -2e-6, 1e-6]))
    omega, rms_px, _ = pl.fit_shake(pose, world, obs)
    assert np.all(omega == 0.0) and rms_px > 1e-3  # the residual of no shake
    monkeypatch.setattr(pl, "NO_SHAKE_BELOW", 0.0)
    omega, rms_px, _ = pl.fit_shake(pose, world, obs)
    assert np.allclose(omega, [4e-6, -2e-6, 1e-6], rtol=0, atol=1e-15) and rms_px < 1e-6


def test_fit_shake_covariance_matches_the_scatter():
    omega = np.array([1e-3, 2e-3, -1e-3])
    fits = [pl.fit_shake(*_scene(omega, noise=2e-5, seed=s)) for s in range(200)]
    got = np.array([f[0] for f in fits])
    stated = np.mean([np.sqrt(np.diag(f[2])) for f in fits], axis=0)
    assert np.allclose(got.std(axis=0), stated, rtol=0.25)
