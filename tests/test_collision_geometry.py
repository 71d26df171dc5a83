"""Collision geometry: obstacle values, robot collision models, signed distances.

Distances are held to closed forms on tiny inline models and to coal called
directly on the same shapes; obstacles to their validation rules.
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET

import coal
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import (
    Box,
    Capsule,
    Cylinder,
    HalfSpace,
    InvalidInput,
    ModelError,
    MujocoRobot,
    Sphere,
    available,
    load,
    load_mjcf,
    load_urdf,
    mujoco_model,
)
from qpik.robots.catalog import CATALOG, robots_folder
from qpik.robots.mujoco_collision import CUTOFF_MARGIN, FAR, mujoco_shape
from qpik.robots.mujoco_model import compile_chain, mujoco_spec


def translation(x: float, y: float, z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, y, z)
    return pose


# -- obstacles ---------------------------------------------------------------------------------


def test_obstacles_are_values_equal_and_hashable():
    pose = translation(0.1, 0.2, 0.3)
    first = Box(pose, [0.1, 0.2, 0.3], name="table")
    second = Box(pose.tolist(), (0.1, 0.2, 0.3), name="table")
    assert first == second
    assert hash(first) == hash(second)
    assert len({first, second, Sphere([0, 0, 0], 0.1)}) == 2
    assert first.size == (0.1, 0.2, 0.3)
    np.testing.assert_array_equal(np.array(first.pose), pose)


def test_floor_half_space_holds_its_normal_and_offset():
    floor = HalfSpace([0, 0, 1], 0)
    assert floor.normal == (0.0, 0.0, 1.0)
    assert floor.offset == 0.0
    assert floor.name is None


@pytest.mark.parametrize(
    ("build", "field", "message"),
    [
        (lambda: Sphere([0, 0, 0], -0.1), "radius", "radius: expected a finite length > 0 [m]"),
        (lambda: Sphere([0, 0, 0], 0.0), "radius", "got 0.0"),
        (lambda: Sphere([0, 0, math.nan], 0.1), "center", "a NaN or Inf entry"),
        (lambda: Sphere([0, 0], 0.1), "center", "3 finite floats"),
        (lambda: Sphere([0, 0, 0], math.inf), "radius", "got inf"),
        (lambda: Sphere([0, 0, 0], "0.1"), "radius", "got str"),
        (lambda: Sphere([0, 0, 0], 0.1, name=3), "name", "a string or None"),
        (lambda: Box(np.eye(4), [0.1, -0.2, 0.3]), "size", "got -0.2"),
        (lambda: Box(np.eye(3), [0.1, 0.2, 0.3]), "pose", "a finite 4x4 matrix"),
        (lambda: Box(2 * np.eye(4), [0.1, 0.2, 0.3]), "pose", "a rotation matrix"),
        (lambda: Capsule(np.eye(4), 0.1, -1.0), "length", "a finite length >= 0 [m]"),
        (lambda: Capsule(np.eye(4), -0.1, 1.0), "radius", "got -0.1"),
        (lambda: Cylinder(np.eye(4), 0.1, 0.0), "length", "a finite length > 0 [m]"),
        (lambda: HalfSpace([0, 0, 2], 0.0), "normal", "a unit vector, got norm 2.0"),
        (lambda: HalfSpace([0, 0, 1], math.nan), "offset", "a finite float [m], got nan"),
        (lambda: HalfSpace([0, 0, 1], None), "offset", "got NoneType"),
    ],
)
def test_bad_obstacle_values_name_their_field(build, field, message):
    with pytest.raises(InvalidInput) as caught:
        build()
    assert caught.value.field == field
    assert message in str(caught.value)
    assert str(caught.value).startswith(f"{field}: ")


def test_a_capsule_of_zero_length_is_a_sphere_and_allowed():
    capsule = Capsule(np.eye(4), 0.1, 0)
    assert capsule.length == 0.0
    assert isinstance(capsule.length, float)


# -- tiny inline models: closed forms ----------------------------------------------------------


def link(name: str, geometry: str = "", xyz: str = "0 0 0", rpy: str = "0 0 0") -> str:
    collision = (
        f'<collision><origin xyz="{xyz}" rpy="{rpy}"/><geometry>{geometry}</geometry></collision>'
        if geometry
        else ""
    )
    return f'<link name="{name}">{collision}</link>'


def joint(name: str, parent: str, child: str, kind: str, axis: str, xyz: str = "0 0 0") -> str:
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="{axis}"/>'
        '<limit lower="-3" upper="3" velocity="1" effort="1"/></joint>'
    )


def one_slider(geometry: str, xyz: str = "0 0 0", rpy: str = "0 0 0") -> str:
    """A base and one link on a prismatic x joint, the link carrying ``geometry``."""
    return (
        '<robot name="slider">'
        + link("base")
        + link("carriage", geometry, xyz, rpy)
        + joint("slide", "base", "carriage", "prismatic", "1 0 0")
        + "</robot>"
    )


def three_links(radius_base: float, radius_tip: float) -> str:
    """A base sphere and a tip sphere two joints apart (not adjacent), the middle bare."""
    return (
        '<robot name="chain">'
        + link("base", f'<sphere radius="{radius_base}"/>')
        + link("middle")
        + link("tip", f'<sphere radius="{radius_tip}"/>', xyz="0.3 0 0")
        + joint("j1", "base", "middle", "revolute", "0 0 1", xyz="0 0 0.4")
        + joint("j2", "middle", "tip", "prismatic", "1 0 0")
        + "</robot>"
    )


def by_pair(distances):
    return {(d.a, d.b): d for d in distances}


def assert_witnesses_consistent(pair):
    """Apart, the witness points are ``distance`` apart along the normal."""
    gap = pair.point_b - pair.point_a
    np.testing.assert_allclose(np.linalg.norm(pair.normal), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(gap), abs(pair.distance), atol=1e-6)
    np.testing.assert_allclose(gap, pair.distance * pair.normal, atol=1e-6)


@pytest.mark.parametrize("x", [-0.4, 0.0, 0.25, 0.9])
def test_sphere_link_to_sphere_obstacle_is_the_centre_gap_less_both_radii(x):
    robot = load_urdf(one_slider('<sphere radius="0.1"/>', xyz="0 0.05 0.2"), "carriage")
    obstacle = Sphere([0.5, -0.1, 0.3], 0.15, name="ball")
    (pair,) = robot.distances([x], [obstacle], self_collision=False)
    c1, c2 = np.array([x, 0.05, 0.2]), np.array(obstacle.center)
    u = (c2 - c1) / np.linalg.norm(c2 - c1)
    assert (pair.a, pair.b) == ("carriage", "ball")
    np.testing.assert_allclose(pair.distance, np.linalg.norm(c2 - c1) - 0.25, atol=1e-9)
    np.testing.assert_allclose(pair.normal, u, atol=1e-9)
    np.testing.assert_allclose(pair.point_a, c1 + 0.1 * u, atol=1e-9)
    np.testing.assert_allclose(pair.point_b, c2 - 0.15 * u, atol=1e-9)


def test_overlapping_spheres_give_the_penetration_depth_as_a_negative_distance():
    robot = load_urdf(one_slider('<sphere radius="0.2"/>'), "carriage")
    (pair,) = robot.distances([0.1], [Sphere([0.3, 0, 0], 0.1)])
    np.testing.assert_allclose(pair.distance, 0.2 - 0.3, atol=1e-9)
    np.testing.assert_allclose(pair.normal, [1.0, 0.0, 0.0], atol=1e-9)
    assert pair.b == "obstacles[0]"


@pytest.mark.parametrize("seed", range(4))
def test_box_link_above_a_floor_is_its_lowest_corner_height(seed):
    rng = np.random.default_rng(seed)
    rpy = rng.uniform(-np.pi, np.pi, 3)
    size = rng.uniform(0.05, 0.3, 3)
    robot = load_urdf(
        one_slider(
            f'<box size="{size[0]} {size[1]} {size[2]}"/>',
            xyz="0 0 0.5",
            rpy=" ".join(repr(float(a)) for a in rpy),
        ),
        "carriage",
    )
    (pair,) = robot.distances([0.2], [HalfSpace([0, 0, 1], 0.1, name="floor")])
    R = pin.rpy.rpyToMatrix(rpy)
    corners = (
        np.array([0.2, 0.0, 0.5])
        + (
            np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            * (size / 2)
        )
        @ R.T
    )
    lowest = corners[np.argmin(corners[:, 2])]
    np.testing.assert_allclose(pair.distance, lowest[2] - 0.1, atol=1e-9)
    np.testing.assert_allclose(pair.normal, [0.0, 0.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(pair.point_a, lowest, atol=1e-6)
    np.testing.assert_allclose(pair.point_b, [lowest[0], lowest[1], 0.1], atol=1e-6)


@pytest.mark.parametrize("center", [[0.1, 0.4, 0.0], [0.1, 0.0, 0.7], [0.3, -0.2, -0.5]])
def test_capsule_link_to_sphere_is_the_segment_gap_less_both_radii(center):
    # capsule along the link's z, of cylinder length 0.6, centred at (x, 0, 0)
    robot = load_urdf(one_slider('<capsule radius="0.05" length="0.6"/>'), "carriage")
    (pair,) = robot.distances([0.1], [Sphere(center, 0.08)])
    c = np.array(center)
    closest = np.array([0.1, 0.0, np.clip(c[2], -0.3, 0.3)])
    np.testing.assert_allclose(pair.distance, np.linalg.norm(c - closest) - 0.13, atol=1e-9)
    assert_witnesses_consistent(pair)


def test_a_capsule_link_loads_without_urdfdoms_complaint(capfd):
    load_urdf(one_slider('<capsule radius="0.05" length="0.6"/>'), "carriage")
    assert capfd.readouterr().err == ""


def test_self_collision_of_two_spheres_two_joints_apart():
    robot = load_urdf(three_links(0.1, 0.05), "tip")
    q = np.array([0.7, 0.2])
    (pair,) = robot.distances(q)
    pose_tip = robot.fk(q, "tip")
    c_tip = pose_tip[:3, :3] @ [0.3, 0.0, 0.0] + pose_tip[:3, 3]
    assert (pair.a, pair.b) == ("base", "tip")
    np.testing.assert_allclose(pair.distance, np.linalg.norm(c_tip) - 0.15, atol=1e-9)
    np.testing.assert_allclose(pair.normal, c_tip / np.linalg.norm(c_tip), atol=1e-9)
    assert robot.distances(q, self_collision=False) == []


def test_max_distance_leaves_out_the_farther_pairs():
    robot = load_urdf(one_slider('<sphere radius="0.1"/>'), "carriage")
    near, far = Sphere([0.3, 0, 0], 0.1, name="near"), Sphere([2, 0, 0], 0.1, name="far")
    reported = robot.distances([0.0], [near, far], max_distance=0.5)
    assert [(d.a, d.b) for d in reported] == [("carriage", "near")]


def test_obstacles_are_in_the_base_frame_when_it_is_not_the_root():
    urdf = (
        '<robot name="offset">'
        + link("root")
        + link("base")
        + link("carriage", '<sphere radius="0.1"/>')
        + joint("mount", "root", "base", "fixed", "1 0 0", xyz="1 2 3")
        + joint("slide", "base", "carriage", "prismatic", "1 0 0")
        + "</robot>"
    )
    robot = load_urdf(urdf, "carriage", base_frame="base")
    (pair,) = robot.distances([0.2], [Sphere([0.2, 0.0, 0.5], 0.1)])
    np.testing.assert_allclose(pair.distance, 0.3, atol=1e-9)
    np.testing.assert_allclose(pair.point_a, [0.2, 0.0, 0.1], atol=1e-9)


def test_a_missing_mesh_loads_for_kinematics_and_is_named_when_collision_is_asked():
    mesh = '<mesh filename="package://no_such_package/meshes/part.stl"/>'
    robot = load_urdf(one_slider(mesh), "carriage")
    np.testing.assert_allclose(robot.fk([0.3])[:3, 3], [0.3, 0.0, 0.0])
    with pytest.raises(ModelError) as caught:
        robot.distances([0.3])
    assert "no_such_package/meshes/part.stl" in str(caught.value)
    assert caught.value.field == "package_dirs"


def write_unit_cube(folder, binary: bool = False) -> None:
    """A unit cube [0, 1]^3 as an STL, ASCII or binary: its hull is the cube itself."""
    folder.mkdir(parents=True)
    corners = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    faces += [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    if binary:
        records = [
            struct.pack("<12fH", 0, 0, 0, *(c for i in face for c in corners[i]), 0)
            for face in faces
        ]
        body = b"cube".ljust(80) + struct.pack("<I", len(faces)) + b"".join(records)
        (folder / "cube.stl").write_bytes(body)
        return
    lines = ["solid cube"]
    for face in faces:
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {' '.join(str(c) for c in corners[i])}" for i in face]
        lines += ["endloop", "endfacet"]
    (folder / "cube.stl").write_text("\n".join(lines + ["endsolid cube"]) + "\n")


def test_package_dirs_resolve_a_users_mesh(tmp_path):
    write_unit_cube(tmp_path / "my_robot" / "meshes")
    mesh = '<mesh filename="package://my_robot/meshes/cube.stl"/>'
    robot = load_urdf(one_slider(mesh), "carriage", package_dirs=[tmp_path])
    floor, ceiling = HalfSpace([0, 0, 1], -0.5), HalfSpace([0, 0, -1], -1.25)
    below, above = robot.distances([0.0], [floor, ceiling], self_collision=False)
    # the cube spans z in [0, 1]: 0.5 above the floor z <= -0.5, 0.25 below the ceiling z >= 1.25
    np.testing.assert_allclose([below.distance, above.distance], [0.5, 0.25], atol=1e-6)


@pytest.mark.parametrize("binary", [False, True])  # ASCII STL: MuJoCo refuses, coal reads it
def test_mujoco_model_resolves_a_users_mesh_and_its_scale(tmp_path, binary):
    write_unit_cube(tmp_path / "my_robot" / "meshes", binary)
    mesh = '<mesh filename="package://my_robot/meshes/cube.stl" scale="2 1 0.5"/>'
    robot = load_urdf(one_slider(mesh, xyz="0 0 0.1"), "carriage", package_dirs=[tmp_path])
    spec = mujoco_spec(robot)
    on_mujoco = MujocoRobot(
        compile_chain(spec, robot),
        name="slider",
        tip_frame="carriage",
        spec=spec,
        geom_frames=False,
    )
    floor, ceiling = HalfSpace([0, 0, 1], -0.5), HalfSpace([0, 0, -1], -1.25)
    for mujoco_robot_or_not in (robot, on_mujoco):
        below, above = mujoco_robot_or_not.distances([0.3], [floor, ceiling])
        # scaled, the cube spans z in [0.1, 0.6]: 0.6 above the floor, 0.65 below the ceiling
        np.testing.assert_allclose([below.distance, above.distance], [0.6, 0.65], atol=1e-6)
    (shape,) = on_mujoco.collision_shapes()
    assert shape == robot.collision_shapes()[0]._replace(size=shape.size)
    np.testing.assert_allclose(shape.size, [2.0, 1.0, 0.5], atol=1e-7)


def test_mujoco_model_names_a_missing_mesh():
    mesh = '<mesh filename="package://no_such_package/meshes/part.stl"/>'
    robot = load_urdf(one_slider(mesh), "carriage")
    with pytest.raises(ModelError) as caught:
        mujoco_model(robot)
    assert "no_such_package/meshes/part.stl" in str(caught.value)
    assert caught.value.field == "package_dirs"


def test_an_srdf_disables_its_pairs(tmp_path):
    srdf = tmp_path / "chain.srdf"
    srdf.write_text(
        '<robot name="chain"><disable_collisions link1="tip" link2="base" reason="Never"/></robot>'
    )
    robot = load_urdf(three_links(0.1, 0.05), "tip", srdf=srdf)
    assert robot.distances([0.0, 0.0]) == []


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"q": [0.0, 0.0]}, "q"),
        ({"q": [math.nan]}, "q"),
        ({"q": [0.0], "obstacles": Sphere([0, 0, 0], 0.1)}, "obstacles"),
        ({"q": [0.0], "obstacles": [Sphere([0, 0, 0], 0.1), "wall"]}, "obstacles[1]"),
        ({"q": [0.0], "obstacles": 3}, "obstacles"),
        ({"q": [0.0], "max_distance": math.nan}, "max_distance"),
        ({"q": [0.0], "max_distance": "far"}, "max_distance"),
        ({"q": [0.0], "self_collision": "yes"}, "self_collision"),
    ],
)
def test_bad_distance_arguments_name_their_field(kwargs, field):
    robot = load_urdf(one_slider('<sphere radius="0.1"/>'), "carriage")
    with pytest.raises(InvalidInput) as caught:
        robot.distances(**kwargs)
    assert caught.value.field == field


def test_sphere_link_to_a_turned_box_is_the_gap_to_its_closest_point():
    robot = load_urdf(one_slider('<sphere radius="0.05"/>'), "carriage")
    pose = translation(0.0, 0.6, 0.2)
    pose[:3, :3] = pin.rpy.rpyToMatrix(np.array([0.3, -0.2, 0.9]))
    box = Box(pose, [0.2, 0.4, 0.1])
    (pair,) = robot.distances([0.1], [box])
    # the closest point of the box: the sphere centre, in box axes, clipped to the half sizes
    local = pose[:3, :3].T @ (np.array([0.1, 0.0, 0.0]) - pose[:3, 3])
    closest = pose[:3, :3] @ np.clip(local, -np.array(box.size) / 2, np.array(box.size) / 2)
    closest += pose[:3, 3]
    np.testing.assert_allclose(
        pair.distance, np.linalg.norm(closest - [0.1, 0.0, 0.0]) - 0.05, atol=1e-9
    )
    np.testing.assert_allclose(pair.point_b, closest, atol=1e-6)


def test_sphere_link_on_a_cylinders_axis_is_the_gap_to_its_end_cap():
    robot = load_urdf(one_slider('<sphere radius="0.05"/>'), "carriage")
    pose = np.eye(4)
    pose[:3, :3] = pin.rpy.rpyToMatrix(np.array([0.0, np.pi / 2, 0.0]))  # z along base x
    pose[:3, 3] = (1.0, 0.0, 0.0)
    (pair,) = robot.distances([0.2], [Cylinder(pose, 0.1, 0.4)])
    # the end cap facing the sphere is at x = 1 - 0.4 / 2
    np.testing.assert_allclose(pair.distance, (1.0 - 0.2) - 0.2 - 0.05, atol=1e-9)
    np.testing.assert_allclose(pair.normal, [1.0, 0.0, 0.0], atol=1e-9)


# -- bundled robots: coal called directly on the packages' geometry ----------------------------


def scene(rng: np.random.Generator) -> list:
    """Five seeded obstacles around a bundled arm's workspace, one of each type."""

    def pose() -> np.ndarray:
        placed = np.eye(4)
        placed[:3, :3] = pin.exp3(rng.normal(size=3))
        placed[:3, 3] = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 0.9])
        return placed

    return [
        Sphere(rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 0.9]), 0.1, name="ball"),
        Box(pose(), [0.3, 0.2, 0.1], name="crate"),
        Capsule(pose(), 0.05, 0.3, name="pole"),
        Cylinder(pose(), 0.08, 0.2, name="can"),
        HalfSpace([0, 0, 1], -0.05, name="floor"),
    ]


def coal_obstacle(obstacle) -> tuple:
    """The obstacle as a coal shape and pose, written from URDF's conventions."""
    if isinstance(obstacle, HalfSpace):
        return coal.Halfspace(np.array(obstacle.normal), obstacle.offset), pin.SE3.Identity()
    if isinstance(obstacle, Sphere):
        return coal.Sphere(obstacle.radius), pin.SE3(np.eye(3), np.array(obstacle.center))
    pose = pin.SE3(np.array(obstacle.pose))
    if isinstance(obstacle, Box):
        return coal.Box(*obstacle.size), pose
    if isinstance(obstacle, Capsule):
        return coal.Capsule(obstacle.radius, obstacle.length), pose
    return coal.Cylinder(obstacle.radius, obstacle.length), pose


class PackageGeometry:
    """A bundled robot's collision geometry, built by Pinocchio from the package's URDF.

    Meshes become their convex hulls, as the robot's collision model makes them.
    """

    def __init__(self, name: str, robot) -> None:
        spec = CATALOG[name]
        folder = robots_folder()
        path = str(folder / (spec.collision_urdf or spec.urdf))
        self.model = pin.buildModelFromUrdf(path)
        self.geometry = pin.buildGeomFromUrdf(
            self.model, path, pin.COLLISION, package_dirs=[str(folder.parent.parent)]
        )
        self.meshes = {}
        for i, geometry in enumerate(self.geometry.geometryObjects):
            if isinstance(geometry.geometry, coal.BVHModelBase):
                self.meshes[i] = geometry.geometry
                corners = coal.StdVec_Vec3s()
                for vertex in geometry.geometry.vertices():
                    corners.append(np.array(vertex))
                geometry.geometry = coal.Convex.convexHull(corners, False, "Qt")
        self.values = {**spec.locked_joints, **robot.locked_joints}
        self.links = [self.model.frames[g.parentFrame].name for g in self.geometry.geometryObjects]

    def place(self, robot, q: np.ndarray) -> list[pin.SE3]:
        """Return each geometry's pose in the robot's base frame at ``q``."""
        q_full = pin.neutral(self.model)
        values = {**self.values, **dict(zip(robot.joint_names, q, strict=True))}
        for name, value in values.items():
            joint = self.model.joints[self.model.getJointId(name)]
            if joint.nq == 2:  # a continuous joint: (cos, sin)
                q_full[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                q_full[joint.idx_q] = value
        data = self.model.createData()
        geometry_data = pin.GeometryData(self.geometry)
        pin.framesForwardKinematics(self.model, data, q_full)
        pin.updateGeometryPlacements(self.model, data, self.geometry, geometry_data)
        base = data.oMf[self.model.getFrameId(robot.base_frame, pin.FrameType.BODY)]
        return [base.inverse() * placement for placement in geometry_data.oMg]

    def distance(self, placements, link: str, shape, pose) -> float:
        """Return the least coal distance between a link's geometries and a placed shape."""
        return min(
            coal.distance(g.geometry, placements[i], shape, pose, *request())
            for i, g in enumerate(self.geometry.geometryObjects)
            if self.links[i] == link
        )


def request() -> tuple:
    return coal.DistanceRequest(), coal.DistanceResult()


@pytest.fixture(scope="module", params=["panda", "ur5", "talos_left_arm"])
def bundled(request):
    robot = load(request.param)
    return request.param, robot, PackageGeometry(request.param, robot)


@pytest.mark.parametrize("seed", range(3))
def test_bundled_distances_equal_coal_on_the_packages_geometry(bundled, seed):
    name, robot, package = bundled
    rng = np.random.default_rng(seed)
    q = robot.random(rng)
    obstacles = scene(rng)
    placements = package.place(robot, q)
    reported = robot.distances(q, obstacles)
    shapes = {o.name: coal_obstacle(o) for o in obstacles}
    for pair in reported:
        if pair.b in shapes:
            expected = package.distance(placements, pair.a, *shapes[pair.b])
        else:
            expected = min(
                package.distance(placements, pair.a, g.geometry, placements[i])
                for i, g in enumerate(package.geometry.geometryObjects)
                if package.links[i] == pair.b
            )
        np.testing.assert_allclose(pair.distance, expected, atol=1e-6, err_msg=f"{pair.a}-{pair.b}")
        if pair.distance > 1e-6:
            assert_witnesses_consistent(pair)
    links_with_geometry = set(package.links)
    obstacle_pairs = {(d.a, d.b) for d in reported if d.b in shapes}
    assert obstacle_pairs == {(link, o) for link in links_with_geometry for o in shapes}


@pytest.mark.parametrize("seed", range(3))
def test_mesh_hull_distances_are_at_most_the_mesh_distances(bundled, seed):
    """A hull holds its mesh, so it is never farther from an obstacle than the mesh is."""
    name, robot, package = bundled
    rng = np.random.default_rng(seed)
    q = robot.random(rng)
    obstacles = scene(rng)
    placements = package.place(robot, q)
    by_link = {(d.a, d.b): d.distance for d in robot.distances(q, obstacles, self_collision=False)}
    for obstacle in obstacles:
        shape, pose = coal_obstacle(obstacle)
        for i, mesh in package.meshes.items():
            mesh_distance = coal.distance(mesh, placements[i], shape, pose, *request())
            hull_distance = by_link[(package.links[i], obstacle.name)]
            if mesh_distance > 0.0:  # a mesh's signed distance is not defined inside it
                assert hull_distance <= mesh_distance + 1e-5  # GJK stops within ~1e-6 relative


def test_panda_self_collision_pairs_leave_out_the_srdf_and_the_adjacent_links():
    robot = load("panda")
    pairs = {frozenset((d.a, d.b)) for d in robot.distances(robot.middle())}
    disabled = {
        frozenset((e.get("link1"), e.get("link2")))
        for e in ET.parse(robots_folder() / CATALOG["panda"].srdf).getroot()
    }
    assert not pairs & disabled
    assert frozenset(("panda_link1", "panda_link5")) in pairs
    assert frozenset(("panda_link4", "panda_link5")) not in pairs  # joined by panda_joint5
    assert frozenset(("panda_hand", "panda_leftfinger")) not in pairs  # locked together


@pytest.mark.parametrize("backend", ["pinocchio", "mujoco"])
def test_a_calls_results_are_its_own_after_the_next_call(primitives, backend):
    robot = primitives[0] if backend == "pinocchio" else primitives[1]
    first = robot.distances([0.3, 0.2, 0.1], [Sphere([0.5, 0.0, 0.5], 0.1)])
    kept = [(d.point_a.copy(), d.point_b.copy(), d.normal.copy()) for d in first]
    robot.distances([-1.0, 1.0, -0.2], [Sphere([0.1, 0.3, 0.2], 0.1)])
    for pair, (point_a, point_b, normal) in zip(first, kept, strict=True):
        np.testing.assert_array_equal(pair.point_a, point_a)
        np.testing.assert_array_equal(pair.point_b, point_b)
        np.testing.assert_array_equal(pair.normal, normal)


def test_robot_copies_share_the_collision_model_but_not_the_workspace():
    robot = load("panda")
    twin = robot.copy()
    q = robot.middle()
    mine, theirs = robot.distances(q), twin.distances(q)
    assert [(d.a, d.b, d.distance) for d in mine] == [(d.a, d.b, d.distance) for d in theirs]
    assert robot.collision is twin.collision
    assert robot._collision_workspace is not twin._collision_workspace


# -- the MuJoCo backend: mj_geomDistance on the same primitives --------------------------------

#: One chain, written as URDF and as MJCF: a box base, a capsule, a cylinder and a sphere link.
PRIMITIVES_URDF = (
    '<robot name="primitives">'
    + link("base", '<box size="0.3 0.2 0.1"/>')
    + link("upper", '<capsule radius="0.04" length="0.4"/>', xyz="0 0 0.25")
    + link("fore", '<cylinder radius="0.05" length="0.3"/>', xyz="0.2 0 0", rpy="0 1.5707963 0")
    + link("hand", '<sphere radius="0.06"/>', xyz="0.05 0 0")
    + joint("shoulder", "base", "upper", "revolute", "0 0 1", xyz="0 0 0.1")
    + joint("elbow", "upper", "fore", "revolute", "0 1 0", xyz="0 0 0.5")
    + joint("wrist", "fore", "hand", "prismatic", "1 0 0", xyz="0.35 0 0")
    + "</robot>"
)

PRIMITIVES_MJCF = """
<mujoco model="primitives">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base">
      <geom type="box" size="0.15 0.1 0.05"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" size="0.04 0.2" pos="0 0 0.25"/>
        <body name="fore" pos="0 0 0.5">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-3 3"/>
          <geom type="cylinder" size="0.05 0.15" pos="0.2 0 0" euler="0 1.5707963 0"/>
          <body name="hand" pos="0.35 0 0">
            <joint name="wrist" type="slide" axis="1 0 0" range="-3 3"/>
            <geom type="sphere" size="0.06" pos="0.05 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def primitives():
    return load_urdf(PRIMITIVES_URDF, "hand"), load_mjcf(PRIMITIVES_MJCF, "hand")


@pytest.mark.parametrize("seed", range(5))
def test_mujoco_and_pinocchio_agree_on_primitives(primitives, seed):
    pinocchio_robot, mujoco_robot = primitives
    rng = np.random.default_rng(seed)
    q = rng.uniform([-3, -2.5, -0.3], [3, 2.5, 0.3])
    obstacles = scene(rng)
    expected = by_pair(pinocchio_robot.distances(q, obstacles))
    found = by_pair(mujoco_robot.distances(q, obstacles))
    assert set(found) == set(expected)
    assert {("base", "fore"), ("base", "hand"), ("upper", "hand")} <= set(found)
    for key, pair in found.items():
        # closed forms on both sides for sphere, capsule and box; GJK (coal) and
        # MPR/GJK (MuJoCo's ccd) for the cylinder, each converged to ~1e-6
        np.testing.assert_allclose(pair.distance, expected[key].distance, atol=2e-6, err_msg=key)
        if pair.distance > 1e-3:
            # a distance converged to 1e-6 fixes its direction to about sqrt(1e-6)
            np.testing.assert_allclose(pair.normal, expected[key].normal, atol=5e-3, err_msg=key)
            assert_witnesses_consistent(pair)


def test_mujoco_sphere_overlap_is_negative_with_the_separating_normal(primitives):
    _, mujoco_robot = primitives
    hand = mujoco_robot.fk([0.0, 0.0, 0.0], "hand")
    centre = hand[:3, :3] @ [0.05, 0.0, 0.0] + hand[:3, 3]
    ball = Sphere(centre + [0.1, 0.0, 0.0], 0.06, name="ball")
    pair = by_pair(mujoco_robot.distances([0.0, 0.0, 0.0], [ball], self_collision=False))[
        ("hand", "ball")
    ]
    np.testing.assert_allclose(pair.distance, 0.1 - 0.12, atol=1e-9)
    np.testing.assert_allclose(pair.normal, [1.0, 0.0, 0.0], atol=1e-9)


def test_mujoco_obstacles_survive_a_compiler_that_discards_visual_geoms(primitives):
    pinocchio_robot, _ = primitives
    discarding = load_mjcf(
        PRIMITIVES_MJCF.replace('angle="radian"', 'angle="radian" discardvisual="true"'), "hand"
    )
    q, ball = [0.4, 0.3, 0.1], Sphere([0.3, 0.2, 0.6], 0.1, name="ball")
    found = by_pair(discarding.distances(q, [ball], self_collision=False))
    expected = by_pair(pinocchio_robot.distances(q, [ball], self_collision=False))
    assert set(found) == set(expected)
    for key, pair in found.items():
        np.testing.assert_allclose(pair.distance, expected[key].distance, atol=2e-6)


# -- bundled robots on MuJoCo: the URDF's collision geometry as geoms --------------------------

#: Agreement of the two backends on bundled robots [m]. Both collide the same
#: primitives and the same convex hulls of the meshes' vertices (qhull on both
#: sides), so apart they differ by their solvers' tolerances only (GJK in coal,
#: MuJoCo's ccd; measured up to 2e-6 over the nine robots).
BUNDLED_AGREEMENT = 5e-6

#: Relative agreement on penetration depths: MuJoCo's depth of two overlapping
#: cylinders differs from coal's EPA by up to 7 % (measured on the panda's
#: cylinders; 3e-7 m on every other robot).
PENETRATION_AGREEMENT = 0.1


@pytest.fixture(scope="module", params=available())
def both_backends(request):
    return load(request.param), load(request.param, backend="mujoco")


@pytest.mark.parametrize("seed", range(3))
def test_mujoco_and_pinocchio_agree_on_every_bundled_robot(both_backends, seed):
    pinocchio_robot, mujoco_robot = both_backends
    rng = np.random.default_rng(seed)
    for _ in range(3):
        q = pinocchio_robot.random(rng)
        obstacles = scene(rng)
        expected = pinocchio_robot.distances(q, obstacles)
        found = mujoco_robot.distances(q, obstacles)
        # the same pairs, in the same order
        assert [(d.a, d.b) for d in found] == [(d.a, d.b) for d in expected]
        for pair, reference in zip(found, expected, strict=True):
            if reference.distance > -BUNDLED_AGREEMENT:
                np.testing.assert_allclose(
                    pair.distance, reference.distance, atol=BUNDLED_AGREEMENT, err_msg=pair.b
                )
            else:
                assert pair.distance < 0, (pair.a, pair.b)
                np.testing.assert_allclose(
                    pair.distance, reference.distance, rtol=PENETRATION_AGREEMENT, err_msg=pair.b
                )
            if reference.distance > 1e-2:
                # the witness points of two faces are not unique, their gap vector is;
                # near parallel faces a distance converged to 1e-6 fixes it to ~1e-3
                gap = pair.point_b - pair.point_a
                np.testing.assert_allclose(gap, reference.point_b - reference.point_a, atol=2e-3)
                np.testing.assert_allclose(pair.normal, reference.normal, atol=1e-2)


def test_mujoco_self_collision_pairs_are_the_pinocchio_ones(both_backends):
    """Every non-adjacent link pair less the SRDF's, whatever MuJoCo's own filter would drop."""
    pinocchio_robot, mujoco_robot = both_backends
    q = pinocchio_robot.middle()
    expected = [(d.a, d.b) for d in pinocchio_robot.distances(q)]
    assert [(d.a, d.b) for d in mujoco_robot.distances(q)] == expected
    spec = CATALOG[pinocchio_robot.name]
    if spec.srdf is not None:
        disabled = {
            frozenset((e.get("link1"), e.get("link2")))
            for e in ET.parse(robots_folder() / spec.srdf).getroot().iter("disable_collisions")
        }
        assert not {frozenset(pair) for pair in expected} & disabled


def test_mujoco_collision_geoms_are_named_after_their_links_and_are_no_frames(both_backends):
    pinocchio_robot, mujoco_robot = both_backends
    model = mujoco_model(pinocchio_robot)
    spec = CATALOG[pinocchio_robot.name]
    urdf = ET.parse(robots_folder() / (spec.collision_urdf or spec.urdf)).getroot()
    expected = [
        f"{link.get('name')}/collision_{index}"
        for link in urdf.iter("link")
        for index, _ in enumerate(link.findall("collision"))
    ]
    names = [model.geom(g).name for g in range(model.ngeom)]
    assert sorted(names) == sorted(expected)
    for g, name in enumerate(names):
        assert model.body(int(model.geom_bodyid[g])).name == name.rpartition("/collision_")[0]
        assert model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 1
    assert not set(names) & set(mujoco_robot.frames)
    assert mujoco_robot.copy().frames == mujoco_robot.frames


# -- per-geometry pairs, for the QP's collision rows --------------------------------------------


def test_per_geometry_gives_one_row_per_sphere_near_an_obstacle():
    sphere = '<geometry><sphere radius="0.05"/></geometry>'
    two_spheres = (
        '<robot name="dumbbell">'
        + link("base")
        + '<link name="bar">'
        + f'<collision><origin xyz="0 0.2 0"/>{sphere}</collision>'
        + f'<collision><origin xyz="0 -0.2 0"/>{sphere}</collision>'
        + "</link>"
        + joint("slide", "base", "bar", "prismatic", "1 0 0")
        + "</robot>"
    )
    robot = load_urdf(two_spheres, "bar")
    ball = Sphere([0.5, 0.0, 0.0], 0.1, name="ball")
    q = np.array([0.1])
    rows = robot.unchecked_distances(q, (ball,), False, np.inf, per_geometry=True)
    gaps = [np.hypot(0.4, 0.2) - 0.15, np.hypot(0.4, 0.2) - 0.15]
    assert [(d.a, d.b) for d in rows] == [("bar", "ball"), ("bar", "ball")]
    np.testing.assert_allclose([d.distance for d in rows], gaps, atol=1e-9)
    # each witness on its own sphere, a radius from the centre towards the ball
    lean = 0.05 * 0.2 / np.hypot(0.4, 0.2)
    np.testing.assert_allclose([d.point_a[1] for d in rows], [0.2 - lean, -0.2 + lean], atol=1e-9)
    (closest,) = robot.distances(q, [ball])
    assert closest.distance == min(d.distance for d in rows)
    # only the sphere within max_distance is a row: move the ball towards y = 0.2
    near_one = Sphere([0.3, 0.35, 0.0], 0.1, name="ball")
    rows = robot.unchecked_distances(q, (near_one,), False, 0.2, per_geometry=True)
    assert len(rows) == 1 and rows[0].point_a[1] > 0.0


@pytest.mark.parametrize("backend", ["pinocchio", "mujoco"])
@pytest.mark.parametrize("seed", range(3))
def test_per_geometry_minimum_over_a_link_pair_is_the_link_pairs_answer(backend, seed):
    robot = load("panda", backend=backend)
    rng = np.random.default_rng(seed)
    for max_distance in (np.inf, 0.1):
        q, obstacles = robot.random(rng), tuple(scene(rng))
        per_link = robot.unchecked_distances(q, obstacles, True, max_distance)
        rows = robot.unchecked_distances(q, obstacles, True, max_distance, per_geometry=True)
        assert all(d.distance <= max_distance for d in rows)
        grouped: dict[tuple[str, str], list[float]] = {}
        for row in rows:
            grouped.setdefault((row.a, row.b), []).append(row.distance)
            if row.distance > 1e-6:
                assert_witnesses_consistent(row)
        assert list(grouped) == [(d.a, d.b) for d in per_link]
        for pair in per_link:
            # the second call may start the solvers from the first's answers: equal to
            # the solvers' tolerance (1e-6)
            np.testing.assert_allclose(min(grouped[(pair.a, pair.b)]), pair.distance, atol=1e-6)
        if max_distance == np.inf:  # every geometry pair: the panda's links are 3 to 6 spheres
            assert len(rows) > 4 * len(per_link)


# -- the broad phase: the same answers as every pair measured ----------------------------------


def brute_force_pinocchio(robot, obstacles, max_distance, per_geometry, q):
    """Every geometry pair through coal (a fresh request each), reduced as distances() says."""
    shared = robot.collision.get(robot.model, robot.locked_joints, robot.name)
    geometry = shared.geometry_model
    data, geometry_data = robot.model.createData(), pin.GeometryData(geometry)
    pin.updateGeometryPlacements(robot.model, data, geometry, geometry_data, q)
    placements = geometry_data.oMg
    to_base = pin.SE3(robot.transform_world_base).inverse()

    def measure(shape_a, pose_a, shape_b, pose_b):
        result = coal.DistanceResult()
        coal.distance(shape_a, pose_a, shape_b, pose_b, coal.DistanceRequest(), result)
        points = (to_base.act(result.getNearestPoint1()), to_base.act(result.getNearestPoint2()))
        return result.min_distance, *points

    shapes = [g.geometry for g in geometry.geometryObjects]
    found = []
    for (a, b), group in zip(shared.link_pairs, shared.pair_groups, strict=True):
        pairs = [shared.geometry_pairs[k] for k in group]
        results = [measure(shapes[i], placements[i], shapes[j], placements[j]) for i, j in pairs]
        found += reduce_pairs(a, b, results, max_distance, per_geometry)
    world_base = pin.SE3(robot.transform_world_base)
    for index, obstacle in enumerate(obstacles):
        shape, pose = coal_obstacle(obstacle)
        label = obstacle.name or f"obstacles[{index}]"
        for link in dict.fromkeys(shared.geometry_links):
            results = [
                measure(shapes[g], placements[g], shape, world_base * pose)
                for g, owner in enumerate(shared.geometry_links)
                if owner == link
            ]
            found += reduce_pairs(link, label, results, max_distance, per_geometry)
    return found


def brute_force_mujoco(robot, obstacles, max_distance, per_geometry, q):
    """Every geom pair through mj_geomDistance, on the scene of the robot's last call at q."""
    workspace = robot._collision
    if obstacles:
        scene = workspace._placed_scene
        model, data, obstacle_geoms = scene.model, scene.data, scene.geoms
    else:
        model, data, obstacle_geoms = robot.mj_model, robot.configuration.data, []
    np.testing.assert_array_equal(data.qpos, q)
    cutoff = max_distance + CUTOFF_MARGIN if np.isfinite(max_distance) else FAR
    to_base = workspace._transform_base_world

    def measure(g1, g2):
        fromto = np.zeros(6)
        distance = mujoco.mj_geomDistance(model, data, g1, g2, cutoff, fromto)
        R, t = to_base[:3, :3], to_base[:3, 3]
        return distance, R @ fromto[:3] + t, R @ fromto[3:] + t

    found = []
    for a, b, geom_pairs in workspace.pairs:
        results = [measure(g1, g2) for g1, g2 in geom_pairs]
        found += reduce_pairs(a, b, results, max_distance, per_geometry)
    for index, (obstacle, obstacle_geom) in enumerate(zip(obstacles, obstacle_geoms, strict=True)):
        label = obstacle.name or f"obstacles[{index}]"
        for link in dict.fromkeys(workspace.links):
            geoms = [
                g
                for g, owner in zip(workspace.geoms, workspace.links, strict=True)
                if owner == link
            ]
            results = [measure(g, obstacle_geom) for g in geoms]
            found += reduce_pairs(link, label, results, max_distance, per_geometry)
    return found


def reduce_pairs(a, b, results, max_distance, per_geometry):
    """(a, b, distance, point_a, point_b) of each result within reach, or of the first closest."""
    kept = [r for r in results if r[0] <= max_distance]
    if not per_geometry and kept:
        kept = [min(kept, key=lambda r: r[0])]
    return [(a, b, *r) for r in kept]


BRUTE_FORCE = {"pinocchio": brute_force_pinocchio, "mujoco": brute_force_mujoco}


@pytest.mark.parametrize("backend", ["pinocchio", "mujoco"])
@pytest.mark.parametrize("name", ["panda", "ur5", "z1", "talos_left_arm"])
@pytest.mark.parametrize("per_geometry", [False, True])
def test_the_broad_phase_leaves_the_answers_of_every_pair_measured(backend, name, per_geometry):
    """Bitwise the same distances as every pair through coal or MuJoCo, whatever is pruned."""
    robot = load(name, backend=backend)
    rng = np.random.default_rng(7)
    for _ in range(4):
        q = robot.random(rng)
        obstacles = tuple(scene(rng))
        for max_distance in (np.inf, 0.1, 0.02, 0.0, -0.01):
            found = robot.unchecked_distances(
                q, obstacles, True, max_distance, per_geometry=per_geometry
            )
            expected = BRUTE_FORCE[backend](robot, obstacles, max_distance, per_geometry, q)
            assert [(d.a, d.b) for d in found] == [e[:2] for e in expected], max_distance
            for pair, (_, _, distance, point_a, point_b) in zip(found, expected, strict=True):
                assert pair.distance == distance, (pair.a, pair.b, max_distance)
                np.testing.assert_allclose(pair.point_a, point_a, rtol=0, atol=1e-12)
                np.testing.assert_allclose(pair.point_b, point_b, rtol=0, atol=1e-12)


def test_both_backends_bound_the_same_primitives_alike():
    """The balls that prune pairs: the panda's spheres and cylinders, read by each backend."""
    pinocchio_robot, mujoco_robot = load("panda"), load("panda", backend="mujoco")
    q = pinocchio_robot.neutral()
    pinocchio_robot.distances(q)
    mujoco_robot.distances(q)
    ours, theirs = pinocchio_robot._collision_workspace.model.bounds, mujoco_robot._collision.bounds
    np.testing.assert_allclose(theirs.radius, ours.radius, atol=1e-12)
    np.testing.assert_allclose(theirs.inner_radius, ours.inner_radius, atol=1e-12)
    assert np.all(np.isfinite(ours.inner_radius))  # spheres and cylinders: every ball known


def test_a_deep_small_sphere_beats_a_shallow_big_one_inside_a_box():
    """Inside an obstacle a ball's centre has no cheap lower bound: it must not be pruned.

    Nine small spheres deep in a box and one big sphere near its face: the big
    one's upper bound (-0.3) is below what a small one's would be if its centre's
    distance to the box's outside (0) stood for its lower bound.
    """
    small = [
        f'<collision><origin xyz="{x} 0 0"/><geometry><sphere radius="0.02"/></geometry>'
        "</collision>"
        for x in np.linspace(-0.4, 0.4, 9)
    ]
    big = (
        '<collision><origin xyz="0.69 0 0"/><geometry><sphere radius="0.3"/></geometry></collision>'
    )
    urdf = (
        '<robot name="cluster">'
        + link("base")
        + '<link name="cluster">'
        + "".join(small)
        + big
        + "</link>"
        + joint("slide", "base", "cluster", "prismatic", "1 0 0")
        + "</robot>"
    )
    robot = load_urdf(urdf, "cluster")
    box = Box(np.eye(4), [2.0, 2.0, 2.0], name="box")
    (pair,) = robot.distances([0.0], [box], self_collision=False, max_distance=0.1)
    # the sphere at the centre: 1 from every face, less its radius
    np.testing.assert_allclose(pair.distance, -1.02, atol=1e-9)


# -- what the collision model is made of -------------------------------------------------------


def urdf_shapes(name: str) -> list[tuple[str, str, tuple[float, ...]]]:
    """Each collision element of the package's collision URDF: link, kind, URDF size [m]."""
    spec = CATALOG[name]
    root = ET.parse(robots_folder() / (spec.collision_urdf or spec.urdf)).getroot()
    shapes = []
    for element in root.iter("link"):
        for collision in element.findall("collision"):
            shape = collision.find("geometry")[0]
            if shape.tag == "mesh":
                shapes.append((element.get("name"), "convex", ()))
            elif shape.tag == "sphere":
                shapes.append((element.get("name"), "sphere", (float(shape.get("radius")),)))
            elif shape.tag == "box":
                size = tuple(float(x) for x in shape.get("size").split())
                shapes.append((element.get("name"), "box", size))
            else:
                size = (float(shape.get("radius")), float(shape.get("length")))
                shapes.append((element.get("name"), shape.tag, size))
    return shapes


def test_collision_shapes_are_the_urdfs_on_both_backends(both_backends):
    pinocchio_robot, mujoco_robot = both_backends
    ours, theirs = pinocchio_robot.collision_shapes(), mujoco_robot.collision_shapes()
    expected = urdf_shapes(pinocchio_robot.name)
    assert sorted((s.link, s.kind) for s in ours) == sorted((e[0], e[1]) for e in expected)
    primitives = sorted(e for e in expected if e[1] != "convex")
    found = sorted((s.link, s.kind, s.size) for s in ours if s.kind != "convex")
    for (link, kind, size), (_, _, reported) in zip(primitives, found, strict=True):
        np.testing.assert_allclose(reported, size, rtol=1e-12, err_msg=f"{link} {kind}")
    # the same shapes in the same order on MuJoCo; a hull's box from MuJoCo's float vertices
    assert [(s.link, s.kind) for s in theirs] == [(s.link, s.kind) for s in ours]
    for mine, other in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(other.size, mine.size, rtol=1e-6, atol=1e-7)
        assert all(edge > 0 for edge in mine.size)


def test_pair_counts_add_up_and_match_the_reported_pairs(both_backends):
    pinocchio_robot, mujoco_robot = both_backends
    counts = pinocchio_robot.collision_pair_counts()
    assert mujoco_robot.collision_pair_counts() == counts
    links = {s.link for s in pinocchio_robot.collision_shapes()}
    assert sum(counts) == len(links) * (len(links) - 1) // 2
    reported = {(d.a, d.b) for d in pinocchio_robot.distances(pinocchio_robot.middle())}
    assert counts.checked == len(reported)
    # adjacent: moved by one joint, or by a joint and its parent (read off Pinocchio's model)
    model = pinocchio_robot.model
    body = pin.FrameType.BODY
    moved = {link: model.frames[model.getFrameId(link, body)].parentJoint for link in links}

    def is_adjacent(a, b):
        parent_a, parent_b = model.parents[moved[a]], model.parents[moved[b]]
        return (
            moved[a] == moved[b]
            or (moved[a] != 0 and parent_a == moved[b])
            or (moved[b] != 0 and parent_b == moved[a])
        )

    assert counts.adjacent == sum(is_adjacent(a, b) for a in links for b in links if a < b)


def test_panda_pair_counts_name_the_srdfs_disabled_pairs():
    counts = load("panda").collision_pair_counts()
    assert counts == (20, 16, 19)  # 11 links with geometry: 55 pairs


def test_a_robot_without_collision_geometry_says_so_for_shapes_and_counts():
    robot = load_mjcf(
        PRIMITIVES_MJCF.replace("<geom ", '<geom contype="0" conaffinity="0" '), "hand"
    )
    for method in (robot.collision_shapes, robot.collision_pair_counts):
        with pytest.raises(ModelError) as caught:
            method()
        assert caught.value.field == "robot" and "no colliding geoms" in str(caught.value)


def test_mujoco_obstacles_that_change_size_reuse_the_scene_and_agree(both_backends):
    """Sizes are set on the compiled scene (and its bounding radii, as MuJoCo's compiler sets)."""
    pinocchio_robot, mujoco_robot = both_backends
    rng = np.random.default_rng(11)
    q = pinocchio_robot.random(rng)
    base = scene(rng)
    mujoco_robot.distances(q, base)
    compiled = mujoco_robot._collision._placed_scene
    for scale in (0.5, 1.7, 3.0):
        resized = [
            Sphere(base[0].center, 0.1 * scale, name="ball"),
            Box(base[1].pose, [0.3 * scale, 0.2, 0.1 * scale], name="crate"),
            Capsule(base[2].pose, 0.05 * scale, 0.3 * scale, name="pole"),
            Cylinder(base[3].pose, 0.08 * scale, 0.2 * scale, name="can"),
            HalfSpace([0, 0, 1], -0.05 * scale, name="floor"),
        ]
        found = mujoco_robot.distances(q, resized, self_collision=False)
        assert mujoco_robot._collision._placed_scene is compiled
        expected = pinocchio_robot.distances(q, resized, self_collision=False)
        assert [(d.a, d.b) for d in found] == [(d.a, d.b) for d in expected]
        for pair, reference in zip(found, expected, strict=True):
            if reference.distance > -BUNDLED_AGREEMENT:
                np.testing.assert_allclose(
                    pair.distance, reference.distance, atol=BUNDLED_AGREEMENT, err_msg=pair.b
                )
    # the radii set by hand are those MuJoCo's compiler gives the same geoms
    spec = mujoco.MjSpec()
    for index, obstacle in enumerate(resized):
        kind, size = mujoco_shape(obstacle)
        spec.worldbody.add_geom(name=f"g{index}", type=mujoco.mjtGeom(kind), size=list(size))
    reference = spec.compile()
    np.testing.assert_allclose(
        compiled.model.geom_rbound[compiled.geoms], reference.geom_rbound, rtol=1e-12
    )
