r"""Collision avoidance: a velocity damper per pair of bodies closer than a detection distance.

For a pair at signed distance ``d`` with witness points ``p_a`` (on a link)
and ``p_b`` (on a link or an obstacle) and unit normal ``n`` from ``a`` to
``b``, the distance changes at the rate ``d' = n^T (v_b - v_a)``, the
points' linear velocities ``v = J_p\,\dot q``. The damper of Faverjon and
Tournassoud lets the gap close by at most the fraction ``gain`` of what is
left above ``d_min`` in one step of joint displacement ``dq``:

.. math:: n^T (J_{p_b} - J_{p_a})\, dq \ge -\,\mathrm{gain}\,(d - d_{min})

and, for a pair already below ``d_min``, it must separate: by the same
fraction of its deficit, but by at most ``recovery_speed * dt`` in one step.
As a row ``g^T dq <= h``:

.. math:: g = (J_{p_a} - J_{p_b})^T n,\qquad
   h = \max\big(\mathrm{gain}\,(d - d_{min}),\ -v_{rec}\,dt\big).

The rows are exact to first order only. A task that presses a link against
an obstacle finds the motions the linear rows allow and that close the gap at
second order (a capsule rolling on a table): with ``h = 0`` below ``d_min`` such
a pair creeps closer a few hundredths of a millimetre every step, without end;
with the recovery term it settles within about that much of ``d_min``. When
the recovery asks more than the other limits allow (a start deep in
collision, a joint at its limit), the step is solved again with those pairs
only held (``h = 0``), which ``dq = 0`` satisfies.

A point ``p`` on a link whose frame origin ``o`` has the world-aligned
Jacobian ``[J_v; J_\omega]`` moves at ``v_p = J_v\,\dot q + \omega \times (p - o)``,
so ``n^T J_p = n^T J_v + ((p - o) \times n)^T J_\omega``: one 6-vector
``[n; (p - o) \times n]`` times the link's Jacobian. An obstacle does not move
(``J_{p_b} = 0``). Under ``dq = 0`` every row holds (``h >= 0``), so the rows never
make a step infeasible on their own once held. See docs/formulation.md, Collision avoidance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from qpik.robots import PairDistance, Robot
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.robots.obstacles import obstacle_label
from qpik.robots.robot import check_obstacles

from ..checks import as_scalar
from .limit import Constraint, RowLimit

if TYPE_CHECKING:
    from ..kinematics import Kinematics

#: Defaults of :class:`CollisionLimit` (mink's gain and minimum distance; a
#: detection distance that sees an obstacle a few steps ahead at arm speeds).
MINIMUM_DISTANCE = 0.005
DETECTION_DISTANCE = 0.1
GAIN = 0.85

#: A row whose gradient is shorter than this moves the pair by less than a
#: nanometre per radian: no joint can move the pair, and it is dropped [m/rad].
STILL_ROW = 1e-9

#: Fastest separation asked of a pair below the minimum distance [m/s].
RECOVERY_SPEED = 0.05

#: How far below ``min(d, d_min)`` a step may take a pair before it is shortened
#: (:meth:`CollisionLimit.verify`), and how many times it is halved before the
#: arm is held still [m].
VERIFY_SLACK = 1e-4
VERIFY_HALVINGS = 3

#: A step whose rows all predict their pair this far above ``d_min`` is not
#: checked: four times the largest first-order miss measured in a step (1.2 mm,
#: a UR5 convex hull's face tilting on a table) [m].
VERIFY_MARGIN = 0.005


class CollisionRows:
    """The damper rows of one step and the pair each row stands for.

    Attributes:
        limit: The limit that made them.
        pairs: One per row, the geometry pair at the step's ``q`` (base frame).
        constraint: The rows ``G dq <= h`` (``Constraint()`` when no pair is near).
    """

    __slots__ = ("_make", "_pairs", "constraint", "limit")

    def __init__(
        self, limit: CollisionLimit, pairs: tuple[PairDistance, ...], constraint: Constraint
    ) -> None:
        self.limit = limit
        self._pairs: tuple[PairDistance, ...] | None = pairs
        self._make: Callable[[], tuple[PairDistance, ...]] | None = None
        self.constraint = constraint

    @classmethod
    def _made_later(
        cls,
        limit: CollisionLimit,
        make: Callable[[], tuple[PairDistance, ...]],
        constraint: Constraint,
    ) -> CollisionRows:
        """The rows whose pairs ``make()`` builds when first read.

        The compiled step's pairs come as arrays: a control loop that reads no
        report saves building a :class:`PairDistance` per row (about 5 us each).
        """
        rows = cls(limit, (), constraint)
        rows._pairs, rows._make = None, make
        return rows

    @property
    def pairs(self) -> tuple[PairDistance, ...]:
        """One per row, the geometry pair at the step's ``q`` (base frame)."""
        if self._pairs is None:
            assert self._make is not None
            self._pairs, self._make = self._make(), None
        return self._pairs

    def __repr__(self) -> str:
        return f"CollisionRows(limit={self.limit!r}, pairs={self.pairs!r})"


@dataclass(frozen=True)
class CollisionCheck:
    """The bodies' distances at one configuration, within the detection distance.

    Attributes:
        min_distance: The smallest signed distance [m]; ``inf`` when no pair is
            within the limit's detection distance.
        closest_pair: The pair at ``min_distance`` (None when none is near).
        penetrating: The pairs that overlap (negative distance), closest first.
    """

    min_distance: float
    closest_pair: PairDistance | None
    penetrating: tuple[PairDistance, ...]


@dataclass(frozen=True)
class CollisionReport:
    """What the collision limit did in one step.

    Attributes:
        min_distance: The smallest signed distance at ``q_next`` [m]; ``inf``
            when no pair is within the detection distance there.
        closest_pair: The pair at ``min_distance`` (None when none is near).
        penetrating: The pairs that overlap at ``q_next``, closest first.
        active_pairs: The geometry pairs within the detection distance at ``q``,
            one per row of the QP.
        binding: Indices into ``active_pairs`` of the rows the answer touches:
            the pairs whose approach the limit held back.
        step_scale: The fraction of the QP's answer the step took: 1, unless the
            true distances shortened it (see :meth:`CollisionLimit.verify`).
    """

    min_distance: float
    closest_pair: PairDistance | None
    penetrating: tuple[PairDistance, ...]
    active_pairs: tuple[PairDistance, ...]
    binding: tuple[int, ...]
    step_scale: float


class CollisionLimit(RowLimit):
    """Keep links apart from each other and from obstacles by ``minimum_distance``.

    One row per geometry pair closer than ``detection_distance`` (see the module
    docstring): ``n^T (J_b - J_a) dq >= -gain (d - d_min)``, and ``>= 0`` for a
    pair already at or below ``d_min``. Pairs come from
    :meth:`Robot.distances <qpik.robots.Robot.distances>`: every pair of links
    that are not adjacent, less the SRDF's disabled pairs (``self_collision``),
    and every link against every obstacle.

    Args:
        robot: The robot (it needs collision geometry).
        obstacles: Obstacles in the base frame (:mod:`qpik.robots.obstacles`).
        self_collision: Whether link-link pairs get rows.
        minimum_distance: The gap to keep [m]; negative allows that much overlap.
        detection_distance: Pairs farther apart than this add no row [m],
            ``> minimum_distance``.
        gain: Fraction of the gap above ``minimum_distance`` that one step may
            close, in ``(0, 1]``.
        recovery_speed: Fastest separation asked of a pair below
            ``minimum_distance`` [m/s], ``>= 0`` (0: such pairs are only held).

    Raises:
        InvalidInput: A malformed argument (the field is named).
        ModelError: The robot has no collision geometry (or a mesh file is
            missing, named in the message).
    """

    name = "collision"

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Any] = (),
        self_collision: bool = True,
        minimum_distance: Any = MINIMUM_DISTANCE,
        detection_distance: Any = DETECTION_DISTANCE,
        gain: Any = GAIN,
        recovery_speed: Any = RECOVERY_SPEED,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInput("robot", "a qpik.robots.Robot", type(robot).__name__)
        super().__init__(robot.dof)
        self.robot = robot
        self.obstacles = check_obstacles(obstacles)
        if not isinstance(self_collision, (bool, np.bool_)):
            raise InvalidInput("self_collision", "a bool", type(self_collision).__name__)
        self.self_collision = bool(self_collision)
        self.minimum_distance = as_scalar(minimum_distance, "minimum_distance")
        self.detection_distance = as_scalar(
            detection_distance,
            "detection_distance",
            minimum=self.minimum_distance,
            strict_minimum=True,
        )
        self.gain = as_scalar(gain, "gain", minimum=0.0, maximum=1.0, strict_minimum=True)
        self.recovery_speed = as_scalar(recovery_speed, "recovery_speed", minimum=0.0)
        self._obstacle_labels = frozenset(
            obstacle_label(obstacle, index) for index, obstacle in enumerate(self.obstacles)
        )
        for index, obstacle in enumerate(self.obstacles):
            if obstacle.name is not None and _is_frame(robot, obstacle.name):
                raise InvalidInput(
                    f"obstacles[{index}].name",
                    "a name that no frame of the robot has",
                    obstacle.name,
                )
        # Build the geometry now, so a robot without any fails here, not in a step.
        robot.unchecked_distances(robot.middle(), self.obstacles, self.self_collision, 0.0)

    def __repr__(self) -> str:
        return (
            f"CollisionLimit(obstacles={len(self.obstacles)}, "
            f"self_collision={self.self_collision}, minimum_distance={self.minimum_distance}, "
            f"detection_distance={self.detection_distance}, gain={self.gain})"
        )

    def compute_constraint(
        self, kinematics: Kinematics, dt: float, velocity_previous: np.ndarray | None
    ) -> Constraint:
        """Return one damper row per geometry pair within the detection distance [m]."""
        return self.compute_rows(kinematics, dt).constraint

    @property
    def obstacle_labels(self) -> frozenset[str]:
        """Each obstacle's name (``obstacles[i]`` if unnamed): a pair's ``b`` that is no link."""
        return self._obstacle_labels

    def pairs_near(self, q: np.ndarray) -> tuple[PairDistance, ...]:
        """The geometry pairs within the detection distance at ``q``: the rows' pairs."""
        return tuple(
            self.robot.unchecked_distances(
                q, self.obstacles, self.self_collision, self.detection_distance, per_geometry=True
            )
        )

    def compute_rows(self, kinematics: Kinematics, dt: float) -> CollisionRows:
        """Return the rows and, per row, its pair (see the module docstring)."""
        pairs = self.pairs_near(kinematics.q)
        if not pairs:
            return CollisionRows(self, (), Constraint())
        G, h = self.damper_rows(kinematics, pairs, dt)
        # A pair that no joint moves along its normal (a base link on the floor)
        # constrains nothing: its row would only be a degenerate one for the solver.
        moving = np.linalg.norm(G, axis=1) > STILL_ROW
        if not moving.all():
            pairs = tuple(pair for pair, keep in zip(pairs, moving.tolist(), strict=True) if keep)
            if not pairs:
                return CollisionRows(self, (), Constraint())
            G, h = G[moving], h[moving]
        return CollisionRows(self, pairs, Constraint(G, h))

    def damper_rows(
        self, kinematics: Kinematics, pairs: Sequence[PairDistance], dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``G, h``: per pair ``g^T dq <= h``, ``g = (J_a - J_b)^T n`` (module docstring).

        ``n^T J_p = [n; (p - o) x n]^T [J_v; J_w]`` for a point ``p`` on a link
        whose frame origin is ``o`` and world-aligned Jacobian ``J`` (base axes):
        every row's 6-vector at once, times its link's Jacobian in one batched
        product (a numpy call per row costs more than the arithmetic).
        """
        slots: dict[str, int] = {}
        a = [slots.setdefault(pair.a, len(slots)) for pair in pairs]
        labels = self._obstacle_labels
        moving = [row for row, pair in enumerate(pairs) if pair.b not in labels]
        b = [slots.setdefault(pairs[row].b, len(slots)) for row in moving]
        frames = [kinematics.frame(name, field="link") for name in slots]
        origins = np.array([pose[:3, 3] for pose, _ in frames])
        jacobians = np.array([jacobian for _, jacobian in frames])  # (links, 6, n)
        normals = np.array([pair.normal for pair in pairs])
        points_a = np.array([pair.point_a for pair in pairs])
        G = _normal_rates(points_a - origins[a], normals, jacobians[a])
        if moving:
            points_b = np.array([pairs[row].point_b for row in moving])
            G[moving] -= _normal_rates(points_b - origins[b], normals[moving], jacobians[b])
        distances = np.array([pair.distance for pair in pairs])
        h = np.maximum(self.gain * (distances - self.minimum_distance), -self.recovery_speed * dt)
        return G, h

    @staticmethod
    def held(rows: CollisionRows) -> CollisionRows | None:
        """Return ``rows`` with every recovery row only held (``h = 0``); None if none recovers."""
        h = rows.constraint.h
        if h is None or not (h < 0.0).any():
            return None
        return CollisionRows(
            rows.limit, rows.pairs, Constraint(rows.constraint.G, np.maximum(h, 0.0))
        )

    def check(self, q: np.ndarray) -> CollisionCheck:
        """Return the per-link-pair distances at ``q`` within the detection distance."""
        return _summary(
            self.robot.unchecked_distances(
                q, self.obstacles, self.self_collision, self.detection_distance
            )
        )

    def verify(self, rows: CollisionRows, q: np.ndarray, dq: np.ndarray) -> float:
        """Return the largest tried fraction of ``dq`` that the true distances allow.

        The rows are first order: a link pressed onto a flat face can tilt so
        that the row's witness point stays put while another corner dips
        (the distance is the minimum over the features, not smooth). Each link
        pair must end at least at ``min(d, d_min) - VERIFY_SLACK``, ``d`` its
        distance at ``q``: ``dq``, then halved up to ``VERIFY_HALVINGS`` times,
        then no motion, which leaves every distance as it was. One distance
        query, cut off at ``d_min`` (a pair farther apart passes), so the broad
        phase leaves out nearly every pair; none when every row predicts its
        pair ``VERIFY_MARGIN`` clear of ``d_min`` (``d - g^T dq``, exact to first
        order), more than the linearisation has been seen to miss by in a step.
        """
        d_min = self.minimum_distance
        G, h = rows.constraint
        if G is not None and h is not None:
            distances = np.array([pair.distance for pair in rows.pairs])
            if (distances - G @ dq).min() >= d_min + VERIFY_MARGIN:
                return 1.0
        floor: dict[tuple[str, str], float] = {}
        for pair in rows.pairs:
            key = (pair.a, pair.b)
            floor[key] = min(floor.get(key, d_min), pair.distance)
        fallback = d_min - VERIFY_SLACK
        scale = 1.0
        for _ in range(VERIFY_HALVINGS + 1):
            pairs = self.robot.unchecked_distances(
                q + scale * dq, self.obstacles, self.self_collision, d_min
            )
            if all(
                [
                    pair.distance >= floor.get((pair.a, pair.b), d_min) - VERIFY_SLACK
                    or pair.distance >= fallback
                    for pair in pairs
                ]
            ):
                return scale
            scale *= 0.5
        return 0.0

    def report(
        self,
        rows: CollisionRows,
        after: CollisionCheck,
        binding: tuple[int, ...],
        step_scale: float,
    ) -> CollisionReport:
        """Return the step's :class:`CollisionReport` from the distances at ``q_next``."""
        return CollisionReport(
            min_distance=after.min_distance,
            closest_pair=after.closest_pair,
            penetrating=after.penetrating,
            active_pairs=rows.pairs,
            binding=binding,
            step_scale=step_scale,
        )


_NEXT, _AFTER = [1, 2, 0], [2, 0, 1]  # (r x n)_i = r_{i+1} n_{i+2} - r_{i+2} n_{i+1}


def _normal_rates(levers: np.ndarray, normals: np.ndarray, jacobians: np.ndarray) -> np.ndarray:
    """Return per row ``[n; r x n]^T J`` (m, n); levers ``r``, normals (m, 3); ``J`` (m, 6, n)."""
    wrenches = np.empty((normals.shape[0], 6))
    wrenches[:, :3] = normals
    # r x n by its components: np.cross's axis handling costs twice the arithmetic here
    np.subtract(
        levers[:, _NEXT] * normals[:, _AFTER],
        levers[:, _AFTER] * normals[:, _NEXT],
        out=wrenches[:, 3:],
    )
    return np.einsum("ij,ijk->ik", wrenches, jacobians)


def _summary(pairs: Sequence[PairDistance]) -> CollisionCheck:
    """Return the smallest distance, its pair and the overlapping pairs (closest first)."""
    if not pairs:
        return CollisionCheck(math.inf, None, ())
    ordered = sorted(pairs, key=lambda pair: pair.distance)
    penetrating = tuple(pair for pair in ordered if pair.distance < 0.0)
    return CollisionCheck(ordered[0].distance, ordered[0], penetrating)


def _is_frame(robot: Robot, name: str) -> bool:
    try:
        robot.frame_id(name)
    except UnknownFrame:
        return False
    return True
