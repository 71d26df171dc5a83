"""The compiled kernel: ``solve_ik``'s search and the plain step in C++, behind one switch.

``qpik_kernel`` is a nanobind module built from ``solvers/kernel/src`` by the
ordinary install (``make``; see this folder's README). It computes with its own
copy of a :class:`~qpik.robots.PinocchioRobot`'s model (passed as Pinocchio's
own serialisation, so it is the same model) and its own exact box-QP solver, a
primal active-set method that returns the unique minimiser as DAQP does. The
Python code it mirrors stays the reference: each entry point takes
``kernel="compiled" | "python"``, and the tests hold the two equal.

Where the module is missing (no C++17 compiler at install time) everything runs
on the Python kernel; :func:`status` says which, once, for the logs and the
service's ``info``.
"""

from __future__ import annotations

import importlib
import os
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np
from qpik.robots import Obstacle, PinocchioRobot, Robot
from qpik.robots.broad_phase import ObstacleBounds
from qpik.robots.errors import InvalidInput
from qpik.robots.obstacles import obstacle_label
from qpik.robots.spatial import inverse_transform
from qpik.robots.urdf_collision import shape_numbers
from scipy.linalg import cython_lapack

try:
    compiled: Any = importlib.import_module("qpik_kernel")  # the built module, or None
except ImportError as exc:  # no compiler when qpik was installed
    compiled = None
    _MISSING = f"{type(exc).__name__}: {exc}"
else:
    _MISSING = ""
    # The singular values of a step's reports come from LAPACK's dgesvd, the routine
    # qpik.solvers.linalg calls, through SciPy's export of it (src/lapack.hpp).
    compiled.use_dgesvd(cython_lapack.__pyx_capi__["dgesvd"])

#: The kernels a ``kernel=`` argument may name.
KERNELS = ("compiled", "python")

#: The QP solver the compiled kernel stands in for: DAQP is exact, as its box QP is,
#: so both give the same answer; another solver's answer differs by its tolerance.
COMPILED_SOLVER = "daqp"

#: The environment variable that sets the default of every ``kernel=None``
#: (``"compiled"`` or ``"python"``): the test suite runs the step and IK tests on each.
ENVIRONMENT = "QPIK_KERNEL"

_made: weakref.WeakKeyDictionary[Robot, dict[Any, Any]] = weakref.WeakKeyDictionary()


def available() -> bool:
    """Whether the compiled kernel was built and loads."""
    return compiled is not None


def status() -> str:
    """``"compiled"``, or ``"python"`` with the reason the compiled kernel is missing."""
    if compiled is not None:
        return "compiled"
    return f"python (the compiled kernel is not built: {_MISSING})"


def choose(kernel: Any, robot: Robot, solver: str) -> str:
    """Return the kernel a call runs on: ``"compiled"`` or ``"python"``.

    ``None`` (the default) takes the compiled kernel wherever it covers the
    call: it is built, the robot is a Pinocchio robot and the solver is
    ``COMPILED_SOLVER``, unless ``QPIK_KERNEL=python`` is set. Asking for
    ``"compiled"`` where it cannot run is an error.

    Raises:
        InvalidInput: ``kernel`` is not one of ``KERNELS``, or ``"compiled"`` cannot run.
    """
    # A subclass may compute its kinematics otherwise: the kernel knows only this class's.
    covered = type(robot) is PinocchioRobot and solver == COMPILED_SOLVER
    if kernel is None:
        if os.environ.get(ENVIRONMENT) == "python":
            return "python"
        return "compiled" if covered and compiled is not None else "python"
    if kernel not in KERNELS:
        raise InvalidInput("kernel", f"one of {list(KERNELS)} or None", repr(kernel))
    if kernel == "compiled":
        if compiled is None:
            raise InvalidInput("kernel", "'python': the compiled kernel is not built", "'compiled'")
        if type(robot) is not PinocchioRobot:
            what = (
                type(robot).__name__ if robot.backend == "pinocchio" else f"a {robot.backend} robot"
            )
            raise InvalidInput("kernel", f"'python' for {what}", "'compiled'")
        if solver != COMPILED_SOLVER:
            raise InvalidInput(
                "kernel",
                f"'python' with solver {solver!r} (the kernel solves as DAQP)",
                repr(kernel),
            )
    return str(kernel)


def arm(robot: Robot) -> Any:
    """Return the kernel's copy of ``robot``'s kinematics, made once per robot object.

    One per robot object, as the robot's own ``pinocchio.Data`` is: a robot's
    copy (one per thread) gets its own.
    """
    assert compiled is not None and isinstance(robot, PinocchioRobot)  # choose() said so
    return cached(
        robot,
        "arm",
        lambda: compiled.Arm(
            robot.model.saveToString(), inverse_transform(robot.transform_world_base)
        ),
    )


class _Scene:
    """A robot's compiled collision scene and the obstacles last set on it."""

    __slots__ = ("compiled", "obstacles")

    def __init__(self, compiled_scene: Any) -> None:
        self.compiled = compiled_scene
        self.obstacles: tuple[Obstacle, ...] | None = None


def collision_scene(robot: Robot, obstacles: tuple[Obstacle, ...]) -> Any:
    """Return the kernel's copy of ``robot``'s coal geometry with ``obstacles``, or None.

    The same shapes as the robot's collision workspace (each rebuilt from its
    numbers, a hull from its mesh's vertices), the same pairs and broad-phase
    balls: ``CollisionScene.distances`` is ``robot.distances``. Made once per robot
    object; the obstacles are set again when they change. None when a shape is one
    the kernel does not build.

    Raises:
        ModelError: The robot has no collision geometry.
    """
    assert compiled is not None and isinstance(robot, PinocchioRobot)  # choose() said so
    scene = cached(robot, "collision", lambda: _make_scene(robot))
    if scene is False:
        return None
    if obstacles is not scene.obstacles and obstacles != scene.obstacles:
        numbers = _obstacle_numbers(robot, obstacles)
        if numbers is None:
            return None
        scene.compiled.set_obstacles(numbers)
        scene.obstacles = obstacles
    return scene.compiled


def _make_scene(robot: PinocchioRobot) -> _Scene | bool:
    """The compiled scene of ``robot``'s geometry, or False if a shape is not the kernel's."""
    workspace = robot.collision_workspace()
    model = workspace.model
    bounds = model.bounds
    geometries = []
    for g, geometry in enumerate(model.geometry_model.geometryObjects):
        numbers = shape_numbers(geometry.geometry, model.hull_sources[g])
        if numbers is None:
            return False
        geometries.append(
            (
                numbers[0],
                np.atleast_2d(numbers[1]),  # one row of numbers, or a hull's vertices
                int(geometry.parentJoint),
                geometry.placement.homogeneous,
                int(bounds.link_of[g]),
                robot.frame_id(model.geometry_links[g], field="link"),
                model.centres_in_joint[g],
                float(bounds.radius[g]),
                float(bounds.inner_radius[g]),
            )
        )
    group = [k for k, members in enumerate(model.pair_groups) for _ in members]
    return _Scene(
        compiled.CollisionScene(
            arm(robot),
            geometries,
            [i for i, _ in model.geometry_pairs],
            [j for _, j in model.geometry_pairs],
            group,
            bounds.link_count,
            workspace.base_is_world,
            workspace.transform_base_world,
        )
    )


def _obstacle_numbers(robot: PinocchioRobot, obstacles: tuple[Obstacle, ...]) -> list[Any] | None:
    """The obstacles as ``CollisionScene.set_obstacles`` takes them, or None."""
    workspace = robot.collision_workspace()
    placed = workspace.obstacles.placed(obstacles)
    boxes = ObstacleBounds(
        obstacles, workspace.transform_world_base, workspace.model.bounds.radius
    ).boxes()
    labels = [obstacle_label(obstacle, index) for index, obstacle in enumerate(obstacles)]
    made = []
    for index, ((shape, pose), box) in enumerate(zip(placed, boxes, strict=True)):
        numbers = shape_numbers(shape)
        if numbers is None:
            return None
        made.append(
            (
                numbers[0],
                np.atleast_2d(numbers[1]),
                pose.homogeneous,
                *box,
                labels.index(labels[index]),
            )
        )
    return made


def cached(robot: Robot, key: Any, make: Callable[[], Any]) -> Any:
    """Return what ``make()`` made for ``robot`` and ``key``, made once per robot object.

    A kernel object on a robot (an IK search with its settings) is made once and
    reused, as the robot's own workspace is: one per robot object, so one per thread.
    """
    made = _made.get(robot)
    if made is None:
        made = _made[robot] = {}
    found = made.get(key)
    if found is None:
        found = made[key] = make()
    return found


__all__ = [
    "COMPILED_SOLVER",
    "ENVIRONMENT",
    "KERNELS",
    "arm",
    "available",
    "cached",
    "choose",
    "collision_scene",
    "compiled",
    "status",
]
