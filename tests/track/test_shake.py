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


def test_batched_mapping_equals_frame_by_frame():
    """markers._PlaneMap.frames (the camera model's frames fitted together, grouped by the
    references they see) gives the frame-by-frame mapping to 1e-9 m, shakes to 1e-12 rad,
    with frames that lack a reference or a body marker."""
    from pipeline.rig import load_camera, load_layout, square_corners
    from pipeline.track.markers import _PlaneMap

    layout, camera = load_layout(), load_camera()
    ids = tuple(sorted(layout.ids()))
    mapper = _PlaneMap(ids, layout, camera, "camera model")
    rng = np.random.default_rng(4)
    K, dist = camera.K, camera.dist
    # every fifth frame without shake
    poses = [pl.shaken(pl.CameraPose.of(camera), rng.normal(0, 2e-4, 3) * (f % 5 != 0)) for f in range(40)]
    # corners of every marker from the layout through each frame's pose, with noise
    heights = layout.marker_heights()
    world = {}
    for r in layout.references:
        c = square_corners(r.position, r.angle, layout.side)
        world[r.id] = np.column_stack([c[:, 0], np.full(4, heights[r.id]), c[:, 1]])
    for m in layout.markers:
        c = square_corners(m.position, m.angle, layout.side)
        world[m.id] = np.column_stack([c[:, 0], np.full(4, heights[m.id]), c[:, 1]])
    corners = np.full((len(poses), len(ids), 4, 2), np.nan)
    for f, pose in enumerate(poses):
        for i, mid in enumerate(ids):
            if mid not in world:
                continue
            P = world[mid] @ pose.R.T + pose.t
            px, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
            corners[f, i] = px.reshape(4, 2) + rng.normal(0, 0.02, (4, 2))
    corners[3, ids.index(layout.references[0].id)] = np.nan  # a reference not seen
    corners[7, ids.index(layout.markers[2].id)] = np.nan  # a body marker not seen
    out, res, n_refs, params = mapper.frames(corners)
    one = [mapper.frame(c) for c in corners]
    assert np.allclose(out, np.stack([o.points for o in one]), atol=1e-9, equal_nan=True)
    assert np.allclose(params[:, :3], np.stack([o.params[:3] for o in one]), atol=1e-12)
    assert np.allclose(res, [o.residual for o in one], rtol=1e-9)
    assert n_refs.tolist() == [o.n_refs for o in one]
