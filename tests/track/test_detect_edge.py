"""Markers near the frame's edge: the detector finds them (ArUco alone misses a marker whose
black square lies 6-16 px from the edge) and the template fit puts their centres where they
were drawn, as away from it. Frames drawn by the test-frame drawer (pipeline.render.quads),
nothing of the tracker's."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.render.quads import draw_markers
from pipeline.track import detect as dt

SHAPE = (240, 320)  # H, W px
SIDE = 27.0  # px, the sample's marker size


def _quad(x0: float, y0: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + SIDE, y0], [x0 + SIDE, y0 + SIDE], [x0, y0 + SIDE]])


@pytest.mark.parametrize("gap", [4.0, 6.5, 9.0, 12.0, 15.5])
def test_markers_by_every_edge_are_found_where_they_are(gap):
    """``gap`` px between the black square and the frame's edge (the quiet border's cell is 4.5
    px): each marker is detected and its template fit lands where it was drawn."""
    H, W = SHAPE
    quads = {3: _quad(140.0, gap), 5: _quad(gap, 100.0), 7: _quad(W - 1 - gap - SIDE, 60.0),
             9: _quad(200.0, H - 1 - gap - SIDE), 11: _quad(90.0, 110.0)}
    img = draw_markers(SHAPE, quads, "DICT_4X4_50", np.random.default_rng(int(gap * 10)))
    det = dt.detector("DICT_4X4_50", "contour")
    assert set(dt.detect(img, det)) == set(quads)
    finder = dt.Finder(det, "DICT_4X4_50", frozenset(quads))
    rows, unknown = finder.find_rows(img, np.full((len(quads), 4, 2), np.nan))
    assert not unknown
    err = {mid: rows[r] - quads[mid] for r, mid in enumerate(finder.order)}
    for mid in (3, 5, 7, 9, 11):
        # the centre where it was drawn, by the edge as inside (0.01 px; the drawer's square and
        # the template's differ by ~0.15 px in size, which moves corners, not centres)
        assert np.abs(err[mid].mean(axis=0)).max() < 0.02, mid
