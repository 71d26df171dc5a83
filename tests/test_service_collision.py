"""Collision avoidance through ``step`` and ``ik``, in process and over a real zenoh session.

A step with obstacles is held to ``DiffIK.step`` with the same
``CollisionLimit`` added to its limits, on a robot asked the same things in
the same order (coal's distance queries start from the previous call's
guess, so two robots with different histories agree only to about 5e-7 m);
the scene below pulls panda's hand into a ball, so the limit binds while the
pseudo-inverse goes through the ball. A request without obstacles or
self_collision gets the reply of a step without a collision limit. Every bad
option is refused naming its field.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from qpik.robots import InvalidInput, Sphere, load
from qpik.service.dispatcher import Dispatcher
from qpik.service.replies import StepReply, record_to_json
from qpik.service.requests.collision import CollisionLimitCache
from qpik.service.requests.obstacles import obstacle_to_json
from qpik.solvers import (
    CollisionCheck,
    CollisionLimit,
    CollisionReport,
    ConfigurationLimit,
    DiffIK,
    FrameTask,
    VelocityLimit,
    solve_ik,
)
from service_helpers import (
    client_fixture,
    only_reply,
    run_cli,
    session_fixture,
    validate,
    worker_fixture,
)

PANDA = load("panda")
Q = PANDA.middle()
TIP = PANDA.fk(Q)
#: A ball 10 cm below panda's hand at its middle configuration (its fingers 3.9 cm above it).
BALL = Sphere(TIP[:3, 3] + [0.0, 0.0, -0.10], 0.05, name="ball")
#: The hand's target, 8 cm down: into the ball.
TARGET = TIP.copy()
TARGET[:3, 3] += [0.0, 0.0, -0.08]
DT = 0.05


def step_body(**extra: Any) -> dict[str, Any]:
    task = {"type": "frame", "target": {"matrix": TARGET.tolist()}}
    return {"q": Q.tolist(), "dt": DT, "tasks": [task], **extra}


def call(dispatcher: Dispatcher, endpoint: str, body: dict[str, Any]) -> tuple[bool, dict]:
    reply = dispatcher.handle("panda", endpoint, json.dumps(body).encode())
    return reply.ok, json.loads(reply.payload)


def as_json(value: Any) -> Any:
    return json.loads(json.dumps(value))


# -- step ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options",
    [{}, {"minimum_distance": 0.02, "detection_distance": 0.05, "gain": 0.5}],
    ids=["defaults", "options"],
)
def test_a_step_with_obstacles_is_the_librarys_with_a_collision_limit(options):
    dispatcher = Dispatcher([load("panda")])
    robot = load("panda")  # the same history of distance queries as the dispatcher's
    body = step_body(obstacles=[obstacle_to_json(BALL)], collision=options)
    validate("step.request", body)
    ok, reply = call(dispatcher, "step", body)
    assert ok, reply
    validate("step.reply", reply)
    limit = CollisionLimit(robot, [BALL], self_collision=False, **options)
    limits = (ConfigurationLimit(robot), VelocityLimit(robot), limit)
    expected = DiffIK(robot).step(Q, [FrameTask(robot.tip_frame, TARGET)], DT, limits=limits)
    np.testing.assert_array_equal(reply["velocity"], expected.velocity)
    assert reply["collision"] == as_json(record_to_json(expected.collision))
    pinv = reply["comparison"]["pinv"]
    assert pinv["collision"] == as_json(record_to_json(expected.comparison.pinv.collision))
    # The limit holds the hand off the ball, which the pseudo-inverse goes into.
    report = StepReply.from_json(reply)
    assert isinstance(report.collision, CollisionReport)
    assert report.collision.binding and report.collision.step_scale == 1.0
    assert report.active_rows == ({"limit": "collision", "rows": list(report.collision.binding)},)
    minimum = options.get("minimum_distance", 0.005)
    assert report.collision.min_distance >= minimum - 1e-4
    assert all(
        p.distance <= options.get("detection_distance", 0.1) for p in report.collision.active_pairs
    )
    assert {p.b for p in report.collision.active_pairs} == {"ball"}
    assert report.pinv is not None and isinstance(report.pinv.collision, CollisionCheck)
    assert report.pinv.collision.min_distance < 0.0 < report.collision.min_distance
    assert report.pinv.collision.penetrating[0].b == "ball"


def test_without_obstacles_a_step_answers_as_before():
    dispatcher = Dispatcher([load("panda")])
    ok, reply = call(dispatcher, "step", step_body())
    assert ok
    validate("step.reply", reply)
    assert reply["collision"] is None and reply["comparison"]["pinv"]["collision"] is None
    expected = DiffIK(PANDA).step(Q, [FrameTask(PANDA.tip_frame, TARGET)], DT)
    np.testing.assert_array_equal(reply["velocity"], expected.velocity)
    # The options alone change nothing: there is nothing to keep apart.
    ok, alone = call(dispatcher, "step", step_body(collision={"gain": 0.5}, self_collision=False))
    assert ok and alone["velocity"] == reply["velocity"] and alone["collision"] is None
    assert len(dispatcher._served["panda"].collision_limits) == 0


def test_self_collision_and_the_given_limits_are_kept():
    dispatcher = Dispatcher([load("panda")])
    robot = load("panda")
    body = step_body(self_collision=True, limits={"velocity": False}, compare=False)
    ok, reply = call(dispatcher, "step", body)
    assert ok, reply
    validate("step.reply", reply)
    limits = (ConfigurationLimit(robot), CollisionLimit(robot, (), self_collision=True))
    expected = DiffIK(robot).step(
        Q, [FrameTask(robot.tip_frame, TARGET)], DT, limits=limits, compare=False
    )
    np.testing.assert_array_equal(reply["velocity"], expected.velocity)
    assert reply["collision"] == as_json(record_to_json(expected.collision))
    assert all(pair["b"] != "ball" for pair in reply["collision"]["active_pairs"])


def test_a_repeated_scene_builds_its_limit_once():
    dispatcher = Dispatcher([load("panda")])
    served = dispatcher._served["panda"]
    body = step_body(obstacles=[obstacle_to_json(BALL)])
    replies = [call(dispatcher, "step", body) for _ in range(3)]
    assert len(served.obstacles) == 1 and len(served.collision_limits) == 1
    robot = load("panda")
    limit = CollisionLimit(robot, [BALL], self_collision=False)
    ik = DiffIK(robot, limits=(ConfigurationLimit(robot), VelocityLimit(robot), limit))
    for ok, reply in replies:  # as one limit asked three times
        assert ok
        expected = ik.step(Q, [FrameTask(robot.tip_frame, TARGET)], DT)
        np.testing.assert_array_equal(reply["velocity"], expected.velocity)
        assert reply["collision"] == as_json(record_to_json(expected.collision))
    call(dispatcher, "step", step_body(obstacles=[obstacle_to_json(BALL)], self_collision=True))
    assert len(served.collision_limits) == 2


def test_the_limit_cache_keeps_at_most_its_capacity():
    from qpik.service.requests.collision import CollisionRequest

    cache = CollisionLimitCache(capacity=2)
    requests = [CollisionRequest((BALL,), False, 0.005 * (k + 1)) for k in range(3)]
    built = [cache.get(PANDA, request) for request in requests]
    assert len(cache) == 2
    assert cache.get(PANDA, requests[2]) is built[2]
    assert cache.get(PANDA, requests[0]) is not built[0]  # the oldest went
    with pytest.raises(InvalidInput, match=r"^collision\.gain"):
        cache.get(PANDA, CollisionRequest((BALL,), False, 0.005, gain=0.0))
    assert len(cache) == 2


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        (
            {"collision": {"gain": 0}},
            "collision.gain",
            "collision.gain: expected a number in (0, 1], got 0",
        ),
        (
            {"collision": {"minimum_distance": True}},
            "collision.minimum_distance",
            "collision.minimum_distance: expected a finite number [m], got True",
        ),
        (
            {"collision": {"margin": 0.1}},
            "collision.margin",
            "collision.margin: expected no such field; known fields are "
            "['detection_distance', 'gain', 'minimum_distance']",
        ),
        (
            {"obstacles": [obstacle_to_json(BALL)], "collision": {"detection_distance": 0.001}},
            "collision.detection_distance",
            "collision.detection_distance: expected",
        ),
        (
            {"obstacles": [{**obstacle_to_json(BALL), "name": "panda_hand"}]},
            "obstacles[0].name",
            "obstacles[0].name: expected a name that no frame of the robot has",
        ),
        (
            {"obstacles": [{"type": "sphere", "center": [0, 0, 0], "radius": 0}]},
            "obstacles[0].radius",
            "obstacles[0].radius: expected a finite length > 0 [m]",
        ),
        ({"self_collision": "yes"}, "self_collision", "self_collision: expected true or false"),
    ],
)
def test_bad_collision_fields_name_the_field(change, field, message):
    dispatcher = Dispatcher([load("panda")])
    ok, reply = call(dispatcher, "step", step_body(**change))
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]
    ok, _ = call(dispatcher, "step", step_body(obstacles=[obstacle_to_json(BALL)]))
    assert ok


# -- ik --------------------------------------------------------------------------------------


def test_ik_keeps_the_obstacles_away_and_reports_the_distance():
    dispatcher = Dispatcher([load("panda")])
    target = TIP.copy()
    target[:3, 3] += [0.0, 0.05, -0.05]
    # A ball the unconstrained solution from the middle would pass the fingers through.
    ball = Sphere(TIP[:3, 3] + [0.0, 0.05, -0.15], 0.06, name="ball")
    body = {
        "target": {"matrix": target.tolist()},
        "seed": Q.tolist(),
        "obstacles": [obstacle_to_json(ball)],
        "collision": {"minimum_distance": 0.01},
        "timeout_ms": 500.0,
    }
    validate("ik.request", body)
    ok, reply = call(dispatcher, "ik", body)
    assert ok, reply
    validate("ik.reply", reply)
    assert reply["success"] is True, reply
    least = min(p.distance for p in PANDA.distances(reply["q"], [ball], self_collision=False))
    assert reply["min_distance"] == pytest.approx(least, abs=2e-6)
    assert least >= 0.01 - 2e-6
    expected = solve_ik(
        load("panda"), target, seed=Q, obstacles=[ball], minimum_distance=0.01, timeout_ms=500.0
    )
    assert expected.success and expected.min_distance >= 0.01 - 2e-6
    # Without obstacles the result reports no distance.
    ok, plain = call(dispatcher, "ik", {"target": body["target"], "timeout_ms": 200.0})
    assert ok and plain["min_distance"] is None


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        (
            {"method": "pinv", "obstacles": [obstacle_to_json(BALL)]},
            "obstacles",
            "obstacles: expected no collision avoidance with method 'pinv' (only \"qp\")",
        ),
        (
            {"method": "dls", "self_collision": True},
            "self_collision",
            "self_collision: expected no collision avoidance with method 'dls'",
        ),
        (
            {"collision": {"gain": 0.5}},
            "collision.gain",
            "collision.gain: expected no such field; known fields are ['minimum_distance']",
        ),
    ],
)
def test_bad_ik_collision_fields_name_the_field(change, field, message):
    ok, reply = call(
        Dispatcher([load("panda")]), "ik", {"target": {"matrix": TIP.tolist()}, **change}
    )
    assert not ok
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]


# -- over zenoh ------------------------------------------------------------------------------

worker = worker_fixture("--robot", "panda")
client = client_fixture()
session = session_fixture()


def test_the_client_gets_the_librarys_collision_report(client, session):
    task = {"type": "frame", "target": TARGET}
    reply = client.step("panda", Q, [task], DT, obstacles=[BALL])
    expected = DiffIK(PANDA).step(
        Q,
        [FrameTask(PANDA.tip_frame, TARGET)],
        DT,
        limits=(
            ConfigurationLimit(PANDA),
            VelocityLimit(PANDA),
            CollisionLimit(PANDA, [BALL], False),
        ),
    )
    np.testing.assert_allclose(reply.velocity, expected.velocity, atol=1e-6)
    assert reply.collision is not None and expected.collision is not None
    assert reply.collision.binding == expected.collision.binding
    assert [(p.a, p.b) for p in reply.collision.active_pairs] == [
        (p.a, p.b) for p in expected.collision.active_pairs
    ]
    assert reply.collision.min_distance == pytest.approx(expected.collision.min_distance, abs=1e-5)
    assert reply.pinv is not None and reply.pinv.collision is not None
    assert reply.pinv.collision.penetrating
    ok, body = only_reply(
        session, "qpik/panda/step", step_body(obstacles=[obstacle_to_json(BALL)], id="c-1")
    )
    assert ok and body["id"] == "c-1"
    validate("step.reply", body)
    with pytest.raises(InvalidInput, match=r"^collision\.gain: expected a number in \(0, 1\]"):
        client.step("panda", Q, [task], DT, obstacles=[BALL], collision={"gain": 2})
    assert client.step("panda", Q, [task], DT).collision is None  # the worker goes on
    solution = client.ik(
        "panda", TIP, seed=Q, obstacles=[BALL], minimum_distance=0.01, timeout_ms=300.0
    )
    assert solution.success and solution.min_distance is not None
    assert solution.min_distance >= 0.01 - 2e-6
    assert client.ik("panda", TIP, seed=Q, timeout_ms=100.0).min_distance is None
    batch = client.ik_many("panda", [TIP, TIP], seed=Q, obstacles=[BALL], timeout_ms=400.0)
    assert all(r.success and r.min_distance is not None for r in batch)


def test_cli_ik_with_obstacles(worker):
    x, y, z = TIP[:3, 3]
    scene = json.dumps([obstacle_to_json(BALL)])
    command = ["ik", "panda", "--target", str(x), str(y), str(z), "--seed", *map(str, Q)]
    command += ["--obstacles", scene, "--minimum-distance", "0.01", "--timeout-ms", "300"]
    result = run_cli(*command, "--connect", worker.endpoint)
    assert result.returncode == 0, result.stderr
    reply = json.loads(result.stdout)
    assert reply["success"] is True and reply["min_distance"] >= 0.01 - 2e-6
    result = run_cli(*command, "--method", "dls", "--connect", worker.endpoint)
    assert result.returncode == 1
    assert result.stderr.startswith(
        "qpik ik: invalid_request: obstacles: expected no collision avoidance with method 'dls'"
    )
