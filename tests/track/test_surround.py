"""Reference markers with something moving beside them (track.surround), on frames drawn
here: two ArUco squares on a grey table, a dark plate beside one of them that slides away,
noise and a flickering gain; and the held-joint helpers of track.events."""

from __future__ import annotations

import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pipeline.track import _moving_surrounds
from pipeline.track import events as ev
from pipeline.track import surround as su

SIDE = 48  # px, the black square
BORDER = SIDE // 6  # one cell of white quiet border


def _frames(n=12, plate=True, seed=0):
    """n grey frames (H, W) uint8 kept as every 5th decoded frame ({0: ..., 5: ..., ...}; the
    watch compares those 10 apart) and the corners (5 n, 2, 4, 2) px of two markers in every decoded
    frame; with ``plate`` a dark plate touches the first marker's quiet border at first and
    slides away from it by 6 px per kept frame."""
    rng = np.random.default_rng(seed)
    H, W = 240, 480
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    tops = [(60, 80), (60, 320)]  # (y, x) of each black square's corner 0
    frames, corners = [], []
    for k in range(n):
        img = np.full((H, W), 150.0)
        if plate:
            x1 = tops[0][1] - BORDER - 2 - 6 * k  # the plate's right edge, moving left
            img[40:200, max(x1 - 120, 0):max(x1, 0)] = 40.0
        for i, (y, x) in enumerate(tops):
            img[y - BORDER:y + SIDE + BORDER, x - BORDER:x + SIDE + BORDER] = 255.0  # the quiet border
            img[y:y + SIDE, x:x + SIDE] = cv2.aruco.generateImageMarker(d, i, SIDE, borderBits=1)
        img = cv2.GaussianBlur(img, (0, 0), 0.7)
        img = img * (1.0 + 0.05 * math.sin(2 * math.pi * k / 5)) + rng.normal(0, 2.0, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        corners.append([[(x - 0.5, y - 0.5), (x + SIDE - 0.5, y - 0.5), (x + SIDE - 0.5, y + SIDE - 0.5),
                         (x - 0.5, y + SIDE - 0.5)] for y, x in tops])
    return {5 * k: f for k, f in enumerate(frames)}, np.repeat(np.array(corners, float), 5, axis=0)


def test_a_plate_leaving_a_reference_is_seen_and_flicker_is_not():
    frames, corners = _frames()
    step, since = su.surround_change(frames, corners)
    moving, typical = su.changing(step, since)
    assert moving.tolist() == [True, False]
    assert typical < su.MIN_CHANGE_GREY


def test_still_surrounds_are_not_flagged():
    frames, corners = _frames(plate=False)
    moving, _ = su.changing(*su.surround_change(frames, corners))
    assert not moving.any()


def _clip(n_refs):
    refs = [SimpleNamespace(id=i) for i in range(n_refs)]
    return SimpleNamespace(references=refs)


@pytest.mark.parametrize("kind, third, left_out", [("camera model", "still", [0]), ("camera model", None, []),
                                                   ("camera model", "unseen", []), ("homography", "still", [])])
def test_references_left_out_only_where_enough_remain(kind, third, left_out):
    """A disturbed reference beside a still one, and a third (still, never in view, or none):
    the camera model leaves the disturbed one out where two references in view remain; else,
    and for the homography (three needed), it is kept and the record warns."""
    frames, corners = _frames()
    if third is not None:
        extra = corners[:, 1:2] + (0.0 if third == "still" else np.nan)
        corners = np.concatenate([corners, extra], axis=1)
    tracks = SimpleNamespace(ids=tuple(range(corners.shape[1])), corners=corners)
    exclude, findings = _moving_surrounds(frames, tracks, _clip(corners.shape[1]), kind)
    assert sorted(exclude) == left_out
    assert [f.code for f in findings] == ["reference_surround"]
    assert findings[0].severity == ("info" if left_out else "warning")


def test_held_until_and_held_value():
    """A joint held at 0.3 rad (with a slow creep and correlated noise) that slips at 0.25 s:
    held_until finds the slip within 10 ms, held_value the held angle at the start within 3 u."""
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 0.5, 1e-3)
    y = 0.3 + 1e-4 * t + np.where(t > 0.25, 20.0 * (t - 0.25) ** 2, 0.0)  # 0.05 deg after 6.6 ms
    noise = np.convolve(rng.normal(0, 2e-4, len(t) + 9), np.ones(10) / 10, mode="valid")
    t_move = ev.held_until(t, y + noise, 0.0, math.radians(0.05), 15)
    assert 0.25 < t_move < 0.26
    value, unc, n = ev.held_value(t, y + noise, 0.0, 0.5 * t_move)
    assert n > 100 and abs(value - 0.3) < 3 * unc and unc < 1e-4
    assert ev.held_until(t, 0.3 + noise, 0.0, math.radians(0.05), 15) == math.inf


def test_held_scatter_sees_a_slow_error_and_averages_white_noise():
    """A held signal with a slow error (0.2 s period, amplitude 0.01 deg) and white noise of
    0.01 deg per frame: the local cubic's readings scatter by the slow error's rms (A / sqrt 2,
    within 25 %; a cubic over +-50 ms passes it); with the white noise alone, by well under a
    third of the per-frame noise."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 0.6, 1e-3)
    amp, noise = math.radians(0.01), rng.normal(0, math.radians(0.01), len(t))
    slow = amp * np.sin(2 * math.pi * t / 0.2)
    s = ev.held_scatter(t, 0.2 + slow + noise, 0.2, 0.05, 0.55, 0.05)
    assert abs(s / (amp / math.sqrt(2)) - 1) < 0.25
    assert ev.held_scatter(t, 0.2 + noise, 0.2, 0.05, 0.55, 0.05) < math.radians(0.01) / 3
    assert math.isnan(ev.held_scatter(t, 0.2 + noise, 0.2, 0.5, 0.52, 0.05))
