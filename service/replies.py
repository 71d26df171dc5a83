"""Reply bodies both ways: the library's results to JSON (worker), JSON to numpy (client).

The worker side (:func:`step_to_json`, :func:`ik_to_json`) writes exactly the
fields of ``docs/protocol.md``; the client side (:class:`StepReply`,
:class:`IkReply`, :class:`JacobianReply`) reads them back into numpy arrays,
``null`` becoming ``inf`` where the protocol says a value may be infinite.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from qpik.robots import PairDistance
from qpik.solvers import CollisionCheck, CollisionReport, IKSolution, StepResult

from .codec import finite_or_none

# -- worker side -----------------------------------------------------------------------------


def step_to_json(result: StepResult) -> dict[str, Any]:
    """Return the ``step`` reply of a :class:`~qpik.solvers.StepResult`.

    The reports are named tuples, unpacked in their fields' order (which
    tests/test_replies_step.py holds to the keys): fewer lookups than by attribute.
    """
    singularity = result.singularity
    body: dict[str, Any] = {
        "velocity": result.velocity.tolist(),
        "q_next": result.q_next.tolist(),
        "status": result.status,
        "solver": result.solver,
        "solve_time_us": result.solve_time_us,
        "active_limits": [
            {"joint": joint, "limit": limit, "side": side, "bound": bound}
            for joint, limit, side, bound in result.active_limits
        ],
        "relaxed_limits": [
            {
                "joint": joint,
                "limit": limit,
                "side": side,
                "requested": requested,
                "applied": applied,
                "amount": amount,
            }
            for joint, limit, side, requested, applied, amount in result.relaxed_limits
        ],
        "outside_limits": list(result.outside_limits),
        "active_rows": [{"limit": limit, "rows": list(rows)} for limit, rows in result.active_rows],
        "tasks": [
            {
                "name": name,
                "kind": kind,
                "priority": priority,
                "error_before": error_before,
                "error_after": error_after,
            }
            for name, kind, priority, error_before, error_after in result.tasks
        ],
        "singularity": {
            "manipulability": singularity.manipulability,
            "condition_number": finite_or_none(singularity.condition_number),
            "sigma_min": singularity.sigma_min,
            "damping": singularity.damping,
        },
        "collision": None if result.collision is None else record_to_json(result.collision),
        "comparison": None,
    }
    comparison = result.comparison
    if comparison is not None:
        pinv = comparison.pinv
        body["comparison"] = {
            "pinv": {
                "velocity": pinv.velocity.tolist(),
                "q_next": pinv.q_next.tolist(),
                "limit_violations": [
                    {
                        "joint": joint,
                        "limit": limit,
                        "side": side,
                        "value": value,
                        "bound": bound,
                        "amount": amount,
                    }
                    for joint, limit, side, value, bound, amount in pinv.limit_violations
                ],
                "task_errors": list(pinv.task_errors),
                "collision": None if pinv.collision is None else record_to_json(pinv.collision),
            },
            "velocity_difference": comparison.velocity_difference,
        }
    return body


def ik_to_json(solution: IKSolution) -> dict[str, Any]:
    """Return one ``ik`` result."""
    return {
        "success": solution.success,
        "q": solution.q.tolist(),
        "iterations": solution.iterations,
        "position_error": solution.position_error,
        "orientation_error": solution.orientation_error,
        "time_ms": solution.time_ms,
        "restarts": solution.restarts,
        "status": solution.status,
        # None when collisions were not asked about; an infinity (no pair within the
        # detection distance) is null too, as JSON has none.
        "min_distance": None
        if solution.min_distance is None
        else finite_or_none(solution.min_distance),
    }


def pair_to_json(pair: PairDistance) -> dict[str, Any]:
    """Return one pair of a ``distances`` reply: the :class:`~qpik.robots.PairDistance` fields."""
    return {
        "a": pair.a,
        "b": pair.b,
        "distance": pair.distance,
        "point_a": pair.point_a.tolist(),
        "point_b": pair.point_b.tolist(),
        "normal": pair.normal.tolist(),
    }


def _value_to_json(value: Any) -> Any:
    if type(value) is PairDistance:
        return pair_to_json(value)
    if type(value) is tuple:
        return [_value_to_json(item) for item in value]
    if type(value) is float:
        return finite_or_none(value)
    return value


def record_to_json(record: CollisionReport | CollisionCheck) -> dict[str, Any]:
    """Return a collision report's fields, by their library names.

    A pair is written as in ``distances``, a tuple as a list, an infinite
    distance as ``null``.
    """
    return {f.name: _value_to_json(getattr(record, f.name)) for f in dataclasses.fields(record)}


def closest(pairs: Sequence[PairDistance]) -> PairDistance | None:
    """The pair of least signed distance (the first of equals), or None when there is none."""
    return min(pairs, key=lambda pair: pair.distance, default=None)


def distances_to_json(pairs: Sequence[PairDistance]) -> dict[str, Any]:
    """Return the ``distances`` reply: the least distance, its pair, and every pair in order.

    ``min_distance`` is ``null`` (infinite) and ``closest_pair`` ``null`` when no pair
    is reported (no obstacle, no self-collision pair, or all beyond ``max_distance``).
    """
    nearest = closest(pairs)
    return {
        "min_distance": None if nearest is None else nearest.distance,
        "closest_pair": None if nearest is None else pair_to_json(nearest),
        "pairs": [pair_to_json(pair) for pair in pairs],
    }


# -- client side -----------------------------------------------------------------------------


def _inf(value: float | None) -> float:
    return math.inf if value is None else float(value)


_Reply = TypeVar("_Reply")


def _frozen(cls: type[_Reply], fields: dict[str, Any]) -> _Reply:
    """An instance of the frozen dataclass ``cls`` holding ``fields`` (every field, by name).

    What ``cls(**fields)`` returns, made ~5x faster: a frozen dataclass's ``__init__``
    sets each field through ``object.__setattr__``, on the client's hot path once per
    reply (once per target of an ``ik`` batch).
    """
    reply = object.__new__(cls)
    reply.__dict__.update(fields)
    return reply


@dataclass(frozen=True)
class JacobianReply:
    """A ``jacobian`` reply.

    Attributes:
        jacobian: 6 x dof, rows linear [m/s] then angular [rad/s] per joint rate.
        singular_values: Descending.
        rank: Numerical rank.
        manipulability: Product of the singular values.
        condition_number: ``sigma_max / sigma_min`` (``inf`` at a singularity).
    """

    jacobian: np.ndarray
    singular_values: np.ndarray
    rank: int
    manipulability: float
    condition_number: float

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> JacobianReply:
        """Read a ``jacobian`` reply body."""
        return cls(
            jacobian=np.array(body["jacobian"], dtype=float),
            singular_values=np.array(body["singular_values"], dtype=float),
            rank=int(body["rank"]),
            manipulability=float(body["manipulability"]),
            condition_number=_inf(body["condition_number"]),
        )


def pair_from_json(body: dict[str, Any]) -> PairDistance:
    """Read one pair of a ``distances`` reply into a :class:`~qpik.robots.PairDistance`."""
    return PairDistance(
        a=body["a"],
        b=body["b"],
        distance=float(body["distance"]),
        point_a=np.array(body["point_a"], dtype=float),
        point_b=np.array(body["point_b"], dtype=float),
        normal=np.array(body["normal"], dtype=float),
    )


#: How a collision report's field reads back, by the annotation of its library field.
_FIELD_READERS: dict[str, Callable[[Any], Any]] = {
    "float": _inf,
    "PairDistance | None": lambda value: None if value is None else pair_from_json(value),
    "tuple[PairDistance, ...]": lambda value: tuple(pair_from_json(pair) for pair in value),
    "tuple[int, ...]": lambda value: tuple(int(index) for index in value),
}

_Record = TypeVar("_Record", CollisionReport, CollisionCheck)


def record_from_json(cls: type[_Record], body: dict[str, Any] | None) -> _Record | None:
    """Read a collision report of a ``step`` reply into the library's ``cls`` (None: null)."""
    if body is None:
        return None
    return cls(
        **{f.name: _FIELD_READERS[str(f.type)](body[f.name]) for f in dataclasses.fields(cls)}
    )


@dataclass(frozen=True)
class PinvReply:
    """The pseudo-inverse answer of a ``step`` reply's comparison.

    Attributes:
        velocity: Joint velocity [rad/s].
        q_next: ``q + velocity dt``.
        limit_violations: ``{"joint", "limit", "side", "value", "bound", "amount"}`` each.
        task_errors: Per task, the predicted error after the step.
        collision: Where the answer takes the bodies (distances at its ``q_next``
            and the pairs it makes overlap), or None without a collision limit.
    """

    velocity: np.ndarray
    q_next: np.ndarray
    limit_violations: tuple[dict[str, Any], ...]
    task_errors: np.ndarray
    collision: CollisionCheck | None


@dataclass(frozen=True)
class StepReply:
    """A ``step`` reply, arrays as numpy arrays.

    Attributes:
        velocity: Joint velocity [rad/s or m/s].
        q_next: ``q + velocity dt``.
        status: ``"ok"`` or ``"recovered"``.
        solver: QP backend that solved it.
        solve_time_us: Backend time [us].
        active_limits: ``{"joint", "limit", "side", "bound"}`` each.
        relaxed_limits: ``{"joint", "limit", "side", "requested", "applied", "amount"}`` each.
        outside_limits: Joints that started outside their position range.
        active_rows: ``{"limit", "rows"}`` per row limit (frame velocity, collision)
            whose rows the answer touches, ``rows`` indices among that limit's own.
        tasks: ``{"name", "kind", "priority", "error_before", "error_after"}`` per task.
        manipulability, condition_number, sigma_min, damping: The singularity report
            (``condition_number`` is ``inf`` at a singularity).
        collision: What the collision limit did (distances at ``q_next``, the pairs
            that gave rows and those the answer touches), or None without one.
        pinv: The pseudo-inverse answer, or None when ``compare`` was false.
        velocity_difference: ``||v_qp - v_pinv||`` [rad/s], or None.
    """

    velocity: np.ndarray
    q_next: np.ndarray
    status: str
    solver: str
    solve_time_us: float
    active_limits: tuple[dict[str, Any], ...]
    relaxed_limits: tuple[dict[str, Any], ...]
    outside_limits: tuple[str, ...]
    active_rows: tuple[dict[str, Any], ...]
    tasks: tuple[dict[str, Any], ...]
    manipulability: float
    condition_number: float
    sigma_min: float
    damping: float
    collision: CollisionReport | None
    pinv: PinvReply | None
    velocity_difference: float | None

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> StepReply:
        """Read a ``step`` reply body."""
        singularity = body["singularity"]
        comparison = body.get("comparison")
        pinv = None
        if comparison is not None:
            answer = comparison["pinv"]
            pinv = _frozen(
                PinvReply,
                {
                    "velocity": np.array(answer["velocity"], dtype=float),
                    "q_next": np.array(answer["q_next"], dtype=float),
                    "limit_violations": tuple(answer["limit_violations"]),
                    "task_errors": np.array(answer["task_errors"], dtype=float),
                    "collision": record_from_json(CollisionCheck, answer["collision"]),
                },
            )
        return _frozen(
            cls,
            dict(
                velocity=np.array(body["velocity"], dtype=float),
                q_next=np.array(body["q_next"], dtype=float),
                status=body["status"],
                solver=body["solver"],
                solve_time_us=float(body["solve_time_us"]),
                active_limits=tuple(body["active_limits"]),
                relaxed_limits=tuple(body["relaxed_limits"]),
                outside_limits=tuple(body["outside_limits"]),
                active_rows=tuple(body["active_rows"]),
                tasks=tuple(body["tasks"]),
                manipulability=float(singularity["manipulability"]),
                condition_number=_inf(singularity["condition_number"]),
                sigma_min=float(singularity["sigma_min"]),
                damping=float(singularity["damping"]),
                collision=record_from_json(CollisionReport, body["collision"]),
                pinv=pinv,
                velocity_difference=None
                if comparison is None
                else float(comparison["velocity_difference"]),
            ),
        )


@dataclass(frozen=True)
class IkReply:
    """One ``ik`` result.

    Attributes:
        success: Whether the position error, and for a pose target the orientation
            error, are within the request's tolerances.
        q: The configuration found (the best iterate when unsuccessful) [rad or m].
        iterations: Iterations over all attempts.
        position_error: [m].
        orientation_error: [rad]; for a position target, against the base frame's
            axes, for information only.
        time_ms: Worker time spent on this target [ms].
        restarts: Random restarts used.
        status: Why the solver stopped (``"converged"``, ``"timeout"``, ``"collision"``, ...).
        min_distance: The smallest distance between the bodies at ``q`` [m] when
            collisions were asked about; None otherwise, and when no pair is within
            0.1 m (the collision limit's detection distance).
    """

    success: bool
    q: np.ndarray
    iterations: int
    position_error: float
    orientation_error: float
    time_ms: float
    restarts: int
    status: str
    min_distance: float | None = None

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> IkReply:
        """Read one ``ik`` result."""
        return _frozen(
            cls,
            dict(
                success=bool(body["success"]),
                q=np.array(body["q"], dtype=float),
                iterations=int(body["iterations"]),
                position_error=float(body["position_error"]),
                orientation_error=float(body["orientation_error"]),
                time_ms=float(body["time_ms"]),
                restarts=int(body["restarts"]),
                status=body["status"],
                min_distance=None if body["min_distance"] is None else float(body["min_distance"]),
            ),
        )


@dataclass(frozen=True)
class DistancesReply:
    """A ``distances`` reply.

    Attributes:
        min_distance: The least signed distance [m] (``inf`` when no pair is reported).
        closest_pair: The pair at ``min_distance``, or None.
        pairs: Every pair reported, in the library's order (self-collision pairs,
            then each link against each obstacle), as :meth:`Robot.distances
            <qpik.robots.Robot.distances>` returns them.
    """

    min_distance: float
    closest_pair: PairDistance | None
    pairs: tuple[PairDistance, ...]

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> DistancesReply:
        """Read a ``distances`` reply body."""
        nearest = body["closest_pair"]
        return cls(
            min_distance=_inf(body["min_distance"]),
            closest_pair=None if nearest is None else pair_from_json(nearest),
            pairs=tuple(pair_from_json(pair) for pair in body["pairs"]),
        )
