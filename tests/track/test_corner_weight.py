"""The corner weight (detect.corner_weight) a marker's corners enter a rigid fit with: the
ratio of its template fit's centre error to its turn error times the corners' radius, from
the fit's covariance, against that ratio measured by fitting drawn noisy markers.

Markers are drawn by the track stage's synthetic-frame helper (render.quads: the printed
pattern warped by a known homography, supersampled, with sensor noise), not by the fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.render.quads import draw_markers
from pipeline.track import detect as dt

DICTIONARY = "DICT_4X4_50"


@pytest.mark.parametrize("marker_id, side_px", [(7, 27.5), (23, 40.0)])
def test_the_corner_weight_is_the_fits_own_centre_to_turn_ratio(marker_id, side_px):
    """200 fits of one marker under fresh noise (2 grey) at a fixed place: sigma_centre /
    (sigma_turn r) lies within 12 % of corner_weight (the ratio of two scatters from 200 draws
    has about 7 % standard error), and both sit near one half, far from the 1 that equal
    independent corners would mean."""
    rng = np.random.default_rng(marker_id)
    st = dt.stack([dt.pattern(DICTIONARY, marker_id)])
    a = math.radians(17.0)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    r = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side_px / 2) @ R.T
    q = r + [70.3, 70.6]
    out = []
    for _ in range(200):
        img = draw_markers((140, 160), {marker_id: q}, DICTIONARY, rng, blur=0.0, noise=2.0, ss=8)
        C, _ = dt.fit_batch(img.astype(np.float32), (q + 0.03)[None], st, iterations=3)
        e = C[0] - q
        ec = e - e.mean(axis=0)
        out.append([*e.mean(axis=0), np.mean((r[:, 0] * ec[:, 1] - r[:, 1] * ec[:, 0]) / (side_px**2 / 2))])
    E = np.array(out)
    E -= E.mean(axis=0)
    measured = np.sqrt(np.mean(E[:, :2] ** 2)) / (E[:, 2].std() * side_px / math.sqrt(2))
    w = dt.corner_weight(DICTIONARY, marker_id)
    assert measured == pytest.approx(w, rel=0.12)
    assert 0.4 < w < 0.65
