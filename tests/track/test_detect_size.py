"""Markers larger in the image than the rig's (a reference printed at 300 mm, 7.2 px a bit
cell): the template is sampled finely enough for them (detect.samples_per_cell). A frame of
the render stage, the truth projected with OpenCV: nothing of the tracker's."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.track import detect as dt

SIDES_MM = {2: 300.0, 5: 150.0}  # reference id -> printed side; the others 190 mm


@pytest.fixture(scope="module")
def sized_frame(tmp_path_factory):
    """(frame 0 of a 3-frame render of the rig at rest with references 2 and 5 printed at
    their own sizes, the references' true corners id -> (4, 2) px)."""
    from pipeline import render
    from pipeline.rig import DEFAULT_CAMERA, DEFAULT_LAYOUT, load_camera
    from pipeline.track.frames import open_frames

    root = tmp_path_factory.mktemp("sized")
    text = Path(DEFAULT_LAYOUT).read_text()
    for mid, (x, z) in {2: (-3900.0, -1050.0), 5: (3650.0, 4350.0)}.items():
        text = text.replace(f"world_mm = [{x}, {z}]", f"world_mm = [{x}, {z}]\nside_mm = {SIDES_MM[mid]}")
    (root / "layout.toml").write_text(text)
    clip = render.render("attitude1", out_path=root / "clip", images=True, duration=0.003, progress=False,
                         layout_path=root / "layout.toml").video
    cam = load_camera(DEFAULT_CAMERA)
    truth = {}
    for mid, (x, z) in {0: (-600.0, -705.0), 2: (-3900.0, -1050.0), 5: (3650.0, 4350.0)}.items():
        h = SIDES_MM.get(mid, 190.0) / 2000.0
        world = np.array([[x / 1000 - h, 0.25, z / 1000 - h], [x / 1000 + h, 0.25, z / 1000 - h],
                          [x / 1000 + h, 0.25, z / 1000 + h], [x / 1000 - h, 0.25, z / 1000 + h]])
        truth[mid] = cv2.projectPoints(world, cam.rvec, cam.tvec, cam.K, cam.dist)[0].reshape(4, 2)
    return next(iter(open_frames(clip))), truth


def test_a_large_marker_s_centre_is_found_where_it_was_drawn(sized_frame):
    """The 300 mm reference's centre within 0.04 px of the truth (0.15 px off with four
    samples a cell at every size), the 150 and 190 mm ones as before (within 0.03 px)."""
    img, truth = sized_frame
    finder = dt.Finder(dt.detector("DICT_4X4_50", "contour"), "DICT_4X4_50", frozenset(truth))
    rows, _ = finder.find_rows(img, np.full((len(truth), 4, 2), np.nan))  # detected, then fitted
    rows, _ = finder.find_rows(img, rows)  # the next frame's fit from a prediction, as in a clip
    err = {mid: float(np.hypot(*(rows[r].mean(axis=0) - truth[mid].mean(axis=0)))) for r, mid in enumerate(finder.order)}
    assert err[2] < 0.04 and err[0] < 0.03 and err[5] < 0.03, err
    assert dt.samples_per_cell(truth[2], "DICT_4X4_50") == 6 and dt.samples_per_cell(truth[0], "DICT_4X4_50") == 4
