"""Signed distances on a MuJoCo model's colliding geoms, through ``mujoco.mj_geomDistance``.

A geom collides when its ``contype`` or ``conaffinity`` is non-zero; its link
is its body. Self-collision pairs are the pairs of bodies that are not
adjacent (welded together, or one's weld the parent of the other's), whose
geoms pass MuJoCo's ``contype``/``conaffinity`` filter and that no
``<exclude>`` names. Obstacles become mocap geoms of a copy of the model
(``contype = conaffinity = 0``, so they change no contact), compiled once
per set of obstacle shapes; their poses are set per call.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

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

#: The part of an obstacle that fixes its compiled geom: type and size.
Shape = tuple[int, tuple[float, ...]]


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


def _adjacent(model: mujoco.MjModel, body_a: int, body_b: int) -> bool:
    """Whether two bodies are welded together or one's weld is the parent of the other's."""
    weld_a, weld_b = int(model.body_weldid[body_a]), int(model.body_weldid[body_b])
    parent_a = int(model.body_weldid[model.body_parentid[weld_a]])
    parent_b = int(model.body_weldid[model.body_parentid[weld_b]])
    return weld_a == weld_b or parent_a == weld_b or parent_b == weld_a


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
        excluded = set(int(s) for s in model.exclude_signature)
        bodies: dict[str, int] = {}
        for g, link in zip(self.geoms, self.links, strict=True):
            bodies.setdefault(link, int(model.geom_bodyid[g]))
        self.pairs: list[tuple[str, str, list[tuple[int, int]]]] = []
        names = list(bodies)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                body_a, body_b = bodies[a], bodies[b]
                low, high = sorted((body_a, body_b))
                if _adjacent(model, body_a, body_b) or (low << 16) + high in excluded:
                    continue
                geom_pairs = [
                    (g1, g2)
                    for g1, l1 in zip(self.geoms, self.links, strict=True)
                    if l1 == a
                    for g2, l2 in zip(self.geoms, self.links, strict=True)
                    if l2 == b and _collides(model, g1, g2)
                ]
                if geom_pairs:
                    self.pairs.append((a, b, geom_pairs))
        self._scenes: dict[tuple[Shape, ...], tuple[mujoco.MjModel, mujoco.MjData]] = {}
        self._fromto = np.zeros(6)

    def _scene(self, shapes: tuple[Shape, ...]) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Return the model with one mocap geom per obstacle shape, compiled once per shapes."""
        if shapes not in self._scenes:
            if self._read_spec is None:
                raise ModelError(
                    f"robot {self.robot!r}: obstacles on the MuJoCo backend need the robot "
                    "loaded from MJCF (load_mjcf), whose model can be extended",
                    field="obstacles",
                )
            spec = self._read_spec()
            for index, (kind, size) in enumerate(shapes):
                body = spec.worldbody.add_body(name=f"qpik_obstacle_{index}", mocap=True)
                body.add_geom(type=mujoco.mjtGeom(kind), size=list(size), contype=0, conaffinity=0)
            scene = spec.compile()
            self._scenes = {shapes: (scene, mujoco.MjData(scene))}  # only the last set
        return self._scenes[shapes]

    def distances(
        self,
        qpos: np.ndarray,
        data: mujoco.MjData,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        max_distance: float,
    ) -> list[PairDistance]:
        """Return the pair distances for the full ``qpos`` [rad or m], ``data`` at it."""
        model = self.model
        if obstacles:
            model, data = self._scene(tuple(mujoco_shape(o) for o in obstacles))
            data.qpos[:] = qpos
            first = model.nmocap - len(obstacles)
            for k, obstacle in enumerate(obstacles):
                pose = self._transform_world_base @ geom_pose_base(obstacle)
                data.mocap_pos[first + k] = pose[:3, 3]
                mujoco.mju_mat2Quat(data.mocap_quat[first + k], pose[:3, :3].flatten())
            mujoco.mj_kinematics(model, data)
        cutoff = max_distance if np.isfinite(max_distance) else FAR
        found: list[PairDistance] = []
        if self_collision:
            for a, b, geom_pairs in self.pairs:
                best = min((self._distance(model, data, g1, g2, cutoff) for g1, g2 in geom_pairs))
                if best[0] <= max_distance:
                    found.append(self._pair(a, b, best))
        first_geom = model.ngeom - len(obstacles)
        for k, obstacle in enumerate(obstacles):
            label = obstacle_label(obstacle, k)
            best_by_link: dict[str, tuple[float, np.ndarray]] = {}
            for g, link in zip(self.geoms, self.links, strict=True):
                result = self._distance(model, data, g, first_geom + k, cutoff)
                held = best_by_link.get(link)
                if result[0] <= max_distance and (held is None or result[0] < held[0]):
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
