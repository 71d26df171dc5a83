"""The service's protocol in process: codec, request checks, error mapping, dispatcher.

The same dispatcher the worker runs, driven with bytes, without zenoh (the
network path is in ``test_service_e2e.py``).
"""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from jsonschema import Draft202012Validator
from qpik.robots import InvalidInput, QpikError, UnknownFrame, UnknownRobot, load
from qpik.robots.orientation_rates import matrix_to_quaternion, quaternion_to_matrix
from qpik.service import protocol
from qpik.service.codec import decode, encode, pose_from_json, pose_to_json
from qpik.service.config import DEFAULT_CONFIG, build_config, client_config
from qpik.service.dispatcher import Dispatcher
from qpik.service.schemas import COMMON, SCHEMAS, render
from qpik.solvers import DeadlineExceeded, NoSolution, UnknownSolver
from service_helpers import validate

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


@pytest.fixture(scope="module")
def dispatcher(panda, ur5) -> Dispatcher:
    return Dispatcher([load("panda"), load("ur5")], debug_fault=True, tag="test")


def call(dispatcher: Dispatcher, robot: str | None, endpoint: str, body) -> tuple[bool, dict]:
    payload = (
        None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    )
    reply = dispatcher.handle(robot, endpoint, payload)
    return reply.ok, json.loads(reply.payload)


# -- codec -----------------------------------------------------------------------------------


def test_pose_round_trip_matches_the_robots_quaternion_maths(rng):
    for _ in range(50):
        transform = pin.SE3.Random().homogeneous
        wire = pose_to_json(transform)
        got = wire["orientation"]
        quaternion = np.array([got["w"], got["x"], got["y"], got["z"]])
        np.testing.assert_allclose(quaternion, matrix_to_quaternion(transform[:3, :3]), atol=1e-14)
        assert got["w"] >= 0.0
        np.testing.assert_array_equal(wire["position"], transform[:3, 3])
        back = pose_from_json(wire, "target")
        np.testing.assert_allclose(back[:3, :3], quaternion_to_matrix(quaternion), atol=1e-15)
        np.testing.assert_allclose(back, transform, atol=1e-12)
        np.testing.assert_array_equal(
            pose_from_json({"matrix": transform.tolist()}, "t"), transform
        )


def test_pose_normalises_a_nearly_unit_quaternion_and_refuses_others():
    pose = {"position": [0, 0, 0], "orientation": {"w": 1.00005, "x": 0, "y": 0, "z": 0}}
    np.testing.assert_allclose(pose_from_json(pose, "target")[:3, :3], np.eye(3), atol=1e-15)
    pose["orientation"]["w"] = 1.01
    with pytest.raises(InvalidInput, match=r"target\.orientation: expected a unit quaternion"):
        pose_from_json(pose, "target")


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([1, 2, 3], r"^target: expected a pose"),
        (
            {"position": [0, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
            r"^target\.position: expected 3 finite floats",
        ),
        (
            {"position": [0, 0, 0], "orientation": [1, 0, 0, 0]},
            r"^target\.orientation: expected a unit quaternion",
        ),
        ({"position": [0, 0, 0]}, r"^target: expected a pose .*got keys \['position'\]"),
        ({"matrix": np.eye(3).tolist()}, r"^target\.matrix: expected a finite 4x4 matrix"),
        ({"matrix": (2 * np.eye(4)).tolist()}, r"^target\.matrix: expected a rotation matrix"),
        (
            {"matrix": np.eye(4).tolist(), "position": [0, 0, 0]},
            r"^target: expected \{\"matrix\"\} alone",
        ),
    ],
)
def test_bad_poses_name_the_field(value, message):
    with pytest.raises(InvalidInput, match=message):
        pose_from_json(value, "target")


def test_encode_refuses_non_finite_and_decode_refuses_non_json():
    with pytest.raises(ValueError):
        encode({"x": math.inf})
    with pytest.raises(ValueError):
        encode({"x": math.nan})
    assert decode(b"") == {}
    for payload, got in [
        (b"{", "invalid JSON"),
        (b"[1]", "list"),
        (b'{"q": NaN}', "invalid JSON"),
        (b"\xff", "invalid JSON"),
    ]:
        with pytest.raises(InvalidInput, match=f"request: expected .*got {got}"):
            decode(payload)


# -- configuration ---------------------------------------------------------------------------


def test_embedded_default_and_overrides():
    config = build_config()
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    config = build_config(mode="client", listen=[], connect=["tcp/127.0.0.1:1"])
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    client = client_config()
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(client.get_json("listen/endpoints")) == []
    assert "7447" in DEFAULT_CONFIG


def test_config_file_is_passed_through(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9"] } }')
    config = build_config(config_file=path, listen=["tcp/127.0.0.1:8"])
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:8"]
    with pytest.raises(InvalidInput, match="^config: expected a readable zenoh JSON5 config file"):
        build_config(config_file=tmp_path / "missing.json5")
    with pytest.raises(
        InvalidInput, match=r"^mode: expected one of \['peer', 'client', 'router'\]"
    ):
        build_config(mode="broker")
    with pytest.raises(InvalidInput, match="^listen: expected zenoh endpoints"):
        build_config(listen=["7447"])


# -- errors ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "error",
    [
        InvalidInput("q", "7 finite floats", "list of length 3"),
        UnknownRobot("kuka", ["panda"]),
        UnknownFrame("hand", "panda", field="tasks[0].frame"),
        UnknownSolver("gurobi", ["daqp"]),
        NoSolution("contradictory limits", status="infeasible"),
        DeadlineExceeded("ran out of 1 ms"),
        QpikError("internal error (RuntimeError)"),
    ],
)
def test_error_bodies_rebuild_the_same_class(error):
    body = json.loads(encode(protocol.error_body(error, "r-1")))
    validate("error", body)
    assert body["id"] == "r-1"
    rebuilt = protocol.error_from_body(body)
    assert type(rebuilt) is type(error)
    assert rebuilt.code == error.code
    assert rebuilt.message == error.message == str(rebuilt)
    assert rebuilt.field == error.field
    assert set(protocol.ERROR_CLASSES) == {
        "invalid_request",
        "unknown_robot",
        "unknown_frame",
        "unknown_solver",
        "infeasible",
        "timeout",
        "internal",
    }
    assert protocol.ERROR_CLASSES[error.code] is type(error)


def test_malformed_error_body_is_internal():
    error = protocol.error_from_body({"oops": 1})
    assert type(error) is QpikError and error.code == "internal"
    assert "malformed error reply" in error.message


# -- dispatcher ------------------------------------------------------------------------------


def test_dispatcher_answers_like_the_library(dispatcher, panda, rng):
    q = panda.random(rng)
    ok, body = call(
        dispatcher, "panda", "fk", {"q": q.tolist(), "frames": ["panda_link4", panda.tip_frame]}
    )
    assert ok
    validate("fk.reply", body)
    for frame, pose in body["poses"].items():
        np.testing.assert_allclose(pose_from_json(pose, "pose"), panda.fk(q, frame), atol=1e-12)
    ok, body = call(dispatcher, "panda", "jacobian", {"q": q.tolist(), "reference": "local"})
    assert ok
    validate("jacobian.reply", body)
    np.testing.assert_allclose(body["jacobian"], panda.jacobian(q, None, "local"), atol=1e-12)


def test_request_id_is_echoed(dispatcher):
    ok, body = call(dispatcher, "ur5", "info", {"id": "abc"})
    assert ok and body["id"] == "abc" and body["name"] == "ur5"
    ok, body = call(dispatcher, "ur5", "fk", {"id": 7, "q": [0.0]})
    assert not ok and body["id"] == "7"
    ok, body = call(dispatcher, "ur5", "fk", {"q": [0.0]})
    assert not ok and re.fullmatch(r"test-\d+", body["id"])
    ok, body = call(dispatcher, "ur5", "info", {"id": [1]})
    assert not ok and body["error"]["field"] == "id"


@pytest.mark.parametrize(
    ("robot", "endpoint", "body", "code", "field", "message"),
    [
        (
            "panda",
            "fk",
            {"q": [0.0] * 6},
            "invalid_request",
            "q",
            "q: expected 7 finite floats, got list of length 6",
        ),
        (
            "panda",
            "fk",
            None,
            "invalid_request",
            "q",
            "q: expected this required field, got nothing",
        ),
        (
            "panda",
            "fk",
            b"not json",
            "invalid_request",
            "request",
            "request: expected a UTF-8 JSON object",
        ),
        (
            "panda",
            "fk",
            {"q": [0.0] * 7, "frame": "x"},
            "invalid_request",
            "frame",
            "frame: expected no such field; known fields are ['frames', 'q']",
        ),
        (
            "panda",
            "fk",
            {"q": [0.0] * 7, "frames": ["nope"]},
            "unknown_frame",
            "frames[0]",
            "frames[0]: robot 'panda' has no frame 'nope'",
        ),
        (
            "panda",
            "jacobian",
            {"q": [0.0] * 7, "reference": "base"},
            "invalid_request",
            "reference",
            "reference: expected one of ['local', 'world', 'world_aligned'], got 'base'",
        ),
        (
            "panda",
            "statics",
            {"q": [0.0] * 7, "wrench": {"force": [0, 0, 1]}},
            "invalid_request",
            "wrench.torque",
            "wrench.torque: expected this required field",
        ),
        (
            "panda",
            "info",
            {"q": []},
            "invalid_request",
            "q",
            "q: expected no such field; known fields are []",
        ),
        (
            "kuka",
            "fk",
            {"q": []},
            "unknown_robot",
            "robot",
            "robot: unknown robot 'kuka'; expected one of ['panda', 'ur5']",
        ),
        ("panda", "walk", {}, "invalid_request", "key", "key: expected an endpoint in"),
    ],
)
def test_bad_requests_get_typed_errors(dispatcher, robot, endpoint, body, code, field, message):
    ok, reply = call(dispatcher, robot, endpoint, body)
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == code
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message)


def test_refusals_for_keys_without_handler(dispatcher):
    reply = json.loads(dispatcher.handle_other("kuka/fk", None).payload)
    assert reply["error"]["code"] == "unknown_robot"
    reply = json.loads(dispatcher.handle_other("panda/walk", None).payload)
    assert reply["error"]["code"] == "invalid_request" and "'walk'" in reply["error"]["message"]
    reply = json.loads(dispatcher.handle_other("*/fk", None).payload)
    assert reply["error"]["message"].startswith("key: expected a key without wildcards")
    assert dispatcher.serves("panda", "fk") and not dispatcher.serves("panda", "walk")


def test_handler_exception_becomes_internal_and_one_log_line(dispatcher, caplog, panda):
    with caplog.at_level(logging.DEBUG, logger="qpik.service.dispatcher"):
        ok, reply = call(dispatcher, "panda", "fault", {"id": "boom-1"})
    assert not ok
    assert reply == {
        "error": {
            "code": "internal",
            "message": "internal error (RuntimeError) on panda/fault; "
            "the worker log has it under request id boom-1",
        },
        "id": "boom-1",
    }
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1
    assert errors[0].getMessage() == (
        "request boom-1 on panda/fault: internal error: RuntimeError: "
        "deliberate fault on 'panda' (qpik serve --debug-fault)"
    )
    ok, _ = call(dispatcher, "panda", "fk", {"q": panda.neutral().tolist()})
    assert ok  # the lock was released


def test_warm_up_answers_every_endpoint_in_process(caplog):
    dispatcher = Dispatcher([load("ur5")])
    with caplog.at_level(logging.DEBUG, logger="qpik.service.dispatcher"):
        dispatcher.warm_up()
    lines = [r.getMessage() for r in caplog.records]
    assert [line.split(":")[0] for line in lines] == [
        "warm-up ur5/fk",
        "warm-up ur5/jacobian",
        "warm-up ur5/distances",
        "warm-up ur5/step",
        "warm-up ur5/ik",
    ]


def test_fault_endpoint_is_off_by_default():
    dispatcher = Dispatcher([load("ur5")])
    assert "fault" not in dispatcher.endpoints
    ok, reply = call(dispatcher, "ur5", "fault", {})
    assert not ok and reply["error"]["code"] == "invalid_request"


def test_robot_names_must_be_distinct_key_chunks(ur5):
    with pytest.raises(InvalidInput, match="^robot: expected distinct robot names"):
        Dispatcher([load("ur5"), load("ur5")])
    robot = load("ur5")
    robot.name = "ur/5"
    with pytest.raises(InvalidInput, match="^robot: expected a non-empty name without '/'"):
        Dispatcher([robot])


# -- the document ----------------------------------------------------------------------------


def documented_schemas() -> dict[str, dict]:
    text = DOC.read_text()
    blocks = re.findall(r"<!-- schema: ([\w.]+) -->\s*```json\n(.*?)```", text, flags=re.S)
    return {name: json.loads(body) for name, body in blocks}


def test_every_schema_is_documented_verbatim():
    documented = documented_schemas()
    assert documented.pop("common") == COMMON
    assert documented == SCHEMAS
    # Byte for byte as the generator writes them: `python -m qpik.service.schemas docs/protocol.md`.
    assert render(DOC.read_text()) == DOC.read_text()
    for schema in [COMMON, *SCHEMAS.values()]:
        Draft202012Validator.check_schema(schema)


# -- step and ik requests --------------------------------------------------------------------


def frame_task(robot, q, **extra) -> dict:
    target = robot.fk(q)
    target[:3, 3] += [0.03, -0.02, 0.01]
    return {"type": "frame", "frame": robot.tip_frame, "target": pose_to_json(target), **extra}


def step_body(robot, q, **extra) -> dict:
    return {"q": q.tolist(), "dt": 0.01, "tasks": [frame_task(robot, q)], **extra}


def test_cached_tasks_answer_as_fresh_ones_and_refuse_what_they_refused(panda, rng):
    # A robot's tasks are reused from request to request when their fields match (the frame
    # target set anew): the answers are those of a dispatcher that never saw a request before,
    # and a field that differs only in its JSON type is checked as if never seen.
    posture = {"type": "posture", "target": panda.middle().tolist(), "cost": 0.01, "priority": 1}
    bodies = []
    for _ in range(3):
        body = step_body(panda, panda.random(rng))
        body["tasks"].append(posture)
        bodies.append(body)
    warm = Dispatcher([load("panda")])
    replies = [call(warm, "panda", "step", body) for body in [*bodies, bodies[0]]]
    assert len(warm._served["panda"].tasks) == 2  # one frame task, one posture task
    for body, (ok, reply) in zip([*bodies, bodies[0]], replies, strict=True):
        ok_fresh, fresh = call(Dispatcher([load("panda")]), "panda", "step", body)
        assert ok and ok_fresh
        for name in ("velocity", "q_next"):
            np.testing.assert_allclose(reply[name], fresh[name], rtol=0, atol=1e-12)
        for mine, theirs in zip(reply["tasks"], fresh["tasks"], strict=True):
            assert mine["name"] == theirs["name"] and mine["priority"] == theirs["priority"]
            assert mine["error_after"] == pytest.approx(theirs["error_after"], abs=1e-12)
    refused = [
        ({**posture, "priority": 1.0}, "tasks[1].priority", "tasks[1].priority: expected an"),
        ({**posture, "target": [True] * 7}, "tasks[1].target[0]", "tasks[1].target[0]: expected"),
        (
            {**posture, "target": [[0.0]] * 7},
            "tasks[1].target",
            "tasks[1].target: expected a vector",
        ),
    ]
    for task, field, message in refused:
        ok, reply = call(
            warm, "panda", "step", {**bodies[0], "tasks": [bodies[0]["tasks"][0], task]}
        )
        assert not ok
        assert reply["error"]["field"] == field
        assert reply["error"]["message"].startswith(message), reply["error"]["message"]
    frame = bodies[0]["tasks"][0]
    without_target = {k: v for k, v in frame.items() if k != "target"}
    bad_target = {
        **frame,
        "target": {"position": [0.0, 0.0], "orientation": frame["target"]["orientation"]},
    }
    for task, field in (
        (without_target, "tasks[0].target"),
        (bad_target, "tasks[0].target.position"),
    ):
        ok, reply = call(warm, "panda", "step", {**bodies[0], "tasks": [task]})
        assert not ok
        assert reply["error"]["field"] == field, reply


def test_task_cache_keeps_at_most_its_capacity(panda):
    from qpik.service.requests.step import TaskCache

    cache = TaskCache(capacity=2)
    built = [
        cache.build(panda, {"type": "posture", "target": [float(i)] * 7}, f"tasks[{i}]")
        for i in range(3)
    ]
    assert len(cache) == 2
    again = cache.build(panda, {"type": "posture", "target": [2.0] * 7}, "tasks[0]")
    assert again is built[2]  # kept
    first = cache.build(panda, {"type": "posture", "target": [0.0] * 7}, "tasks[0]")
    assert first is not built[0]  # the oldest went
    np.testing.assert_array_equal(first.target, np.zeros(7))


@pytest.mark.parametrize(
    ("change", "code", "field", "message"),
    [
        ({"dt": 0.0}, "invalid_request", "dt", "dt: expected"),
        (
            {"tasks": []},
            "invalid_request",
            "tasks",
            "tasks: expected a list of 1 to 64 task objects",
        ),
        (
            {"tasks": [{"type": "orbit"}]},
            "invalid_request",
            "tasks[0].type",
            "tasks[0].type: expected one of ['frame', 'posture', 'relative_frame', "
            "'joint_limit', 'manipulability'], got 'orbit'",
        ),
        (
            {"tasks": [{"type": "frame"}]},
            "invalid_request",
            "tasks[0].target",
            "tasks[0].target: expected this required field",
        ),
        (
            {"tasks": [{"type": "frame", "target": {"position": [0, 0, 0]}}]},
            "invalid_request",
            "tasks[0].target",
            "tasks[0].target: expected a pose",
        ),
        (
            {
                "tasks": [
                    {"type": "frame", "frame": "hand", "target": {"matrix": np.eye(4).tolist()}}
                ]
            },
            "unknown_frame",
            "tasks[0].frame",
            "tasks[0].frame: robot 'panda' has no frame 'hand'",
        ),
        (
            {"tasks": [{"type": "posture", "target": [0.0] * 7, "cost": -1}]},
            "invalid_request",
            "tasks[0].cost",
            "tasks[0].cost: expected",
        ),
        (
            {"tasks": [{"type": "posture", "target": [0.0] * 3}]},
            "invalid_request",
            "tasks[0].target",
            "tasks[0].target: expected 7 finite floats",
        ),
        (
            {"tasks": [{"type": "joint_limit", "margin": 0.9}]},
            "invalid_request",
            "tasks[0].margin",
            "tasks[0].margin: expected",
        ),
        (
            {"tasks": [{"type": "manipulability", "target": 0.1, "part": "wrist"}]},
            "invalid_request",
            "tasks[0].part",
            "tasks[0].part: expected one of",
        ),
        (
            {"tasks": [{"type": "posture", "target": [0.0] * 7, "weight": 1}]},
            "invalid_request",
            "tasks[0].weight",
            "tasks[0].weight: expected no such field",
        ),
        (
            {"priorities": "lexicographic"},
            "invalid_request",
            "priorities",
            "priorities: expected one of ['weighted', 'strict']",
        ),
        (
            {"solver": "gurobi"},
            "unknown_solver",
            "solver",
            "solver: unknown or unavailable solver 'gurobi'",
        ),
        ({"compare": "yes"}, "invalid_request", "compare", "compare: expected true or false"),
        (
            {"damping": {"type": "magic"}},
            "invalid_request",
            "damping.type",
            "damping.type: expected one of ['constant', 'error_adaptive', 'singular_value']",
        ),
        ({"damping": -1.0}, "invalid_request", "damping", "damping: expected"),
        (
            {"limits": {"position": {"gain": 2.0}}},
            "invalid_request",
            "limits.position.gain",
            "limits.position.gain: expected",
        ),
        (
            {"limits": {"velocity": {"max_velocity": [1.0] * 3}}},
            "invalid_request",
            "limits.velocity.max_velocity",
            "limits.velocity.max_velocity: expected",
        ),
        (
            {"limits": {"acceleration": {}}},
            "invalid_request",
            "limits.acceleration.max_acceleration",
            "limits.acceleration.max_acceleration: expected this required field",
        ),
        (
            {"limits": {"torque": True}},
            "invalid_request",
            "limits.torque",
            "limits.torque: expected no such field",
        ),
        (
            {"velocity_previous": [0.0]},
            "invalid_request",
            "velocity_previous",
            "velocity_previous: expected 7 finite floats",
        ),
        ({"position_cost": 1e200}, "infeasible", None, "daqp found no solution to the weighted QP"),
    ],
)
def test_bad_step_requests(dispatcher, panda, change, code, field, message):
    body = step_body(panda, panda.middle())
    if "position_cost" in change:  # a cost whose square overflows: no solver can take H
        body["tasks"][0].update(change)
    else:
        body.update(change)
    ok, reply = call(dispatcher, "panda", "step", body)
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == code
    assert reply["error"].get("field") == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]


def test_step_equals_the_library_and_matches_its_schema(dispatcher, panda, rng):
    from qpik.solvers import DiffIK, FrameTask, PostureTask

    ik = DiffIK(panda)
    for _ in range(5):
        q = panda.random(rng)
        body = step_body(panda, q)
        body["tasks"].append(
            {"type": "posture", "target": panda.middle().tolist(), "cost": 0.01, "priority": 1}
        )
        validate("step.request", body)
        ok, reply = call(dispatcher, "panda", "step", body)
        assert ok, reply
        validate("step.reply", reply)
        tasks = [
            FrameTask(panda.tip_frame, pose_from_json(body["tasks"][0]["target"], "t")),
            PostureTask(panda.middle(), cost=0.01, priority=1),
        ]
        result = ik.step(q, tasks, 0.01)
        np.testing.assert_allclose(reply["velocity"], result.velocity, rtol=0, atol=1e-12)
        np.testing.assert_allclose(reply["q_next"], result.q_next, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            reply["comparison"]["pinv"]["velocity"], result.comparison.pinv.velocity, atol=1e-12
        )
        assert [t["error_before"] for t in reply["tasks"]] == pytest.approx(
            [t.error_before for t in result.tasks], abs=1e-12
        )


@pytest.mark.parametrize(
    ("change", "code", "field", "message"),
    [
        (
            {},
            "invalid_request",
            "target",
            'target: expected exactly one of "target" (a pose) and "targets"',
        ),
        (
            {"targets": []},
            "invalid_request",
            "targets",
            "targets: expected a list of 1 to 1000 poses",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "method": "newton"},
            "invalid_request",
            "method",
            "method: expected one of ['qp', 'pinv', 'dls']",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "method": "dls", "solver": "daqp"},
            "invalid_request",
            "solver",
            "solver: expected no solver with method 'dls'",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "solver": "gurobi"},
            "unknown_solver",
            "solver",
            "solver: unknown or unavailable solver 'gurobi'",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "tolerance": {"position": 0}},
            "invalid_request",
            "tolerance.position",
            "tolerance.position: expected a finite number > 0",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "timeout_ms": -1},
            "invalid_request",
            "timeout_ms",
            "timeout_ms: expected a number in (0, 60000] [ms], got -1",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "frame": "hand"},
            "unknown_frame",
            "frame",
            "frame: robot 'panda' has no frame 'hand'",
        ),
        (
            {"target": {"matrix": np.eye(4).tolist()}, "seed": [0.0]},
            "invalid_request",
            "seed",
            "seed: expected 7 finite floats",
        ),
        (
            {"targets": [{"matrix": np.eye(4).tolist()}] * 50, "timeout_ms": 0.001},
            "timeout",
            "timeout_ms",
            "timeout_ms: the deadline of 0.001 ms passed before the request started",
        ),
    ],
)
def test_bad_ik_requests(dispatcher, change, code, field, message):
    # A budget that a loaded machine does not spend before the request starts (the default,
    # 5 ms, it may), so that the error is the one under test rather than a timeout.
    ok, reply = call(dispatcher, "panda", "ik", {"timeout_ms": 1000.0, **change})
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == code
    assert reply["error"].get("field") == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]


# -- general-inequality limits: frame velocity, the rows the answer touches -------------------


def test_a_frame_velocity_limit_is_the_librarys_and_its_rows_are_reported(dispatcher, panda):
    from qpik.solvers import (
        ConfigurationLimit,
        DiffIK,
        FrameTask,
        FrameVelocityLimit,
        VelocityLimit,
    )

    q = panda.middle()
    body = step_body(panda, q)
    body["dt"] = 0.1
    body["limits"] = {"frame_velocity": {"frame": panda.tip_frame, "max_linear_speed": 0.05}}
    validate("step.request", body)
    ok, reply = call(dispatcher, "panda", "step", body)
    assert ok, reply
    validate("step.reply", reply)
    target = pose_from_json(body["tasks"][0]["target"], "t")
    limits = (
        ConfigurationLimit(panda),
        VelocityLimit(panda),
        FrameVelocityLimit(panda, panda.tip_frame, max_linear_speed=0.05),
    )
    expected = DiffIK(panda).step(q, [FrameTask(panda.tip_frame, target)], 0.1, limits=limits)
    np.testing.assert_allclose(reply["velocity"], expected.velocity, rtol=0, atol=1e-12)
    assert reply["active_rows"] == [
        {"limit": a.limit, "rows": list(a.rows)} for a in expected.active_rows
    ]
    assert reply["active_rows"] and reply["active_rows"][0]["limit"] == "frame_velocity"
    speed = np.linalg.norm(panda.jacobian(q)[:3] @ np.array(reply["velocity"]))
    assert speed <= 0.05 + 1e-9
    # Unlimited, the step moves the hand 3.7 cm in 0.1 s, faster than the limit.
    ok, free = call(dispatcher, "panda", "step", {**body, "limits": {}})
    assert ok and free["active_rows"] == []
    assert np.linalg.norm(panda.jacobian(q)[:3] @ np.array(free["velocity"])) > 0.3


@pytest.mark.parametrize(
    ("change", "code", "field", "message"),
    [
        (
            {"max_linear_speed": 0},
            "invalid_request",
            "limits.frame_velocity.max_linear_speed",
            "limits.frame_velocity.max_linear_speed: expected",
        ),
        (
            {"max_linear_speed": True},
            "invalid_request",
            "limits.frame_velocity.max_linear_speed",
            "limits.frame_velocity.max_linear_speed: expected a number",
        ),
        (
            {"frame": "hand", "max_linear_speed": 1.0},
            "unknown_frame",
            "limits.frame_velocity.frame",
            "limits.frame_velocity.frame: robot 'panda' has no frame 'hand'",
        ),
        (
            {},
            "invalid_request",
            "limits.frame_velocity.max_linear_speed",
            "limits.frame_velocity.max_linear_speed: expected this required field",
        ),
        (
            {"max_linear_speed": 1.0, "max_angular_speed": 1.0},
            "invalid_request",
            "limits.frame_velocity.max_angular_speed",
            "limits.frame_velocity.max_angular_speed: expected no such field",
        ),
    ],
)
def test_bad_frame_velocity_limits_name_the_field(dispatcher, panda, change, code, field, message):
    body = {**step_body(panda, panda.middle()), "limits": {"frame_velocity": change}}
    ok, reply = call(dispatcher, "panda", "step", body)
    assert not ok
    assert reply["error"]["code"] == code
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]
