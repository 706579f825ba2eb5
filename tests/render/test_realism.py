"""The render stage's harder rig (issue 14): markers at their own heights, few references,
mains flicker, vignetting, defocus, a glint crossing a marker, camera shake as a turn."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline import rig
from pipeline.model import dynamics
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.render import clip as rc


@pytest.fixture(scope="module")
def arm():
    m = load_manipulator()
    am = dynamics.build(m)
    q = load_attitudes(DEFAULT_ATTITUDES, m)["attitude1"].q
    P = dynamics.body_poses(am, dynamics.configuration(q), dynamics.reference_axes(am, q))
    return am, q, P


def rest_poses(scene, P):
    return np.array([P[g.body] for g in scene.groups])


@pytest.fixture(scope="module")
def plain(arm):
    am, q, _ = arm
    return rc.build_scene(am, q, rig.load_camera(), rig.load_layout(), rc.load_look())


def test_flicker_gain_at_100_and_120_hz():
    look = rc.load_look()
    one = rc.Realism(flicker_hz=(100.0,))
    assert rc.flicker_gain(0.0, one, look) == pytest.approx(1 + look.flicker_depth)
    assert rc.flicker_gain(0.005, one, look) == pytest.approx(1 - look.flicker_depth)
    both = rc.Realism.harsh()
    t = np.arange(0, 0.1, 1e-3)  # 1000 fps for 100 ms: whole periods of both
    g = np.array([rc.flicker_gain(x, both, look) for x in t])
    assert g.mean() == pytest.approx(1.0, abs=1e-9) and g.max() - g.min() > 2 * look.flicker_depth


def test_flicker_scales_the_frame(arm, plain):
    am, q, P = arm
    scene = rc.Scene(**{**plain.__dict__, "realism": rc.Realism(flicker_hz=(100.0,))})
    img = rc.draw(scene, rest_poses(scene, P)[None])
    lo = rc.finish(scene, img, (0.0, 0.0), 0.0, None, None, t=0.005).astype(float)
    hi = rc.finish(scene, img, (0.0, 0.0), 0.0, None, None, t=0.0).astype(float)
    black = scene.look.read_offset_grey
    d = scene.look.flicker_depth
    ratio = (hi.mean() - black) / (lo.mean() - black)
    assert ratio == pytest.approx((1 + d) / (1 - d), rel=0.01)


def test_vignetting_darkens_the_corners_only():
    cam, look = rig.load_camera(), rc.load_look()
    ratio = rc._gain(cam, look, rc.Realism(vignetting=True)) / rc._gain(cam, look)
    H, W = ratio.shape
    assert ratio[H // 2, W // 2] == pytest.approx(1.0, abs=1e-6)
    assert ratio[0, 0] == pytest.approx(1 - look.vignetting, abs=0.01)


def test_defocus_blurs_without_moving_the_markers(arm, plain):
    _, _, P = arm
    scene = rc.Scene(**{**plain.__dict__, "realism": rc.Realism(defocus=True)})
    poses = rest_poses(scene, P)
    sharp, soft = rc.still_frame(plain, poses), rc.still_frame(scene, poses)
    assert cv2.Laplacian(soft, cv2.CV_64F).var() < 0.7 * cv2.Laplacian(sharp, cv2.CV_64F).var()
    errors = rc.centre_errors(scene, poses, soft)
    # every marker still found; the edge-sum centre measure itself reads blurred edges to ~0.1 px
    assert len(errors) == 16 and max(errors.values()) < 0.15


def test_glint_crosses_its_marker(arm, plain):
    _, _, P = arm
    scene = rc.Scene(**{**plain.__dict__, "realism": rc.Realism(glint=12)})
    poses = rest_poses(scene, P)
    base = rc.draw(scene, poses[None])
    t0, t1 = scene.look.glint_s
    sprite = next(m for m in scene.markers if m.id == 12)
    quad = rc._project_xz(scene.camera, rig.planar_to_world(poses[sprite.group], sprite.corners), sprite.height)
    spots = []
    for f in (0.2, 0.8):
        d = rc.draw(scene, poses[None], t=t0 + f * (t1 - t0)) - base
        y, x = np.unravel_index(int(np.argmax(d)), d.shape)
        assert d.max() == pytest.approx(scene.look.glint_grey, rel=0.1)
        assert cv2.pointPolygonTest(quad.astype(np.float32), (float(x), float(y)), False) >= 0
        spots.append(np.array([x, y], float))
    assert np.hypot(*(spots[1] - spots[0])) > 5
    assert np.array_equal(rc.draw(scene, poses[None], t=t1 + 0.01), base)  # outside its window


def test_few_references_leave_the_others_off(arm, plain):
    am, q, _ = arm
    scene = rc.build_scene(am, q, plain.camera, plain.layout, plain.look, realism=rc.Realism(references=(0, 1)))
    cam, layout = plain.camera, plain.layout
    for r in layout.references:
        c = np.rint(rc._project_xz(cam, [r.position], layout.height_of(r))[0]).astype(int)
        patch = lambda s: s.background[c[1] - 3:c[1] + 4, c[0] - 3:c[0] + 4]
        same = np.array_equal(patch(scene), patch(plain))
        assert same == (r.id in (0, 1))


def test_markers_are_drawn_at_their_heights(arm, plain, tmp_path):
    am, q, P = arm
    text = rig.DEFAULT_LAYOUT.read_text().replace("base = 250.0", "base = 400.0").replace("link6 = 250.0",
                                                                                           "link6 = 300.0")
    (tmp_path / "layout.toml").write_text(text)
    layout = rig.load_layout(tmp_path / "layout.toml")
    scene = rc.build_scene(am, q, plain.camera, layout, plain.look)
    poses = rest_poses(scene, P)
    errors = rc.centre_errors(scene, poses, rc.still_frame(scene, poses))
    assert {10, 11, 12, 13, 40, 41} <= set(errors) and max(errors.values()) < 0.02
    # 150 mm higher, seen from ~7 m: the base markers sit ~2 % farther from the nadir
    low = rc.centre_errors(plain, poses, rc.still_frame(scene, poses))
    assert min(low[i] for i in (10, 11, 12, 13)) > 0.3 and max(low[i] for i in (20, 21)) < 0.02


def test_shake_is_a_turn_of_the_camera():
    cam = rig.load_camera()
    mx, my = rc.shake_maps(cam, (1.5, -0.7))
    cx, cy = int(round(cam.K[0, 2])), int(round(cam.K[1, 2]))
    assert (mx[cy, cx] - cx, my[cy, cx] - cy) == (pytest.approx(-1.5, abs=0.01), pytest.approx(0.7, abs=0.01))
    # a turn, not a plain shift: the content moves more off the axis (and through the lens)
    w = rc.shake_rotation(cam, (1.5, -0.7))
    ray = cv2.undistortPoints(np.array([[[0.0, 0.0]]]), cam.K, cam.dist).reshape(2)
    src, _ = cv2.projectPoints(np.array([[ray[0], ray[1], 1.0]]), cv2.Rodrigues(-w)[0], np.zeros(3), cam.K, cam.dist)
    assert src.ravel() == pytest.approx([mx[0, 0], my[0, 0]], abs=2e-3)
    assert abs(mx[0, 0] + 1.5) > 0.1


def test_shake_through_a_short_lens_is_the_turned_projection():
    """A camera 4.6 m over the table with a short, strongly distorted lens: the shake's map at
    a pixel is where the turned camera sees that pixel's ray, all over the frame (the rays are
    chosen and projected forward here; OpenCV's default five-step undistortion, which the
    fields once used, is up to 1 px off for this lens)."""
    from scipy.ndimage import map_coordinates

    K = np.array([[650.0, 0, 652.0], [0, 655.0, 498.0], [0, 0, 1]])
    cam = rig.Camera(K, np.array([-0.22, 0.05, 0.0, 0.0, -0.004]), (1280, 1024), np.zeros(3), np.zeros(3))
    shake = (1.5, -0.7)
    mx, my = rc.shake_maps(cam, shake)
    x, y = np.meshgrid(np.linspace(-1.3, 1.3, 11), np.linspace(-1.05, 1.05, 9))
    rays = np.column_stack([x.ravel(), y.ravel(), np.ones(x.size)])
    px = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, cam.dist)[0].reshape(-1, 2)
    inside = (px[:, 0] > 1) & (px[:, 0] < 1278) & (px[:, 1] > 1) & (px[:, 1] < 1022)
    rays, px = rays[inside], px[inside]
    assert len(px) > 40 and px[:, 0].min() < 60 and px[:, 1].max() > 960  # the corners' reach
    w = rc.shake_rotation(cam, shake)
    src = cv2.projectPoints(rays, cv2.Rodrigues(-w)[0], np.zeros(3), K, cam.dist)[0].reshape(-1, 2)
    got = np.column_stack([map_coordinates(m, [px[:, 1], px[:, 0]], order=1) for m in (mx, my)])
    err = np.linalg.norm(got - src, axis=1)
    # the fields are first order in the turn: 4e-4 px median, 0.016 px at the frame's corners
    assert np.median(err) < 1e-3 and err.max() < 0.03


def test_realism_is_described_for_the_sidecar():
    assert rc.Realism().describe() == "none"
    assert rc.Realism.harsh(12).describe() == "flicker 100,120 Hz; vignetting; defocus; glint on 12"


def test_a_marker_above_the_camera_is_refused(arm, plain, tmp_path):
    from pipeline.errors import InputError

    am, q, _ = arm
    text = rig.DEFAULT_LAYOUT.read_text().replace("link2 = 250.0", "link2 = 8000.0")
    (tmp_path / "layout.toml").write_text(text)
    with pytest.raises(InputError, match="marker id 20 height_mm.*below the camera"):
        rc.build_scene(am, q, plain.camera, rig.load_layout(tmp_path / "layout.toml"), plain.look)
