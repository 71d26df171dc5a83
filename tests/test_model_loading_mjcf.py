"""MJCF loading rules: joints off the chain are locked, as a URDF's are; meshes must exist.

The MuJoCo robot computes on the full model with the locked joints at their
values. Held against Pinocchio's own MJCF parser reduced by
``buildReducedModel`` at the same values, and against MuJoCo's full-model
Jacobian with the locked columns dropped, on seeded random configurations.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import InvalidInput, ModelError, MujocoRobot, UnknownFrame, load_mjcf
from qpik.solvers import DiffIK, FrameTask

#: A Panda-shaped arm written for these tests: a hand with two finger slides
#: tied by a tendon, an equality and an actuator, a home keyframe of the full
#: qpos, and a camera pan joint on a side branch listed before ``joint2``, so
#: the chain to the hand skips a locked joint (joint ids 0, 2, 3, 4). The root
#: body sits at the world origin: Pinocchio's MJCF parser drops a root body's
#: own placement (the bases link2 and link3 below are off the origin).
GRIPPER_ARM_MJCF = """<mujoco model="gripper_arm">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint axis="0 0 1" range="-2.9 2.9"/>
    <geom type="sphere" size="0.03"/>
    <default class="finger">
      <joint type="slide" axis="0 1 0" range="0 0.04"/>
      <geom type="box" size="0.01 0.01 0.02"/>
    </default>
  </default>
  <worldbody>
    <body name="link0">
      <geom type="cylinder" size="0.06 0.05"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1"/>
        <geom/>
        <body name="camera_mount" pos="0.05 0 0.1">
          <joint name="pan" range="-1 1"/>
          <geom type="box" size="0.02 0.02 0.02"/>
          <site name="camera" pos="0.03 0 0" euler="0 1.2 0"/>
        </body>
        <body name="link2" quat="1 -1 0 0">
          <joint name="joint2" range="-1.76 1.76"/>
          <geom/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <joint name="joint3"/>
            <geom/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <joint name="joint4" range="-3.07 -0.07"/>
              <geom/>
              <body name="hand" pos="-0.0825 0.384 0" quat="0.9238795 0 0 -0.3826834">
                <geom type="box" size="0.02 0.1 0.03"/>
                <site name="attachment_site" pos="0 0 0.1034"/>
                <body name="left_finger" pos="0 0 0.0584">
                  <joint name="finger_joint1" class="finger"/>
                  <geom class="finger"/>
                  <site name="left_pad" pos="0 0.005 0.045"/>
                </body>
                <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                  <joint name="finger_joint2" class="finger"/>
                  <geom class="finger"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="split">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2"/>
  </equality>
  <actuator>
    <position name="grip" tendon="split" ctrlrange="0 0.04" kp="100"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 0 -1.57 0.04 0.04"/>
  </keyframe>
</mujoco>"""

#: The same arm with asset files that do not exist: the camera mount's only
#: geom (so its only mass) a textured mesh, and a visual mesh on the hand.
MESHED_MJCF = (
    GRIPPER_ARM_MJCF.replace(
        "<worldbody>",
        """<asset>
    <mesh name="shell" file="absent/shell.stl"/>
    <texture name="paint" type="2d" file="absent/paint.png"/>
    <material name="painted" texture="paint"/>
  </asset>
  <worldbody>""",
    )
    .replace(
        '<geom type="box" size="0.02 0.02 0.02"/>',
        '<geom type="mesh" mesh="shell" material="painted"/>',
    )
    .replace(
        '<geom type="box" size="0.02 0.1 0.03"/>',
        '<geom type="box" size="0.02 0.1 0.03"/><geom name="hand_shell" type="mesh" mesh="shell"/>',
    )
)

JOINTS = ("joint1", "pan", "joint2", "joint3", "joint4", "finger_joint1", "finger_joint2")
ARM = ("joint1", "joint2", "joint3", "joint4")
REFERENCES = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}

#: (tip, base, locked_joints given, chain, locked values used), the chain
#: contiguous (camera: joint ids 0, 1) or not (the hand: 0, 2, 3, 4).
CASES = {
    "attachment": (
        "attachment_site",
        None,
        None,
        ARM,
        {"pan": 0.0, "finger_joint1": 0.0, "finger_joint2": 0.0},
    ),
    "attachment-open": (
        "attachment_site",
        None,
        {"finger_joint1": 0.04, "finger_joint2": 0.03, "pan": -0.5},
        ARM,
        {"pan": -0.5, "finger_joint1": 0.04, "finger_joint2": 0.03},
    ),
    "left-pad": (
        "left_pad",
        None,
        {"finger_joint2": 0.02},
        ARM + ("finger_joint1",),
        {"pan": 0.0, "finger_joint2": 0.02},
    ),
    "camera": (
        "camera",
        None,
        {"joint4": -1.0},
        ("joint1", "pan"),
        {"joint2": 0.0, "joint3": 0.0, "joint4": -1.0, "finger_joint1": 0.0, "finger_joint2": 0.0},
    ),
    # joints above the base move the base only: they are off the chain, locked
    "hand-from-link2": (
        "hand",
        "link2",
        {"joint1": 0.3, "joint2": -0.4},
        ("joint3", "joint4"),
        {"joint1": 0.3, "pan": 0.0, "joint2": -0.4, "finger_joint1": 0.0, "finger_joint2": 0.0},
    ),
    # joint4's range is [-3.07, -0.07]: 0 clipped into it
    "pad-clipped": (
        "left_pad",
        "link3",
        None,
        ("joint4", "finger_joint1"),
        {"joint1": 0.0, "pan": 0.0, "joint2": 0.0, "joint3": 0.0, "finger_joint2": 0.0},
    ),
}


@pytest.fixture(scope="module")
def mjcf_path(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("mjcf") / "gripper_arm.xml"
    path.write_text(GRIPPER_ARM_MJCF)
    return path


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request: pytest.FixtureRequest, mjcf_path) -> tuple[MujocoRobot, tuple]:
    tip, base, given, _, _ = CASES[request.param]
    return load_mjcf(mjcf_path, tip, base_frame=base, locked_joints=given), CASES[request.param]


def test_off_chain_joints_are_locked(case):
    robot, (tip, base, _, chain, locked) = case
    assert robot.joint_names == chain and robot.dof == len(chain)
    assert robot.locked_joints == locked
    assert robot.lower.shape == robot.upper.shape == robot.velocity_limit.shape == (len(chain),)
    assert robot.tip_frame == tip and robot.base_frame == (base or "world")
    assert robot.configuration.q.shape == (len(JOINTS),)  # the MuJoCo model keeps every joint
    with pytest.raises(InvalidInput, match=f"expected {len(chain)} finite floats"):
        robot.fk(np.zeros(len(JOINTS)))


def pinocchio_reduced(path, locked: dict[str, float]) -> tuple[pin.Model, pin.Data]:
    """The same MJCF through Pinocchio's parser, reduced at the same locked values."""
    full = pin.buildModelFromMJCF(str(path))
    q_lock = pin.neutral(full)
    for joint, value in locked.items():
        q_lock[full.joints[full.getJointId(joint)].idx_q] = value
    model = pin.buildReducedModel(full, [full.getJointId(j) for j in locked], q_lock)
    return model, model.createData()


def pinocchio_pose_and_jacobians(model, data, q, frame, base):
    """The frame's pose in the base frame and its three Jacobians, by Pinocchio."""
    frame_id = model.getFrameId(frame)
    Js = {r: pin.computeFrameJacobian(model, data, q, frame_id, e) for r, e in REFERENCES.items()}
    pin.framesForwardKinematics(model, data, q)  # the Jacobian placed only the frame itself
    world_frame = data.oMf[frame_id]
    world_base = data.oMf[model.getFrameId(base)] if base else pin.SE3.Identity()
    base_world = world_base.inverse()
    # re-expressed in the base frame: a twist by base_world's action matrix
    Js["world"] = base_world.toActionMatrix() @ Js["world"]
    Js["world_aligned"] = np.kron(np.eye(2), base_world.rotation) @ Js["world_aligned"]
    return (base_world * world_frame).homogeneous, Js


FRAMES = ("attachment_site", "hand", "left_pad", "left_finger", "right_finger", "camera", "link4")


def test_kinematics_equal_pinocchio_reduced_model(case, mjcf_path, rng):
    robot, (_, base, _, chain, locked) = case
    model, data = pinocchio_reduced(mjcf_path, locked)
    assert tuple(model.names[1:]) == chain
    for _ in range(20):
        q = robot.random(rng)
        for frame in FRAMES:
            pose, Js = pinocchio_pose_and_jacobians(model, data, q, frame, base)
            np.testing.assert_allclose(robot.fk(q, frame), pose, atol=1e-12)
            for reference, J in Js.items():
                np.testing.assert_allclose(
                    robot.jacobian(q, frame, reference), J, atol=1e-12, err_msg=reference
                )
                np.testing.assert_allclose(
                    robot.geometric_jacobian(q, frame, reference), J, atol=1e-12
                )


def test_jacobian_is_the_full_models_without_locked_columns(case, mjcf_path, rng):
    robot, (tip, base, _, chain, locked) = case
    model = mujoco.MjModel.from_xml_path(str(mjcf_path))
    data = mujoco.MjData(model)
    columns = [JOINTS.index(j) for j in chain]
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for _ in range(20):
        q = robot.random(rng)
        data.qpos[:] = [locked[j] if j in locked else q[chain.index(j)] for j in JOINTS]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, model.site("left_pad").id)
        J_world = np.vstack([jacp[:, columns], jacr[:, columns]])
        if base is not None:
            R = data.xmat[model.body(base).id].reshape(3, 3).T  # base <- world
            J_world = np.vstack([R @ J_world[:3], R @ J_world[3:]])
        np.testing.assert_allclose(robot.jacobian(q, "left_pad"), J_world, atol=1e-12)


TWO_LINK_MJCF = """<mujoco model="two_link">
  <compiler angle="radian"/>
  <worldbody>
    <body name="upper" pos="0 0 0.2" euler="0.3 0 0">{side}
      <joint name="shoulder" axis="0 0 1" range="-2 2"/>
      <geom type="sphere" size="0.05"/>
      <body name="lower" pos="0.4 0 0">
        <joint name="elbow" axis="0 1 0" range="-2 2"/>
        <geom type="sphere" size="0.05"/>
        <site name="tip" pos="0.3 0.05 0" euler="0 0.2 0.1"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""

#: A side body listed first: its joint gets id 0, and the chain is ids 1, 2.
SIDE_BODY = """
      <body name="side" pos="0 0.1 0"><joint name="side" axis="1 0 0"/>
        <geom type="sphere" size="0.02"/></body>"""


def test_without_locked_joints_the_same_kinematics(rng):
    """A model with nothing to lock takes no copy or slice: the same numbers as with one locked."""
    plain = load_mjcf(TWO_LINK_MJCF.format(side=""), "tip")
    sided = load_mjcf(TWO_LINK_MJCF.format(side=SIDE_BODY), "tip", locked_joints={"side": 0.7})
    assert plain.locked_joints == {} and sided.locked_joints == {"side": 0.7}
    assert plain.joint_names == sided.joint_names == ("shoulder", "elbow")
    for _ in range(20):
        q = plain.random(rng)
        for frame in ("tip", "lower", "upper"):
            np.testing.assert_allclose(plain.fk(q, frame), sided.fk(q, frame), atol=1e-15)
            np.testing.assert_array_equal(
                plain.carriers(plain.frame_id(frame)), sided.carriers(sided.frame_id(frame))
            )
            for reference in REFERENCES:
                J = plain.jacobian(q, frame, reference)
                np.testing.assert_allclose(J, sided.jacobian(q, frame, reference), atol=1e-15)
                np.testing.assert_allclose(
                    plain.geometric_jacobian(q, frame, reference), J, atol=1e-12
                )


def test_copies_keep_the_locked_values(mjcf_path, rng):
    robot = load_mjcf(mjcf_path, "left_pad", locked_joints={"finger_joint2": 0.03, "pan": 0.7})
    other = robot.copy()
    assert other.locked_joints == robot.locked_joints and other.joint_names == robot.joint_names
    q = robot.random(rng)
    np.testing.assert_array_equal(other.fk(q, "right_finger"), robot.fk(q, "right_finger"))
    np.testing.assert_array_equal(other.jacobian(q), robot.jacobian(q))


def test_locked_values_move_the_off_chain_bodies(mjcf_path, rng):
    closed = load_mjcf(mjcf_path, "attachment_site")
    opened = load_mjcf(
        mjcf_path, "attachment_site", locked_joints={"finger_joint1": 0.04, "finger_joint2": 0.04}
    )
    q = closed.random(rng)
    np.testing.assert_array_equal(closed.fk(q), opened.fk(q))
    # the left finger slides 0.04 m along the hand's y axis
    hand = closed.fk(q, "hand")
    gap = opened.fk(q, "left_finger")[:3, 3] - closed.fk(q, "left_finger")[:3, 3]
    np.testing.assert_allclose(hand[:3, :3].T @ gap, [0.0, 0.04, 0.0], atol=1e-12)


def test_a_step_and_an_ik_on_the_chain(mjcf_path, rng):
    robot = load_mjcf(mjcf_path, "attachment_site")
    ik = DiffIK(robot)
    q = robot.middle()
    target = robot.fk(np.clip(q + 0.1, robot.lower, robot.upper))
    result = ik.step(q, [FrameTask("attachment_site", target)], 0.01)
    assert result.velocity.shape == (4,)
    J = robot.jacobian(q)
    assert np.linalg.norm(J @ result.velocity) > 0.0


def test_locked_joint_errors(mjcf_path):
    with pytest.raises(InvalidInput, match="locked_joints: expected joint names of the model"):
        load_mjcf(mjcf_path, "attachment_site", locked_joints={"finger_joint3": 0.0})
    with pytest.raises(InvalidInput, match="joints off the chain, 'joint2' is on it") as info:
        load_mjcf(mjcf_path, "attachment_site", locked_joints={"joint2": 0.1})
    assert info.value.field == "locked_joints"
    with pytest.raises(ModelError, match="no joint moves 'hand' relative to 'hand'") as error:
        load_mjcf(mjcf_path, "hand", base_frame="hand")
    assert error.value.field == "tip_frame"
    with pytest.raises(UnknownFrame, match="no frame 'gripper'") as frame:
        load_mjcf(mjcf_path, "gripper")
    assert frame.value.field == "tip_frame"
    with pytest.raises(UnknownFrame, match="no frame 'table'") as frame:
        load_mjcf(mjcf_path, "hand", base_frame="table")
    assert frame.value.field == "base_frame"


DOCS = Path(__file__).resolve().parents[1] / "docs" / "robots.md"


def documented_mesh_procedure() -> str:
    """The Python block of docs/robots.md's "Meshes must exist." rule, as written there."""
    text = DOCS.read_text(encoding="utf-8")
    rule = text[text.index("**Meshes must exist.**") :]
    start = rule.index("```python\n") + len("```python\n")
    return textwrap.dedent(rule[start : rule.index("```", start)])


def test_missing_mesh_files_fail_to_compile(tmp_path):
    path = tmp_path / "panda.xml"
    path.write_text(MESHED_MJCF)
    with pytest.raises(ModelError, match="MuJoCo cannot compile the model: .*absent/shell.stl"):
        load_mjcf(path, "hand")


def test_the_documented_mesh_procedure_loads_the_kinematics(tmp_path, monkeypatch, rng):
    (tmp_path / "panda.xml").write_text(MESHED_MJCF)
    monkeypatch.chdir(tmp_path)  # the procedure names "panda.xml"
    namespace: dict[str, object] = {}
    exec(documented_mesh_procedure(), namespace)
    robot = namespace["robot"]
    assert isinstance(robot, MujocoRobot) and robot.joint_names == ARM
    assert "hand_shell" not in robot.frames and "camera_mount" in robot.frames
    meshless = load_mjcf(GRIPPER_ARM_MJCF, "hand")
    for _ in range(10):
        q = robot.random(rng)
        for frame in ("hand", "camera", "camera_mount", "left_pad"):
            np.testing.assert_allclose(robot.fk(q, frame), meshless.fk(q, frame), atol=1e-12)
        np.testing.assert_allclose(robot.jacobian(q), meshless.jacobian(q), atol=1e-12)
