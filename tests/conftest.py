"""Shared fixtures: the paper's arm and its attitudes, read once per session."""

from __future__ import annotations

import pytest

from pipeline.model import dynamics
from pipeline.model.data import DEFAULT_ATTITUDES, load_attitudes, load_manipulator


@pytest.fixture(scope="session")
def arm():
    return load_manipulator()


@pytest.fixture(scope="session")
def am(arm):
    return dynamics.build(arm)


@pytest.fixture(scope="session")
def attitudes(arm):
    return load_attitudes(DEFAULT_ATTITUDES, arm)
