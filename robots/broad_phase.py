"""A bounding-sphere broad phase: which geometry pairs can lie within a distance.

Each geometry is held in a ball of radius ``R`` about a centre ``c`` and, where
its shape says so, holds a ball of radius ``rho`` about the same centre
(``rho = -inf`` where it does not, a mesh hull). A signed distance only grows
when a body shrinks, so for two geometries ``A_i``, ``A_j``

    |c_i - c_j| - R_i - R_j  <=  d(A_i, A_j)  <=  |c_i - c_j| - rho_i - rho_j,

and for a geometry and an obstacle ``O``, with ``s(c, O)`` the signed distance
from a point to ``O`` (negative inside),

    s(c, O) - R  <=  d(A, O)  <=  s(c, O) - rho.

A pair is handed to the exact computation (coal, MuJoCo) only when its lower
bound is within ``max_distance``, and, when only each link pair's closest
geometries are wanted, within the least upper bound of its link pair (or of
its link and obstacle). The bounds cost a few vectorised numpy operations
per call, where each exact distance costs a call into coal or MuJoCo.

Obstacles are bounded as a box of half extents ``h`` swelled by a ball of
radius ``s`` (``s(c, O) = s(c, box) - s``): exact for a sphere (``h = 0``), a
box (``s = 0``) and a capsule (``h = (0, 0, length / 2)``); a cylinder lies
between its inscribed box (``h = (r / sqrt 2, r / sqrt 2, length / 2)``, for
the upper bound) and its bounding box (``h = (r, r, length / 2)``, for the
lower); a half-space is a cube of :data:`HALF_SPACE_BOX` behind its plane.
The distance from a point to a box is taken to its outside: exact outside
it, 0 inside it. So a lower bound holds only outside: a point inside the
outer box gets none (``-inf``), and the first test compares with
``max(max_distance, 0)``, which every point inside passes. The distance to
the inner box's outside is at least the signed distance to it: an upper
bound everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .obstacles import (
    Box,
    Capsule,
    Cylinder,
    HalfSpace,
    Obstacle,
    Sphere,
    plane_pose,
    pose_matrix,
)

#: Half edge [m] of the cube behind a half-space's plane that stands for it:
#: their distances from a point agree within this of the plane's foot point,
#: and round-off at this size (1e-13 m) is far below :data:`SLACK`.
HALF_SPACE_BOX = 1e3

#: How far past a bound a pair is still measured [m]: more than the exact
#: solvers' tolerance (GJK and EPA stop within about 1e-6 m), so a pair that the
#: exact computation would keep is never left out.
SLACK = 1e-4

#: Up to this many pairs pass on to the exact computation unrefined: refining
#: them against upper bounds (a dozen numpy operations) costs more than the
#: exact calls it would save.
FEW = 8


def squared_limit(limit: np.ndarray) -> np.ndarray:
    """Return ``limit**2`` where ``limit >= 0``, else -1: ``x <= limit`` iff ``x**2 <= that``.

    For ``x >= 0`` (a length); lets a test on squared lengths skip a square root.
    """
    return np.where(limit >= 0.0, np.square(limit), -1.0)


class GeometryBounds:
    """The bounding and inscribed balls of a robot's geometries, and the pairs to bound.

    Attributes:
        radius: ``(G,)`` radius ``R`` of the ball about each geometry's centre
            that holds it [m] (``inf`` where unbounded).
        inner_radius: ``(G,)`` radius ``rho`` of a ball about the centre that
            the geometry holds [m] (``-inf`` where none is known).
        link_of: ``(G,)`` each geometry's link, numbered in order of first appearance.
        link_count: Number of links.
    """

    def __init__(
        self,
        radius: Sequence[float],
        inner_radius: Sequence[float],
        geometry_links: Sequence[str],
        pair_groups: Sequence[Sequence[tuple[int, int]]],
    ) -> None:
        """Precompute the index arrays.

        Args:
            radius: Each geometry's bounding radius [m].
            inner_radius: Each geometry's inscribed radius [m].
            geometry_links: Each geometry's link.
            pair_groups: For each link pair, its geometry pairs ``(i, j)``; the
                pairs are numbered in this order, group after group.
        """
        self.radius = np.array(radius, dtype=float)
        self.inner_radius = np.array(inner_radius, dtype=float)
        links = list(dict.fromkeys(geometry_links))
        self.link_of = np.array([links.index(link) for link in geometry_links], dtype=int)
        self.link_count = len(links)
        pairs = [pair for group in pair_groups for pair in group]
        self._first = np.array([i for i, _ in pairs], dtype=int)
        self._second = np.array([j for _, j in pairs], dtype=int)
        self._radius_sum = self.radius[self._first] + self.radius[self._second]
        self._inner_sum = self.inner_radius[self._first] + self.inner_radius[self._second]
        self._group = np.array([k for k, group in enumerate(pair_groups) for _ in group], dtype=int)
        self._group_count = len(pair_groups)
        self._limit_key = math.nan
        self._limit = np.empty(0)

    def self_candidates(
        self, centres: np.ndarray, max_distance: float, closest_only: bool
    ) -> list[tuple[int, int]]:
        """Return ``(link pair, geometry pair)`` numbers of the pairs to measure, in order.

        Args:
            centres: ``(3, G)`` centres of the geometries' balls, one frame [m].
            max_distance: Pairs farther apart than this are not wanted [m].
            closest_only: Whether only each link pair's closest pair is wanted.
        """
        if self._first.size == 0:
            return []
        if max_distance != self._limit_key:  # a solver's max_distance stays: computed once
            self._limit = squared_limit(max_distance + SLACK + self._radius_sum)
            self._limit_key = max_distance
        gap = centres.take(self._first, axis=1) - centres.take(self._second, axis=1)
        squared = np.einsum("ij,ij->j", gap, gap)
        passing = np.flatnonzero(squared <= self._limit)
        if closest_only and passing.size > FEW:
            between = np.sqrt(squared[passing])
            keep = _below_least(
                between - self._radius_sum[passing],
                between - self._inner_sum[passing],
                self._group[passing],
                self._group_count,
            )
            passing = passing[keep]
        return list(zip(self._group[passing].tolist(), passing.tolist(), strict=True))

    def obstacle_candidates(
        self,
        centres: np.ndarray,
        obstacles: ObstacleBounds,
        max_distance: float,
        closest_only: bool,
    ) -> list[tuple[tuple[int, int], tuple[int, int]]]:
        """Return ``((obstacle, link), (obstacle, geometry))`` of the pairs to measure, in order.

        Args:
            centres: ``(3, G)`` centres of the geometries' balls, in the obstacles' frame [m].
            obstacles: The obstacles' bounds.
            max_distance: Pairs farther apart than this are not wanted [m].
            closest_only: Whether only each link's closest geometry is wanted per obstacle.
        """
        if obstacles.count == 0:
            return []
        obstacle, geometry = obstacles.passing(centres, max_distance)
        if closest_only and obstacle.size > FEW:
            below, above = obstacles.point_bounds(obstacle, geometry)
            keep = _below_least(
                below - self.radius[geometry],
                above - self.inner_radius[geometry],
                obstacle * self.link_count + self.link_of[geometry],
                obstacles.count * self.link_count,
            )
            obstacle, geometry = obstacle[keep], geometry[keep]
        indices, geometries = obstacle.tolist(), geometry.tolist()
        links = self.link_of[geometry].tolist()
        return [((k, link), (k, g)) for k, link, g in zip(indices, links, geometries, strict=True)]


def _below_least(
    lower: np.ndarray, upper: np.ndarray, group: np.ndarray, group_count: int
) -> np.ndarray:
    """Return where ``lower`` is within the least ``upper`` of its group (plus the slack)."""
    least = np.full(group_count, np.inf)
    np.minimum.at(least, group, upper)
    return lower <= least[group] + SLACK


class ObstacleBounds:
    """One call's obstacles, placed in the frame of the centres, as boxes swelled by balls.

    Attributes:
        count: Number of obstacles.
    """

    def __init__(
        self,
        obstacles: Sequence[Obstacle],
        transform_frame_base: np.ndarray,
        geometry_radius: np.ndarray,
    ) -> None:
        """Place the obstacles (given in the base frame) in the frame of ``transform_frame_base``.

        Args:
            obstacles: The obstacles, in the base frame.
            transform_frame_base: 4x4 pose of the base frame in the frame of the centres [m].
            geometry_radius: ``(G,)`` the geometries' bounding radii [m].
        """
        self.count = len(obstacles)
        self._radius = geometry_radius
        rotations, offsets, outer, inner, swells = [], [], [], [], []
        for obstacle in obstacles:
            pose = transform_frame_base @ _box_pose(obstacle)
            box_outer, box_inner, swell = _box_and_ball(obstacle)
            rotations.append(pose[:3, :3].T)
            offsets.append(pose[:3, :3].T @ pose[:3, 3])  # local = R^T c - R^T t
            outer.append(box_outer)
            inner.append(box_inner)
            swells.append(swell)
        self._rotation = np.array(rotations).reshape(-1, 3, 3)
        self._offset = np.array(offsets).reshape(-1, 3, 1)
        self._outer = np.array(outer).reshape(-1, 3, 1)
        self._inner = np.array(inner).reshape(-1, 3)
        self._swell = np.array(swells, dtype=float)
        self._limit_key = math.nan
        self._limit = np.empty((0, geometry_radius.size))
        self._local = np.empty((0, 3, geometry_radius.size))

    def boxes(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]]:
        """Per obstacle ``(R, o, outer, inner, swell)``: a point ``c`` is ``|R c - o|`` in its box.

        ``R`` (3, 3) and ``o`` (3,) take a point into the box's frame, folded into its
        positive octant; ``outer`` and ``inner`` (3,) are the boxes' half extents [m].
        """
        return [
            (
                self._rotation[k],
                self._offset[k, :, 0],
                self._outer[k, :, 0],
                self._inner[k],
                float(self._swell[k]),
            )
            for k in range(self.count)
        ]

    def passing(self, centres: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the (obstacle, geometry) index arrays of the pairs within reach, by obstacle.

        Args:
            centres: ``(3, G)`` centres of the balls of the radii given at construction [m].
            max_distance: Pairs farther apart than this are not wanted [m].
        """
        if max_distance != self._limit_key:  # a solver's max_distance stays: computed once
            # inside a box is 0 from its outside (see the module): compare with 0 at least
            reach = max(max_distance, 0.0) + SLACK + self._radius[None, :]
            self._limit = squared_limit(reach + self._swell[:, None])
            self._limit_key = max_distance
        self._local = np.abs(self._rotation @ centres - self._offset)  # (K, 3, G)
        past = np.maximum(self._local - self._outer, 0.0)
        obstacle, geometry = np.nonzero(np.einsum("kig,kig->kg", past, past) <= self._limit)
        return obstacle, geometry

    def point_bounds(
        self, obstacle: np.ndarray, geometry: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return bounds ``(below, above)`` on ``s(c_g, O_k)`` [m] for pairs of :meth:`passing`.

        Below: to the outer box's outside, swelled, where the point is outside
        the box, else ``-inf``. Above: to the inner box's outside, swelled.
        """
        local = self._local[obstacle, :, geometry]  # (N, 3)
        past = np.maximum(local - self._outer[obstacle, :, 0], 0.0)
        outside = np.sqrt(np.einsum("ni,ni->n", past, past))
        below = np.where(outside > 0.0, outside - self._swell[obstacle], -np.inf)
        past = np.maximum(local - self._inner[obstacle], 0.0)
        above = np.sqrt(np.einsum("ni,ni->n", past, past)) - self._swell[obstacle]
        return below, above


def _box_pose(obstacle: Obstacle) -> np.ndarray:
    """Return the pose of the box of :func:`_box_and_ball` in the base frame [m].

    A half-space's box lies behind its plane, its z along the normal.
    """
    if not isinstance(obstacle, HalfSpace):
        return pose_matrix(obstacle)
    pose = plane_pose(obstacle)
    pose[:3, 3] -= HALF_SPACE_BOX * pose[:3, 2]
    return pose


def _box_and_ball(obstacle: Obstacle) -> tuple[np.ndarray, np.ndarray, float]:
    """Return an obstacle's outer and inner box half extents [m] and its swell [m]."""
    if isinstance(obstacle, HalfSpace):
        cube = np.full(3, HALF_SPACE_BOX)
        return cube, cube, 0.0
    if isinstance(obstacle, Sphere):
        return np.zeros(3), np.zeros(3), obstacle.radius
    if isinstance(obstacle, Box):
        half = np.array(obstacle.size) / 2
        return half, half, 0.0
    if isinstance(obstacle, Capsule):
        segment = np.array([0.0, 0.0, obstacle.length / 2])
        return segment, segment, obstacle.radius
    if isinstance(obstacle, Cylinder):
        r, half_length = obstacle.radius, obstacle.length / 2
        inscribed = r / math.sqrt(2.0)
        return np.array([r, r, half_length]), np.array([inscribed, inscribed, half_length]), 0.0
    raise TypeError(f"not a solid obstacle: {type(obstacle).__name__}")
