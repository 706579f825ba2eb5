"""Render stage: exactness of drawn markers, the clip's files, degradations, reproducibility."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from pipeline import rig
from pipeline.render import clip as render
from pipeline.errors import InputError
from pipeline.model import dynamics as dy
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator
from pipeline.model.simulate import simulate


@pytest.fixture(scope="module")
def am():
    return dy.build(load_manipulator())


@pytest.fixture(scope="module")
def attitudes(am):
    return load_attitudes(DEFAULT_ATTITUDES, am.arm)


def rest_poses(am, scene, q):
    P = dy.body_poses(am, dy.configuration(q), dy.reference_axes(am, q))
    return P[[g.body for g in scene.groups]]


def frames_of(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    return out


def detected(frame, dictionary="DICT_4X4_50"):
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    corners, ids, _ = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters()).detectMarkers(frame)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def test_marker_centres_are_exact(am, attitudes):
    """Fitted from the pixels (edge sums, line fits, diagonals), every marker's centre is
    within 0.02 px of the camera model's projection of its true centre."""
    q = attitudes["attitude1"].q
    scene = render.build_scene(am, q, rig.load_camera(), rig.load_layout(), render.load_look())
    P = rest_poses(am, scene, q)
    errors = render.centre_errors(scene, P, render.still_frame(scene, P))
    assert len(errors) >= 14
    assert max(errors.values()) <= 0.02, errors


def test_every_attitude_stays_in_view(am, attitudes):
    """All five attitudes, the ESD and the references stay in the frame through the stroke and
    the default flight time, with every drawn body marker clear of later-drawn links."""
    camera, layout, look = rig.load_camera(), rig.load_layout(), render.load_look()
    W, H = camera.size
    for name, att in attitudes.items():
        scene = render.build_scene(am, att.q, camera, layout, look)
        groups = {g.name for g in scene.groups}
        drawn = {m.group for m in scene.markers}
        assert drawn == set(range(len(groups))), name
        assert sum(m.group == 0 for m in scene.markers) >= 3
        assert all(sum(m.group == g for m in scene.markers) >= 2 for g in range(1, len(groups)))
        sim = simulate(am, np.array(att.q))
        ts = np.linspace(0.0, sim.characteristics.ejection_time + look.flight, 12)
        B = sim.sample(ts).bodies[:, [g.body for g in scene.groups]]
        for k in range(len(ts)):
            for gi, g in enumerate(scene.groups):
                for _, poly in g.layers:
                    px = render._project_xz(camera, rig.planar_to_world(B[k, gi], poly), layout.plane_height)
                    assert px.min() >= 0 and px[:, 0].max() < W and px[:, 1].max() < H, (name, g.name)


@pytest.mark.slow
def test_clip_round_trip(tmp_path):
    out = tmp_path / "clip.mp4"
    res = render.render("attitude2", out_path=out, duration=0.05, progress=False)
    for p in (res.video, res.sidecar, res.truth_csv, res.truth_json):
        assert p.exists()
    side = rig.load_sidecar(res.sidecar)
    assert side.frames == res.frames == 50
    assert side.capture_fps == 1000.0 and side.start_time < 0 and side.attitude == "attitude2"
    assert side.video == out.resolve() and side.layout == rig.DEFAULT_LAYOUT.resolve()
    with open(res.truth_csv) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 50
    for col in ("frame", "time_s", "base_x_mm", "base_z_mm", "base_angle_deg", "link2_x_mm", "link4_angle_deg",
                "link6_z_mm", "joint2_deg", "joint4_deg", "joint6_deg", "travel_mm", "velocity_mm_s"):
        assert col in rows[0]
    assert float(rows[0]["time_s"]) == pytest.approx(side.start_time)
    assert len(frames_of(res.video)) == side.frames
    import json

    js = json.loads(res.truth_json.read_text())
    assert js["stable_time_s"] is None and js["ejection_time_s"] > 0.2


@pytest.mark.slow
def test_occluded_marker_is_absent_while_hidden(tmp_path):
    res = render.render("attitude1", out_path=tmp_path / "o.mp4", duration=0.03, progress=False,
                        occlusions=["21:-0.015:-0.005"])
    frames = frames_of(res.video)
    start = rig.load_sidecar(res.sidecar).start_time
    before, during, after = (int(round((t - start) * 1000)) for t in (-0.025, -0.010, -0.002))
    assert 21 in detected(frames[before]) and 21 in detected(frames[after])
    assert 21 not in detected(frames[during])
    assert 20 in detected(frames[during])


@pytest.mark.slow
def test_same_seed_same_frames_and_shake_moves_references(tmp_path):
    kw = dict(duration=0.04, shake_px=2.0, noise=2.0, images=True, progress=False)
    a = render.render("attitude1", out_path=tmp_path / "a.mp4", seed=3, **kw)
    b = render.render("attitude1", out_path=tmp_path / "b.mp4", seed=3, **kw)
    c = render.render("attitude1", out_path=tmp_path / "c.mp4", seed=4, **kw)
    fa, fb, fc = (sorted(r.video.glob("frame_*.png")) for r in (a, b, c))
    assert len(fa) == len(fb) == 40
    for x, y in zip(fa, fb):
        assert np.array_equal(cv2.imread(str(x), 0), cv2.imread(str(y), 0))
    assert not np.array_equal(cv2.imread(str(fa[-1]), 0), cv2.imread(str(fc[-1]), 0))
    # before the push the camera is still; after it the fixed references move with the shake
    with open(a.truth_csv) as fh:
        rows = list(csv.DictReader(fh))
    moved = [i for i, r in enumerate(rows) if abs(float(r["shake_x_px"])) + abs(float(r["shake_y_px"])) > 1.0]
    assert moved and all(float(rows[i]["time_s"]) > 0 for i in moved)
    ref0 = detected(cv2.imread(str(fa[0]), 0))[0].mean(0)
    refm = detected(cv2.imread(str(fa[moved[-1]]), 0))[0].mean(0)
    shift = np.array([float(rows[moved[-1]]["shake_x_px"]), float(rows[moved[-1]]["shake_y_px"])])
    assert np.hypot(*(refm - ref0 - shift)) < 0.3


@pytest.mark.slow
def test_drop_frames(tmp_path):
    res = render.render("attitude1", out_path=tmp_path / "d.mp4", duration=0.06, drop_frames=6, progress=False)
    with open(res.truth_csv) as fh:
        rows = list(csv.DictReader(fh))
    idx = [int(r["capture_index"]) for r in rows]
    steps = np.diff(idx)
    assert res.frames == len(rows) == len(frames_of(res.video)) == rig.load_sidecar(res.sidecar).frames
    lost = set(range(60)) - set(idx)  # every event hides one capture: dropped, or shown as its predecessor
    repeats = int((steps == 0).sum())
    assert len(lost) == 6 and steps.min() >= 0
    assert res.frames == 60 - (6 - repeats)
    assert all(float(rows[i]["time_s"]) > 0 for i in range(1, len(rows)) if steps[i - 1] != 1)


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="unknown attitude"):
        render.render("attitude9", out_path=tmp_path / "x.mp4", progress=False)
    for text in ("21:0.1", "a:0:1", "21:0.2:0.1"):
        with pytest.raises(InputError, match="--occlude"):
            render.parse_occlusion(text)
    with pytest.raises(InputError, match="not in"):
        render.render("attitude1", out_path=tmp_path / "x.mp4", occlusions=["99:0:1"], progress=False)
    with pytest.raises(InputError, match="--out"):
        render.render("attitude1", out_path=tmp_path / "x.avi", progress=False)
    bad = tmp_path / "s.toml"
    bad.write_text('video = "nope.mp4"\ncapture_fps = 1000.0\nframes = 3\nstart_time_s = 0.0\n'
                   'layout = "l"\ncamera = "c"\nmodel = "m"\njoints_deg = [0.0]\n')
    with pytest.raises(InputError, match="video"):
        rig.load_sidecar(bad)
