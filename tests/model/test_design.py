"""`pipeline design`: geometry, Pareto ranking, the design file's bad inputs, a small run."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline import design
from pipeline.errors import InputError
from pipeline.model import dynamics as dy
from pipeline.model.data import load_attitudes
from pipeline.model.flight import DEFAULT_FLIGHT, load_flight

DEFAULT_TEXT = design.DEFAULT_DESIGN.read_text()


@pytest.fixture(scope="module")
def flight():
    return load_flight()


def _design_file(tmp_path: Path, **replace) -> Path:
    text = DEFAULT_TEXT.replace('flight = "flight.toml"', f'flight = "{DEFAULT_FLIGHT}"')
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "design.toml"
    path.write_text(text)
    return path


def _brute_distance(P1, Q1, P2, Q2, n=301):
    u = np.linspace(0, 1, n)
    a = P1 + u[:, None] * (Q1 - P1)
    b = P2 + u[:, None] * (Q2 - P2)
    return np.min(np.linalg.norm(a[:, None] - b[None], axis=2))


def test_segment_distance_against_sampling():
    rng = np.random.default_rng(5)
    P1, Q1, P2, Q2 = (rng.normal(size=(40, 3)) for _ in range(4))
    # parallel, collinear-overlapping and point-like cases
    Q2[0] = P2[0] + (Q1[0] - P1[0])
    P2[1], Q2[1] = P1[1] + 0.3 * (Q1[1] - P1[1]), P1[1] + 2.0 * (Q1[1] - P1[1])
    Q1[2] = P1[2]
    got = design.segment_distance(P1, Q1, P2, Q2)
    ref = np.array([_brute_distance(*x) for x in zip(P1, Q1, P2, Q2)])
    np.testing.assert_allclose(got, ref, atol=2e-2)
    assert np.all(got <= ref + 1e-12)


def test_box_clearance_known_cases():
    box = design.Box(np.array([-1.0, -1.0, -3.0]), np.array([1.0, 1.0, -1.0]))
    A = np.array([[[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], [[3.0, 0.0, 0.0]]])
    B = np.array([[[0.0, 0.0, 1.0]], [[0.0, 0.0, -2.0]], [[3.0, 0.0, -2.0]]])
    c = design.box_clearance(box, A, B, np.array([0.1]))
    np.testing.assert_allclose(c, [0.9, -1.1, 1.9], atol=1e-12)


def test_pareto_rank():
    F = np.array([[1, 5], [2, 2], [5, 1], [3, 3], [6, 6], [2, 2]], float)
    np.testing.assert_array_equal(design.pareto_rank(F), [1, 1, 1, 3, 6, 1])


def test_default_design_file(flight):
    spec, fl = design.load_design()
    assert spec.objectives == ("spin", "joint_change")
    assert spec.n_screen == 10000 and spec.n_simulate == 200
    am = dy.build(fl.space)
    A, B, _ = design.capsules(am, spec, np.zeros((1, 7)))
    # the straight arm: base 250, upper arm 1800, elbow 150, forearm 2280, wrist 280, tool 350 mm
    lengths = np.linalg.norm(B[0] - A[0], axis=1) * 1e3
    np.testing.assert_allclose(lengths, [250, 1800, 150, 2280, 280, 350], atol=1e-9)


@pytest.mark.parametrize("old, new, field, words", [
    ("max_mm = [3000.0, 3000.0, -200.0]", "max_mm = [3000.0, 3000.0, 100.0]", "keep_out", "start pose"),
    ('minimise = ["spin", "joint_change"]', 'minimise = ["spin", "wobble"]', "objectives.minimise", "expected"),
    ("radius_mm = [60.0, 60.0, 70.0, 60.0, 60.0, 60.0, 50.0, 50.0]",
     "radius_mm = [60.0, 60.0, 90.0, 90.0, 90.0, 60.0, 50.0, 50.0]", "capsules.radius_mm", "overlap"),
    ("simulate = 200", "simulate = 20000", "search.simulate", "at most"),
])
def test_bad_design_files(tmp_path, flight, old, new, field, words):
    with pytest.raises(InputError) as e:
        design.load_design(_design_file(tmp_path, **{old: new}), flight=flight)
    assert e.value.field == field and words in str(e.value) and "\n" not in str(e.value)


def test_unreachable_floor_is_one_line(tmp_path, flight):
    path = _design_file(tmp_path, **{"ejection_velocity_floor_mm_s = 550.0": "ejection_velocity_floor_mm_s = 5000.0",
                                     "screen = 10000": "screen = 60", "simulate = 200": "simulate = 5"})
    spec, fl = design.load_design(path, flight=flight)
    with pytest.raises(InputError) as e:
        design.run_design(spec, fl, workers=1)
    assert e.value.field == "objectives" and "5000" in str(e.value) and "\n" not in str(e.value)


def test_small_run_and_outputs(tmp_path, flight):
    path = _design_file(tmp_path, **{"screen = 10000": "screen = 60", "simulate = 200": "simulate = 2",
                                     "test_plan = 3": "test_plan = 1"})
    spec, fl = design.load_design(path, flight=flight)
    res = design.run_design(spec, fl, workers=1)
    assert len(res.screened.Q) == 60
    assert 1 <= len(res.candidates) <= 2
    ranked = [c for c in res.candidates if c.rank > 0]
    assert [c.order for c in res.candidates] == list(range(1, len(res.candidates) + 1))
    assert ranked and ranked[0].rank == 1 and all(c.velocity >= spec.floor for c in ranked)
    # the front is non-dominated among the ranked candidates
    F = np.array([[c.objective(k) for k in spec.objectives] for c in ranked])
    for c in res.front:
        f = np.array([c.objective(k) for k in spec.objectives])
        assert not np.any(np.all(F <= f, axis=1) & np.any(F < f, axis=1))
    # every candidate is feasible at its start attitude
    am = dy.build(fl.space)
    Q = np.array([c.q for c in res.candidates])
    A, B, r = design.capsules(am, spec, Q)
    assert np.all(design.box_clearance(spec.box, A, B, r) > 0) and np.all(design.self_clearance(A, B, r) > 0)
    out = design.write_outputs(res, tmp_path / "out")
    for name in ("design.csv", "pareto.png", "best_attitudes.png", "test_plan.toml", "design.json"):
        assert (out / name).stat().st_size > 0
    plan = load_attitudes(out / "test_plan.toml", fl.plane)
    (entry,) = plan.values()
    assert dy.is_planar(dy.build(fl.plane), entry.q)
    assert "ejection_velocity_mm_s" in entry.targets
    assert tomllib.loads((out / "test_plan.toml").read_text())["design1"]["joints_deg"][1] == pytest.approx(
        math.degrees(res.candidates[0].q[1]), abs=1e-3)
