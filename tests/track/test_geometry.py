"""The image -> table mappings (camera model with shake, homography), markers at their own
heights, what the mapping implies, and the bad-input lines (issue 14). Synthetic corners from
the camera file's projection: no rendering, fast."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.rig import Camera, load_camera, load_layout, square_corners
from pipeline.track import markers as mk
from pipeline.track import plane as pl

TILT = math.radians(2.2)


def tilted_camera(dist=(-0.035, 0.008, 0.0, 0.0, 0.0)) -> Camera:
    """The rig camera 7 m above the table, tilted 2.2 deg, with barrel distortion."""
    R0 = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # looking down, image y along +z
    R = cv2.Rodrigues(np.array([TILT, 0.0, 0.0]))[0] @ R0
    centre = np.array([0.0, 7.25, 1.6])
    K = np.array([[1020.0, 0, 641.3], [0, 1020.0, 509.2], [0, 0, 1]])
    return Camera(K, np.array(dist, float), (1280, 1024), cv2.Rodrigues(R)[0].ravel(), -R @ centre, "cam.toml")


def write_layout(path, heights: str = "", refs=((-300, -705), (300, -705), (-3900, -1050), (3650, 1500))) -> None:
    text = ['dictionary = "DICT_4X4_50"', "marker_side_mm = 190.0", "plane_height_mm = 250.0", heights]
    for i, (x, z) in enumerate(refs):
        text += ["[[reference]]", f"id = {i}", f"world_mm = [{x}, {z}]"]
    for i, (body, u, w) in enumerate([("base", -250, -360), ("base", 250, -30), ("link2", 420, 0),
                                      ("link2", 1320, 0), ("link4", 500, 0), ("link4", 1700, 0)]):
        text += ["[[marker]]", f"id = {10 + i}", f'body = "{body}"', f"position_mm = [{u}, {w}]"]
    path.write_text("\n".join(text) + "\n")


HEIGHTS = "[height_mm]\nbase = 400.0\nlink2 = 300.0\nlink4 = 330.0\nreferences = 250.0\n"
POSES = {"base": (0.0, 0.3, 0.1), "link2": (0.2, 0.4, -0.6), "link4": (1.6, 2.6, 0.9)}


def scene_corners(layout, camera: Camera, shake=np.zeros(3), poses=POSES):
    """Image corners (M, 4, 2) px in the layout's sorted id order, the camera turned by
    ``shake`` (rad, camera frame), the bodies at ``poses`` (name -> X, Z m, phi rad), and the
    true world (x, z) corners of the body markers."""
    from pipeline.rig import planar_to_world

    S = cv2.Rodrigues(shake.reshape(3, 1))[0]
    R = S @ cv2.Rodrigues(camera.rvec)[0]
    cam = Camera(camera.K, camera.dist, camera.size, cv2.Rodrigues(R)[0].ravel(), S @ camera.tvec)
    heights = layout.marker_heights()
    ids = tuple(sorted(layout.ids()))
    out, truth = np.full((len(ids), 4, 2), np.nan), {}
    def side(m):  # a marker's own side_mm, else the layout's
        return m.side if math.isfinite(m.side) else layout.side

    for r in layout.references:
        xz = square_corners(r.position, r.angle, side(r))
        out[ids.index(r.id)] = cam.project(np.column_stack([xz[:, 0], np.full(4, heights[r.id]), xz[:, 1]]))
    for m in layout.markers:
        xz = planar_to_world(np.array(poses[m.body]), square_corners(m.position, m.angle, side(m)))
        truth[m.id] = xz
        out[ids.index(m.id)] = cam.project(np.column_stack([xz[:, 0], np.full(4, heights[m.id]), xz[:, 1]]))
    return ids, out, truth


def tracks_of(ids, corners):
    return mk.MarkerTracks(ids, corners[None], frozenset(), np.array([math.nan]))


def errors(pp, truth):
    return np.array([np.max(np.hypot(*(pp.points[0, k] - truth[m]).T)) for k, m in enumerate(pp.ids)])


def test_camera_model_holds_beyond_the_references_with_heights_and_shake(tmp_path):
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    shake = np.array([4e-4, -9e-4, 2e-4])  # about 1 px at the image centre
    ids, corners, truth = scene_corners(layout, camera, shake)
    pp = mk.to_plane(tracks_of(ids, corners), layout, camera, mapping="camera model")
    assert pp.kind == "camera model"
    assert np.max(errors(pp, truth)) < 1e-6
    assert np.allclose(pp.params[0, :3], shake, atol=1e-9)
    # the one-plane homography extrapolates and ignores the heights: millimetres off
    hp = mk.to_plane(tracks_of(ids, corners), layout, camera, mapping="homography")
    assert np.max(errors(hp, truth)) > 5e-3


def test_camera_model_with_one_reference_and_the_implied_accuracy(tmp_path):
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, truth = scene_corners(layout, camera)
    rng = np.random.default_rng(1)
    noisy = corners + rng.normal(0, 0.05, corners.shape)
    one = noisy.copy()
    one[[1, 2, 3]] = np.nan  # only reference 0 seen
    tr = tracks_of(ids, one)
    pp = mk.to_plane(tr, layout, camera)  # auto: the camera is located
    assert pp.kind == "camera model" and pp.n_references[0] == 1
    assert np.max(errors(pp, truth)) < 5e-3
    info = mk.mapping_info(tr, pp, layout, camera)
    assert info.kind == "camera model" and info.one_plane_error == 0.0
    assert 0 < info.reference_rms_px < 0.1 and 0 < info.position_unc < 5e-3
    f = info.finding()
    assert f.code == "mapping" and f.unit == "mm" and "camera model" in f.message
    hinfo = mk.mapping_info(tracks_of(ids, noisy), mk.to_plane(tracks_of(ids, noisy), layout, camera,
                                                               mapping="homography"), layout, camera)
    # 400 mm base against 250 mm references from 7 m: ~2 % one-plane scale error
    assert hinfo.kind == "homography" and 0.015 < hinfo.one_plane_error < 0.03
    assert hinfo.finding().severity == "warning"


def test_one_plane_layout_keeps_the_homography_exact_on_an_undistorted_untilted_view(tmp_path):
    write_layout(tmp_path / "layout.toml")
    layout = load_layout(tmp_path / "layout.toml")
    assert layout.one_plane() and layout.height_of(layout.markers[0]) == pytest.approx(0.25)
    camera = tilted_camera(dist=(0, 0, 0, 0, 0))
    ids, corners, truth = scene_corners(layout, camera)
    for kind in ("homography", "camera model"):
        assert np.max(errors(mk.to_plane(tracks_of(ids, corners), layout, camera, mapping=kind), truth)) < 1e-6


def test_table_points_inverts_the_projection():
    camera = tilted_camera()
    pose = pl.CameraPose.of(camera)
    world = np.array([[0.5, 0.3, 1.0], [-2.0, 0.45, 3.5], [3.0, 0.1, -1.0]])
    norm = pl.normalised(camera.project(world), camera)
    assert np.allclose(pl.table_points(pose, norm, world[:, 1]), world[:, [0, 2]], atol=1e-9)


def test_the_camera_model_is_inverted_to_convergence_through_a_short_lens():
    """A camera 4.6 m over the table with a short, strongly distorted lens (k1 = -0.22): image
    points all over the frame map back onto their table points (OpenCV's undistortion at its
    five default steps is up to 1 px off here: 14 mm on the table at the frame's corners)."""
    R0 = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    R = cv2.Rodrigues(np.array([TILT, 0.0, 0.0]))[0] @ R0
    K = np.array([[650.0, 0, 652.0], [0, 655.0, 498.0], [0, 0, 1]])
    camera = Camera(K, np.array([-0.22, 0.05, 0.0, 0.0, -0.004]), (1280, 1024), cv2.Rodrigues(R)[0].ravel(),
                    -R @ np.array([-0.5, 4.6, 1.5]), "short.toml")
    x, z = np.meshgrid(np.linspace(-7.0, 6.0, 27), np.linspace(-3.5, 6.5, 21))
    world = np.column_stack([x.ravel(), np.full(x.size, 0.25), z.ravel()])
    px = camera.project(world)
    inside = (px[:, 0] > 0) & (px[:, 0] < 1279) & (px[:, 1] > 0) & (px[:, 1] < 1023)
    world, px = world[inside], px[inside]
    assert len(px) > 150 and px[:, 0].min() < 40 and px[:, 1].max() > 980  # the frame's corners
    table = pl.table_points(pl.CameraPose.of(camera), pl.normalised(px, camera), world[:, 1])
    assert np.abs(table - world[:, [0, 2]]).max() < 1e-7


def test_heights_per_marker_body_and_references(tmp_path):
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    text = (tmp_path / "layout.toml").read_text().replace('position_mm = [1700, 0]',
                                                          'position_mm = [1700, 0]\nheight_mm = 345.0')
    (tmp_path / "layout.toml").write_text(text)
    h = load_layout(tmp_path / "layout.toml").marker_heights()
    assert h[10] == pytest.approx(0.4) and h[12] == pytest.approx(0.3) and h[14] == pytest.approx(0.33)
    assert h[15] == pytest.approx(0.345) and h[0] == pytest.approx(0.25)


def test_the_committed_layout_keeps_one_plane():
    layout = load_layout()
    assert layout.one_plane() and np.allclose(list(layout.marker_heights().values()), 0.25)


def test_marker_above_the_camera_is_one_line(tmp_path):
    write_layout(tmp_path / "layout.toml", "[height_mm]\nlink4 = 9000.0\n")
    layout = load_layout(tmp_path / "layout.toml")
    ids, corners, _ = scene_corners(load_layout(tmp_path / "layout.toml"), tilted_camera(dist=(0, 0, 0, 0, 0)))
    with pytest.raises(InputError) as e:
        mk.to_plane(tracks_of(ids, corners), layout, tilted_camera(), mapping="camera model")
    msg = str(e.value)
    assert "\n" not in msg and "layout.toml" in msg and "marker id 14 height_mm" in msg and "below the camera" in msg


def test_collinear_references_are_one_line(tmp_path):
    write_layout(tmp_path / "layout.toml", refs=((-3000, -700), (0, -700), (3000, -700)))
    with pytest.raises(InputError) as e:
        load_layout(tmp_path / "layout.toml")
    msg = str(e.value)
    assert "\n" not in msg and "layout.toml" in msg and "one line" in msg and "move" in msg


def test_camera_without_pose_is_one_line_when_the_camera_model_is_asked(tmp_path):
    from pipeline.rig import write_camera

    cam = tilted_camera()
    path = tmp_path / "camera.toml"
    write_camera(Camera(cam.K, cam.dist, cam.size, np.zeros(3), np.zeros(3)), path)
    text = path.read_text()
    path.write_text(text[:text.index("[pose]")])  # a calibrated camera, never located
    loaded = load_camera(path)
    assert not loaded.located
    assert mk.choose_mapping(loaded) == "homography"
    with pytest.raises(InputError) as e:
        mk.choose_mapping(loaded, "camera model")
    msg = str(e.value)
    assert "\n" not in msg and "camera.toml" in msg and "pipeline camera locate" in msg


def test_overlay_and_contact_sheet_draw_the_result(tmp_path):
    import pandas as pd
    from types import SimpleNamespace

    from pipeline.track import overlay as ov

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, _ = scene_corners(layout, camera)
    F = 12
    tracks = mk.MarkerTracks(ids, np.repeat(corners[None], F, axis=0), frozenset(), np.zeros(F))
    pp = mk.to_plane(tracks, layout, camera)
    rows = [dict(frame=f, t_s=(f - 2) * 1e-3, body=b, x_m=p[0], z_m=p[1], heading_rad=p[2], markers=2,
                 residual_m=0.0, filled=False) for f in range(F) for b, p in POSES.items()]
    result = SimpleNamespace(tracks=pd.DataFrame(rows), markers=tracks, plane=pp,
                             measured={"push_start_s": 0.0, "ejection_time_s": 0.006, "stable_time_s": None})
    frames = {f: np.full((1024, 1280), 90, np.uint8) for f in range(0, F, 3)}
    img = ov.draw_frame(frames[0], 0, result)
    assert img.shape == (1024, 1280, 3)
    # the fitted base frame is drawn where the camera sees the base origin (at its height)
    o = camera.project(np.array([[POSES["base"][0], 0.4, POSES["base"][1]]]))[0]
    x, y = np.rint(o).astype(int)
    assert np.any(img[y - 2:y + 3, x - 2:x + 3] != 90)
    assert np.any(np.all(img == ov.GREEN, axis=2))  # detected markers
    assert not np.any(np.all(img == ov.ORANGE, axis=2))
    # a reference left out of the mapping is drawn orange
    ref = layout.references[0].id
    left_out = SimpleNamespace(**{**vars(result), "plane": mk.to_plane(tracks, layout, camera, exclude={ref})})
    assert left_out.plane.excluded == (ref,)
    assert np.any(np.all(ov.draw_frame(frames[0], 0, left_out) == ov.ORANGE, axis=2))
    picks = ov.sheet_frames(frames, ov.overlay_data(result))
    assert [p[0] for p in picks] == ["rest", "push start", "separation", "end"]
    assert [p[1] for p in picks] == [0, 3, 9, 9]
    sheet = ov.contact_sheet(frames, result, width=640)
    assert sheet.shape[1] == 640 and sheet.shape[2] == 3
    path = ov.write_overlay((frames[f] for f in sorted(frames)), result, tmp_path / "o.mp4")
    assert path.stat().st_size > 0


def test_layout_check_reads_height_errors_as_radial_offsets(tmp_path):
    from pipeline.camera.layoutcheck import radial_offsets

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, predicted, _ = scene_corners(layout, camera)
    wrong = HEIGHTS.replace("link4 = 330.0", "link4 = 380.0")  # the forearm's faces 50 mm higher
    write_layout(tmp_path / "real.toml", wrong)
    _, detected, _ = scene_corners(load_layout(tmp_path / "real.toml"), camera)
    out = radial_offsets(dict(zip(ids, predicted)), dict(zip(ids, detected)), layout, camera)
    for mid, (rad, across, dh) in out.items():
        if mid in (14, 15):  # the forearm
            assert rad > 0.3 and abs(across) < 0.1 * rad and dh == pytest.approx(0.05, rel=0.1)
        else:
            assert abs(rad) < 1e-6 and (dh is None or abs(dh) < 1e-6)


def _noisy_clip(layout, camera, frames: int = 30, noise_px: float = 0.05, seed: int = 5):
    """``frames`` frames of the static scene, each with its own shake (~1 px) and white corner
    noise of ``noise_px``: MarkerTracks."""
    rng = np.random.default_rng(seed)
    stack = []
    for _ in range(frames):
        ids, c, _ = scene_corners(layout, camera, rng.normal(0, 5e-4, 3))
        stack.append(c + rng.normal(0, noise_px, c.shape))
    return mk.MarkerTracks(ids, np.stack(stack), frozenset(), np.full(frames, math.nan))


def test_a_camera_file_or_layout_off_at_the_references_is_told_apart_from_their_noise(tmp_path):
    """The references stand still, so their corners' noise (0.05 px a frame) averages away over
    the frames and a steady misfit is the camera model's: none with the true camera; the
    camera file's k1 off by 0.01, or one reference 3 mm (0.4 px) off its layout position, gives
    a misfit well above MISFIT_WARN_PX and a warning."""
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    tracks = _noisy_clip(layout, camera)

    def info(lay, cam):
        return mk.mapping_info(tracks, mk.to_plane(tracks, lay, cam, mapping="camera model"), lay, cam)

    good = info(layout, camera)
    assert good.reference_rms_px < 0.1 and good.reference_misfit_px < 0.03
    assert good.misfit_finding() is None
    bad_k1 = info(layout, tilted_camera(dist=(-0.025, 0.008, 0.0, 0.0, 0.0)))
    assert bad_k1.reference_misfit_px > 3 * mk.MISFIT_WARN_PX
    f = bad_k1.misfit_finding()
    assert f.code == "reference_misfit" and f.severity == "warning" and "camera file" in f.message
    write_layout(tmp_path / "moved.toml", HEIGHTS, refs=((-300, -705), (300, -705), (-3903, -1050), (3650, 1500)))
    moved = load_layout(tmp_path / "moved.toml")
    assert info(moved, camera).reference_misfit_px > 1.5 * mk.MISFIT_WARN_PX
    assert mk.mapping_info(tracks, mk.to_plane(tracks, layout, camera, mapping="homography"), layout,
                           camera).misfit_finding() is None  # the homography's misfit is not measured


def test_markers_of_their_own_sizes(tmp_path):
    """A layout whose far references are printed larger (side_mm 320 against the layout's 190)
    and one forearm marker smaller: mapped exactly through the camera model; taken at the
    layout's one side instead, the references misfit by over a pixel."""
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    text = (tmp_path / "layout.toml").read_text()
    text = text.replace("world_mm = [-3900, -1050]", "world_mm = [-3900, -1050]\nside_mm = 320.0")
    text = text.replace("world_mm = [3650, 1500]", "world_mm = [3650, 1500]\nside_mm = 320.0")
    text = text.replace("position_mm = [1700, 0]", "position_mm = [1700, 0]\nside_mm = 120.0")
    (tmp_path / "sized.toml").write_text(text)
    sized, camera = load_layout(tmp_path / "sized.toml"), tilted_camera()
    assert sized.side_of(sized.references[2]) == pytest.approx(0.32) and sized.side_of(sized.references[0]) == 0.19
    ids, corners, truth = scene_corners(sized, camera)
    tracks = mk.MarkerTracks(ids, np.repeat(corners[None], 3, axis=0), frozenset(), np.full(3, math.nan))
    pp = mk.to_plane(tracks, sized, camera, mapping="camera model")
    assert np.max([np.max(np.hypot(*(pp.points[0, k] - truth[m]).T)) for k, m in enumerate(pp.ids)]) < 1e-6
    plain = load_layout(tmp_path / "layout.toml")  # every marker at 190 mm
    info = mk.mapping_info(tracks, mk.to_plane(tracks, plain, camera, mapping="camera model"), plain, camera)
    assert info.reference_misfit_px > 1.0


def test_a_marker_side_must_be_positive(tmp_path):
    write_layout(tmp_path / "layout.toml")
    text = (tmp_path / "layout.toml").read_text().replace("world_mm = [-300, -705]", "world_mm = [-300, -705]\nside_mm = 0")
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(InputError, match=r"side_mm"):
        load_layout(tmp_path / "bad.toml")


def test_a_common_growth_of_every_reference_s_square_is_no_misfit(tmp_path):
    """Every reference's square imaged 0.15 px larger on each side (a border unlike the
    template's: a template fit's bias that moves no centre): no misfit, no warning; the same
    growth on one reference only is the layout's or the camera's fault, and shows."""
    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    tracks = _noisy_clip(layout, camera)
    refs = [tracks.ids.index(r.id) for r in layout.references]

    def grown(cols):
        C = tracks.corners.copy()
        for k in cols:
            centre = C[:, k].mean(axis=1, keepdims=True)
            d = C[:, k] - centre
            C[:, k] = centre + d * (1 + 0.15 / np.linalg.norm(d, axis=2, keepdims=True))
        t = mk.MarkerTracks(tracks.ids, C, frozenset(), tracks.change)
        return mk.mapping_info(t, mk.to_plane(t, layout, camera, mapping="camera model"), layout, camera)

    common, none = grown(refs), grown([])
    assert abs(common.reference_misfit_px - none.reference_misfit_px) < 0.002 and common.misfit_finding() is None
    assert grown(refs[:1]).reference_misfit_px > 0.05


# --------------------------------------------------------------------------------------------
# the camera file's stated uncertainty carried to the arm (pipeline.track.camera_error)

MOVED = {"base": (0.0, 0.35, 0.1), "link2": (0.2, 0.45, -0.59), "link4": (1.6, 2.65, 0.92)}  # 50 mm on


def _two_frames(layout, camera):
    """Corners (2, M, 4, 2) px of the arm at POSES then MOVED, and the true corners of each."""
    (ids, a, ta), (_, b, tb) = scene_corners(layout, camera), scene_corners(layout, camera, poses=MOVED)
    return ids, np.stack([a, b]), (ta, tb)


def _located_again(camera: Camera, layout, ids, corners) -> Camera:
    """The pose refitted to the references (what `camera locate` does) with ``camera``'s intrinsics."""
    from dataclasses import replace as _replace

    heights = layout.marker_heights()
    world = np.concatenate([np.column_stack([c[:, 0], np.full(4, heights[r.id]), c[:, 1]])
                            for r in layout.references for c in [square_corners(r.position, r.angle, layout.side)]])
    img = np.concatenate([corners[0, ids.index(r.id)] for r in layout.references])
    ok, r, t = cv2.solvePnP(world, img, camera.K, camera.dist, camera.rvec.copy(), camera.tvec.copy(), True)
    return _replace(camera, rvec=r.ravel(), tvec=t.ravel())


def _actual(layout, camera, ids, corners, truths):
    """Through ``camera``: the worst corner's table error (m), the base travel's relative error,
    the errors of the relative headings' changes (G - 1,) rad and of the groups' mean turn (rad),
    the relative error of the groups' mean displacement along it, and the errors of the relative
    headings in the first frame (G - 1,) rad (the rest attitude's)."""
    tr = mk.MarkerTracks(ids, corners, frozenset(), np.full(2, math.nan))
    pp = mk.to_plane(tr, layout, camera, mapping="camera model")
    worst = max(float(np.max(np.hypot(*(pp.points[f, k] - truths[f][m]).T))) for f in range(2)
                for k, m in enumerate(pp.ids))
    poses = mk.fit_groups(pp, layout, ("base", "link2", "link4")).poses
    travel = poses[1, 0, 1] - poses[0, 0, 1]
    rel = np.diff(poses[:, :, 2], axis=1)
    true = np.array([[POSES[g][2] for g in ("base", "link2", "link4")], [MOVED[g][2] for g in ("base", "link2", "link4")]])
    true_rel = np.diff(true, axis=1)
    turn = float(np.mean((poses[1, :, 2] - true[1]) - (poses[0, :, 2] - true[0])))  # the groups' mean turn error
    moved = np.mean(poses[1, :, :2] - poses[0, :, :2], axis=0)
    true_moved = np.mean([np.subtract(MOVED[g][:2], POSES[g][:2]) for g in ("base", "link2", "link4")], axis=0)
    flight = float(np.dot(moved - true_moved, true_moved) / np.dot(true_moved, true_moved))
    return worst, travel / 0.05 - 1, (rel[1] - rel[0]) - (true_rel[1] - true_rel[0]), turn, flight, rel[0] - true_rel[0]


#: The moments camera_file_effect judges at, on the two frames (the second also the flight's end).
MOMENTS = {"rest": 0, "before": 0, "after": 1, "separation": 1, "stable": 0, "flight": 0, "spin": 0, "end": 1}


@pytest.mark.parametrize("step", [(3.0, 2.5, 1.5, -1.0, 0.002, -0.001, 0.0, 0.0, 0.0),
                                  (-2.0, -2.0, 0.0, 0.0, -0.003, 0.002, 2e-4, -1e-4, 0.0005)])
def test_the_stated_intrinsics_uncertainty_is_the_error_it_would_make(tmp_path, step):
    """A camera file whose intrinsics are off by one stated standard deviation (its covariance
    the one direction step step^T): located again from the references, the track's table
    positions, travel scale, joint change, the groups' turn over the flight (the spin's, over
    0.1 s), their mean displacement (the stable velocity's) and the rest attitude are off by what
    the file's stated uncertainty carries to them (linear, so within a few per cent)."""
    from dataclasses import replace as _replace

    from pipeline.track import camera_error as ce

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, true = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, truths = _two_frames(layout, true)
    step = np.array(step)
    file = _located_again(true.with_intrinsics(true.intrinsics - step), layout, ids, corners)
    worst, scale, dq, turn, flight, rest = _actual(layout, file, ids, corners, truths)
    assert worst > 1e-3  # millimetres: the case is not noise
    stated = ce.camera_file_effect(corners, ids, layout, _replace(file, intrinsics_cov=np.outer(step, step)),
                                   ("base", "link2", "link4"), (2, 4), MOMENTS, np.array([0, 1]), spin_s=0.1)
    assert stated.stated == "intrinsics"
    assert stated.spin == pytest.approx(abs(turn) / 0.1, rel=0.1, abs=2e-7)
    assert stated.position == pytest.approx(worst, rel=0.05)
    assert stated.scale == pytest.approx(abs(scale), rel=0.1, abs=2e-6)
    assert stated.joints[2] == pytest.approx(abs(dq[0]), rel=0.05, abs=2e-7)
    # (the second case's is 6e-5: second order terms show; the stable velocity's own u is 0.4-2 %)
    assert stated.flight_scale == pytest.approx(abs(flight), rel=0.05, abs=1e-5)
    assert [stated.joints_rest[k] for k in (2, 4)] == pytest.approx(np.abs(rest), rel=0.05, abs=2e-7)


def test_the_stated_centre_uncertainty_is_the_error_it_would_make(tmp_path):
    """The camera centre 20 mm off where the file says 20 mm is its standard uncertainty: the
    track holds the centre and fits the turn, and is off by what the file's uncertainty says."""
    from dataclasses import replace as _replace

    from pipeline.track import camera_error as ce

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, true = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, truths = _two_frames(layout, true)
    R = cv2.Rodrigues(true.rvec)[0]
    for axis in range(3):
        off = np.eye(3)[axis] * 0.02
        file = _replace(true, tvec=-R @ (true.centre - off))
        worst, scale, dq, turn, flight, rest = _actual(layout, file, ids, corners, truths)
        stated = ce.camera_file_effect(corners, ids, layout, _replace(file, centre_unc=np.abs(off)),
                                       ("base", "link2", "link4"), (2, 4), MOMENTS, np.array([0, 1]), spin_s=0.1)
        assert stated.stated == "centre"
        assert stated.spin == pytest.approx(abs(turn) / 0.1, rel=0.1, abs=2e-7), axis
        assert stated.position == pytest.approx(worst, rel=0.05), axis
        assert stated.scale == pytest.approx(abs(scale), rel=0.1, abs=2e-6), axis
        assert stated.flight_scale == pytest.approx(abs(flight), rel=0.05, abs=1e-5), axis
        assert [stated.joints_rest[k] for k in (2, 4)] == pytest.approx(np.abs(rest), rel=0.05, abs=2e-7), axis


def test_a_camera_file_without_uncertainty_says_so(tmp_path):
    from pipeline.track import camera_error as ce

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, _ = _two_frames(layout, camera)
    e = ce.camera_file_effect(corners, ids, layout, camera, ("base", "link2", "link4"), (2, 4),
                              {"rest": 0, "before": 0, "after": 1, "separation": 1}, np.array([0, 1]))
    assert e.stated == "" and e.position == 0.0 and e.joints == {2: 0.0, 4: 0.0}
    f = e.finding()
    assert f.code == "camera_file" and f.severity == "info" and "states no uncertainty" in f.message


def test_what_the_camera_file_s_uncertainty_cannot_reach_is_said(tmp_path):
    """The base unseen in the frame after separation: the velocity's and the joints' terms
    cannot be carried (NaN, left out of their uncertainties) and the finding says so; without
    the flight's frames, so it does for the spin and the stable velocity."""
    from dataclasses import replace as _replace

    from pipeline.track import camera_error as ce

    write_layout(tmp_path / "layout.toml", HEIGHTS)
    layout, camera = load_layout(tmp_path / "layout.toml"), tilted_camera()
    ids, corners, _ = _two_frames(layout, camera)
    corners[1, [ids.index(10), ids.index(11)]] = np.nan  # the base's two markers
    e = ce.camera_file_effect(corners, ids, layout, _replace(camera, centre_unc=np.array([0.01, 0.0, 0.0])),
                              ("base", "link2", "link4"), (2, 4),
                              {"rest": 0, "before": 0, "after": 1, "separation": 1}, np.array([0, 1]))
    assert math.isnan(e.scale) and math.isnan(e.joints[2]) and e.position > 0
    assert "not carried to 2, the velocity: the arm was not seen whole" in e.message()
    # (no flight among the moments: the spin and the stable velocity are said to be left out)
    assert e.spin is None and e.flight_scale is None and "the arm is not seen in flight" in e.message()
