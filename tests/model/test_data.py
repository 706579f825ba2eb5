"""The data loader: SI conversion and one-line errors naming file and field."""

from __future__ import annotations

import math

import pytest

from pipeline.errors import InputError
from pipeline.model.data import (DEFAULT_MODEL, attitude_from_joints_deg, load_attitudes,
                                 load_manipulator)


def test_paper_arm_in_si(arm):
    assert arm.n_joints == 7
    assert arm.total_mass == pytest.approx(116.899, abs=1e-9)  # Table II masses summed
    assert arm.joints[2].d == pytest.approx(1.8)
    assert arm.joints[1].offset == pytest.approx(math.pi)
    assert arm.bodies[2].inertia[0, 0] == pytest.approx(2.0)  # 2.00e6 kg mm^2
    assert arm.esd.rail_stiffness == pytest.approx(2 * 812.7)
    assert arm.esd.force(0.0) == pytest.approx(2 * 812.7 * 0.086)
    assert arm.esd.force(0.1) == 0.0
    assert arm.rigid_groups() == ((0, 1), (2, 3), (4, 5), (6, 7))
    assert arm.joint_sets["joint4_locked"] == (2, 6)


def _broken(tmp_path, old, new):
    text = DEFAULT_MODEL.read_text()
    assert old in text
    path = tmp_path / "broken.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old, new, field, words", [
    ("d_mm = 250.0", "d_m = 0.25", "joint[0].d_m", "unknown key"),
    ('name = "joint1"\n', "", "joint[0].name", "missing key"),
    ("mass_kg = 6.528", "mass_kg = -6.528", "body[0].mass_kg", "positive"),
    ("xx = 8.70e3, yy = 8.71e3, zz = 7.29e3", "xx = 8.70e3, yy = -8.71e3, zz = 7.29e3",
     "body[0].inertia_kg_mm2", "positive definite"),
    ("compression_mm = 86.0", 'compression_mm = "86"', "esd.compression_mm", "number"),
    ("plane = [2, 4, 6]", "plane = [2, 4, 9]", "joint_sets.plane", "joint numbers"),
    ("coulomb_Nm = 2.0", "coulomb_Nm = 5.0", "friction.coulomb_Nm", "at most"),
])
def test_bad_model_file_names_file_and_field(tmp_path, old, new, field, words):
    path = _broken(tmp_path, old, new)
    with pytest.raises(InputError) as err:
        load_manipulator(path)
    message = str(err.value)
    assert str(path) in message and field in message and words in message
    assert "\n" not in message


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_manipulator(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_manipulator(bad)


def test_attitude_out_of_range(tmp_path, arm):
    path = tmp_path / "att.toml"
    path.write_text("[bent]\njoints_deg = [0, 0, 0, 30, 0, 0, 0]\n")
    with pytest.raises(InputError, match=r"bent\.joints_deg: joint 4 = 30\.000 deg is outside"):
        load_attitudes(path, arm)
    path.write_text("[short]\njoints_deg = [0, 0, 0]\n")
    with pytest.raises(InputError, match="expected a list of 7 numbers"):
        load_attitudes(path, arm)


def test_joints_from_command_line(arm):
    att = attitude_from_joints_deg("0,-10,0,-20,0,5,0", arm)
    assert att.q_deg == pytest.approx([0, -10, 0, -20, 0, 5, 0])
    with pytest.raises(InputError, match="comma-separated"):
        attitude_from_joints_deg("0,a", arm)
    with pytest.raises(InputError, match="expected 7 joint angles"):
        attitude_from_joints_deg("0,0", arm)


def test_with_damping_copies(arm):
    other = arm.with_damping(6.0)
    assert other.friction.damping == 6.0 and arm.friction.damping == 5.4
    with pytest.raises(InputError):
        arm.with_damping(-1.0)
