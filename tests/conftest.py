"""Shared fixtures: every bundled robot on every kinematics backend, loaded once per session."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import BACKENDS, PinocchioRobot, Robot, available, load

ROBOT_NAMES = available()


@pytest.fixture(
    scope="session",
    params=[(name, backend) for backend in BACKENDS for name in ROBOT_NAMES],
    ids=lambda p: f"{p[0]}-{p[1]}",
)
def robot(request: pytest.FixtureRequest) -> Robot:
    """Each bundled robot on each backend in turn: backend-agnostic tests use this."""
    name, backend = request.param
    return load(name, backend=backend)


@pytest.fixture(scope="session", params=ROBOT_NAMES)
def pin_robot(request: pytest.FixtureRequest) -> PinocchioRobot:
    """Each bundled robot on Pinocchio, for tests that use the Pinocchio model itself."""
    loaded = load(request.param)
    if not isinstance(loaded, PinocchioRobot):
        raise TypeError("load() must default to the Pinocchio backend")
    return loaded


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
