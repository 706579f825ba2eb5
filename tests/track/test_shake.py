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
    """markers.PlaneMap.frames (the camera model's frames fitted together, grouped by the
    references they see) gives the frame-by-frame mapping to 1e-9 m, shakes to 1e-12 rad,
    with frames that lack a reference or a body marker."""
    from pipeline.rig import load_camera, load_layout, square_corners
    from pipeline.track.markers import PlaneMap

    layout, camera = load_layout(), load_camera()
    ids = tuple(sorted(layout.ids()))
    mapper = PlaneMap(ids, layout, camera, "camera model")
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
    out, res, n_refs, params, shake, other = mapper.frames(corners)
    assert shake.per_frame and shake.evident and other is None  # 0.2 mrad of shake, 0.02 px of noise
    one = [mapper.frame(c) for c in corners]
    assert np.allclose(out, np.stack([o.points for o in one]), atol=1e-9, equal_nan=True)
    assert np.allclose(params[:, :3], np.stack([o.params[:3] for o in one]), atol=1e-12)
    assert np.allclose(res, [o.residual for o in one], rtol=1e-9)
    assert n_refs.tolist() == [o.n_refs for o in one]


def _frames_of(shake_rad: float, common_px: float, own_px: float, F: int = 200, seed: int = 5):
    """Corners (F, M, 4, 2) px of the default layout through the default camera: the camera
    turned by a random shake of ``shake_rad`` (rad, each axis, each frame), the references
    moved together by ``common_px`` (what a light or a codec does to markers side by side:
    the same image offset on all of them), and every marker by its own ``own_px`` (its four
    corners together) plus 0.01 px per corner."""
    from pipeline.rig import load_camera, load_layout, square_corners

    layout, camera = load_layout(), load_camera()
    ids = tuple(sorted([m.id for m in layout.markers] + [r.id for r in layout.references]))
    refs = {r.id for r in layout.references}
    heights = layout.marker_heights()
    world = {}
    for m in list(layout.references) + list(layout.markers):
        c = square_corners(m.position, m.angle, layout.side)
        world[m.id] = np.column_stack([c[:, 0], np.full(4, heights[m.id]), c[:, 1]])
    rng = np.random.default_rng(seed)
    R0, t0 = cv2.Rodrigues(np.asarray(camera.rvec, float))[0], np.asarray(camera.tvec, float)
    corners = np.full((F, len(ids), 4, 2), np.nan)
    for f in range(F):
        turn = cv2.Rodrigues(rng.normal(0, shake_rad, 3))[0]  # the camera turned about its centre
        R, t = turn @ R0, turn @ t0
        common = rng.normal(0, common_px, 2)
        for i, mid in enumerate(ids):
            P = world[mid] @ R.T + t
            px, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.dist)
            move = rng.normal(0, own_px, 2) + (common if mid in refs else 0.0)
            corners[f, i] = px.reshape(4, 2) + move + rng.normal(0, 0.01, (4, 2))
    return layout, camera, ids, corners


@pytest.mark.parametrize("kind", ["camera model", "homography"])
def test_shake_evidence_is_about_one_for_the_references_noise_alone(kind):
    """The evidence (plane.shake_evidence; the homography's: the references' common motion
    under the held homography): each reference's own noise (no shake, nothing common) -> ~1,
    and the mapping is held; a real shake of 0.1 mrad (0.1 px) against the same noise ->
    above SHAKE_EVIDENT (seen 68 and 25), frame by frame."""
    from pipeline.track.markers import SHAKE_EVIDENT, PlaneMap

    # noise alone: the mean of 200 frames' chi-square/3, about 6 % of scatter (seen 1.01, 1.00)
    for shake, lo, hi in ((0.0, 0.8, 1.25), (1e-4, SHAKE_EVIDENT, np.inf)):
        layout, camera, ids, corners = _frames_of(shake, 0.0, 0.03)
        *_, choice, other = PlaneMap(ids, layout, camera, kind).frames(corners)
        assert lo < choice.evidence < hi, (shake, choice.evidence)
        assert choice.per_frame == (shake > 0) and (other is None) == (shake > 0)


def test_a_shake_fitted_to_what_moves_the_references_together_is_held():
    """References moved together by 0.03 px (no shake): the per-frame fit reads that as a turn
    of the camera and would add it to every body marker; the bodies are steadier without it,
    and the clip's mean shake is used (one shake for every frame), the per-frame mapping kept
    beside it for u(v)."""
    from pipeline.track.markers import SHAKE_EVIDENT, PlaneMap

    layout, camera, ids, corners = _frames_of(0.0, 0.03, 0.02)
    mapper = PlaneMap(ids, layout, camera, "camera model")
    out, res, n_refs, params, choice, other = mapper.frames(corners)
    assert choice.evidence < SHAKE_EVIDENT and not choice.per_frame
    assert other is not None and not np.allclose(other, out, equal_nan=True)  # the per-frame mapping, kept
    assert choice.steadiness[1] < 0.8 * choice.steadiness[0]  # seen: 0.61
    assert np.ptp(params[:, :3], axis=0).max() == 0.0  # one shake for the clip
    assert "camera shake held for the clip" in choice.finding().message


def test_choose_shake_takes_the_evident_or_the_steadier():
    from pipeline.track.markers import SHAKE_EVIDENT, choose_shake

    assert choose_shake(2 * SHAKE_EVIDENT, 2e-5, 1e-5).per_frame  # evident: whatever the bodies say
    assert choose_shake(2.0, 1e-5, 2e-5).per_frame  # the bodies steadier with it
    assert not choose_shake(2.0, 2e-5, 1e-5).per_frame
    assert not choose_shake(2.0, float("nan"), float("nan")).per_frame  # the evidence says no
    assert choose_shake(float("nan"), float("nan"), float("nan")).per_frame  # nothing says: as fitted
