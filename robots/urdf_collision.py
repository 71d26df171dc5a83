"""A URDF's collision geometry on a Pinocchio model, and signed distances through coal.

The geometry is read from the URDF's ``<collision>`` elements by Pinocchio:
primitives (box, sphere, cylinder, capsule) stay primitives, meshes become
their convex hulls, since coal's distance between convex shapes (GJK/EPA)
is fast and signed, while a triangle soup's is neither. The joints that the
robot locked are locked here too (``pinocchio.buildReducedModel``), so each
geometry hangs on the robot's own joints and its placement follows from the
robot's forward kinematics.

Built once per model (:class:`UrdfCollisionModel`, shared by the robot's
copies); each robot owns its :class:`PinocchioCollision` workspace.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .broad_phase import GeometryBounds, ObstacleBounds
from .closest_pairs import closest_per_group
from .coal_obstacles import CoalObstacles
from .collision_pairs import LinkPair, pair_counts, self_collision_pairs, srdf_disabled_pairs
from .collision_shape import CollisionShape
from .errors import ModelError
from .example_robot_data import package_folder
from .obstacles import Obstacle, obstacle_label
from .pair_distance import PairDistance


@dataclass(frozen=True)
class CollisionSource:
    """Where a robot's collision geometry comes from.

    Attributes:
        urdf: URDF text whose ``<collision>`` elements are the geometry; its
            joints are the robot's (continuous joints already bounded).
        package_dirs: Folders that ``package://NAME/...`` mesh paths resolve in,
            before the installed example-robot-data.
        srdf: Path of an SRDF whose ``<disable_collisions>`` pairs are not
            checked, or None.
    """

    urdf: str
    package_dirs: tuple[str, ...] = ()
    srdf: str | None = None


def mesh_folders(source: CollisionSource) -> list[str]:
    """Return the folders that mesh paths resolve in: the source's, then example-robot-data's."""
    installed = package_folder()
    return [*source.package_dirs, *([str(installed)] if installed is not None else [])]


def resolve_mesh(filename: str, folders: list[str], robot: str) -> str:
    """Return the absolute path of a URDF mesh ``filename``, as Pinocchio resolves it.

    ``package://NAME/PATH`` and relative paths are searched in ``folders`` in
    order; ``file://`` and absolute paths are taken as they are.

    Raises:
        ModelError: No folder holds the file (field ``package_dirs``).
    """
    path = filename.removeprefix("file://")
    if path.startswith("package://"):
        path = path.removeprefix("package://")
    elif os.path.isabs(path):
        if os.path.isfile(path):
            return path
        folders = []
    for folder in folders:
        candidate = os.path.join(folder, path)
        if os.path.isfile(candidate):
            return os.path.abspath(candidate)
    raise ModelError(
        f"collision geometry of robot {robot!r}: mesh {filename!r} not found "
        f"(package_dirs searched: {folders})",
        field="package_dirs",
    )


class LazyCollisionModel:
    """A robot's collision model, built on first use and shared by the robot's copies.

    Loading a robot stays as fast as its kinematics: meshes are read and
    hulls computed only when distances are first asked for.

    Attributes:
        source: What the model is built from.
    """

    def __init__(self, source: CollisionSource) -> None:
        self.source = source
        self._built: UrdfCollisionModel | None = None

    def get(
        self, model: pin.Model, locked_joints: Mapping[str, float], robot: str
    ) -> UrdfCollisionModel:
        """Return the collision model on ``model``'s joints, building it the first time.

        Raises:
            ModelError: See :class:`UrdfCollisionModel`.
        """
        if self._built is None:
            self._built = UrdfCollisionModel(self.source, model, locked_joints, robot)
        return self._built


class UrdfCollisionModel:
    """The collision geometry of one robot model, with the pairs to check.

    Raises (when built):
        ModelError: A mesh file is missing (the message names it), the SRDF
            cannot be read, or the source's joints are not the robot's.

    Attributes:
        geometry_model: Pinocchio's geometry model on the robot's joints.
        geometry_links: The link of each geometry, in geometry order: links in
            :func:`tree_order`, each link's geometries in the URDF's order.
        link_pairs: The link pairs checked for self-collision.
        pair_groups: For each link pair, the indices of its geometry pairs.
        geometry_pairs: The geometry pairs ``(i, j)`` checked for
            self-collision, link pair by link pair.
        centre_joints: ``(G,)`` the joint that moves each geometry.
        centres_in_joint: ``(G, 3)`` each geometry's ball centre in its joint's frame [m].
        bounds: The geometries' balls and pairs, for the broad phase.
        shapes: Each geometry's link, kind and size.
        pair_counts: How the link pairs divide: checked, adjacent, disabled.
        hull_sources: Per geometry, the ``(V, 3)`` mesh vertices its convex hull
            was built from [m], or None for a primitive: what rebuilds the same hull.
    """

    def __init__(
        self,
        source: CollisionSource,
        model: pin.Model,
        locked_joints: Mapping[str, float],
        robot: str,
    ) -> None:
        reduced = _reduced_geometry(source, model, locked_joints, robot)
        # geometries in the order MuJoCo gives a URDF's bodies, so both backends list alike
        rank = tree_order(source.urdf)
        self.geometry_model = pin.GeometryModel()
        self.hull_sources: list[np.ndarray | None] = []
        for geometry in sorted(
            reduced.geometryObjects,
            key=lambda g: rank.get(model.frames[g.parentFrame].name, len(rank)),
        ):
            self.hull_sources.append(_to_convex(geometry))
            self.geometry_model.addGeometryObject(geometry)
        self.geometry_links = tuple(
            model.frames[g.parentFrame].name for g in self.geometry_model.geometryObjects
        )
        link_joints = {
            model.frames[g.parentFrame].name: int(g.parentJoint)
            for g in self.geometry_model.geometryObjects
        }
        disabled = srdf_disabled_pairs(source.srdf) if source.srdf is not None else frozenset()
        self.link_pairs: list[LinkPair] = self_collision_pairs(
            link_joints, list(model.parents), disabled
        )
        self.pair_counts = pair_counts(link_joints, list(model.parents), self.link_pairs)
        self.shapes = [
            _shape(link, g.geometry)
            for link, g in zip(
                self.geometry_links, self.geometry_model.geometryObjects, strict=True
            )
        ]
        self.pair_groups: list[list[int]] = []
        self.geometry_pairs: list[tuple[int, int]] = []
        for a, b in self.link_pairs:
            group = []
            for i, link_i in enumerate(self.geometry_links):
                for j, link_j in enumerate(self.geometry_links):
                    if link_i == a and link_j == b:
                        group.append(len(self.geometry_pairs))
                        self.geometry_pairs.append((i, j))
            self.pair_groups.append(group)
        balls = [_balls(g) for g in self.geometry_model.geometryObjects]
        self.centre_joints = np.array(
            [g.parentJoint for g in self.geometry_model.geometryObjects], dtype=int
        )
        self.centres_in_joint = np.array(
            [
                g.placement.act(centre)
                for g, (centre, _, _) in zip(
                    self.geometry_model.geometryObjects, balls, strict=True
                )
            ]
        ).reshape(-1, 3)
        self.bounds = GeometryBounds(
            [radius for _, radius, _ in balls],
            [inner for _, _, inner in balls],
            self.geometry_links,
            [[self.geometry_pairs[k] for k in group] for group in self.pair_groups],
        )


def tree_order(urdf: str) -> dict[str, int]:
    """Return each link's rank in the URDF's tree, depth first, children in joint order.

    The order in which MuJoCo's URDF compiler creates a URDF's bodies (Pinocchio
    visits children by joint name instead).
    """
    root = ET.fromstring(urdf)
    children: dict[str, list[str]] = {}
    has_parent: set[str] = set()
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            children.setdefault(parent.get("link", ""), []).append(child.get("link", ""))
            has_parent.add(child.get("link", ""))
    roots = [link.get("name", "") for link in root.iter("link")]
    pending = [link for link in roots if link not in has_parent]
    rank: dict[str, int] = {}
    while pending:
        link = pending.pop(0)
        if link not in rank:  # a malformed URDF may loop
            rank[link] = len(rank)
            pending[:0] = children.get(link, [])
    return rank


def _reduced_geometry(
    source: CollisionSource, model: pin.Model, locked_joints: Mapping[str, float], robot: str
) -> pin.GeometryModel:
    """Return the source's collision geometry on ``model``'s joints, the others locked.

    Raises:
        ModelError: A mesh file is missing (the message names it), or the
            source's joints are not the robot's.
    """
    urdf, capsules = split_capsules(source.urdf)
    folders = mesh_folders(source)
    try:
        full = pin.buildModelFromXML(urdf)
        geometry = pin.buildGeomFromUrdfString(full, urdf, pin.COLLISION, package_dirs=folders)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(
            f"collision geometry of robot {robot!r} cannot be built: {exc} "
            f"(package_dirs searched: {folders}); kinematics needs no meshes, "
            "collision does",
            field="package_dirs",
        ) from exc
    for capsule in capsules:
        geometry.addGeometryObject(capsule.geometry_object(full))
    expected = ET.fromstring(source.urdf).iter("collision")
    if geometry.ngeoms != sum(1 for _ in expected):
        raise ModelError(
            f"collision geometry of robot {robot!r}: Pinocchio read {geometry.ngeoms} of the "
            f"URDF's {sum(1 for _ in ET.fromstring(source.urdf).iter('collision'))} "
            "<collision> elements (see urdfdom's message above for the one it refused)",
            field="source",
        )
    chain = set(model.names[1:])
    to_lock = [j for j in range(1, full.njoints) if full.names[j] not in chain]
    q_lock = np.clip(np.zeros(full.nq), full.lowerPositionLimit, full.upperPositionLimit)
    for j in to_lock:
        q_lock[full.joints[j].idx_q] = locked_joints.get(
            full.names[j], q_lock[full.joints[j].idx_q]
        )
    reduced, geometry = pin.buildReducedModel(full, geometry, to_lock, q_lock)
    same = list(reduced.names) == list(model.names) and all(
        a.isApprox(b) for a, b in zip(reduced.jointPlacements, model.jointPlacements, strict=True)
    )
    if not same:
        raise ModelError(
            f"collision geometry of robot {robot!r}: its URDF's joints differ from the robot's",
            field="collision_urdf",
        )
    return geometry


@dataclass(frozen=True)
class _Capsule:
    """A ``<capsule radius length>`` collision element, which urdfdom does not read."""

    link: str
    transform_link_capsule: np.ndarray
    radius: float
    length: float
    index: int

    def geometry_object(self, full: pin.Model) -> pin.GeometryObject:
        """Return the capsule as a geometry object on its link's frame of ``full``."""
        frame_id = full.getFrameId(self.link, pin.FrameType.BODY)
        frame = full.frames[frame_id]
        return pin.GeometryObject(
            f"{self.link}_capsule_{self.index}",
            frame.parentJoint,
            frame_id,
            frame.placement * pin.SE3(self.transform_link_capsule),
            coal.Capsule(self.radius, self.length),
        )


def split_capsules(urdf: str) -> tuple[str, list[_Capsule]]:
    """Return the URDF without its capsule collision elements, and the capsules.

    Capsules are common in URDFs written for collision checking (ROS 2's
    parser reads them); urdfdom drops them with an error, so they are taken
    out here and added to the geometry model directly.
    """
    root = ET.fromstring(urdf)
    capsules: list[_Capsule] = []
    for link in root.iter("link"):
        for collision in link.findall("collision"):
            shape = collision.find("geometry/capsule")
            if shape is None:
                continue
            origin = collision.find("origin")
            xyz = (origin.get("xyz") if origin is not None else None) or "0 0 0"
            rpy = (origin.get("rpy") if origin is not None else None) or "0 0 0"
            transform = np.eye(4)
            transform[:3, :3] = pin.rpy.rpyToMatrix(np.array([float(a) for a in rpy.split()]))
            transform[:3, 3] = [float(x) for x in xyz.split()]
            name = link.get("name", "")
            capsules.append(
                _Capsule(
                    name,
                    transform,
                    float(shape.get("radius", "0")),
                    float(shape.get("length", "0")),
                    len(capsules),
                )
            )
            link.remove(collision)
    if not capsules:
        return urdf, capsules
    return ET.tostring(root, encoding="unicode"), capsules


def _centre_map(joints: np.ndarray, centres_in_joint: np.ndarray, joint_count: int) -> np.ndarray:
    """Return ``M`` such that ``M @ f`` are the ``(3, G)`` world centres, flattened.

    ``f`` is the joints' rotations ``R_j`` (3 rows each), then their
    translations ``t_j`` (one row each), flattened row by row; a geometry's
    centre ``c`` in its joint's frame lies at ``R_j c + t_j``.
    """
    count = len(joints)
    lift = np.zeros((3 * count, 12 * joint_count))
    for g, (j, centre) in enumerate(zip(joints, centres_in_joint, strict=True)):
        for a in range(3):
            row = a * count + g
            lift[row, 9 * j + 3 * a : 9 * j + 3 * a + 3] = centre
            lift[row, 9 * joint_count + 3 * j + a] = 1.0
    return lift


def _shape(link: str, shape: coal.CollisionGeometry) -> CollisionShape:
    """Return a coal shape as a :class:`CollisionShape` (URDF sizes, full lengths) [m]."""
    if isinstance(shape, coal.Sphere):
        return CollisionShape(link, "sphere", (float(shape.radius),))
    if isinstance(shape, coal.Box):
        return CollisionShape(link, "box", tuple(float(2 * h) for h in shape.halfSide))
    if isinstance(shape, coal.Capsule):
        return CollisionShape(link, "capsule", (float(shape.radius), float(2 * shape.halfLength)))
    if isinstance(shape, coal.Cylinder):
        return CollisionShape(link, "cylinder", (float(shape.radius), float(2 * shape.halfLength)))
    if isinstance(shape, coal.ConvexBase):
        points = np.asarray(shape.points())
        return CollisionShape(link, "convex", _extent(points))
    return CollisionShape(link, "mesh", _extent(np.array([np.array(v) for v in shape.vertices()])))


def _extent(points: np.ndarray) -> tuple[float, ...]:
    """Return the full edge lengths [m] of the points' axis-aligned bounding box."""
    return tuple(float(e) for e in points.max(axis=0) - points.min(axis=0))


def _balls(geometry: pin.GeometryObject) -> tuple[np.ndarray, float, float]:
    """Return a geometry's ball centre (its own frame) [m], bounding and inscribed radii [m].

    A primitive's balls are about its centre; a hull's bounding ball is about
    the middle of its vertices' box, and it has no inscribed ball (``-inf``).
    """
    shape = geometry.geometry
    origin = np.zeros(3)
    if isinstance(shape, coal.Sphere):
        return origin, shape.radius, shape.radius
    if isinstance(shape, coal.Capsule):
        return origin, shape.radius + shape.halfLength, shape.radius
    if isinstance(shape, coal.Cylinder):
        return (
            origin,
            math.hypot(shape.radius, shape.halfLength),
            min(shape.radius, shape.halfLength),
        )
    if isinstance(shape, coal.Box):
        half = np.asarray(shape.halfSide)
        return origin, float(np.linalg.norm(half)), float(half.min())
    if isinstance(shape, coal.ConvexBase):
        points = np.asarray(shape.points())
        centre = (points.min(axis=0) + points.max(axis=0)) / 2
        return centre, float(np.linalg.norm(points - centre, axis=1).max()), -math.inf
    shape.computeLocalAABB()
    return np.asarray(shape.aabb_center), float(shape.aabb_radius), -math.inf


def _to_convex(geometry: pin.GeometryObject) -> np.ndarray | None:
    """Replace a mesh by its convex hull (qhull, through coal); primitives are kept.

    Returns the ``(V, 3)`` vertices the hull was built from (None for a primitive):
    :data:`HULL_COMMAND` on the same vertices in the same order builds the same hull.

    The hull is built from the mesh's vertices, so it holds its corners only.
    ``BVHModel.buildConvexRepresentation`` keeps every vertex of the mesh, the
    interior ones too, and coal's hill-climbing support then stops at a local
    maximum: distances came out centimetres too long on the UR5's links.
    """
    shape = geometry.geometry
    if not isinstance(shape, coal.BVHModelBase):
        return None
    source = np.array([np.array(vertex) for vertex in shape.vertices()], dtype=float)
    vertices = coal.StdVec_Vec3s()
    for vertex in source:
        vertices.append(vertex)
    geometry.geometry = coal.Convex.convexHull(vertices, False, HULL_COMMAND)
    return source


#: qhull's options for a mesh's hull: ``Qt``, triangulated output.
HULL_COMMAND = "Qt"


def shape_numbers(
    shape: coal.CollisionGeometry, hull_source: np.ndarray | None = None
) -> tuple[str, np.ndarray] | None:
    """Return a coal shape as ``(kind, numbers)``, what builds the same shape again [m].

    ``sphere`` (radius), ``box`` (half sides), ``capsule`` and ``cylinder`` (radius,
    half length), ``halfspace`` (normal, offset) and ``hull`` (the vertices its hull
    was built from, ``hull_source``); None for any other shape.
    """
    if isinstance(shape, coal.Sphere):
        return "sphere", np.array([shape.radius])
    if isinstance(shape, coal.Box):
        return "box", np.array(shape.halfSide, dtype=float)
    if isinstance(shape, coal.Capsule):
        return "capsule", np.array([shape.radius, shape.halfLength])
    if isinstance(shape, coal.Cylinder):
        return "cylinder", np.array([shape.radius, shape.halfLength])
    if isinstance(shape, coal.Halfspace):
        return "halfspace", np.array([*np.asarray(shape.n, dtype=float), shape.d])
    if isinstance(shape, coal.ConvexBase) and hull_source is not None:
        return "hull", hull_source
    return None


class PinocchioCollision:
    """One robot's workspace for distances: geometry placements and cached obstacles.

    Each call bounds every pair first (:mod:`~qpik.robots.broad_phase`: one
    ball per geometry, a few numpy operations) and calls coal only on the
    pairs whose bounds allow them within ``max_distance`` (and, for the
    closest pair of each link pair, below the least upper bound of its link
    pair): on the panda in a tabletop scene most of its 252 self-collision and
    195 obstacle geometry pairs are never handed to coal.

    Attributes:
        model: The shared collision model.
        data: This robot's ``pinocchio.GeometryData`` (placements).
        obstacles: The obstacles as coal shapes in Pinocchio's world.
        base_is_world: Whether the base frame is Pinocchio's world (to 1e-12): the
            results' points are then its own.
        transform_world_base: 4x4 pose of the base frame in Pinocchio's world [m].
        transform_base_world: Its inverse [m].
    """

    def __init__(
        self, model: UrdfCollisionModel, transform_world_base: np.ndarray, robot_data: pin.Data
    ) -> None:
        self.model = model
        self.data = pin.GeometryData(model.geometry_model)
        self.obstacles = CoalObstacles(transform_world_base)
        transform_base_world = pin.SE3(transform_world_base).inverse()
        self.transform_world_base = np.array(transform_world_base, dtype=float)
        self._rotation_base_world = transform_base_world.rotation.copy()
        self._position_base_world = transform_base_world.translation.copy()
        self.transform_base_world = transform_base_world.homogeneous.copy()
        self.base_is_world = transform_base_world.isIdentity()
        self._request = coal.DistanceRequest()
        self._shapes = [g.geometry for g in model.geometry_model.geometryObjects]
        # tolist() hands out views of the placements, which each kinematics pass
        # updates in place: indexing a list saves 1.3 us per pybind access
        self._placements = self.data.oMg.tolist()
        joints = robot_data.oMi.tolist()
        self._joint_frames = [j.rotation for j in joints] + [j.translation[None] for j in joints]
        self._lift = _centre_map(model.centre_joints, model.centres_in_joint, len(joints))
        first, second = (
            zip(*model.geometry_pairs, strict=True) if model.geometry_pairs else ((), ())
        )
        self._first, self._second = list(first), list(second)
        self._pair_results = [coal.DistanceResult() for _ in model.geometry_pairs]
        self._results = [coal.DistanceResult() for _ in self._shapes]
        self._bounds_key: tuple[Obstacle, ...] | None = None
        self._bounds = ObstacleBounds((), self.transform_world_base, model.bounds.radius)
        self._placed: list[tuple[coal.CollisionGeometry, pin.SE3]] = []

    def _centres(self) -> np.ndarray:
        """Return the ``(3, G)`` centres of the geometries' balls in Pinocchio's world [m]."""
        # the joints' rotations and translations as one vector: the centres are linear in it
        frames = np.concatenate(self._joint_frames).reshape(-1)
        return (self._lift @ frames).reshape(3, -1)

    def distances(
        self,
        robot_model: pin.Model,
        robot_data: pin.Data,
        q: np.ndarray,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        max_distance: float,
        per_geometry: bool = False,
    ) -> list[PairDistance]:
        """Return the link-link and link-obstacle distances within ``max_distance`` [m].

        Each link pair reports its closest geometry pair, or with
        ``per_geometry`` each of its geometry pairs within ``max_distance``.
        Links first, in geometry order; then each link against each obstacle.
        """
        model = self.model
        pin.updateGeometryPlacements(robot_model, robot_data, model.geometry_model, self.data, q)
        centres = self._centres()
        closest_only = not per_geometry
        found: list[PairDistance] = []
        if self_collision and self._first:
            found.extend(
                self._pair(*model.link_pairs[group], result)
                for group, result in closest_per_group(
                    model.bounds.self_candidates(centres, max_distance, closest_only),
                    self._measure_pair,
                    max_distance,
                    per_geometry,
                )
            )
        if not obstacles:
            return found
        self._placed = self.obstacles.placed(obstacles)
        if obstacles != self._bounds_key:
            self._bounds = ObstacleBounds(
                obstacles, self.transform_world_base, model.bounds.radius
            )
            self._bounds_key = obstacles
        candidates = model.bounds.obstacle_candidates(
            centres, self._bounds, max_distance, closest_only
        )
        found.extend(
            self._pair(model.geometry_links[g], obstacle_label(obstacles[index], index), result)
            for (index, _), (result, g) in closest_per_group(
                candidates,
                self._measure_obstacle,
                max_distance,
                per_geometry,
            )
        )
        return found

    def _measure_pair(self, k: int) -> tuple[float, coal.DistanceResult]:
        """Return coal's distance [m] and result for self-collision geometry pair ``k``."""
        i, j = self._first[k], self._second[k]
        result = self._pair_results[k]
        result.clear()
        shapes, placements = self._shapes, self._placements
        distance = coal.distance(
            shapes[i], placements[i], shapes[j], placements[j], self._request, result
        )
        return distance, result

    def _measure_obstacle(
        self, item: tuple[int, int]
    ) -> tuple[float, tuple[coal.DistanceResult, int]]:
        """Return coal's distance [m] and (result, geometry) for an (obstacle, geometry) pair."""
        index, g = item
        shape, pose = self._placed[index]
        result = self._results[g]  # one per geometry: an obstacle's closest is built first
        result.clear()
        distance = coal.distance(
            self._shapes[g], self._placements[g], shape, pose, self._request, result
        )
        return distance, (result, g)

    def _pair(self, a: str, b: str, result: coal.DistanceResult) -> PairDistance:
        """Return a coal result (Pinocchio's world) as a pair distance in the base frame."""
        # coal hands out views of its result, which the next call overwrites: copies
        point_a, point_b = result.getNearestPoint1(), result.getNearestPoint2()
        normal = result.normal
        if self.base_is_world:  # the points are in the base frame already: copying saves 2 us
            return PairDistance(
                a, b, float(result.min_distance), point_a.copy(), point_b.copy(), normal.copy()
            )
        R, t = self._rotation_base_world, self._position_base_world
        return PairDistance(
            a, b, float(result.min_distance), R @ point_a + t, R @ point_b + t, R @ normal
        )
