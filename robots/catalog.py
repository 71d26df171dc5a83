"""The bundled robots: real arms from the ``example-robot-data`` package."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import NoReturn

from .errors import InvalidInput, MissingTipFrame, ModelError, UnknownRobot
from .example_robot_data import robots_folder
from .loader import load_urdf, urdf_tip_candidates
from .mujoco_model import compile_chain, mujoco_spec
from .mujoco_robot import MujocoRobot, mjcf_tip_candidates
from .pinocchio_robot import PinocchioRobot
from .robot import Robot

#: The kinematics backends a bundled robot can be loaded with.
BACKENDS = ("pinocchio", "mujoco")


@dataclass(frozen=True)
class RobotSpec:
    """Where a bundled robot's URDF is and which chain of it qpik uses.

    Attributes:
        collision_urdf: A URDF with the same joints whose ``<collision>``
            elements are the robot's collision geometry (default: ``urdf``'s).
        srdf: The package's SRDF, whose ``disable_collisions`` pairs are not
            checked for self-collision, or None.
    """

    urdf: str
    tip_frame: str
    base_frame: str
    locked_joints: dict[str, float] = field(default_factory=dict)
    collision_urdf: str | None = None
    srdf: str | None = None


#: Bundled robots. URDF paths are relative to example-robot-data's ``robots`` folder.
CATALOG: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        "panda_description/urdf/panda.urdf",
        "panda_hand_tcp",
        "panda_link0",
        {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
        # spheres and cylinders: fast primitives instead of the mesh hulls
        collision_urdf="panda_description/urdf/panda_collision.urdf",
        srdf="panda_description/srdf/panda.srdf",
    ),
    "ur3": RobotSpec("ur_description/urdf/ur3_robot.urdf", "tool0", "base_link"),
    "ur5": RobotSpec(
        "ur_description/urdf/ur5_robot.urdf",
        "tool0",
        "base_link",
        srdf="ur_description/srdf/ur5.srdf",
    ),
    "ur10": RobotSpec("ur_description/urdf/ur10_robot.urdf", "tool0", "base_link"),
    "kinova": RobotSpec(
        "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", "j2s6s200_link_base"
    ),
    "xarm7": RobotSpec("xarm_description/urdf/xarm7.urdf", "link_eef", "link_base"),
    "z1": RobotSpec(
        "z1_description/urdf/z1.urdf", "gripperStator", "link00", {"jointGripper": 0.0}
    ),
    "so101": RobotSpec(
        "so_arm_description/urdf/so101.urdf", "gripper_frame_link", "base_link", {"gripper": 0.0}
    ),
    "talos_left_arm": RobotSpec(
        "talos_data/robots/talos_left_arm.urdf",
        "wrist_left_ft_tool_link",
        "arm_left_1_link",
        {"gripper_left_joint": 0.0},
        srdf="talos_data/srdf/talos.srdf",
    ),
}


#: Model files by suffix (as ``qpik serve --robot PATH:TIP`` takes them): the
#: kind, and the frames that :func:`load` offers as tips when one is named bare.
MODEL_FILES = {".urdf": ("URDF", urdf_tip_candidates), ".xml": ("MJCF", mjcf_tip_candidates)}


def available() -> list[str]:
    """Return the names of the bundled robots, sorted."""
    return sorted(CATALOG)


@cache
def _load_cached(name: str) -> PinocchioRobot:
    spec = CATALOG[name]
    folder = robots_folder()
    return load_urdf(
        folder / spec.urdf,
        spec.tip_frame,
        base_frame=spec.base_frame,
        locked_joints=spec.locked_joints,
        name=name,
        srdf=None if spec.srdf is None else folder / spec.srdf,
        collision_urdf=None if spec.collision_urdf is None else folder / spec.collision_urdf,
    )


@cache
def _mujoco_cached(name: str) -> MujocoRobot:
    urdf_robot = _load_cached(name)
    spec = mujoco_spec(urdf_robot)
    return MujocoRobot(
        compile_chain(spec, urdf_robot),
        name=name,
        tip_frame=urdf_robot.tip_frame,
        base_frame=urdf_robot.base_frame,
        velocity_limits=dict(zip(urdf_robot.joint_names, urdf_robot.velocity_limit, strict=True)),
        spec=spec,
        geom_frames=False,
    )


def load(name: str, backend: str = "pinocchio") -> Robot:
    """Return a bundled robot by name, with its own workspace.

    The model is parsed once per process; each call returns a fresh robot
    (its own workspace) on that model.

    Args:
        name: One of :func:`available`.
        backend: ``"pinocchio"`` (the URDF through Pinocchio) or ``"mujoco"``
            (the same URDF compiled by MuJoCo, computed through mink).

    Raises:
        UnknownRobot: ``name`` is not in :func:`available`.
        MissingTipFrame: ``name`` is a URDF or MJCF file (``.urdf``, ``.xml``),
            which needs a tip frame (:func:`load_urdf`, :func:`load_mjcf`).
        InvalidInput: ``backend`` is not one of :data:`BACKENDS`.
    """
    if not isinstance(name, str) or name not in CATALOG:
        _not_bundled(name)
    if backend == "pinocchio":
        return _load_cached(name).copy()
    if backend == "mujoco":
        return _mujoco_cached(name).copy()
    raise InvalidInput("backend", f"one of {list(BACKENDS)}", repr(backend))


def _not_bundled(name: object) -> NoReturn:
    """Raise for a name that is not bundled, listing tip frames if it is a model file."""
    suffix = Path(name).suffix.lower() if isinstance(name, str) else ""
    if not isinstance(name, str) or suffix not in MODEL_FILES:
        raise UnknownRobot(str(name), available())
    kind, candidates = MODEL_FILES[suffix]
    try:
        tips = candidates(name)
    except ModelError as exc:
        raise MissingTipFrame(name, kind, None, unreadable=exc.message) from exc
    raise MissingTipFrame(name, kind, tips)
