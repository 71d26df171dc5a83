"""Shared fixtures: every bundled robot, loaded once per session."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import Robot, available, load

ROBOT_NAMES = available()


@pytest.fixture(scope="session", params=ROBOT_NAMES)
def robot(request: pytest.FixtureRequest) -> Robot:
    """Each bundled robot in turn."""
    return load(request.param)


@pytest.fixture(scope="session")
def panda() -> Robot:
    return load("panda")


@pytest.fixture(scope="session")
def ur5() -> Robot:
    return load("ur5")


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20261213)
