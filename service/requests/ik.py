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
the budget is spent). With ``obstacles`` or ``"self_collision": true``
(``"qp"`` only; self-collision is off by default), a solution must also keep
every pair ``collision.minimum_distance`` apart (:func:`~qpik.solvers.solve_ik`'s
rule). A batch (``"targets"``) shares one budget: target ``k``
of ``N`` gets what is left divided by ``N - k``; when nothing is left before a
target starts, the request fails with ``timeout``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector
from qpik.solvers import solve_ik

from ..codec import check_numbers, finite_floats, pose_from_json
from .collision import IK_COLLISION, CollisionRequest, collision_fields, collision_request
from .fields import (
    CONFIGURATION,
    FRAME,
    Field,
    Fields,
    Kind,
    array,
    choice,
    number,
    obj,
    optional,
    request_timeout_ms,
    string,
)
from .obstacles import ObstacleCache, request_obstacles

#: IK methods of the protocol.
METHODS = ("qp", "pinv", "dls")

_SOLVE_IK = inspect.signature(solve_ik).parameters

#: Defaults: the library's own (``solve_ik``'s) tolerance [m and rad] and budget [ms] (per
#: target of a batch), read from its signature so that the two cannot drift apart.
DEFAULT_TOLERANCE: float = _SOLVE_IK["tolerance"].default
DEFAULT_TIMEOUT_MS: float = _SOLVE_IK["timeout_ms"].default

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
        tolerance: Position [m] and orientation [rad] tolerances.
        timeout_ms: Budget of the whole request [ms], counted from its arrival.
        method: ``"qp"``, ``"pinv"`` or ``"dls"``.
        solver: QP backend (``"qp"`` only), or None for the default.
        collision: The obstacles, self-collision and minimum distance a solution
            keeps (``"qp"`` only), or None: collisions are not looked at.
    """

    targets: tuple[np.ndarray, ...]
    batch: bool
    frame: str
    seed: np.ndarray | None
    tolerance: tuple[float, float]
    timeout_ms: float
    method: str
    solver: str | None
    collision: CollisionRequest | None = None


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


#: An ``ik`` target.
IK_TARGET = Kind(
    lambda robot, value, at: target_from_json(value, at),
    {
        "description": "An ik target: a pose, or a position alone (position-only IK) [m].",
        "oneOf": [
            {"$ref": "#/$defs/pose"},
            {
                "type": "object",
                "properties": {"position": {"$ref": "#/$defs/vector3"}},
                "required": ["position"],
                "additionalProperties": False,
            },
        ],
    },
    name="ik_target",
)

_TARGETS = array(IK_TARGET, min_items=1, max_items=MAX_TARGETS, noun="poses")

#: A tolerance [m or rad]: what ``success`` is judged against.
_TOLERANCE = number(exclusive_minimum=0)

#: The position and orientation tolerances, from ``{"position"?, "orientation"?}``.
TOLERANCE = obj(
    Fields(
        (
            Field("position", _TOLERANCE, default=DEFAULT_TOLERANCE, description="[m]."),
            Field("orientation", _TOLERANCE, default=DEFAULT_TOLERANCE, description="[rad]."),
        )
    ),
    '{"position"?, "orientation"?}',
    lambda values: (values["position"], values["orientation"]),
)

#: The fields of an ``ik`` request (and the optional ``timeout_ms``, its whole budget).
IK_FIELDS = Fields(
    (
        Field("target", optional(IK_TARGET), description="One target: the reply is one result."),
        Field(
            "targets",
            optional(_TARGETS),
            description='A batch sharing one budget: the reply is {"results": [...]}.',
        ),
        Field("frame", FRAME, description="The frame to place (absent: the tip frame)."),
        Field(
            "seed",
            optional(CONFIGURATION),
            description="First configuration tried (absent: the middle of the ranges).",
        ),
        Field("tolerance", TOLERANCE, default={}),
        Field("method", choice(METHODS), default="qp"),
        Field(
            "solver",
            optional(string("a solver name")),
            description='QP backend, with method "qp" only (absent: the default).',
        ),
        *collision_fields(
            IK_COLLISION, 'Also keep the links apart, with method "qp" only (default false).'
        ),
    ),
    one_of=("target", "targets"),
)


def default_timeout_ms(body: dict[str, Any]) -> float:
    """Return the budget [ms] of an ``ik`` request without ``timeout_ms``: 5 ms per target."""
    targets = body.get("targets")
    count = len(targets) if isinstance(targets, list) and targets else 1
    return DEFAULT_TIMEOUT_MS * min(count, MAX_TARGETS)


def parse_ik(
    robot: Robot, body: dict[str, Any], obstacles: ObstacleCache | None = None
) -> IkRequest:
    """Check an ``ik`` request (:data:`IK_FIELDS`): exactly one of ``target`` and ``targets``.

    ``obstacles`` holds the obstacle sets read for earlier requests (None: read anew).
    """
    values = IK_FIELDS.read(robot, body, skip=("obstacles",))
    target, targets = values["target"], values["targets"]
    if (target is None) == (targets is None):
        raise InvalidInput("target", 'exactly one of "target" (a pose) and "targets" (a list)')
    method, solver = values["method"], values["solver"]
    if solver is not None and method != "qp":
        raise InvalidInput("solver", f'no solver with method {method!r} (only "qp")', repr(solver))
    collision = collision_request(
        request_obstacles(robot, body, obstacles), values["self_collision"], values["collision"]
    )
    if collision is not None and method != "qp":
        field = "obstacles" if collision.obstacles else "self_collision"
        raise InvalidInput(field, f'no collision avoidance with method {method!r} (only "qp")')
    return IkRequest(
        targets=(target,) if targets is None else targets,
        batch=targets is not None,
        frame=values["frame"],
        seed=values["seed"],
        tolerance=values["tolerance"],
        timeout_ms=request_timeout_ms(body, default_timeout_ms(body)),
        method=method,
        solver=solver,
        collision=collision,
    )
