"""Rigid group fits (markers.fit_groups) on plane corners made here from the layout: exact
poses, and a marker that lies off the others (a glint) left out of its group's fit."""

from __future__ import annotations

import numpy as np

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
