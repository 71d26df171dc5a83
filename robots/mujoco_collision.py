"""Signed distances on a MuJoCo model's colliding geoms, through ``mujoco.mj_geomDistance``.

A geom collides when its ``contype`` or ``conaffinity`` is non-zero; its link
is its body. Self-collision pairs are those of
:mod:`~qpik.robots.collision_pairs`, a body's weld standing for the joint
that moves a link: bodies not welded together, whose welds are not parent
and child, that no ``<exclude>`` names; of their geom pairs, those that
pass MuJoCo's ``contype``/``conaffinity`` filter. Obstacles become mocap
geoms of a copy of the model, compiled once per set of obstacle shapes, that
serves distances only (it is never stepped); their poses are set per call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import mujoco
import numpy as np

from .collision_pairs import self_collision_pairs
from .errors import ModelError
from .obstacles import (
    Box,
    Capsule,
    Cylinder,
    HalfSpace,
    Obstacle,
    Sphere,
    obstacle_label,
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
    mocaps: list[int]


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


def geom_pose_base(obstacle: Obstacle) -> np.ndarray:
    """Return the pose [m] of the obstacle's geom in the base frame.

    A MuJoCo plane's solid side is its frame's ``z <= 0``: a half-space's
    plane frame has its origin at ``offset * normal`` and its z along ``normal``.
    """
    if not isinstance(obstacle, HalfSpace):
        return pose_matrix(obstacle)
    z = np.array(obstacle.normal)
    helper = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = obstacle.offset * z
    return pose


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
        self._scenes: dict[tuple[Shape, ...], _Scene] = {}
        self._fromto = np.zeros(6)

    def _scene(self, shapes: tuple[Shape, ...]) -> _Scene:
        """Return the model with one mocap geom per obstacle shape, compiled once per shapes."""
        if shapes not in self._scenes:
            if self._read_spec is None:
                raise ModelError(
                    f"robot {self.robot!r}: obstacles on the MuJoCo backend need the robot "
                    "loaded from MJCF (load_mjcf) or bundled, whose model can be extended",
                    field="obstacles",
                )
            spec = self._read_spec()
            for index, (kind, size) in enumerate(shapes):
                body = spec.worldbody.add_body(name=f"{OBSTACLE_PREFIX}{index}", mocap=True)
                # conaffinity so that a compiler's discardvisual keeps it; the scene
                # only measures distances, it is never stepped, so it makes no contact
                body.add_geom(
                    name=f"{OBSTACLE_PREFIX}{index}",
                    type=mujoco.mjtGeom(kind),
                    size=list(size),
                    contype=0,
                    conaffinity=1,
                )
            model = spec.compile()
            names = [f"{OBSTACLE_PREFIX}{index}" for index in range(len(shapes))]
            scene = _Scene(
                model,
                mujoco.MjData(model),
                [int(model.geom(name).id) for name in names],
                [int(model.body_mocapid[model.body(name).id]) for name in names],
            )
            self._scenes = {shapes: scene}  # only the last set
        return self._scenes[shapes]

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
            scene = self._scene(tuple(mujoco_shape(o) for o in obstacles))
            model, data, obstacle_geoms = scene.model, scene.data, scene.geoms
            data.qpos[:] = qpos
            for mocap, obstacle in zip(scene.mocaps, obstacles, strict=True):
                pose = self._transform_world_base @ geom_pose_base(obstacle)
                data.mocap_pos[mocap] = pose[:3, 3]
                mujoco.mju_mat2Quat(data.mocap_quat[mocap], pose[:3, :3].flatten())
            mujoco.mj_kinematics(model, data)
        # mj_geomDistance returns the cut-off itself for a pair beyond it: a cut-off
        # past max_distance keeps such pairs out of the "<= max_distance" test
        cutoff = max_distance + CUTOFF_MARGIN if np.isfinite(max_distance) else FAR
        found: list[PairDistance] = []
        if self_collision:
            for a, b, geom_pairs in self.pairs:
                if per_geometry:
                    for g1, g2 in geom_pairs:
                        result = self._distance(model, data, g1, g2, cutoff)
                        if result[0] <= max_distance:
                            found.append(self._pair(a, b, result))
                    continue
                best = min(
                    (self._distance(model, data, g1, g2, cutoff) for g1, g2 in geom_pairs),
                    key=lambda result: result[0],
                )
                if best[0] <= max_distance:
                    found.append(self._pair(a, b, best))
        for k, (obstacle, obstacle_geom) in enumerate(zip(obstacles, obstacle_geoms, strict=True)):
            label = obstacle_label(obstacle, k)
            best_by_link: dict[str, tuple[float, np.ndarray]] = {}
            for g, link in zip(self.geoms, self.links, strict=True):
                result = self._distance(model, data, g, obstacle_geom, cutoff)
                if result[0] > max_distance:
                    continue
                if per_geometry:
                    found.append(self._pair(link, label, result))
                    continue
                held = best_by_link.get(link)
                if held is None or result[0] < held[0]:
                    best_by_link[link] = result
            found.extend(self._pair(link, label, r) for link, r in best_by_link.items())
        return found

    def _distance(
        self, model: mujoco.MjModel, data: mujoco.MjData, g1: int, g2: int, cutoff: float
    ) -> tuple[float, np.ndarray]:
        distance = mujoco.mj_geomDistance(model, data, g1, g2, cutoff, self._fromto)
        return float(distance), self._fromto.copy()

    def _pair(self, a: str, b: str, result: tuple[float, np.ndarray]) -> PairDistance:
        """Return ``mj_geomDistance``'s answer (world) as a pair distance in the base frame.

        The normal is ``(point_b - point_a) / distance``: from ``a`` to ``b``
        apart, and still the direction that separates them when they overlap.
        """
        distance, fromto = result
        R, t = self._transform_base_world[:3, :3], self._transform_base_world[:3, 3]
        point_a, point_b = R @ fromto[:3] + t, R @ fromto[3:] + t
        gap = point_b - point_a
        norm = np.linalg.norm(gap)
        normal = gap / norm * np.sign(distance) if norm > 0.0 and distance != 0.0 else gap
        return PairDistance(a, b, distance, point_a, point_b, normal)
