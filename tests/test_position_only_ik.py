"""Position-only IK: a target that gives a position and no orientation, everywhere.

The library (``solve_ik`` / ``iterative_ik`` with a 3-vector), the protocol
(``{"position"}`` alone, one target and batches) over a real worker, the client
(``ik``, ``ik_many``) and the CLI (``--target X Y Z``): the position is reached,
``success`` depends on it alone, and the reported errors equal an independent
computation from forward kinematics of the answer.
"""

from __future__ import annotations

import json
import math
import os
import subprocess

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from qpik.robots import InvalidInput, Robot, load
from qpik.service.cli import main
from qpik.service.codec import pose_to_json
from qpik.service.schemas import COMMON, SCHEMAS
from qpik.solvers import iterative_ik, solve_ik
from referencing import Registry, Resource
from service_helpers import (
    QPIK,
    client_fixture,
    only_reply,
    session_fixture,
    worker_fixture,
)

TOLERANCE = 1e-5
#: Generous: the tests check answers, not speed.
BUDGET_MS = 500.0
TARGETS = 6

REGISTRY = Registry().with_resource("urn:qpik:common", Resource.from_contents(COMMON))


def validate(schema: str, body: dict) -> list[str]:
    validator = Draft202012Validator(SCHEMAS[schema], registry=REGISTRY)
    return [e.message for e in validator.iter_errors(body)]


def reachable_positions(robot: Robot, count: int, seed: int) -> list[np.ndarray]:
    """Positions of the tip at configurations drawn uniformly within the limits [m]."""
    rng = np.random.default_rng(seed)
    return [robot.fk(robot.random(rng))[:3, 3] for _ in range(count)]


def rotation_angle(R: np.ndarray) -> float:
    """The angle of a rotation [rad], ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``.

    Independent of Pinocchio's ``log3`` (and accurate near 0 and near pi, unlike ``acos``).
    """
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return math.atan2(0.5 * float(np.linalg.norm(vee)), 0.5 * (float(np.trace(R)) - 1.0))


def expected_errors(robot: Robot, q: np.ndarray, position: np.ndarray) -> tuple[float, float]:
    """``(||p_t - p(q)||, angle of R(q))``: the errors of a position target, by FK."""
    pose = robot.fk(q)
    return float(np.linalg.norm(position - pose[:3, 3])), rotation_angle(pose[:3, :3])


def pose_at(position: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """The 4x4 pose with this position [m] and rotation (default: the base frame's axes)."""
    pose = np.eye(4)
    pose[:3, 3] = position
    if rotation is not None:
        pose[:3, :3] = rotation
    return pose


def within_limits(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.lower) and np.all(q <= robot.upper))


# -- the library -----------------------------------------------------------------------------


def test_solve_ik_reaches_positions_on_every_robot_and_backend(robot: Robot) -> None:
    orientation_errors = []
    for index, position in enumerate(reachable_positions(robot, TARGETS, seed=robot.dof)):
        solution = solve_ik(robot, position, timeout_ms=BUDGET_MS, rng=index)
        assert solution.success and solution.status == "converged", (index, solution)
        assert within_limits(robot, solution.q)
        position_error, angle = expected_errors(robot, solution.q, position)
        assert position_error <= TOLERANCE
        assert solution.position_error == pytest.approx(position_error, abs=1e-12)
        assert solution.orientation_error == pytest.approx(angle, abs=1e-9)
        orientation_errors.append(solution.orientation_error)
    # The orientation was left free: the frames end up turned, not at the identity.
    assert max(orientation_errors) > 0.1


@pytest.mark.parametrize("method", ["dls", "pinv"])
def test_iterative_ik_reads_a_position_the_same_way(robot: Robot, method: str) -> None:
    for index, position in enumerate(reachable_positions(robot, 3, seed=robot.dof + 1)):
        result = iterative_ik(
            robot, position, method=method, timeout_ms=BUDGET_MS, restarts=None, rng=index
        )
        assert result.success and result.status == "converged", (index, result)
        position_error, angle = expected_errors(robot, result.q, position)
        assert position_error <= TOLERANCE
        assert result.position_error == pytest.approx(position_error, abs=1e-12)
        assert result.orientation_error == pytest.approx(angle, abs=1e-9)


def test_success_never_depends_on_the_orientation(panda: Robot) -> None:
    position = reachable_positions(panda, 1, seed=3)[0]
    # The orientation part of the tolerance is not used: the same iterates either way.
    strict = solve_ik(panda, position, tolerance=(TOLERANCE, 1e-12), timeout_ms=BUDGET_MS)
    loose = solve_ik(panda, position, tolerance=(TOLERANCE, 3.0), timeout_ms=BUDGET_MS)
    assert strict.success and loose.success
    np.testing.assert_array_equal(strict.q, loose.q)
    assert strict.iterations == loose.iterations
    assert strict.orientation_error > 1e-3  # far outside its "tolerance", and still a success


def test_a_5_dof_arm_reaches_positions_it_cannot_reach_in_every_orientation() -> None:
    so101 = load("so101")
    assert so101.dof == 5
    rng = np.random.default_rng(5)
    for index, position in enumerate(reachable_positions(so101, 4, seed=55)):
        solution = solve_ik(so101, position, timeout_ms=BUDGET_MS, rng=index)
        assert solution.success, (index, solution)
        # The same position with an arbitrary orientation: 5 joints cannot give it.
        rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        rotation *= np.linalg.det(rotation)
        assert not solve_ik(so101, pose_at(position, rotation), timeout_ms=20.0).success


def test_an_unreachable_position_returns_the_best_iterate_with_its_errors(ur5: Robot) -> None:
    position = np.array([3.0, 0.0, 0.5])  # beyond a UR5's reach
    solution = solve_ik(ur5, position, timeout_ms=20.0)
    assert not solution.success and solution.status == "timeout"
    position_error, angle = expected_errors(ur5, solution.q, position)
    assert 2.0 < solution.position_error < 3.0
    assert solution.position_error == pytest.approx(position_error, abs=1e-12)
    assert solution.orientation_error == pytest.approx(angle, abs=1e-9)


def test_a_pose_target_accepts_a_large_orientation_tolerance(panda: Robot) -> None:
    target = panda.fk(panda.random(np.random.default_rng(8)))
    solution = solve_ik(panda, target, tolerance=(TOLERANCE, 10.0), timeout_ms=BUDGET_MS)
    assert solution.success and solution.position_error <= TOLERANCE


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ([0.5, 0.0], "target: expected a position [x, y, z] [m] (position-only IK) or a 4x4 pose"),
        ([0.5, math.nan, 0.5], "target: expected 3 finite floats, got a NaN or Inf entry"),
        ([0.5, 0.0, math.inf], "target: expected 3 finite floats, got a NaN or Inf entry"),
        (np.zeros(4), "target: expected a position [x, y, z] [m] (position-only IK) or a 4x4"),
        ("0.5 0 0.5", "target: expected a position [x, y, z] [m] (position-only IK) or a 4x4"),
        (np.eye(3), "target: expected a finite 4x4 matrix"),
    ],
)
def test_bad_targets_are_refused_naming_the_field(panda: Robot, target, message: str) -> None:
    for function in (solve_ik, iterative_ik):
        with pytest.raises(InvalidInput) as info:
            function(panda, target)
        assert info.value.field == "target"
        assert str(info.value).startswith(message), str(info.value)


@pytest.mark.parametrize("tolerance", [(1e-5,), (1e-5, 0.0), (1e-5, math.nan), "1e-5"])
def test_bad_tolerances_are_refused(panda: Robot, tolerance) -> None:
    with pytest.raises(InvalidInput) as info:
        solve_ik(panda, [0.4, 0.0, 0.5], tolerance=tolerance)
    assert info.value.field == "tolerance"


# -- the protocol, the client and the CLI, over a real worker --------------------------------


worker = worker_fixture("--robot", "panda", "--robot", "so101")
client = client_fixture()
session = session_fixture()


def near(robot: Robot, position_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A reachable position [m] and a seed near a configuration that reaches it.

    From a seed this close the solver needs no restart, so the worker's answer
    and the library's are the same iterates.
    """
    rng = np.random.default_rng(position_seed)
    q = robot.random(rng)
    seed = np.clip(q + rng.uniform(-0.05, 0.05, robot.dof), robot.lower, robot.upper)
    return robot.fk(q)[:3, 3], seed


@pytest.mark.parametrize("name", ["panda", "so101"])
def test_a_position_target_over_the_wire_is_position_only(session, name: str) -> None:
    robot = load(name)
    position, seed = near(robot, 21)
    body = {"target": {"position": position.tolist()}, "seed": seed.tolist(), "timeout_ms": 500.0}
    assert validate("ik.request", body) == []
    ok, reply = only_reply(session, f"qpik/{name}/ik", body)
    assert ok, reply
    assert validate("ik.reply", reply) == []
    expected = solve_ik(robot, position, seed=seed, timeout_ms=BUDGET_MS)
    assert reply["success"] is True and expected.success and expected.restarts == 0
    np.testing.assert_allclose(reply["q"], expected.q, rtol=0, atol=1e-12)
    assert reply["iterations"] == expected.iterations
    position_error, angle = expected_errors(robot, np.array(reply["q"]), position)
    assert reply["position_error"] == pytest.approx(position_error, abs=1e-12)
    assert reply["orientation_error"] == pytest.approx(angle, abs=1e-9)
    # A tight orientation tolerance changes nothing: it does not apply to a position.
    body["tolerance"] = {"position": TOLERANCE, "orientation": 1e-12}
    ok, again = only_reply(session, f"qpik/{name}/ik", body)
    assert ok and again["success"] is True and again["q"] == reply["q"]


def test_a_batch_mixes_position_and_pose_targets(session, panda: Robot) -> None:
    rng = np.random.default_rng(31)
    poses = [panda.fk(panda.random(rng)) for _ in range(4)]
    targets = [
        {"position": poses[0][:3, 3].tolist()},
        pose_to_json(poses[1]),
        {"matrix": poses[2].tolist()},
        {"position": poses[3][:3, 3].tolist()},
    ]
    body = {"targets": targets, "timeout_ms": 2000.0}
    assert validate("ik.request", body) == []
    ok, reply = only_reply(session, "qpik/panda/ik", body)
    assert ok, reply
    assert validate("ik.reply", reply) == []
    results = reply["results"]
    assert [r["success"] for r in results] == [True] * 4
    for index in (0, 3):  # position targets: the position is reached, the angle reported
        position_error, angle = expected_errors(
            panda, np.array(results[index]["q"]), poses[index][:3, 3]
        )
        assert position_error <= TOLERANCE
        assert results[index]["orientation_error"] == pytest.approx(angle, abs=1e-9)
    for index in (1, 2):  # pose targets: both errors within the tolerance
        assert results[index]["position_error"] <= TOLERANCE
        assert results[index]["orientation_error"] <= TOLERANCE


def test_client_ik_and_ik_many_take_3_vectors(client) -> None:
    so101 = load("so101")
    positions = reachable_positions(so101, 5, seed=41)
    for target in (positions[0], positions[0].tolist(), tuple(positions[0].tolist())):
        reply = client.ik("so101", target, timeout_ms=500.0)
        assert reply.success
        position_error, angle = expected_errors(so101, reply.q, positions[0])
        assert reply.position_error == pytest.approx(position_error, abs=1e-12)
        assert reply.orientation_error == pytest.approx(angle, abs=1e-9)
    wire = {"position": positions[1].tolist()}
    replies = client.ik_many("so101", [*positions, wire], timeout_ms=3000.0)
    assert len(replies) == 6 and all(r.success for r in replies)
    for reply, position in zip(replies, [*positions, positions[1]], strict=True):
        position_error, _ = expected_errors(so101, reply.q, position)
        assert position_error <= TOLERANCE
        assert reply.position_error == pytest.approx(position_error, abs=1e-12)
    # As one stacked array: one position per row.
    replies = client.ik_many("so101", np.array(positions[:2]), timeout_ms=1000.0)
    assert [r.success for r in replies] == [True, True]


@pytest.mark.parametrize(
    ("target", "field", "message"),
    [
        ({"position": [0.5, 0.0]}, "target.position", "target.position: expected 3 finite floats"),
        (
            {"position": [0.5, "0", 0.5]},
            "target.position[1]",
            "target.position[1]: expected a number or a list of numbers, got a string",
        ),
        (
            {"position": [0.5, 0.0, 0.5], "orientation": {"w": 2.0, "x": 0, "y": 0, "z": 0}},
            "target.orientation",
            "target.orientation: expected a unit quaternion (norm within 0.0001 of 1)",
        ),
        (
            {"position": [0.5, 0.0, 0.5], "orientation": [1, 0, 0, 0]},
            "target.orientation",
            'target.orientation: expected a unit quaternion {"w", "x", "y", "z"}',
        ),
        (
            {"position": [0.5, 0.0, 0.5], "orientation": None},
            "target.orientation",
            "target.orientation: expected a unit quaternion",
        ),
        (
            {"position": [0.5, 0.0, 0.5], "frame": "panda_link7"},
            "target",
            'target: expected a target {"position": [x, y, z]} (position only)',
        ),
        ([0.5, 0.0, 0.5], "target", 'target: expected a target {"position": [x, y, z]}'),
    ],
)
def test_bad_wire_targets_name_the_field(session, target, field: str, message: str) -> None:
    ok, reply = only_reply(session, "qpik/panda/ik", {"target": target})
    assert not ok
    assert validate("error", reply) == []
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]
    # The schema refuses them too (but for a quaternion's norm, which it cannot say).
    assert (validate("ik.request", {"target": target}) == []) == ("norm" in message)
    # The batch form names the index.
    ok, reply = only_reply(
        session, "qpik/panda/ik", {"targets": [{"position": [0.4, 0, 0.5]}, target]}
    )
    assert not ok and reply["error"]["field"] == field.replace("target", "targets[1]", 1)


@pytest.mark.parametrize(
    ("target", "field"),
    [([0.5, 0.0], "target"), ([0.5, math.nan, 0.5], "target"), (np.array([0.5, 0.0]), "target")],
)
def test_the_client_names_a_bad_3_vector(client, target, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        client.ik("panda", target)
    assert info.value.field == field and "3 finite floats" in str(info.value)
    with pytest.raises(InvalidInput) as info:
        client.ik_many("panda", [[0.4, 0.0, 0.5], target])
    assert info.value.field == "targets[1]"


def test_the_cli_target_of_three_numbers_is_position_only(worker, capsys) -> None:
    so101 = load("so101")
    position = reachable_positions(so101, 1, seed=61)[0]
    connect = ["--connect", worker.endpoint]
    # The identity orientation a 3-number target used to ask for: out of a 5-dof arm's reach.
    assert not solve_ik(so101, pose_at(position), timeout_ms=20.0).success
    code = main(
        ["ik", "so101", "--target", *map(repr, position.tolist()), "--timeout-ms", "500", *connect]
    )
    out, err = capsys.readouterr()
    assert code == 0, err
    reply = json.loads(out)
    assert reply["success"] is True
    position_error, angle = expected_errors(so101, np.array(reply["q"]), position)
    assert position_error <= TOLERANCE
    assert reply["orientation_error"] == pytest.approx(angle, abs=1e-9)
    # Seven numbers stay a pose, the quaternion scalar first.
    target = so101.fk(so101.random(np.random.default_rng(62)))
    x, y, z = target[:3, 3].tolist()
    quaternion = pose_to_json(target)["orientation"]
    numbers = [x, y, z, *(quaternion[k] for k in ("w", "x", "y", "z"))]
    code = main(["ik", "so101", "--target", *map(repr, numbers), "--timeout-ms", "500", *connect])
    out, err = capsys.readouterr()
    assert code == 0, err
    reply = json.loads(out)
    assert reply["success"] is True and reply["orientation_error"] <= TOLERANCE


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (["0.5", "0"], "qpik ik: invalid_request: target: expected 3 or 7 numbers"),
        (["0.5", "nan", "0.5"], "qpik ik: invalid_request: target: expected finite numbers"),
        (
            ["0.5", "0", "0.5", "2", "0", "0", "0"],
            "qpik ik: invalid_request: target.orientation: expected a unit quaternion",
        ),
    ],
)
def test_the_cli_refuses_bad_targets_naming_the_field(worker, capsys, values, message) -> None:
    code = main(["ik", "panda", "--target", *values, "--connect", worker.endpoint])
    out, err = capsys.readouterr()
    assert code == 1 and out == ""
    assert err.startswith(message), err


def test_the_qpik_command_asks_for_a_position_only(worker) -> None:
    """The command of the defect, as a user types it."""
    panda = load("panda")
    result = subprocess.run(
        [str(QPIK), "ik", "panda", "--target", "0.5", "0", "0.5", "--connect", worker.endpoint],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert result.returncode == 0, result.stderr
    reply = json.loads(result.stdout)
    assert reply["success"] is True
    position_error, angle = expected_errors(panda, np.array(reply["q"]), np.array([0.5, 0.0, 0.5]))
    assert position_error <= TOLERANCE
    assert reply["orientation_error"] == pytest.approx(angle, abs=1e-9)
