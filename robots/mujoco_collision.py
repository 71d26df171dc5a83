"""Signed distances on a MuJoCo model's colliding geoms, through ``mujoco.mj_geomDistance``.

A geom collides when its ``contype`` or ``conaffinity`` is non-zero; its link
is its body. Self-collision pairs are those of
:mod:`~qpik.robots.collision_pairs`, a body's weld standing for the joint
that moves a link: bodies not welded together, whose welds are not parent
and child, that no ``<exclude>`` names; of their geom pairs, those that
pass MuJoCo's ``contype``/``conaffinity`` filter. Obstacles become mocap
geoms of a copy of the model that serves distances only (it is never
stepped), compiled once per sequence of obstacle types; their sizes are set
once per set of obstacles, their poses per call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import mujoco
import numpy as np

from .broad_phase import GeometryBounds, ObstacleBounds
from .closest_pairs import closest_per_group
from .collision_pairs import pair_counts, self_collision_pairs
from .collision_shape import CollisionShape
from .errors import ModelError
from .obstacles import (
    Box,
    Capsule,
    Cylinder,
    HalfSpace,
    Obstacle,
    Sphere,
    obstacle_label,
    plane_pose,
    pose_matrix,
)
from .pair_distance import PairDistance

#: ``mj_geomDistance``'s cut-off when the caller gives none [m]: farther than any robot.
FAR = 1e6

#: How far past ``max_distance`` the cut-off lies [m] (any positive value would do).
CUTOFF_MARGIN = 1e-6

#: The part of an obstacle that fixes its compiled geom: type and size.
Shape = tuple[int, tuple[float, ...]]

#: Name of the bodies and geoms of obstacles in the scene model, before their index.
OBSTACLE_PREFIX = "qpik_obstacle_"


class _Scene(NamedTuple):
    """The model with the obstacles' mocap geoms, its data, the geoms' and mocaps' ids."""

    model: mujoco.MjModel
    data: mujoco.MjData
    geoms: list[int]
    mocaps: np.ndarray


def mujoco_shape(obstacle: Obstacle) -> Shape:
    """Return the obstacle's MuJoCo geom type and ``size`` (half lengths, MuJoCo's convention)."""
    if isinstance(obstacle, Sphere):
        return int(mujoco.mjtGeom.mjGEOM_SPHERE), (obstacle.radius, 0.0, 0.0)
    if isinstance(obstacle, Box):
        return int(mujoco.mjtGeom.mjGEOM_BOX), tuple(s / 2 for s in obstacle.size)
    if isinstance(obstacle, Capsule):
        return int(mujoco.mjtGeom.mjGEOM_CAPSULE), (obstacle.radius, obstacle.length / 2, 0.0)
    if isinstance(obstacle, Cylinder):
        return int(mujoco.mjtGeom.mjGEOM_CYLINDER), (obstacle.radius, obstacle.length / 2, 0.0)
    return int(mujoco.mjtGeom.mjGEOM_PLANE), (0.0, 0.0, 1.0)


def obstacle_rbound(kind: int, size: tuple[float, ...]) -> float:
    """Return the radius [m] of the ball about a primitive geom's origin that holds it.

    What MuJoCo's compiler puts in ``geom_rbound``; 0 (MuJoCo's "unbounded") for a plane.
    """
    geom = mujoco.mjtGeom(kind)
    if geom == mujoco.mjtGeom.mjGEOM_SPHERE:
        return size[0]
    if geom == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return size[0] + size[1]
    if geom == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return math.hypot(size[0], size[1])
    if geom == mujoco.mjtGeom.mjGEOM_BOX:
        return math.sqrt(sum(s * s for s in size))
    return 0.0


def geom_pose_base(obstacle: Obstacle) -> np.ndarray:
    """Return the pose [m] of the obstacle's geom in the base frame.

    A MuJoCo plane's solid side is its frame's ``z <= 0``: a half-space's geom
    frame is :func:`~qpik.robots.obstacles.plane_pose`.
    """
    return plane_pose(obstacle) if isinstance(obstacle, HalfSpace) else pose_matrix(obstacle)


def _shape(model: mujoco.MjModel, g: int, link: str) -> CollisionShape:
    """Return a geom as a :class:`CollisionShape`: URDF's sizes, full lengths [m]."""
    size, kind = model.geom_size[g], mujoco.mjtGeom(int(model.geom_type[g]))
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return CollisionShape(link, "sphere", (float(size[0]),))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return CollisionShape(link, "box", tuple(float(2 * s) for s in size))
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return CollisionShape(link, "capsule", (float(size[0]), float(2 * size[1])))
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return CollisionShape(link, "cylinder", (float(size[0]), float(2 * size[1])))
    if kind == mujoco.mjtGeom.mjGEOM_MESH:  # collided as its hull
        return CollisionShape(link, "convex", _mesh_extent(model, int(model.geom_dataid[g])))
    extent = tuple(float(2 * h) for h in model.geom_aabb[g, 3:])
    return CollisionShape(
        link, "convex" if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID else "mesh", extent
    )


def _mesh_extent(model: mujoco.MjModel, mesh: int) -> tuple[float, ...]:
    """Return the full edge lengths [m] of a mesh's bounding box in the frame it was given in.

    MuJoCo moves a mesh's vertices to its inertial frame (``R^T (v - t)``) and
    the geom with them; ``R v + t`` takes them back.
    """
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.mesh_quat[mesh])
    given = model.mesh_vert[start : start + count] @ rotation.reshape(3, 3).T + model.mesh_pos[mesh]
    return tuple(float(e) for e in given.max(axis=0) - given.min(axis=0))


def _bounding_radius(model: mujoco.MjModel, g: int) -> float:
    """Return the radius [m] of a ball about the geom's origin that holds it (``inf``: none)."""
    unbounded = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD)
    kind = mujoco.mjtGeom(int(model.geom_type[g]))
    return math.inf if kind in unbounded else float(model.geom_rbound[g])


def _inscribed_radius(model: mujoco.MjModel, g: int) -> float:
    """Return the radius [m] of a ball about the geom's origin that it holds (``-inf``: none)."""
    size, kind = model.geom_size[g], mujoco.mjtGeom(int(model.geom_type[g]))
    if kind in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE):
        return float(size[0])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return float(min(size[0], size[1]))
    if kind in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return float(min(size))
    return -math.inf


def _collides(model: mujoco.MjModel, g1: int, g2: int) -> bool:
    """MuJoCo's filter: ``(contype1 & conaffinity2) | (contype2 & conaffinity1)``."""
    return bool(
        (model.geom_contype[g1] & model.geom_conaffinity[g2])
        | (model.geom_contype[g2] & model.geom_conaffinity[g1])
    )


def _excluded_pairs(model: mujoco.MjModel) -> frozenset[frozenset[str]]:
    """Return the body pairs of the model's ``<exclude>`` elements, by name."""
    # a signature is (body1 << 16) + body2
    return frozenset(
        frozenset((model.body(int(s) >> 16).name, model.body(int(s) & 0xFFFF).name))
        for s in model.exclude_signature
    )


class MujocoCollision:
    """One MuJoCo robot's workspace for distances.

    Attributes:
        geoms: Ids of the colliding geoms.
        links: Each colliding geom's body name.
        pairs: Each self-collision pair of bodies, with its geom pairs.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        read_spec: Callable[[], mujoco.MjSpec] | None,
        transform_base_world: np.ndarray,
        robot: str,
    ) -> None:
        self.model = model
        self.robot = robot
        self._read_spec = read_spec
        self._transform_base_world = transform_base_world
        self._transform_world_base = np.linalg.inv(transform_base_world)
        self._base_is_world = bool(np.array_equal(transform_base_world, np.eye(4)))
        self.geoms = [
            g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]
        ]
        self.links = [model.body(int(model.geom_bodyid[g])).name for g in self.geoms]
        bodies: dict[str, int] = {}
        for g, link in zip(self.geoms, self.links, strict=True):
            bodies.setdefault(link, int(model.geom_bodyid[g]))
        # a body's weld plays the part of the joint that moves a link (collision_pairs)
        welds = {link: int(model.body_weldid[body]) for link, body in bodies.items()}
        weld_parents = [int(model.body_weldid[p]) for p in model.body_parentid]
        self.pairs: list[tuple[str, str, list[tuple[int, int]]]] = []
        for a, b in self_collision_pairs(welds, weld_parents, _excluded_pairs(model)):
            geom_pairs = [
                (g1, g2)
                for g1, l1 in zip(self.geoms, self.links, strict=True)
                if l1 == a
                for g2, l2 in zip(self.geoms, self.links, strict=True)
                if l2 == b and _collides(model, g1, g2)
            ]
            if geom_pairs:
                self.pairs.append((a, b, geom_pairs))
        self.pair_counts = pair_counts(welds, weld_parents, [(a, b) for a, b, _ in self.pairs])
        self.shapes = [
            _shape(model, g, link) for g, link in zip(self.geoms, self.links, strict=True)
        ]
        self._scenes: dict[tuple[int, ...], _Scene] = {}
        self._fromto = np.zeros(6)
        position = {g: k for k, g in enumerate(self.geoms)}
        self.bounds = GeometryBounds(
            [_bounding_radius(model, g) for g in self.geoms],
            [_inscribed_radius(model, g) for g in self.geoms],
            self.links,
            [[(position[g1], position[g2]) for g1, g2 in pairs] for _, _, pairs in self.pairs],
        )
        self._geom_array = np.array(self.geoms, dtype=int)
        self._pair_geoms = [pair for _, _, pairs in self.pairs for pair in pairs]
        self._bounds_key: tuple[Obstacle, ...] | None = None
        self._place(())

    def _scene(self, kinds: tuple[int, ...]) -> _Scene:
        """Return the model with one mocap geom per obstacle, compiled once per geom types.

        The geoms' sizes are the scene's to set (:meth:`_place`): obstacles that
        change size but not type need no new model, which would compile every
        mesh of the robot again.
        """
        if kinds not in self._scenes:
            if self._read_spec is None:
                raise ModelError(
                    f"robot {self.robot!r}: obstacles on the MuJoCo backend need the robot "
                    "loaded from MJCF (load_mjcf) or bundled, whose model can be extended",
                    field="obstacles",
                )
            spec = self._read_spec()
            for index, kind in enumerate(kinds):
                body = spec.worldbody.add_body(name=f"{OBSTACLE_PREFIX}{index}", mocap=True)
                # conaffinity so that a compiler's discardvisual keeps it; the scene
                # only measures distances, it is never stepped, so it makes no contact
                body.add_geom(
                    name=f"{OBSTACLE_PREFIX}{index}",
                    type=mujoco.mjtGeom(kind),
                    size=[1.0, 1.0, 1.0],
                    contype=0,
                    conaffinity=1,
                )
            model = spec.compile()
            names = [f"{OBSTACLE_PREFIX}{index}" for index in range(len(kinds))]
            scene = _Scene(
                model,
                mujoco.MjData(model),
                [int(model.geom(name).id) for name in names],
                np.array([model.body_mocapid[model.body(name).id] for name in names], dtype=int),
            )
            self._scenes = {kinds: scene}  # only the last set
        return self._scenes[kinds]

    def distances(
        self,
        qpos: np.ndarray,
        data: mujoco.MjData,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        max_distance: float,
        per_geometry: bool = False,
    ) -> list[PairDistance]:
        """Return the pair distances for the full ``qpos`` [rad or m], ``data`` at it.

        Each pair of a link and a link or an obstacle at its closest geoms, or
        with ``per_geometry`` each of its geom pairs within ``max_distance`` [m].
        """
        model = self.model
        obstacle_geoms: list[int] = []
        if obstacles:
            if obstacles != self._bounds_key:  # a new scene: its model, poses and bounds, once
                self._place(obstacles)
            scene = self._placed_scene
            model, data, obstacle_geoms = scene.model, scene.data, scene.geoms
            data.qpos[:] = qpos
            data.mocap_pos[scene.mocaps] = self._mocap_pos
            data.mocap_quat[scene.mocaps] = self._mocap_quat
            mujoco.mj_kinematics(model, data)
        # mj_geomDistance returns the cut-off itself for a pair beyond it: a cut-off
        # past max_distance keeps such pairs out of the "<= max_distance" test
        cutoff = max_distance + CUTOFF_MARGIN if np.isfinite(max_distance) else FAR
        found: list[PairDistance] = []
        centres = data.geom_xpos.take(self._geom_array, axis=0).T
        closest_only = not per_geometry
        if self_collision and self.pairs:
            found.extend(
                self._pair(*self.pairs[group][:2], result)
                for group, result in closest_per_group(
                    self.bounds.self_candidates(centres, max_distance, closest_only),
                    lambda k: self._measure(model, data, *self._pair_geoms[k], cutoff),
                    max_distance,
                    per_geometry,
                )
            )
        if not obstacles:
            return found
        candidates = self.bounds.obstacle_candidates(
            centres, self._obstacle_bounds, max_distance, closest_only
        )
        found.extend(
            self._pair(self.links[g], obstacle_label(obstacles[index], index), result)
            for (index, _), (result, g) in closest_per_group(
                candidates,
                lambda item: self._measure_obstacle(model, data, obstacle_geoms, item, cutoff),
                max_distance,
                per_geometry,
            )
        )
        return found

    def _measure_obstacle(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        obstacle_geoms: list[int],
        item: tuple[int, int],
        cutoff: float,
    ) -> tuple[float, tuple[tuple[float, np.ndarray], int]]:
        """Return the distance [m] and ((distance, fromto), geom) of an (obstacle, geom) pair."""
        index, g = item
        result = self._distance(model, data, self.geoms[g], obstacle_geoms[index], cutoff)
        return result[0], (result, g)

    def _place(self, obstacles: tuple[Obstacle, ...]) -> None:
        """Find the obstacles' scene; compute their mocap poses in MuJoCo's world, their bounds."""
        if obstacles:
            shapes = [mujoco_shape(o) for o in obstacles]
            scene = self._scene(tuple(kind for kind, _ in shapes))
            for geom, (kind, size) in zip(scene.geoms, shapes, strict=True):
                scene.model.geom_size[geom] = size
                scene.model.geom_rbound[geom] = obstacle_rbound(kind, size)
            self._placed_scene = scene
        self._mocap_pos = np.empty((len(obstacles), 3))
        self._mocap_quat = np.empty((len(obstacles), 4))
        for k, obstacle in enumerate(obstacles):
            pose = self._transform_world_base @ geom_pose_base(obstacle)
            self._mocap_pos[k] = pose[:3, 3]
            mujoco.mju_mat2Quat(self._mocap_quat[k], pose[:3, :3].flatten())
        self._obstacle_bounds = ObstacleBounds(
            obstacles, self._transform_world_base, self.bounds.radius
        )
        self._bounds_key = obstacles

    def _measure(
        self, model: mujoco.MjModel, data: mujoco.MjData, g1: int, g2: int, cutoff: float
    ) -> tuple[float, tuple[float, np.ndarray]]:
        """Return the distance [m] and ``(distance, fromto)`` of a geom pair."""
        result = self._distance(model, data, g1, g2, cutoff)
        return result[0], result

    def _distance(
        self, model: mujoco.MjModel, data: mujoco.MjData, g1: int, g2: int, cutoff: float
    ) -> tuple[float, np.ndarray]:
        """Return ``mj_geomDistance``'s distance [m] and a copy of its ``fromto`` (world)."""
        distance = mujoco.mj_geomDistance(model, data, g1, g2, cutoff, self._fromto)
        return float(distance), self._fromto.copy()

    def _pair(self, a: str, b: str, result: tuple[float, np.ndarray]) -> PairDistance:
        """Return ``mj_geomDistance``'s answer (world) as a pair distance in the base frame.

        The normal is ``(point_b - point_a) / distance``: from ``a`` to ``b``
        apart, and still the direction that separates them when they overlap.
        """
        distance, fromto = result  # fromto is this result's own copy
        ends = fromto.reshape(2, 3)
        if not self._base_is_world:  # else the ends are in the base frame: saves 4 us
            ends = ends @ self._transform_base_world[:3, :3].T + self._transform_base_world[:3, 3]
        gap = ends[1] - ends[0]
        norm = math.hypot(*gap.tolist())
        normal = gap * (math.copysign(1.0, distance) / norm) if norm > 0.0 and distance else gap
        return PairDistance(a, b, distance, ends[0], ends[1], normal)
