"""Compile a robot's URDF chain with MuJoCo, for mink and for the MuJoCo backend.

The MuJoCo model holds the same chain as the Pinocchio one: joints locked off
the chain become fixed joints at their locked values, meshes and collision
geometry are stripped (kinematics needs none), fixed bodies are kept so that
every URDF link stays a body, and each link also carries a site of the same
name (mink's frame tasks address sites). Links without an ``<inertial>`` get
a negligible one, since MuJoCo refuses massless moving bodies; this changes
no kinematics.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin

from .errors import ModelError
from .pinocchio_robot import PinocchioRobot

#: Mass [kg] and principal inertia [kg m^2] given to links without an inertial.
PLACEHOLDER_MASS = 1e-3
PLACEHOLDER_INERTIA = 1e-6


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
    """Return the robot's URDF with locked joints fixed, meshes stripped, fixed bodies kept."""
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
    ET.SubElement(
        extension, "compiler", {"fusestatic": "false", "discardvisual": "true", "strippath": "true"}
    )
    return ET.tostring(root, encoding="unicode")


def mujoco_model(robot: PinocchioRobot) -> mujoco.MjModel:
    """Return the robot's chain compiled by MuJoCo, a site on every link.

    Joint names and order equal ``robot.joint_names``.

    Raises:
        ModelError: MuJoCo cannot compile the URDF, or the joints differ.
    """
    try:
        spec = mujoco.MjSpec.from_string(chain_urdf_for_mujoco(robot))
        for body in spec.bodies:
            if body.name and body.name != "world":
                body.add_site(name=body.name)
        model = spec.compile()
    except (ValueError, RuntimeError) as exc:
        raise ModelError(f"MuJoCo cannot compile robot {robot.name!r}: {exc}") from exc
    names = tuple(model.joint(i).name for i in range(model.njnt))
    if names != robot.joint_names:
        raise ModelError(f"MuJoCo joints {names} differ from Pinocchio joints {robot.joint_names}")
    return model
