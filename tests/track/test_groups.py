"""Rigid group fits (markers.fit_groups) on plane corners made here from the layout: exact
poses, and a marker that lies off the others (a glint) left out of its group's fit."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.rig import load_layout, square_corners
from pipeline.track import markers as mk


def _plane(layout, pose, F, rng):
    """PlanePoints of the base group's markers at ``pose`` (x, z, heading) in F frames, with
    0.02 mm of noise per corner."""
    base = [m for m in layout.markers if m.body == "base"]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, s], [-s, c]])
    pts = np.stack([square_corners(m.position, m.angle, layout.side) @ R.T + pose[:2] for m in base])
    points = np.repeat(pts[None], F, axis=0) + rng.normal(0, 2e-5, (F,) + pts.shape)
    ids = tuple(m.id for m in base)
    return mk.PlanePoints(ids, points, np.zeros(F), np.full(F, 4)), ids


def _noisy(seed):
    """The layout, the base's pose and its PlanePoints over 300 frames with 0.1 mm more noise
    per corner (a harsh rig's), and the base marker ids."""
    layout = load_layout()
    rng = np.random.default_rng(seed)
    pose = np.array([0.01, 0.05, 0.02])
    pp, ids = _plane(layout, pose, 300, rng)
    pp.points[...] += rng.normal(0, 1e-4, pp.points.shape)
    return layout, pose, pp, ids


def test_a_marker_off_its_group_is_left_out(monkeypatch):
    """One of the four base markers 0.5 mm off in ten frames: left out there, the pose stays
    right to 0.05 mm; with the check off it is pulled by about a quarter of the shift."""
    layout = load_layout()
    rng = np.random.default_rng(5)
    pose = np.array([0.01, 0.05, 0.02])
    pp, ids = _plane(layout, pose, 30, rng)
    clean = mk.fit_groups(pp, layout, ("base",))
    assert clean.left_out == {}
    assert np.allclose(clean.poses[:, 0], pose, atol=5e-5)
    pp.points[10:20, 1] += [4e-4, -3e-4]
    out = mk.fit_groups(pp, layout, ("base",))
    assert out.left_out == {ids[1]: 10}
    assert np.all(out.n_markers[10:20, 0] == len(ids) - 1)
    assert np.allclose(out.poses[:, 0], pose, atol=5e-5)
    monkeypatch.setattr(mk, "OUTLIER_RATIO", np.inf)
    pulled = mk.fit_groups(pp, layout, ("base",))
    assert pulled.left_out == {}
    assert np.max(np.hypot(*(pulled.poses[10:20, 0, :2] - pose[:2]).T)) > 1e-4


def test_a_steady_small_offset_is_left_out_where_single_frames_hide_it():
    """Corner noise of 0.1 mm and one base marker 0.15 mm off for 40 of 300 frames (a glint
    crossing it): too small to stand out in a single frame, but its offset from the others'
    pose averaged over 11 frames does; it is left out there (and at most a window's half
    beyond), and the pose error in those frames falls to under half of the pull."""
    layout, pose, pp, ids = _noisy(8)
    pp.points[100:140, 2] += [1.2e-4, 0.9e-4]
    out = mk.fit_groups(pp, layout, ("base",))
    frames = np.flatnonzero(out.n_markers[:, 0] < len(ids))
    assert set(out.left_out) == {ids[2]}
    assert 30 <= len(frames) <= 40 + 2 * mk.OUTLIER_HALF and frames.min() >= 100 - mk.OUTLIER_HALF
    assert frames.max() < 140 + mk.OUTLIER_HALF
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setattr(mk, "OUTLIER_HALF", 0)  # single frames only: the offset stays in
    single = mk.fit_groups(pp, layout, ("base",))
    monkeypatch.undo()
    assert len(np.flatnonzero(single.n_markers[100:140, 0] < len(ids))) < 10

    def err(g):
        return np.mean(g.poses[100:140, 0, :2], axis=0) - pose[:2]

    assert np.hypot(*err(out)) < 0.5 * np.hypot(*err(single))



def test_a_glint_that_dips_below_the_test_for_a_few_frames_stays_left_out(monkeypatch):
    """One base marker 0.3 mm off for 60 frames but only 0.05 mm in the middle 10 (a glint
    crossing the marker's middle): the test alone lets it back into the fit for a few frames
    there (each return a step of the pose); bridged, it is left out for one unbroken run."""
    layout, _, pp, ids = _noisy(4)
    pp.points[100:160, 2] += [2.4e-4, 1.8e-4]
    pp.points[125:135, 2] -= [2.0e-4, 1.5e-4]

    def runs(g):
        out = np.r_[0, (g.n_markers[:, 0] < len(ids)).astype(int), 0]
        return np.flatnonzero(np.diff(out) == 1), np.flatnonzero(np.diff(out) == -1)

    monkeypatch.setattr(mk, "OUTLIER_BRIDGE", 0)
    starts, ends = runs(mk.fit_groups(pp, layout, ("base",)))
    assert len(starts) >= 2 and any(125 <= e < 135 for e in ends)
    monkeypatch.undo()
    out = mk.fit_groups(pp, layout, ("base",))
    starts, ends = runs(out)
    assert set(out.left_out) == {ids[2]}
    assert len(starts) == 1 and starts[0] <= 100 + mk.OUTLIER_HALF and ends[0] >= 160 - mk.OUTLIER_HALF

def test_a_markers_own_turn_weighs_by_its_corner_weight_squared(monkeypatch):
    """One base marker's corners turned by 1 mrad about its centre: the group's heading turns
    by the share of the heading's information that marker's own turn carries, with its corner
    offsets taken at detect.corner_weight (w): 4 (w r)^2 against the sum over markers of
    4 (w r)^2 + 4 |c - c_mean|^2 (r the corners' radius); about a quarter of what equal corners
    would give (no outlier test: noise-free, any offset would stand out)."""
    from pipeline.track import detect

    monkeypatch.setattr(mk, "OUTLIER_RATIO", np.inf)
    layout = load_layout()
    pp, ids = _plane(layout, np.zeros(3), 3, np.random.default_rng(1))
    pp.points[...] = np.stack([square_corners(m.position, m.angle, layout.side)
                               for m in layout.markers if m.body == "base"])
    turn = 1e-3
    c = pp.points[:, 1].mean(axis=1, keepdims=True)
    d = pp.points[:, 1] - c
    pp.points[:, 1] = c + d @ np.array([[np.cos(turn), np.sin(turn)], [-np.sin(turn), np.cos(turn)]])
    out = mk.fit_groups(pp, layout, ("base",))
    w = np.array([detect.corner_weight(layout.dictionary, i) for i in ids])
    r2 = layout.side**2 / 2
    centres = np.stack([m.position for m in layout.markers if m.body == "base"])
    spread = 4 * np.sum((centres - centres.mean(axis=0)) ** 2)
    share = 4 * w[1] ** 2 * r2 / (4 * np.sum(w**2) * r2 + spread)
    assert 0.4 < w[1] < 0.6
    assert abs(out.poses[0, 0, 2]) == pytest.approx(share * turn, rel=1e-3)
    equal = 4 * r2 / (4 * len(ids) * r2 + spread)
    assert share < 0.4 * equal
