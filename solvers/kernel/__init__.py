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

from qpik.robots import PinocchioRobot, Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.spatial import inverse_transform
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
    "compiled",
    "status",
]
