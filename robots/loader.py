"""Build a :class:`Robot` from a URDF: continuous joints, locked joints, chain reduction.

How URDF details are handled (also in ``docs/robots.md``):

* Meshes are not loaded with the robot: only the kinematic tree is parsed, so
  a URDF whose mesh files are missing loads fine. The ``<collision>`` elements
  are read on the first :meth:`~qpik.robots.robot.Robot.distances` call
  (``qpik.robots.urdf_collision``), which names a missing mesh file.
* A ``continuous`` joint becomes a ``revolute`` joint with range [-pi, pi]
  (every orientation of it stays reachable, and ``q`` keeps one number per joint).
  A ``revolute`` joint without ``lower``/``upper`` (read as 0, 0) is unlimited.
* A joint whose URDF velocity limit is missing or zero gets ``inf``: no
  velocity limit is applied to it. (urdfdom rejects a ``<limit>`` without a
  ``velocity`` attribute; qpik fills in 0, meaning none, before parsing.)
* Joints that are not on the chain from ``base_frame`` to ``tip_frame`` are
  locked (``pinocchio.buildReducedModel``) at the value given in
  ``locked_joints``, else at 0 clipped into the joint's range.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .errors import InvalidInput, ModelError, UnknownFrame
from .pinocchio_robot import PinocchioRobot
from .urdf_collision import CollisionSource, split_capsules

#: Range given to continuous joints [rad].
CONTINUOUS_RANGE = (-math.pi, math.pi)


def _read_source(source: str | os.PathLike[str]) -> str:
    text = str(source)
    if text.lstrip().startswith("<"):
        return text
    try:
        with open(text, encoding="utf-8") as handle:
            return handle.read()
    except OSError as exc:
        raise ModelError(f"source: cannot read URDF file {text!r}: {exc}", field="source") from exc


def _normalise_joints(urdf: str) -> str:
    """Bound continuous joints and give every ``<limit>`` the attributes urdfdom insists on."""
    root = _parse(urdf)
    for limit in root.iter("limit"):
        for attribute in ("velocity", "effort"):
            if limit.get(attribute) is None:
                limit.set(attribute, "0")
    for joint in root.iter("joint"):
        if joint.get("type") != "continuous":
            continue
        joint.set("type", "revolute")
        bounds = joint.find("limit")
        if bounds is None:
            bounds = ET.SubElement(joint, "limit", {"effort": "0", "velocity": "0"})
        bounds.set("lower", repr(CONTINUOUS_RANGE[0]))
        bounds.set("upper", repr(CONTINUOUS_RANGE[1]))
    return ET.tostring(root, encoding="unicode")


def _frame_index(model: pin.Model, name: str, field: str, robot: str) -> int:
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if not ids:
        raise UnknownFrame(name, robot, field=field)
    bodies = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    return (bodies or ids)[0]


def _chain_joints(model: pin.Model, base_id: int, tip_id: int) -> list[int]:
    """Return the joint ids between the base frame's body and the tip frame's body."""
    tip_support = list(model.supports[model.frames[tip_id].parentJoint])
    base_support = set(model.supports[model.frames[base_id].parentJoint])
    return [j for j in tip_support if j != 0 and j not in base_support]


def _build_model(
    urdf: str,
    tip_frame: str,
    base_frame: str | None,
    locked_joints: Mapping[str, float] | None,
    name: str,
) -> tuple[pin.Model, str, str, dict[str, float]]:
    urdf = _normalise_joints(urdf)
    try:
        # without capsules, which urdfdom refuses (on stderr) and kinematics ignores
        full = pin.buildModelFromXML(split_capsules(urdf)[0])
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"source: Pinocchio cannot build the URDF: {exc}", field="source") from exc
    if full.nq != full.nv:
        raise ModelError(
            "source: only revolute, continuous and prismatic joints are supported", field="source"
        )
    base_name = base_frame if base_frame is not None else full.frames[1].name
    tip_id = _frame_index(full, tip_frame, "tip_frame", name)
    base_id = _frame_index(full, base_name, "base_frame", name)
    chain = set(_chain_joints(full, base_id, tip_id))
    if not chain:
        raise ModelError(
            f"tip_frame: no joint moves {tip_frame!r} relative to {base_name!r}", field="tip_frame"
        )
    locked = dict(locked_joints or {})
    unknown = sorted(set(locked) - set(full.names[1:]))
    if unknown:
        raise InvalidInput("locked_joints", f"joint names of the model, got {unknown}")
    q_lock = np.clip(np.zeros(full.nq), full.lowerPositionLimit, full.upperPositionLimit)
    to_lock = []
    for joint_id in range(1, full.njoints):
        joint_name = full.names[joint_id]
        index = full.joints[joint_id].idx_q
        if joint_name in locked:
            if joint_id in chain:
                raise InvalidInput(
                    "locked_joints", f"joints off the chain, {joint_name!r} is on it"
                )
            q_lock[index] = float(locked[joint_name])
        if joint_id not in chain:
            to_lock.append(joint_id)
    model = pin.buildReducedModel(full, to_lock, q_lock) if to_lock else full
    model.name = name
    locked_values = {full.names[j]: float(q_lock[full.joints[j].idx_q]) for j in to_lock}
    return model, base_name, urdf, locked_values


def load_urdf(
    source: str | os.PathLike[str],
    tip_frame: str,
    base_frame: str | None = None,
    locked_joints: Mapping[str, float] | None = None,
    name: str | None = None,
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    srdf: str | os.PathLike[str] | None = None,
    collision_urdf: str | os.PathLike[str] | None = None,
) -> PinocchioRobot:
    """Load a serial chain from a URDF path or URDF XML text.

    Args:
        source: Path to a ``.urdf`` file, or the XML itself.
        tip_frame: Frame (link or fixed joint) at the end of the chain.
        base_frame: Frame in which poses and Jacobians are expressed
            (default: the URDF's root link).
        locked_joints: Values [rad or m] for joints off the chain (default 0,
            clipped into range).
        name: Robot name (default: the URDF's robot name).
        package_dirs: Folders in which ``package://NAME/...`` mesh paths of
            ``<collision>`` elements resolve, searched before the URDF file's
            own folder and the installed example-robot-data.
        srdf: Path of an SRDF whose ``<disable_collisions>`` link pairs are
            left out of self-collision.
        collision_urdf: Path or text of a URDF with the same joints whose
            ``<collision>`` elements give the geometry (default: ``source``'s).

    Raises:
        ModelError: The URDF cannot be read or built, or the chain is empty.
        UnknownFrame: ``tip_frame`` or ``base_frame`` does not exist.
    """
    urdf = _read_source(source)
    robot_name = name or _urdf_name(urdf)
    model, base_name, chain_urdf, locked = _build_model(
        urdf, tip_frame, base_frame, locked_joints, robot_name
    )
    collision_text = (
        chain_urdf if collision_urdf is None else _normalise_joints(_read_source(collision_urdf))
    )
    return PinocchioRobot(
        model,
        name=robot_name,
        tip_frame=tip_frame,
        base_frame=base_name,
        urdf=chain_urdf,
        locked_joints=locked,
        collision=CollisionSource(
            collision_text,
            _mesh_folders(package_dirs, source),
            None if srdf is None else os.fspath(srdf),
        ),
    )


def _mesh_folders(
    package_dirs: Sequence[str | os.PathLike[str]], source: str | os.PathLike[str]
) -> tuple[str, ...]:
    """Return where meshes resolve: the user's folders, then the URDF file's own.

    The installed example-robot-data is searched after these, when the
    geometry is built (finding it takes 15 ms, which loading does not pay).
    """
    folders = [os.fspath(folder) for folder in package_dirs]
    text = str(source)
    if not text.lstrip().startswith("<"):
        folders.append(os.path.dirname(os.path.abspath(text)))
    return tuple(folders)


def urdf_tip_candidates(source: str | os.PathLike[str]) -> list[str]:
    """Return the URDF's leaf links that a joint moves, in file order: likely tip frames.

    A leaf link is the child of no joint. One attached to the root by fixed
    joints only (a UR arm's ``base``) never moves, so it ends no chain.

    Raises:
        ModelError: The URDF cannot be read or is not valid XML.
    """
    root = _parse(_read_source(source))
    joints = {}  # child link -> (parent link, joint type)
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            joints[child.get("link", "")] = (parent.get("link", ""), joint.get("type", ""))
    parents = {parent for parent, _ in joints.values()}
    links = [link.get("name", "") for link in root.findall("link")]
    return [link for link in links if link and link not in parents and _moved(link, joints)]


def _moved(link: str, joints: Mapping[str, tuple[str, str]]) -> bool:
    """Return whether a joint other than a fixed one lies between the root link and ``link``."""
    seen = set()
    while link in joints and link not in seen:  # a malformed URDF may loop
        seen.add(link)
        link, joint_type = joints[link]
        if joint_type != "fixed":
            return True
    return False


def _parse(urdf: str) -> ET.Element:
    try:
        return ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise ModelError(f"source: not valid URDF XML: {exc}", field="source") from exc


def _urdf_name(urdf: str) -> str:
    return _parse(urdf).get("name") or "robot"
