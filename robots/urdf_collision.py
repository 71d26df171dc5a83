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

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .coal_obstacles import CoalObstacles
from .collision_pairs import LinkPair, self_collision_pairs, srdf_disabled_pairs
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
        geometry_model: Pinocchio's geometry model on the robot's joints, its
            collision pairs the geometry pairs of ``link_pairs``.
        geometry_links: The link of each geometry, in geometry order: links in
            :func:`tree_order`, each link's geometries in the URDF's order.
        link_pairs: The link pairs checked for self-collision.
        pair_groups: For each link pair, the indices of its geometry pairs.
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
        for geometry in sorted(
            reduced.geometryObjects,
            key=lambda g: rank.get(model.frames[g.parentFrame].name, len(rank)),
        ):
            _to_convex(geometry)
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
        self.pair_groups: list[list[int]] = []
        for a, b in self.link_pairs:
            group = []
            for i, link_i in enumerate(self.geometry_links):
                for j, link_j in enumerate(self.geometry_links):
                    if link_i == a and link_j == b:
                        group.append(len(self.geometry_model.collisionPairs))
                        self.geometry_model.addCollisionPair(pin.CollisionPair(i, j))
            self.pair_groups.append(group)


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


def _to_convex(geometry: pin.GeometryObject) -> None:
    """Replace a mesh by its convex hull (qhull, through coal); primitives are kept.

    The hull is built from the mesh's vertices, so it holds its corners only.
    ``BVHModel.buildConvexRepresentation`` keeps every vertex of the mesh, the
    interior ones too, and coal's hill-climbing support then stops at a local
    maximum: distances came out centimetres too long on the UR5's links.
    """
    shape = geometry.geometry
    if isinstance(shape, coal.BVHModelBase):
        vertices = coal.StdVec_Vec3s()
        for vertex in shape.vertices():
            vertices.append(np.array(vertex))
        geometry.geometry = coal.Convex.convexHull(vertices, False, "Qt")


class PinocchioCollision:
    """One robot's workspace for distances: geometry placements and cached obstacles.

    Attributes:
        model: The shared collision model.
        data: This robot's ``pinocchio.GeometryData`` (placements, results).
    """

    def __init__(self, model: UrdfCollisionModel, transform_world_base: np.ndarray) -> None:
        self.model = model
        self.data = pin.GeometryData(model.geometry_model)
        self.obstacles = CoalObstacles(transform_world_base)
        transform_base_world = pin.SE3(transform_world_base).inverse()
        self._rotation_base_world = transform_base_world.rotation.copy()
        self._position_base_world = transform_base_world.translation.copy()
        self._base_is_world = transform_base_world.isIdentity()
        self._request = coal.DistanceRequest()
        self._shapes = [g.geometry for g in model.geometry_model.geometryObjects]
        self._results = [coal.DistanceResult() for _ in self._shapes]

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
        geometry_model = self.model.geometry_model
        pin.updateGeometryPlacements(robot_model, robot_data, geometry_model, self.data, q)
        found: list[PairDistance] = []
        if self_collision and self.model.link_pairs:
            pin.computeDistances(geometry_model, self.data)
            results = self.data.distanceResults
            for (a, b), group in zip(self.model.link_pairs, self.model.pair_groups, strict=True):
                if per_geometry:
                    found.extend(
                        self._pair(a, b, results[k])
                        for k in group
                        if results[k].min_distance <= max_distance
                    )
                    continue
                best = min((results[k] for k in group), key=lambda r: r.min_distance)
                if best.min_distance <= max_distance:
                    found.append(self._pair(a, b, best))
        placed = self.obstacles.placed(obstacles)
        oMg = self.data.oMg
        links, shapes, results = self.model.geometry_links, self._shapes, self._results
        for index, (obstacle, (shape, pose)) in enumerate(zip(obstacles, placed, strict=True)):
            label = obstacle_label(obstacle, index)
            # one result per geometry, so each link's pair is built once, from its best
            closest: dict[str, int] = {}
            for g, link in enumerate(links):
                result = results[g]
                result.clear()
                distance = coal.distance(shapes[g], oMg[g], shape, pose, self._request, result)
                if distance > max_distance:
                    continue
                if per_geometry:
                    found.append(self._pair(link, label, result))
                    continue
                held = closest.get(link)
                if held is None or distance < results[held].min_distance:
                    closest[link] = g
            found.extend(self._pair(link, label, results[g]) for link, g in closest.items())
        return found

    def _pair(self, a: str, b: str, result: coal.DistanceResult) -> PairDistance:
        """Return a coal result (Pinocchio's world) as a pair distance in the base frame."""
        # coal hands out views of its result, which the next call overwrites: copies
        point_a, point_b = result.getNearestPoint1(), result.getNearestPoint2()
        normal = result.normal
        if self._base_is_world:  # the points are in the base frame already: copying saves 2 us
            return PairDistance(
                a, b, float(result.min_distance), point_a.copy(), point_b.copy(), normal.copy()
            )
        R, t = self._rotation_base_world, self._position_base_world
        return PairDistance(
            a, b, float(result.min_distance), R @ point_a + t, R @ point_b + t, R @ normal
        )
