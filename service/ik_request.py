"""The ``ik`` request: one target or a batch, a method, a tolerance, a time budget.

A target is a pose (``{"position", "orientation"}`` or ``{"matrix"}``, as
:func:`~qpik.service.codec.pose_from_json` reads it) or a position alone,
``{"position": [x, y, z]}`` without ``orientation``: position-only IK, passed
to the library as the 3-vector its functions take for it (only the position
error decides ``success``; the orientation error is reported against the base
frame's axes).

``method`` picks the library function: ``"qp"`` is
:func:`qpik.solvers.solve_ik` (iterated QP steps within the position limits,
random restarts within the budget), ``"pinv"`` and ``"dls"`` are
:func:`qpik.solvers.iterative_ik` with that closed-form step (restarts until
the budget is spent). A batch (``"targets"``) shares one budget: target ``k``
of ``N`` gets what is left divided by ``N - k``; when nothing is left before a
target starts, the request fails with ``timeout``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector

from .codec import check_numbers, finite_floats, pose_from_json
from .protocol import check_fields, configuration, frame_name, request_timeout_ms

#: IK methods of the protocol.
METHODS = ("qp", "pinv", "dls")

#: Defaults: the library's (solve_ik) tolerance and budget (per target of a batch).
DEFAULT_TOLERANCE = 1e-5
DEFAULT_TIMEOUT_MS = 5.0

#: Most targets one batch request may hold.
MAX_TARGETS = 1000


@dataclass(frozen=True)
class IkRequest:
    """A checked ``ik`` request.

    Attributes:
        targets: In the base frame, each a 4x4 pose or a position ``(3,)``
            (position-only) [m]; one unless ``batch``.
        batch: Whether the request used ``"targets"`` (the reply is ``{"results"}``).
        frame: The frame to place.
        seed: First configuration tried, or None (the middle of the ranges).
        position_tolerance: [m].
        orientation_tolerance: [rad].
        timeout_ms: Budget of the whole request [ms], counted from its arrival.
        method: ``"qp"``, ``"pinv"`` or ``"dls"``.
        solver: QP backend (``"qp"`` only), or None for the default.
    """

    targets: tuple[np.ndarray, ...]
    batch: bool
    frame: str
    seed: np.ndarray | None
    position_tolerance: float
    orientation_tolerance: float
    timeout_ms: float
    method: str
    solver: str | None


def _positive(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInput(field, "a number > 0", type(value).__name__)
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        raise InvalidInput(field, "a finite number > 0", repr(value))
    return number


_TARGET = (
    'a target {"position": [x, y, z]} (position only), with "orientation": {"w", "x", "y", "z"} '
    '(a pose), or {"matrix"}'
)


def target_from_json(value: Any, field: str) -> np.ndarray:
    """Return an ``ik`` target: a 4x4 pose, or for ``{"position"}`` alone the position (3,) [m].

    Raises:
        InvalidInput: Not a target, naming the sub-field at fault (``target.position``,
            ``targets[2].orientation``, ...).
    """
    if type(value) is not dict:
        raise InvalidInput(field, _TARGET, type(value).__name__)
    if "orientation" in value or "matrix" in value:
        return pose_from_json(value, field)
    if set(value) != {"position"}:
        raise InvalidInput(field, _TARGET, f"keys {sorted(value)}")
    position = value["position"]
    at = f"{field}.position"
    return np.array(finite_floats(position, 3) or as_vector(check_numbers(position, at), 3, at))


def default_timeout_ms(body: dict[str, Any]) -> float:
    """Return the budget [ms] of an ``ik`` request without ``timeout_ms``: 5 ms per target."""
    targets = body.get("targets")
    count = len(targets) if isinstance(targets, list) and targets else 1
    return DEFAULT_TIMEOUT_MS * min(count, MAX_TARGETS)


def parse_ik(robot: Robot, body: dict[str, Any]) -> IkRequest:
    """Check an ``ik`` request: exactly one of ``target`` and ``targets``, and options."""
    allowed = ("target", "targets", "frame", "seed", "tolerance", "timeout_ms", "method", "solver")
    check_fields(body, allowed, ())
    if ("target" in body) == ("targets" in body):
        raise InvalidInput("target", 'exactly one of "target" (a pose) and "targets" (a list)')
    batch = "targets" in body
    if batch:
        values = body["targets"]
        if not isinstance(values, list) or not 1 <= len(values) <= MAX_TARGETS:
            raise InvalidInput(
                "targets", f"a list of 1 to {MAX_TARGETS} poses", type(values).__name__
            )
        targets = tuple(target_from_json(v, f"targets[{i}]") for i, v in enumerate(values))
    else:
        targets = (target_from_json(body["target"], "target"),)
    tolerance = body.get("tolerance", {})
    if not isinstance(tolerance, dict):
        raise InvalidInput("tolerance", '{"position"?, "orientation"?}', type(tolerance).__name__)
    check_fields(tolerance, ("position", "orientation"), (), "tolerance")
    method = body.get("method", "qp")
    if method not in METHODS:
        raise InvalidInput("method", f"one of {list(METHODS)}", repr(method))
    solver = body.get("solver")
    if solver is not None:
        if method != "qp":
            raise InvalidInput(
                "solver", f'no solver with method {method!r} (only "qp")', repr(solver)
            )
        if not isinstance(solver, str):
            raise InvalidInput("solver", "a solver name (a string)", type(solver).__name__)
    seed = body.get("seed")
    return IkRequest(
        targets=targets,
        batch=batch,
        frame=frame_name(robot, body.get("frame")),
        seed=None if seed is None else configuration(robot, seed, "seed"),
        position_tolerance=_positive(
            tolerance.get("position", DEFAULT_TOLERANCE), "tolerance.position"
        ),
        orientation_tolerance=_positive(
            tolerance.get("orientation", DEFAULT_TOLERANCE), "tolerance.orientation"
        ),
        timeout_ms=request_timeout_ms(body, default_timeout_ms(body)),
        method=method,
        solver=solver,
    )
