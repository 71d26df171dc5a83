"""A URDF or MJCF file named without its tip frame: the error says ``PATH:TIP`` and lists tips."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from qpik.robots import (
    MissingTipFrame,
    ModelError,
    UnknownRobot,
    load,
    load_mjcf,
    load_urdf,
    mjcf_tip_candidates,
    urdf_tip_candidates,
)
from qpik.robots.catalog import CATALOG, robots_folder
from test_model_loading_mjcf import GRIPPER_ARM_MJCF, MESHED_MJCF

#: Leaf links of the installed URDFs; UR's ``base`` hangs off ``base_link`` by
#: a fixed joint, so it never moves and ends no chain.
URDF_TIPS = {
    "panda": ["panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"],
    "ur5": ["ee_link", "tool0"],
}

#: In model order: each moved body's sites, then the body itself if a leaf.
#: link0 carries no joint, so nothing on it moves.
MJCF_TIPS = ["camera", "camera_mount", "attachment_site", "left_pad", "left_finger", "right_finger"]


def urdf_path(name: str) -> str:
    return str(robots_folder() / CATALOG[name].urdf)


@pytest.mark.parametrize("name", sorted(URDF_TIPS))
def test_urdf_tip_candidates_are_the_moved_leaf_links(name):
    assert urdf_tip_candidates(urdf_path(name)) == URDF_TIPS[name]


@pytest.mark.parametrize("name", sorted(CATALOG))
def test_every_urdf_candidate_ends_a_chain(name):
    tips = urdf_tip_candidates(urdf_path(name))
    assert tips
    for tip in tips:
        robot = load_urdf(urdf_path(name), tip, base_frame=CATALOG[name].base_frame)
        assert robot.dof >= 1 and robot.carriers(robot.frame_id(tip)).all()


def test_mjcf_tip_candidates_are_moved_sites_and_leaf_bodies(tmp_path):
    path = tmp_path / "gripper_arm.xml"
    path.write_text(GRIPPER_ARM_MJCF)
    for source in (GRIPPER_ARM_MJCF, path, str(path)):
        assert mjcf_tip_candidates(source) == MJCF_TIPS
    for tip in MJCF_TIPS:
        robot = load_mjcf(path, tip)
        assert robot.dof >= 1 and robot.carriers(robot.frame_id(tip)).all()


def test_mjcf_candidates_need_no_mesh_files(tmp_path):
    path = tmp_path / "meshed.xml"
    path.write_text(MESHED_MJCF)
    assert mjcf_tip_candidates(path) == MJCF_TIPS
    with pytest.raises(ModelError, match="absent/shell.stl"):
        load_mjcf(path, "camera")  # compiling does open them


def test_bad_sources_for_candidates(tmp_path):
    with pytest.raises(ModelError, match="cannot read URDF file"):
        urdf_tip_candidates(tmp_path / "absent.urdf")
    with pytest.raises(ModelError, match="not valid URDF XML"):
        urdf_tip_candidates("<robot name='x'><link")
    with pytest.raises(ModelError, match="MuJoCo cannot parse the model") as info:
        mjcf_tip_candidates("<mujoco><worldbody><body></mujoco>")
    assert info.value.field == "source"


@pytest.mark.parametrize(
    ("suffix", "kind", "loader", "what", "tips"),
    [
        (".urdf", "URDF", "load_urdf", "leaf links", URDF_TIPS["panda"]),
        (".URDF", "URDF", "load_urdf", "leaf links", URDF_TIPS["panda"]),
        (".xml", "MJCF", "load_mjcf", "sites and leaf bodies", MJCF_TIPS),
    ],
)
def test_load_of_a_bare_model_file_asks_for_its_tip(tmp_path, suffix, kind, loader, what, tips):
    text = GRIPPER_ARM_MJCF if kind == "MJCF" else Path(urdf_path("panda")).read_text()
    path = tmp_path / f"arm{suffix}"
    path.write_text(text)
    with pytest.raises(MissingTipFrame) as info:
        load(str(path))
    error = info.value
    assert str(error) == (
        f"robot: {kind} file '{path}' needs its tip frame: give it as '{path}:TIP' "
        f"(in Python: {loader}(path, tip_frame)); candidate tips, its {what}: {tips}"
    )
    assert error.candidates == tuple(tips) and error.kind == kind and error.source == str(path)
    assert error.field == "robot" and error.code == "invalid_request"
    assert isinstance(error, ModelError)


def test_an_unreadable_bare_model_file_still_asks_for_its_tip(tmp_path):
    path = tmp_path / "absent.urdf"
    with pytest.raises(MissingTipFrame, match="give it as '.*absent.urdf:TIP'") as info:
        load(str(path))
    assert info.value.candidates is None
    assert "its leaf links cannot be listed: source: cannot read URDF file" in str(info.value)
    assert isinstance(info.value.__cause__, ModelError)
    with pytest.raises(MissingTipFrame, match="its sites and leaf bodies cannot be listed"):
        load(str(tmp_path / "absent.xml"))


def test_a_model_without_moving_frames(tmp_path):
    path = tmp_path / "statue.xml"
    path.write_text(
        "<mujoco><worldbody><body name='b'><geom size='0.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(MissingTipFrame, match="it has no sites and leaf bodies moved by a joint"):
        load(str(path))


def test_other_names_stay_unknown_robots():
    for name in ("kuka", "arm.stl", "panda.yaml"):
        with pytest.raises(UnknownRobot, match=f"unknown robot '{name}'"):
            load(name)


def test_qpik_serve_with_a_bare_urdf_names_the_tip_and_candidates():
    """The user's command, as a process: ``qpik serve --robot arm.urdf`` without ``:TIP``."""
    path = urdf_path("ur5")
    code = "import sys; from qpik.service.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [sys.executable, "-c", code, "serve", "--robot", path],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1
    assert done.stderr.strip() == (
        f"qpik serve: invalid_request: robot: URDF file '{path}' needs its tip frame: "
        f"give it as '{path}:TIP' (in Python: load_urdf(path, tip_frame)); "
        "candidate tips, its leaf links: ['ee_link', 'tool0']"
    )
