"""Camera calibration, camera location and the layout check against synthetic ground truth.

Measured (seeds 7, 8, 9; 1280x1024, ss 2, 30 calibration views of which 3 planted blurred, 8
held out): fx, fy within 0.05 %, cx, cy within 0.15 % of the truth, calibration RMS 0.044-0.050
px, independent-view RMS 0.011-0.016 px; the issue's bounds (0.5 %, 0.2 px) hold with a margin
of 3x (principal point) to 10x. Locating the rig
camera from the rendered test clip: RMS 0.03 px, rotation within 1e-5 rad, translation within
0.1 mm (camera 7 m away); the layout check's predicted corners lie within 0.1 px of the
detected ones. Bounds below are set ~10x over those figures.
"""

from __future__ import annotations

import math
import re
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline import rig
from pipeline.render import board as bd
from pipeline.camera import calibrate as cal
from pipeline.errors import PipelineError
from pipeline.camera.layoutcheck import check_layout
from pipeline.rig import DEFAULT_CAMERA, DEFAULT_LAYOUT, Camera, load_camera, write_camera

# A camera with stronger distortion than the rig's (so the distortion model is exercised).
TRUE = Camera(np.array([[1500.0, 0.0, 641.3], [0.0, 1503.0, 509.7], [0.0, 0.0, 1.0]]),
              np.array([-0.15, 0.10, 0.0005, -0.0003, 0.0]), (1280, 1024), np.zeros(3), np.zeros(3))
N_CAL, N_HOLD, N_BLURRED = 30, 8, 3
BOARD = rig.DEFAULT_BOARD


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """(calibration folder, hold-out folder, true views by frame name)."""
    root = tmp_path_factory.mktemp("board")
    folder = bd.render_board_clip(TRUE, rig.load_board(BOARD), root / "all", n_views=N_CAL + N_HOLD, seed=7,
                                  ss=2, blurred=N_BLURRED)
    views = {v["frame"]: v for v in bd.load_views(folder)}
    names = sorted(views)
    cal_dir, hold_dir = root / "cal", root / "hold"
    cal_dir.mkdir()
    hold_dir.mkdir()
    for k, name in enumerate(names):
        if k >= N_CAL:
            views[name]["blur"] = 0.0  # not used for the planted-blur check
        shutil.copy(folder / name, (cal_dir if k < N_CAL else hold_dir) / name)
    return cal_dir, hold_dir, views


@pytest.fixture(scope="module")
def calibrated(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("cam") / "camera.toml"
    return cal.calibrate_camera(clip[0], BOARD, out, progress=False)


@pytest.mark.slow
def test_calibration_recovers_the_known_camera(calibrated, clip):
    rep = calibrated
    K = rep.camera.K
    for (i, j), name in zip([(0, 0), (1, 1), (0, 2), (1, 2)], ["fx", "fy", "cx", "cy"]):
        assert abs(K[i, j] / TRUE.K[i, j] - 1) < 0.005, (name, K[i, j], TRUE.K[i, j])
    assert rep.rms_px < 0.15
    assert rep.frames_read == N_CAL and rep.frames_with_board == N_CAL
    # the file holds what the report says, pose unset
    back = load_camera(rep.out)
    np.testing.assert_allclose(back.K, K, rtol=1e-12)
    np.testing.assert_allclose(back.dist, rep.camera.dist, rtol=1e-12)
    assert back.size == TRUE.size and not np.any(back.tvec)


@pytest.mark.slow
def test_independent_views_reproject_within_0p2_px(calibrated, clip):
    """Hold-out views: pose fitted with the recovered camera, its corners reprojected, against
    the true camera's projection of the true pose."""
    board = rig.load_board(BOARD)
    det, obj = cal.charuco_detector(board), board.corners()
    cam = calibrated.camera
    d2 = []
    for f in sorted(clip[1].iterdir()):
        v = cal.find_board(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board, det, f.name)
        assert v is not None
        ok, r, t = cv2.solvePnP(obj[v.ids], v.corners, cam.K, cam.dist)
        got, _ = cv2.projectPoints(obj[v.ids], r, t, cam.K, cam.dist)
        true, _ = cv2.projectPoints(obj[v.ids], clip[2][f.name]["rvec"], clip[2][f.name]["tvec"], TRUE.K, TRUE.dist)
        d2.append(np.sum((got - true).reshape(-1, 2) ** 2, axis=1))
    rms = math.sqrt(float(np.mean(np.concatenate(d2))))
    assert rms < 0.2, rms


@pytest.mark.slow
def test_the_calibration_states_its_covariance(calibrated, clip):
    """The camera file carries the intrinsics' covariance: its diagonal is OpenCV's standard
    deviations squared for the same views, and it holds the calibration's actual error (the
    Mahalanobis distance of the nine parameters' error is chi-square with 9 degrees of freedom:
    under 27.9 but for one clip in a thousand)."""
    board = rig.load_board(BOARD)
    det = cal.charuco_detector(board)
    used = {label for label, _ in calibrated.per_view_px}
    views = [v for f in sorted(clip[0].iterdir()) if f.name in used
             and (v := cal.find_board(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board, det, f.name))]
    obj = board.corners()
    *_, std, _, _ = cv2.calibrateCameraExtended([obj[v.ids].astype(np.float32) for v in views],
                                                [v.corners.astype(np.float32) for v in views], TRUE.size, None, None,
                                                flags=0, criteria=cal.CALIB_CRITERIA)
    cov = load_camera(calibrated.out).intrinsics_cov
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), std.ravel()[:9], rtol=1e-3)
    error = calibrated.camera.intrinsics - TRUE.intrinsics
    assert float(error @ np.linalg.solve(cov, error)) < 27.9


#: The geometry bench's short lens (4.6 m over the table): strong barrel distortion.
SHORT = Camera(np.array([[650.0, 0.0, 652.0], [0.0, 655.0, 498.0], [0.0, 0.0, 1.0]]),
               np.array([-0.22, 0.05, 0.0, 0.0, -0.004]), (1280, 1024), np.zeros(3), np.zeros(3))


@pytest.mark.slow
def test_a_short_lens_is_calibrated_whatever_opencv_s_start(tmp_path):
    """Board clip seed 3 through the short lens: from OpenCV's own start (no distortion) the fit
    ended at fx 923 px, RMS 1.2 px; the fit from the k3-held start recovers the lens (measured:
    fx within 0.04 %, RMS 0.077 px), its error within the stated covariance."""
    folder = bd.render_board_clip(SHORT, rig.load_board(BOARD), tmp_path / "short", n_views=30, seed=3, ss=2)
    rep = cal.calibrate_camera(folder, BOARD, tmp_path / "short.toml", progress=False)
    assert rep.rms_px < 0.15
    assert abs(rep.camera.K[0, 0] / SHORT.K[0, 0] - 1) < 0.005
    error = rep.camera.intrinsics - SHORT.intrinsics
    assert float(error @ np.linalg.solve(rep.camera.intrinsics_cov, error)) < 27.9


@pytest.mark.slow
def test_views_no_one_lens_explains_are_refused(tmp_path):
    """Board views from two cameras (focal lengths 1500 and 1200 px) in one folder: a fit with
    distortion terms bent to both reaches 0.48 px RMS, under any plain RMS limit a real lens
    would pass, but neighbouring corners' residuals are alike (0.65; -0.08 to -0.10 for one
    camera's views): refused in one line rather than written."""
    other = replace(TRUE, K=np.array([[1200.0, 0.0, 600.0], [0.0, 1200.0, 530.0], [0.0, 0.0, 1.0]]))
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for k, cam in enumerate((TRUE, other)):
        folder = bd.render_board_clip(cam, rig.load_board(BOARD), tmp_path / f"cam{k}", n_views=10, seed=20 + k, ss=2)
        for f in sorted(folder.glob("frame_*.png")):
            shutil.copy(f, mixed / f"{k}_{f.name}")
    out = tmp_path / "camera.toml"
    with pytest.raises(PipelineError, match=r"mixed: the camera model fits the board views to [0-9.]+ px RMS only, "
                       r"neighbouring corners. residuals alike by 0\.[5-9]"):
        cal.calibrate_camera(mixed, BOARD, out, progress=False)
    assert not out.exists()


@pytest.mark.slow
def test_blurred_frames_are_not_used(calibrated, clip):
    planted = {name for name, v in clip[2].items() if v["blur"] >= 2.0}
    assert len(planted) == N_BLURRED
    used = {label for label, _ in calibrated.per_view_px}
    assert not planted & used
    assert calibrated.blurred >= N_BLURRED


@pytest.mark.slow
def test_views_are_capped_and_spread(clip, tmp_path):
    rep = cal.calibrate_camera(clip[0], BOARD, tmp_path / "c.toml", progress=False, max_views=12)
    assert len(rep.per_view_px) + len(rep.dropped_px) == 12
    assert abs(rep.camera.K[0, 0] / TRUE.K[0, 0] - 1) < 0.01  # fewer views, looser (measured ~0.1 %)


def test_farthest_point_selection_prefers_coverage():
    """Ten views bunched at one spot and three spread out: a pick of four takes the spread."""
    def view(label, x, y, s=1.0):
        return cal.BoardView(label, np.arange(12), np.zeros((12, 2)), s, np.array([x, y, 0.3, 0.0, 0.0]))
    views = [view(f"b{i}", 0.5 + 0.001 * i, 0.5) for i in range(10)]
    views += [view("tl", 0.1, 0.1), view("br", 0.9, 0.9), view("tr", 0.9, 0.1)]
    views += [view("blurred", 0.1, 0.9, s=0.05)]
    chosen, blurred = cal.select_views(views, 4)
    labels = {v.label for v in chosen}
    assert blurred == 1 and {"tl", "br", "tr"} <= labels and "blurred" not in labels


@pytest.fixture(scope="module")
def few_views(tmp_path_factory):
    """Four board views (the error paths need no more; the 38-view clip is the slow tests')."""
    return bd.render_board_clip(TRUE, rig.load_board(BOARD), tmp_path_factory.mktemp("few") / "all", n_views=4,
                                seed=7, ss=2)


def test_wrong_dictionary_is_a_one_line_error(few_views, tmp_path):
    few = tmp_path / "few"
    few.mkdir()
    for f in sorted(few_views.glob("frame_*.png"))[:3]:
        shutil.copy(f, few / f.name)
    wrong = tmp_path / "board.toml"
    wrong.write_text(Path(BOARD).read_text().replace("DICT_5X5_100", "DICT_4X4_50"))
    with pytest.raises(PipelineError, match=r"[0-3] DICT_4X4_50 board markers in the first frame; check the board file.s dictionary") as e:
        cal.calibrate_camera(few, wrong, tmp_path / "c.toml", progress=False)
    assert "\n" not in str(e.value)
    squares = tmp_path / "squares.toml"
    squares.write_text(Path(BOARD).read_text().replace("squares_x = 8", "squares_x = 11"))
    with pytest.raises(PipelineError, match="squares_x"):
        cal.calibrate_camera(few, squares, tmp_path / "c.toml", progress=False)


def test_too_few_views_is_an_error(few_views, tmp_path):
    few = tmp_path / "few"
    few.mkdir()
    for f in sorted(few_views.glob("frame_*.png"))[:4]:
        shutil.copy(f, few / f.name)
    with pytest.raises(PipelineError, match=r"only \d usable board views.*more positions"):
        cal.calibrate_camera(few, BOARD, tmp_path / "c.toml", progress=False)
    assert not (tmp_path / "c.toml").exists()


# --------------------------------------------------------------------------------------------
# locating the camera, checking the layout


@pytest.fixture(scope="module")
def test_clip(tmp_path_factory):
    """A 5-frame clip at rest of the rig (markers/camera.toml, layout.toml), as PNG frames."""
    from pipeline import render

    root = tmp_path_factory.mktemp("rig")
    return render.render("attitude1", out_path=root / "clip", images=True, duration=0.005, progress=False).video


@pytest.mark.slow
def test_locate_recovers_the_camera_pose(test_clip, tmp_path):
    true = load_camera(DEFAULT_CAMERA)
    unposed = tmp_path / "camera.toml"
    write_camera(replace(true, rvec=np.zeros(3), tvec=np.zeros(3)), unposed, note="calibrated")
    loc = cal.locate(test_clip, DEFAULT_LAYOUT, unposed)
    assert loc.rms_px < 0.3 and len(loc.ids) == 6
    cam = cal.locate_camera(test_clip, DEFAULT_LAYOUT, unposed).camera
    back = load_camera(unposed)
    np.testing.assert_allclose(back.rvec, true.rvec, atol=1e-4)
    np.testing.assert_allclose(back.tvec, true.tvec, atol=1e-3)
    np.testing.assert_allclose(cam.tvec, back.tvec, atol=1e-9)
    np.testing.assert_allclose(back.K, true.K)


def test_locate_without_references_is_an_error(test_clip, tmp_path):
    text = Path(DEFAULT_LAYOUT).read_text()
    for i in range(6):
        text = text.replace(f"[[reference]]\nid = {i}\n", f"[[reference]]\nid = {44 + i}\n")
    layout = tmp_path / "layout.toml"
    layout.write_text(text)
    with pytest.raises(PipelineError, match="no reference marker .*44, 45.* seen in the first or last 5 frames"):
        cal.locate(test_clip, layout, DEFAULT_CAMERA)


def test_layout_check_on_a_matching_clip(test_clip, tmp_path):
    chk = check_layout(test_clip, DEFAULT_LAYOUT, DEFAULT_CAMERA, tmp_path / "check.png")
    assert chk.ok and not chk.unknown and not chk.short
    assert set(chk.missing) == {32, 33}  # the forearm's hidden face (layout.toml)
    assert max(chk.offsets_px.values()) < 1.0
    img = cv2.imread(chk.picture)
    assert img is not None and img.shape[:2] == (1024, 1280)


def test_layout_check_lists_what_does_not_match(test_clip, tmp_path):
    text = Path(DEFAULT_LAYOUT).read_text().replace("id = 40\n", "id = 49\n")
    layout = tmp_path / "layout.toml"
    layout.write_text(text)
    chk = check_layout(test_clip, layout, DEFAULT_CAMERA, tmp_path / "check.png")
    assert chk.unknown == (40,)
    assert 49 in chk.missing
    assert chk.short == ("link6",) and not chk.ok
    assert any("link6: 2 markers in the layout, 1 seen" in line for line in chk.lines())


@pytest.mark.parametrize("source", ["board", "layout"])
def test_unknown_dictionary_names_file_and_field(source, tmp_path):
    from pipeline.errors import InputError
    from pipeline.rig import load_layout

    original, loader = (BOARD, rig.load_board) if source == "board" else (DEFAULT_LAYOUT, load_layout)
    text = Path(original).read_text()
    bad = tmp_path / f"{source}.toml"
    bad.write_text(re.sub(r'(?m)^dictionary = ".*"$', 'dictionary = "DICT_9X9_7"', text))
    with pytest.raises(InputError, match=r"dictionary: expected an OpenCV ArUco dictionary name.*DICT_9X9_7"):
        loader(bad)


@pytest.mark.parametrize("heights_mm", [(250.0, 250.0, 250.0, 250.0), (250.0, 100.0, 400.0, 180.0)])
def test_pose_from_references_at_their_own_heights(heights_mm):
    """camera locate's solver on reference corners at several heights (SQPnP) and in one plane
    (IPPE): the true pose back to 1e-6, corners projected here with OpenCV directly."""
    true = rig.load_camera()
    side = 0.19
    world = []
    for (x, z), h in zip([(-0.6, -0.7), (1.8, -0.7), (-2.5, 2.4), (2.0, 2.9)], heights_mm):
        c = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2 + [x, z]
        world.append(np.column_stack([c[:, 0], np.full(4, h / 1000.0), c[:, 1]]))
    world = np.concatenate(world)
    img = cv2.projectPoints(world, true.rvec, true.tvec, true.K, true.dist)[0].reshape(-1, 2)
    rvec, tvec, rms = cal.solve_pose(world, img, true.K, true.dist, float(world[:, 1].max()))
    assert rms < 1e-6
    assert np.allclose(rvec, true.rvec, atol=1e-6) and np.allclose(tvec, true.tvec, atol=1e-6)


def _reference_views(noise_px: float, seed: int = 3):
    """World corners (id -> (4, 3) m) of four references and their images (id -> (4, 2) px)
    through the rig camera, projected with OpenCV directly, with ``noise_px`` of white noise."""
    true = rig.load_camera()
    rng = np.random.default_rng(seed)
    world, img = {}, {}
    for i, (x, z) in enumerate([(-0.25, -0.7), (0.25, -0.7), (-3.9, -1.05), (3.65, 1.5)]):
        c = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * 0.095 + [x, z]
        world[i] = np.column_stack([c[:, 0], np.full(4, 0.25), c[:, 1]])
        px = cv2.projectPoints(world[i], true.rvec, true.tvec, true.K, true.dist)[0].reshape(-1, 2)
        img[i] = px + rng.normal(0, noise_px, px.shape)
    return true, world, img


def test_locate_leaves_out_a_reference_whose_corners_are_pulled():
    """A reference whose border something covers has one corner pulled by 0.8 px (measured
    0.78-0.86 px beside the base's air pads): it is left out and the pose of the other three
    comes back to 1e-6; with it in, the camera centre moves by millimetres."""
    true, world, img = _reference_views(0.0)
    img[0][3] += (0.15, -0.78)
    ids, (rvec, tvec, rms), left_out = cal.consistent_pose(world, img, true)
    assert ids == (1, 2, 3) and [i for i, _ in left_out] == [0] and left_out[0][1] > 0.3
    assert rms < 1e-6 and np.allclose(tvec, true.tvec, atol=1e-6)
    obj = np.concatenate([world[i] for i in range(4)])
    r_all, t_all, _ = cal.solve_pose(obj, np.concatenate([img[i] for i in range(4)]), true.K, true.dist, 0.25)
    centre = lambda r, t: -cv2.Rodrigues(r)[0].T @ t
    assert np.linalg.norm(centre(r_all, t_all) - true.centre) > 2e-3


def test_locate_keeps_references_that_agree_within_their_noise():
    true, world, img = _reference_views(0.05)
    ids, (_, tvec, rms), left_out = cal.consistent_pose(world, img, true)
    assert ids == (0, 1, 2, 3) and not left_out
    assert rms < 0.1


def test_the_camera_centre_s_uncertainty_covers_its_error():
    """Over 40 draws of 0.05 px corner noise, the stated standard uncertainty of the camera
    centre covers its error (|error| < 2u on at least 90 % of the axes), and the two far
    references alone hold it about three times worse than with the two clustered ones."""
    hits, n, u2, u4 = 0, 0, [], []
    for seed in range(40):
        true, world, img = _reference_views(0.05, seed)
        for use in ((0, 1, 2, 3), (2, 3)):
            obj = np.concatenate([world[i] for i in use])
            r, t, rms = cal.solve_pose(obj, np.concatenate([img[i] for i in use]), true.K, true.dist, 0.25)
            cam = replace(true, rvec=r, tvec=t)
            u = np.array(cal.centre_uncertainty(cam, obj, rms))
            hits += int(np.sum(np.abs(cam.centre - true.centre) < 2 * u))
            n += 3
            (u4 if len(use) == 4 else u2).append(u)
    assert hits >= 0.9 * n
    assert np.median(np.max(u2, axis=1)) > 2 * np.median(np.max(u4, axis=1))


def test_the_centre_s_uncertainty_from_the_intrinsics_is_the_error_they_make():
    """A camera file whose intrinsics are off by one stated standard deviation (covariance
    step step^T): the pose located through it has its centre off by what
    centre_from_intrinsics states, axis by axis (linear: within 10 %); without a covariance
    it states nothing."""
    true, world, img = _reference_views(0.0)
    obj, px = np.concatenate([world[i] for i in range(4)]), np.concatenate([img[i] for i in range(4)])
    step = np.array([4.0, 4.0, 2.0, -1.5, 0.003, -0.001, 0.0, 0.0, 0.0])
    file = true.with_intrinsics(true.intrinsics - step)
    r, t, _ = cal.solve_pose(obj, px, file.K, file.dist, 0.25)
    located = replace(file, rvec=r, tvec=t, intrinsics_cov=np.outer(step, step))
    error = np.abs(located.centre - true.centre)
    assert np.max(error) > 1e-3  # millimetres: the case is not noise
    np.testing.assert_allclose(cal.centre_from_intrinsics(located, obj, px), error, rtol=0.1, atol=2e-5)
    assert cal.centre_from_intrinsics(replace(located, intrinsics_cov=None), obj, px) is None


def test_locate_says_when_the_references_fit_no_pose_well():
    """Every reference's corners off by 0.4 px in its own way (a wrong distortion spreads its
    error over all of them, so none is left out): the summary says the fit is poor."""
    true, world, img = _reference_views(0.4, seed=8)
    ids, (rvec, tvec, rms), left_out = cal.consistent_pose(world, img, true)
    loc = cal.Location(replace(true, rvec=rvec, tvec=tvec), rms, ids, 10, left_out)
    assert not left_out and rms > 0.1 and "fit one pose to" in loc.summary()
    good = cal.Location(true, 0.03, (0, 1, 2, 3), 10)
    assert "fit one pose" not in good.summary()


def test_the_render_and_locate_take_each_marker_at_its_own_size(tmp_path):
    """References printed at their own sizes (side_mm 300 and 150 against the layout's 190):
    the render stage draws them so and camera locate fits their corners at those sizes (RMS
    well under 0.1 px); read at the layout's one size they fit no pose."""
    from pipeline import render

    text = Path(DEFAULT_LAYOUT).read_text()
    text = text.replace("world_mm = [-3900.0, -1050.0]", "world_mm = [-3900.0, -1050.0]\nside_mm = 300.0")
    text = text.replace("world_mm = [3650.0, 4350.0]", "world_mm = [3650.0, 4350.0]\nside_mm = 150.0")
    sized = tmp_path / "layout.toml"
    sized.write_text(text)
    clip = render.render("attitude1", out_path=tmp_path / "clip", images=True, duration=0.003, progress=False,
                         layout_path=sized).video
    loc = cal.locate(clip, sized, DEFAULT_CAMERA)
    assert len(loc.ids) == 6 and not loc.left_out and loc.rms_px < 0.1
    plain = cal.locate(clip, DEFAULT_LAYOUT, DEFAULT_CAMERA)
    assert plain.rms_px > 1.0 or plain.left_out


def test_locate_finds_a_reference_by_the_frame_s_edge():
    """A marker whose black square lies 10 px from the frame's top edge (ArUco alone misses
    it; a post reference of a 6 deg tilted view sat there): camera locate's detection finds it.
    Drawn by the test-frame drawer."""
    from pipeline.render.quads import draw_markers
    from pipeline.track.detect import Templates, detector

    quad = np.array([[140.0, 10.0], [167.0, 10.0], [167.0, 37.0], [140.0, 37.0]])
    img = draw_markers((240, 320), {3: quad}, "DICT_4X4_50", np.random.default_rng(2))
    got = cal.detect_markers(img, detector("DICT_4X4_50", "subpix"), Templates("DICT_4X4_50"))
    assert 3 in got and np.abs(got[3].mean(axis=0) - quad.mean(axis=0)).max() < 0.1


def test_locate_takes_the_end_of_the_clip_where_the_start_is_spoilt(test_clip, tmp_path):
    """Twenty frames of the rig at rest, the first ten with a small dark pad on reference 0's
    white border by a corner (as the base's air pads lie beside the ESD bracket's references
    at rest): from the first ten alone reference 0 is left out (0.2-0.3 px off the others'
    pose); from all twenty the pose comes from the last ten, with every reference."""
    from pipeline.rig import DEFAULT_LAYOUT as LAYOUT

    frames = sorted(p for p in Path(test_clip).iterdir() if p.suffix == ".png")
    img = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    cam = load_camera(DEFAULT_CAMERA)
    corners = cal.reference_world_corners(rig.load_layout(LAYOUT))[0]
    px = cv2.projectPoints(corners, cam.rvec, cam.tvec, cam.K, cam.dist)[0].reshape(4, 2)
    spoilt = img.copy()
    centre = px[3] + (px[3] - px[1]) * 0.12  # on the border, just outside the bottom-left corner
    cv2.circle(spoilt, tuple(int(round(v)) for v in centre), 3, 40, -1, lineType=cv2.LINE_AA)

    def folder(name, pictures):
        (tmp_path / name).mkdir()
        for k, picture in enumerate(pictures):
            cv2.imwrite(str(tmp_path / name / f"frame_{k:03d}.png"), picture)
        return tmp_path / name

    unposed = tmp_path / "camera.toml"
    write_camera(replace(cam, rvec=np.zeros(3), tvec=np.zeros(3)), unposed, note="calibrated")
    start = cal.locate(folder("start", [spoilt] * 10), LAYOUT, unposed)
    assert [i for i, _ in start.left_out] == [0] and start.stretch == "start"
    loc = cal.locate(folder("both", [spoilt] * 10 + [img] * 10), LAYOUT, unposed)
    assert loc.stretch == "end" and len(loc.ids) == 6 and not loc.left_out


def test_locate_holds_the_centre_of_a_shaking_camera():
    """Ten frames of the four references through the rig camera turned by a random shake of
    about 1.5 px each frame: the pose of each frame averaged puts the camera centre back within
    0.01 mm (a shake turns the camera about its centre); the pose of the corners' medians,
    which mix the frames' turns across the references, is 62 mm off here."""
    true, world, _ = _reference_views(0.0)
    rng = np.random.default_rng(11)
    R0 = cv2.Rodrigues(true.rvec)[0]
    per_frame = []
    for _ in range(10):
        S = cv2.Rodrigues(rng.normal(0.0, 1.5e-3, 3))[0]
        r, t = cv2.Rodrigues(S @ R0)[0], S @ true.tvec
        per_frame.append({i: cv2.projectPoints(w, r, t, true.K, true.dist)[0].reshape(-1, 2) for i, w in world.items()})
    loc = cal._located(true, world, per_frame)
    assert np.linalg.norm(loc.camera.centre - true.centre) < 1e-5
    medians = {i: np.median([f[i] for f in per_frame], axis=0) for i in world}
    _, (r, t, _), _ = cal.consistent_pose(world, medians, true)
    assert np.linalg.norm(-cv2.Rodrigues(r)[0].T @ t - true.centre) > 1e-3
