"""Compile a robot's URDF chain with MuJoCo, for mink and for the MuJoCo backend.

The MuJoCo model holds the same chain as the Pinocchio one: joints locked off
the chain become fixed joints at their locked values, fixed bodies are kept so
that every URDF link stays a body, and each link also carries a site of the
same name (mink's frame tasks address sites). Links without an ``<inertial>``
get a negligible one, since MuJoCo refuses massless moving bodies; this
changes no kinematics.

Visual elements are stripped. The collision geometry that the Pinocchio
backend measures (the robot's collision URDF, which may be another file than
its kinematics URDF) becomes colliding geoms on the links' bodies:
primitives as MuJoCo primitives, meshes as MuJoCo meshes, which MuJoCo
collides as their convex hulls. The SRDF's ``disable_collisions`` pairs
become ``<exclude>`` pairs, so that the model's self-collision pairs are the
Pinocchio backend's.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import coal
import mujoco
import numpy as np
import pinocchio as pin

from .collision_pairs import srdf_disabled_pairs
from .errors import ModelError
from .pinocchio_robot import PinocchioRobot
from .urdf_collision import CollisionSource, mesh_folders, resolve_mesh

#: Mass [kg] and principal inertia [kg m^2] given to links without an inertial.
PLACEHOLDER_MASS = 1e-3
PLACEHOLDER_INERTIA = 1e-6

#: Mesh files MuJoCo decodes itself (STL only when binary); others (COLLADA, ASCII
#: STL) are read through coal's loader.
MUJOCO_MESH_SUFFIXES = (".stl", ".obj", ".msh")


def _floats(text: str | None, default: tuple[float, float, float]) -> np.ndarray:
    return np.array([float(x) for x in text.split()]) if text else np.array(default)


def _fix_joint(joint: ET.Element, value: float) -> None:
    """Turn a locked joint into a fixed one whose origin includes the locked motion."""
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    xyz = _floats(origin.get("xyz"), (0.0, 0.0, 0.0))
    R = pin.rpy.rpyToMatrix(_floats(origin.get("rpy"), (0.0, 0.0, 0.0)))
    axis_element = joint.find("axis")
    axis = _floats(axis_element.get("xyz") if axis_element is not None else None, (1.0, 0.0, 0.0))
    axis = axis / np.linalg.norm(axis)
    if joint.get("type") == "prismatic":
        xyz = xyz + R @ (axis * value)
    else:
        R = R @ pin.exp3(axis * value)
    origin.set("xyz", " ".join(repr(float(x)) for x in xyz))
    origin.set("rpy", " ".join(repr(float(x)) for x in pin.rpy.matrixToRpy(R)))
    joint.set("type", "fixed")
    for tag in ("axis", "limit", "dynamics", "mimic", "safety_controller", "calibration"):
        for child in joint.findall(tag):
            joint.remove(child)


def chain_urdf_for_mujoco(robot: PinocchioRobot) -> str:
    """Return the robot's URDF with locked joints fixed, geometry stripped, fixed bodies kept."""
    if robot.urdf is None:
        raise ModelError(f"robot {robot.name!r} was not loaded from a URDF", field="robot")
    root = ET.fromstring(robot.urdf)
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name in robot.locked_joints:
            _fix_joint(joint, robot.locked_joints[name])
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for child in link.findall(tag):
                link.remove(child)
        if link.find("inertial") is None:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "mass", {"value": repr(PLACEHOLDER_MASS)})
            i = repr(PLACEHOLDER_INERTIA)
            ET.SubElement(
                inertial,
                "inertia",
                {"ixx": i, "iyy": i, "izz": i, "ixy": "0", "ixz": "0", "iyz": "0"},
            )
    for extension in root.findall("mujoco"):
        root.remove(extension)
    extension = ET.SubElement(root, "mujoco")
    # mesh paths are absolute, so their folders stay; the visuals are stripped already
    ET.SubElement(
        extension,
        "compiler",
        {"fusestatic": "false", "discardvisual": "false", "strippath": "false"},
    )
    return ET.tostring(root, encoding="unicode")


def collision_geom_name(link: str, index: int) -> str:
    """Return the name of a link's ``index``-th collision geom: ``"{link}/collision_{index}"``.

    ``index`` counts the link's ``<collision>`` elements in the collision URDF's order.
    """
    return f"{link}/collision_{index}"


def mujoco_spec(robot: PinocchioRobot) -> mujoco.MjSpec:
    """Return the robot's chain as a MuJoCo spec: a site on every link, its collision geoms.

    See :func:`mujoco_model`, which compiles it.

    Raises:
        ModelError: MuJoCo cannot read the URDF, a mesh file is missing
            (field ``package_dirs``), or a collision element names a link
            the chain lacks.
    """
    try:
        spec = mujoco.MjSpec.from_string(chain_urdf_for_mujoco(robot))
    except ValueError as exc:
        raise ModelError(f"MuJoCo cannot read robot {robot.name!r}: {exc}") from exc
    bodies = {body.name: body for body in spec.bodies if body.name}
    for name, body in bodies.items():
        if name != "world":
            body.add_site(name=name)
    if robot.collision is not None:
        _add_collision_geometry(spec, bodies, robot.collision.source, robot.name)
    return spec


def _add_collision_geometry(
    spec: mujoco.MjSpec, bodies: dict[str, mujoco.MjsBody], source: CollisionSource, robot: str
) -> None:
    """Add the source's ``<collision>`` elements as geoms, its SRDF pairs as excludes."""
    folders = mesh_folders(source)
    for link in ET.fromstring(source.urdf).iter("link"):
        name = link.get("name", "")
        for index, element in enumerate(link.findall("collision")):
            if name not in bodies:
                raise ModelError(
                    f"collision geometry of robot {robot!r}: link {name!r} is not in the chain",
                    field="collision_urdf",
                )
            geom_name = collision_geom_name(name, index)
            origin = element.find("origin")
            rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, pin.rpy.rpyToMatrix(rpy).flatten())
            geom = bodies[name].add_geom(
                name=geom_name,
                pos=_floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0)),
                quat=quat,
            )
            _set_shape(spec, geom, element, geom_name, folders, robot)
    if source.srdf is not None:
        for pair in srdf_disabled_pairs(source.srdf):
            if len(pair) == 2 and pair <= bodies.keys():
                first, second = sorted(pair)
                spec.add_exclude(bodyname1=first, bodyname2=second)


def _set_shape(
    spec: mujoco.MjSpec,
    geom: mujoco.MjsGeom,
    element: ET.Element,
    name: str,
    folders: list[str],
    robot: str,
) -> None:
    """Give a geom the shape of a URDF ``<collision>`` (MuJoCo sizes are half lengths).

    Raises:
        ModelError: The element has no shape qpik reads, or its mesh is missing.
    """
    shape = element.find("geometry/*")
    kind = shape.tag if shape is not None else None
    if shape is None or kind not in ("box", "sphere", "cylinder", "capsule", "mesh"):
        raise ModelError(
            f"collision geometry of robot {robot!r}: {name} has no box, sphere, cylinder, "
            f"capsule or mesh, got {kind!r}",
            field="collision_urdf",
        )
    if kind == "box":
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = _floats(shape.get("size"), (0.0, 0.0, 0.0)) / 2
    elif kind == "sphere":
        geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
        geom.size = [float(shape.get("radius", "0")), 0.0, 0.0]
    elif kind in ("cylinder", "capsule"):
        geom.type = (
            mujoco.mjtGeom.mjGEOM_CYLINDER if kind == "cylinder" else mujoco.mjtGeom.mjGEOM_CAPSULE
        )
        geom.size = [float(shape.get("radius", "0")), float(shape.get("length", "0")) / 2, 0.0]
    else:
        path = resolve_mesh(shape.get("filename", ""), folders, robot)
        scale = _floats(shape.get("scale"), (1.0, 1.0, 1.0))
        mesh = spec.add_mesh(name=name)
        if _mujoco_decodes(path):
            mesh.file = path
            mesh.scale = scale
        else:  # the vertices that Pinocchio reads, through the same loader: their hull is the mesh
            loaded = coal.MeshLoader().load(path, scale)
            mesh.uservert = np.array(loaded.vertices()).reshape(-1)
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = name


def _mujoco_decodes(path: str) -> bool:
    """Return whether MuJoCo reads the mesh file: OBJ, MSH, or a binary STL.

    A binary STL is an 80-byte header, a face count ``n`` and ``50 n`` bytes of
    faces; an ASCII one (``solid ...``), which MuJoCo refuses, is not that size.
    """
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in MUJOCO_MESH_SUFFIXES:
        return False
    if suffix != ".stl":
        return True
    with open(path, "rb") as handle:
        header = handle.read(84)
    return len(header) == 84 and os.path.getsize(path) == 84 + 50 * int.from_bytes(
        header[80:], "little"
    )


def mujoco_model(robot: PinocchioRobot) -> mujoco.MjModel:
    """Return the robot's chain compiled by MuJoCo, a site on every link.

    Joint names and order equal ``robot.joint_names``. Each ``<collision>``
    element of the robot's collision URDF is a colliding geom (``contype =
    conaffinity = 1``) on its link's body, named
    ``collision_geom_name(link, index)``, i.e. ``"{link}/collision_{index}"``
    with ``index`` counting the link's collision elements in file order (the
    geom's body is the link, too: ``model.geom_bodyid``). Box, sphere,
    cylinder and capsule stay primitives (sizes as half lengths, MuJoCo's
    convention); a mesh is a MuJoCo mesh asset of the same name as its geom,
    collided as its convex hull. The SRDF's ``disable_collisions`` pairs are
    the model's ``<exclude>`` pairs. Meshes resolve ``package://`` as the
    Pinocchio backend does (``load_urdf``'s ``package_dirs``, then the
    installed example-robot-data).

    Raises:
        ModelError: MuJoCo cannot compile the URDF, a mesh file is missing,
            or the joints differ.
    """
    return compile_chain(mujoco_spec(robot), robot)


def compile_chain(spec: mujoco.MjSpec, robot: PinocchioRobot) -> mujoco.MjModel:
    """Return :func:`mujoco_spec`'s spec of ``robot`` compiled, its joints checked.

    Raises:
        ModelError: MuJoCo cannot compile the spec, or the joints differ.
    """
    try:
        model = spec.compile()
    except (ValueError, RuntimeError) as exc:
        raise ModelError(f"MuJoCo cannot compile robot {robot.name!r}: {exc}") from exc
    names = tuple(model.joint(i).name for i in range(model.njnt))
    if names != robot.joint_names:
        raise ModelError(f"MuJoCo joints {names} differ from Pinocchio joints {robot.joint_names}")
    return model
