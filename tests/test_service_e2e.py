"""The service end to end: real ``qpik serve`` subprocesses, real zenoh sessions on loopback.

Each worker listens on a free TCP port of 127.0.0.1 with multicast scouting
off, so test runs do not see each other. A worker is ready when its
liveliness token ``qpik/@workers/<zid>`` shows up; every fixture kills its
subprocess in teardown.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from qpik.robots import (
    InvalidInput,
    QpikError,
    UnknownFrame,
    UnknownRobot,
    analyze,
    load,
    load_urdf,
)
from qpik.robots.catalog import CATALOG, robots_folder
from qpik.robots.statics import joint_torques
from qpik.service import Client
from qpik.service.codec import pose_from_json, pose_to_json
from qpik.solvers import (
    AccelerationLimit,
    ConfigurationLimit,
    DeadlineExceeded,
    DiffIK,
    FrameTask,
    JointLimitTask,
    ManipulabilityTask,
    NoSolution,
    PostureTask,
    RelativeFrameTask,
    SingularValueDamping,
    UnknownSolver,
    VelocityLimit,
    iterative_ik,
    solve_ik,
)
from service_helpers import (
    QPIK,
    START_TIMEOUT,
    WorkerProcess,
    client_fixture,
    free_port,
    only_reply,
    raw_get,
    run_cli,
    session_config,
    session_fixture,
    start_worker,
    stop_worker,
    validate,
    worker_fixture,
)

POSTURE7 = {"type": "posture", "target": [0.0] * 7}
#: A frame task whose cost squares past the largest float: H is not finite, no solver takes it.
FRAME_UNSOLVABLE = {
    "type": "frame",
    "target": {
        "position": [0.4, 0.0, 0.4],
        "orientation": {"w": 0.0, "x": 1.0, "y": 0.0, "z": 0.0},
    },
    "position_cost": 1e200,
}


worker = worker_fixture("--robot", "panda", "--robot", "ur5", "--debug-fault")
client = client_fixture()
session = session_fixture()


# -- every endpoint, against the library -----------------------------------------------------


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_info_and_robots(client, session, name):
    robot = load(name)
    info = client.info(name)
    validate("info.reply", info)
    assert info["name"] == name and info["dof"] == robot.dof
    assert [j["name"] for j in info["joints"]] == list(robot.joint_names)
    lower, upper, velocity = Client.joint_limits(info)
    np.testing.assert_array_equal(lower, robot.lower)
    np.testing.assert_array_equal(upper, robot.upper)
    np.testing.assert_array_equal(velocity, robot.velocity_limit)
    assert info["frames"] == list(robot.frames)
    assert (info["tip_frame"], info["base_frame"], info["backend"]) == (
        robot.tip_frame,
        robot.base_frame,
        robot.backend,
    )
    assert [r["name"] for r in client.robots()] == ["panda", "ur5"]
    ok, body = only_reply(session, "qpik/robots", None)
    assert ok
    validate("robots.reply", body)
    assert body["robots"][["panda", "ur5"].index(name)] == info


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_fk_jacobian_statics_equal_the_library(client, session, name, rng):
    robot = load(name)
    for _ in range(3):
        q = robot.random(rng)
        frames = [robot.tip_frame, robot.frames[len(robot.frames) // 2]]
        np.testing.assert_allclose(client.fk(name, q), robot.fk(q), rtol=0, atol=1e-12)
        poses = client.fk_many(name, q, frames)
        for frame in frames:
            np.testing.assert_allclose(poses[frame], robot.fk(q, frame), rtol=0, atol=1e-12)
        for reference in ("world_aligned", "local", "world"):
            reply = client.jacobian(name, q, frames[1], reference)
            J = robot.jacobian(q, frames[1], reference)
            analysis = analyze(J)
            np.testing.assert_allclose(reply.jacobian, J, rtol=0, atol=1e-12)
            np.testing.assert_allclose(reply.singular_values, analysis.singular_values, atol=1e-12)
            assert reply.rank == analysis.rank
            assert reply.manipulability == pytest.approx(analysis.manipulability, abs=1e-12)
            assert reply.condition_number == pytest.approx(analysis.condition_number, rel=1e-12)
            force, torque = rng.normal(size=3), rng.normal(size=3)
            tau = client.statics(name, q, force, torque, frames[1], reference)
            expected = joint_torques(J, np.concatenate([force, torque]))
            np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)
    q = robot.random(rng)
    for endpoint, body in [
        ("fk", {"q": q.tolist(), "frames": frames}),
        ("jacobian", {"q": q.tolist()}),
        ("statics", {"q": q.tolist(), "wrench": {"force": [0, 0, -9.81], "torque": [0, 0, 0]}}),
    ]:
        ok, reply = only_reply(session, f"qpik/{name}/{endpoint}", body)
        assert ok
        validate(f"{endpoint}.request", body)
        validate(f"{endpoint}.reply", reply)


def test_singular_jacobian_sends_null_condition_number(client, session):
    q = [0.0] * 6  # ur5 stretched out: a rank-5 Jacobian
    ok, reply = only_reply(session, "qpik/ur5/jacobian", {"q": q, "frame": "tool0"})
    assert ok and reply["rank"] == 5
    analysis = analyze(load("ur5").jacobian(np.zeros(6)))
    if np.isinf(analysis.condition_number):
        assert reply["condition_number"] is None
    else:
        assert reply["condition_number"] == pytest.approx(analysis.condition_number, rel=1e-9)


def far_target(robot, q, rng) -> np.ndarray:
    target = robot.fk(q)
    target[:3, 3] += rng.uniform(-0.03, 0.03, 3)
    return target


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_step_equals_the_library(client, session, name, rng):
    robot = load(name)
    ik = DiffIK(robot)
    for mode in ("weighted", "strict"):
        for _ in range(3):
            q = robot.random(rng)
            target = far_target(robot, q, rng)
            tasks = [
                {
                    "type": "frame",
                    "frame": robot.tip_frame,
                    "target": target,
                    "position_cost": 1.0,
                    "orientation_cost": 0.5,
                },
                {"type": "posture", "target": robot.middle(), "cost": 1e-2, "priority": 1},
            ]
            reply = client.step(name, q, tasks, 0.01, priorities=mode)
            result = ik.step(
                q,
                [
                    FrameTask(robot.tip_frame, target, position_cost=1.0, orientation_cost=0.5),
                    PostureTask(robot.middle(), cost=1e-2, priority=1),
                ],
                0.01,
                mode=mode,
            )
            np.testing.assert_allclose(reply.velocity, result.velocity, rtol=0, atol=1e-12)
            np.testing.assert_allclose(reply.q_next, result.q_next, rtol=0, atol=1e-12)
            assert reply.status == result.status and reply.solver == result.solver == "daqp"
            assert [(a["joint"], a["limit"], a["side"]) for a in reply.active_limits] == [
                (a.joint, a.limit, a.side) for a in result.active_limits
            ]
            for got, expected in zip(reply.tasks, result.tasks, strict=True):
                assert got["error_before"] == pytest.approx(expected.error_before, abs=1e-12)
                assert got["error_after"] == pytest.approx(expected.error_after, abs=1e-12)
            assert reply.manipulability == pytest.approx(
                result.singularity.manipulability, abs=1e-12
            )
            assert reply.condition_number == pytest.approx(
                result.singularity.condition_number, rel=1e-9
            )
            assert reply.damping == result.singularity.damping
            pinv = result.comparison.pinv
            np.testing.assert_allclose(reply.pinv.velocity, pinv.velocity, rtol=0, atol=1e-12)
            np.testing.assert_allclose(reply.pinv.q_next, pinv.q_next, rtol=0, atol=1e-12)
            np.testing.assert_allclose(reply.pinv.task_errors, pinv.task_errors, atol=1e-12)
            assert len(reply.pinv.limit_violations) == len(pinv.limit_violations)
            assert reply.velocity_difference == pytest.approx(
                result.comparison.velocity_difference, abs=1e-12
            )
    body = {
        "q": q.tolist(),
        "dt": 0.01,
        "tasks": [
            {"type": "frame", "frame": robot.tip_frame, "target": {"matrix": target.tolist()}}
        ],
        "compare": False,
    }
    ok, raw = only_reply(session, f"qpik/{name}/step", body)
    assert ok and raw["comparison"] is None
    validate("step.request", body)
    validate("step.reply", raw)


def test_step_options_reach_the_library(client, panda, rng):
    q = panda.random(rng)
    target = far_target(panda, q, rng)
    v_prev = rng.uniform(-0.5, 0.5, panda.dof)
    tasks = [
        {"type": "frame", "frame": panda.tip_frame, "target": target},
        {"type": "joint_limit", "cost": 0.1, "margin": 0.1},
        {"type": "manipulability", "frame": panda.tip_frame, "target": 0.2, "cost": 0.01},
        {
            "type": "relative_frame",
            "frame": panda.tip_frame,
            "root": "panda_link0",
            "target": panda.fk(q),
            "position_cost": 0.1,
            "priority": 1,
        },
    ]
    reply = client.step(
        "panda",
        q,
        tasks,
        0.02,
        limits={
            "position": {"gain": 0.5},
            "velocity": {"max_velocity": 1.0},
            "acceleration": {"max_acceleration": 20.0},
        },
        velocity_previous=v_prev,
        damping={"type": "singular_value", "epsilon": 0.1, "lambda_max": 0.1},
    )
    limits = [
        ConfigurationLimit(panda, gain=0.5),
        VelocityLimit(panda, 1.0),
        AccelerationLimit(panda, 20.0),
    ]
    result = DiffIK(panda, damping=SingularValueDamping(0.1, 0.1)).step(
        q,
        [
            FrameTask(panda.tip_frame, target),
            JointLimitTask(cost=0.1, margin=0.1),
            ManipulabilityTask(panda.tip_frame, 0.2, cost=0.01),
            RelativeFrameTask(
                panda.tip_frame, "panda_link0", panda.fk(q), position_cost=0.1, priority=1
            ),
        ],
        0.02,
        limits=limits,
        velocity_previous=v_prev,
    )
    np.testing.assert_allclose(reply.velocity, result.velocity, rtol=0, atol=1e-12)
    kinds = [t["kind"] for t in reply.tasks]
    assert kinds == ["frame", "joint_limit", "manipulability", "relative_frame"]
    assert reply.damping == pytest.approx(result.damping, abs=1e-15)
    other = client.step("panda", q, tasks[:1], 0.01, solver="proxqp", damping=0.0)
    assert other.solver == "proxqp"


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_ik_equals_the_library(client, session, name, rng):
    robot = load(name)
    for method in ("qp", "pinv", "dls"):
        q = robot.random(rng)
        target = robot.fk(q)
        seed = np.clip(q + rng.uniform(-0.05, 0.05, robot.dof), robot.lower, robot.upper)
        reply = client.ik(name, target, seed=seed, method=method, timeout_ms=200.0)
        if method == "qp":
            expected = solve_ik(robot, target, seed=seed, tolerance=1e-5, timeout_ms=200.0)
        else:
            expected = iterative_ik(
                robot,
                target,
                seed=seed,
                method=method,
                tolerance=(1e-5, 1e-5),
                timeout_ms=200.0,
                restarts=None,
            )
        assert reply.success and expected.success and expected.restarts == 0
        np.testing.assert_allclose(reply.q, expected.q, rtol=0, atol=1e-12)
        assert reply.iterations == expected.iterations
        assert reply.position_error == pytest.approx(expected.position_error, abs=1e-12)
        assert reply.orientation_error == pytest.approx(expected.orientation_error, abs=1e-12)
        np.testing.assert_allclose(client.fk(name, reply.q), target, atol=2e-5)
    targets = [robot.fk(robot.random(rng)) for _ in range(4)]
    results = client.ik_many(name, targets, tolerance=(1e-4, 1e-3), timeout_ms=400.0)
    assert len(results) == 4
    for result, target in zip(results, targets, strict=True):
        assert result.success == (
            result.position_error <= 1e-4 and result.orientation_error <= 1e-3
        )
        if result.success:
            pose = robot.fk(result.q)
            assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) <= 1e-4 + 1e-12
    body = {"targets": [{"matrix": t.tolist()} for t in targets[:2]], "timeout_ms": 100.0}
    ok, raw = only_reply(session, f"qpik/{name}/ik", body)
    assert ok and len(raw["results"]) == 2
    validate("ik.request", body)
    validate("ik.reply", raw)
    body = {"target": {"matrix": targets[0].tolist()}, "id": 3}
    ok, raw = only_reply(session, f"qpik/{name}/ik", body)
    assert ok and raw["id"] == "3"
    validate("ik.reply", raw)


# -- errors ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "body", "code", "field", "message"),
    [
        (
            "qpik/panda/fk",
            {"q": [0.0] * 3},
            "invalid_request",
            "q",
            "q: expected 7 finite floats, got list of length 3",
        ),
        (
            "qpik/panda/fk",
            b"{not json",
            "invalid_request",
            "request",
            "request: expected a UTF-8 JSON object",
        ),
        (
            "qpik/panda/jacobian",
            {"q": [0.0] * 7, "frame": "hand"},
            "unknown_frame",
            "frame",
            "frame: robot 'panda' has no frame 'hand'",
        ),
        (
            "qpik/kuka/fk",
            {"q": [0.0] * 7},
            "unknown_robot",
            "robot",
            "robot: unknown robot 'kuka'; expected one of ['panda', 'ur5']",
        ),
        (
            "qpik/panda/walk",
            {},
            "invalid_request",
            "key",
            "key: expected an endpoint in ['info', 'fk', 'jacobian', 'statics', 'distances', "
            "'step', 'ik'",
        ),
        (
            "qpik/panda/step",
            {"q": [0.0] * 7, "dt": 0.01, "tasks": [POSTURE7], "solver": "gurobi"},
            "unknown_solver",
            "solver",
            "solver: unknown or unavailable solver 'gurobi'",
        ),
        (
            "qpik/panda/step",
            {"q": [0.0] * 7, "dt": 0.01, "tasks": [FRAME_UNSOLVABLE]},
            "infeasible",
            None,
            "daqp found no solution to the weighted QP",
        ),
        (
            "qpik/panda/ik",
            {"targets": [{"matrix": np.eye(4).tolist()}] * 20, "timeout_ms": 0.001},
            "timeout",
            "timeout_ms",
            "timeout_ms: the deadline of 0.001 ms passed before the request started",
        ),
    ],
)
def test_bad_requests_get_exactly_one_typed_error(session, key, body, code, field, message):
    ok, reply = only_reply(session, key, body)
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == code
    assert reply["error"].get("field") == field
    assert reply["error"]["message"].startswith(message)
    assert reply["id"]


def test_client_raises_the_library_classes(client):
    with pytest.raises(InvalidInput, match="^q: expected 6 finite floats") as info:
        client.fk("ur5", [0.0] * 7)
    assert info.value.field == "q" and info.value.code == "invalid_request"
    with pytest.raises(UnknownFrame, match="^frames\\[0\\]: robot 'ur5' has no frame 'x'"):
        client.fk("ur5", [0.0] * 6, "x")
    with pytest.raises(UnknownRobot, match="^robot: unknown robot 'kuka'"):
        client.info("kuka")
    posture = [POSTURE7]
    with pytest.raises(UnknownSolver, match="^solver: unknown or unavailable solver 'gurobi'"):
        client.step("panda", np.zeros(7), posture, 0.01, solver="gurobi")
    # DiffIK relaxes contradictory limits and a failed solve falls back to an exact solver,
    # so only a problem no solver can represent is infeasible: a cost whose square overflows.
    with pytest.raises(NoSolution, match="^daqp found no solution"):
        client.step("panda", np.zeros(7), [FRAME_UNSOLVABLE], 0.01)
    with pytest.raises(DeadlineExceeded, match="^timeout_ms: the deadline of 0.001 ms passed"):
        client.ik_many("ur5", [np.eye(4)] * 10, timeout_ms=0.001)


def test_handler_exception_is_internal_and_the_worker_goes_on(worker, client, session):
    ok, reply = only_reply(session, "qpik/panda/fault", {"id": "fault-1"})
    assert not ok
    assert reply["error"]["code"] == "internal"
    assert reply["error"]["message"] == (
        "internal error (RuntimeError) on panda/fault; "
        "the worker log has it under request id fault-1"
    )
    with pytest.raises(QpikError, match="internal error") as info:
        client.request("ur5/fault", {})
    assert type(info.value) is QpikError and info.value.code == "internal"
    np.testing.assert_allclose(
        client.fk("panda", np.zeros(7)), load("panda").fk(np.zeros(7)), atol=1e-12
    )
    assert worker.process.poll() is None
    for _ in range(50):  # the log line is written by another process: allow it a moment
        lines = [line for line in worker.log_text().splitlines() if "request fault-1 " in line]
        if lines:
            break
        time.sleep(0.1)
    assert len(lines) == 1
    assert (
        "ERROR qpik.service.dispatcher: request fault-1 on panda/fault: "
        "internal error: RuntimeError" in lines[0]
    )


def test_no_worker_for_the_key_is_a_timeout(worker):
    with Client(connect=worker.endpoint, timeout=1.0, prefix="elsewhere") as client:
        with pytest.raises(DeadlineExceeded, match="^elsewhere/panda/info: no worker serves it"):
            client.info("panda")


# -- lifecycle -------------------------------------------------------------------------------


def test_worker_logs_and_stops_cleanly_on_sigterm(tmp_path, rng):
    urdf = robots_folder() / CATALOG["ur3"].urdf
    worker = start_worker(tmp_path, "--robot", f"{urdf}:tool0", prefix="lab/qpik")
    robot = load_urdf(urdf, "tool0")  # named after the URDF's <robot name="ur3">
    try:
        with Client(connect=worker.endpoint, prefix="lab/qpik", timeout=10.0) as client:
            assert [r["name"] for r in client.robots()] == ["ur3"]
            assert client.info("ur3")["base_frame"] == robot.base_frame == "world"
            q = robot.random(rng)
            np.testing.assert_allclose(client.fk("ur3", q), robot.fk(q), rtol=0, atol=1e-12)
        with zenoh.open(session_config([worker.endpoint])) as session:
            tokens = [
                str(r.ok.key_expr) for r in session.liveliness().get("lab/qpik/@workers/*") if r.ok
            ]
            assert tokens == [f"lab/qpik/@workers/{worker.zid}"]
    finally:
        code = stop_worker(worker)
    assert code == 0
    log = worker.log_text()
    assert (
        f"qpik worker {worker.zid} listening on {worker.endpoint}, serving ur3 (6 dof, tip tool0)"
        in log
    )
    assert "received SIGTERM, shutting down" in log
    assert f"qpik worker {worker.zid} stopped" in log
    assert "Traceback" not in log


def test_a_client_opened_before_the_worker_waits_for_it(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Client(connect=endpoint, timeout=START_TIMEOUT, prefix="early") as client:
        log = tmp_path / "early.log"
        with open(log, "w") as sink:
            process = subprocess.Popen(
                [str(QPIK), "serve", "--listen", endpoint, "--robot", "ur5", "--prefix", "early"],
                stdout=sink,
                stderr=subprocess.STDOUT,
            )
        worker = WorkerProcess(process, endpoint, log)
        try:
            # Sent before the worker is up: the client waits until zenoh knows its queryable.
            assert client.info("ur5")["name"] == "ur5"
        finally:
            assert stop_worker(worker) == 0


def test_bad_robot_spec_fails_at_start(tmp_path):
    result = subprocess.run(
        [str(QPIK), "serve", "--robot", "kuka", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert result.stderr.strip().endswith(
        "qpik serve: unknown_robot: robot: unknown robot 'kuka'; expected one of "
        "['kinova', 'panda', 'so101', 'talos_left_arm', 'ur10', 'ur3', 'ur5', 'xarm7', 'z1']"
    )


# -- two workers -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory) -> Iterator[tuple[WorkerProcess, WorkerProcess]]:
    tmp = tmp_path_factory.mktemp("two")
    first = start_worker(tmp, "--robot", "panda")
    # The second worker's zenoh settings come from a config file, passed through as is.
    config = tmp / "zenoh.json5"
    config.write_text(
        "{ mode: 'peer', scouting: { multicast: { enabled: false } },\n"
        f"  connect: {{ endpoints: ['{first.endpoint}'] }} }}\n"
    )
    try:
        second = start_worker(tmp, "--robot", "panda", "--robot", "ur5", "--config", str(config))
    except BaseException:
        stop_worker(first)
        raise
    yield first, second
    stop_worker(second)
    stop_worker(first)


def test_two_workers_answer_each_query_exactly_once(two_workers):
    first, second = two_workers
    robot = load("panda")
    with zenoh.open(session_config([first.endpoint, second.endpoint])) as session:
        deadline = time.monotonic() + 10.0
        while len(list(session.liveliness().get("qpik/@workers/*"))) < 2:
            assert time.monotonic() < deadline, "the client never saw both workers"
            time.sleep(0.1)
        rng = np.random.default_rng(5)
        for i in range(30):
            q = robot.random(rng)
            replies = raw_get(session, "qpik/panda/fk", json.dumps({"q": q.tolist()}).encode())
            assert len(replies) == 1, f"query {i}: {len(replies)} replies"
            assert replies[0].ok is not None
        replies = raw_get(session, "qpik/ur5/info", None)
        assert len(replies) == 1 and json.loads(replies[0].ok.payload.to_bytes())["name"] == "ur5"
        # Nobody serves kuka: each worker's wildcard says so, once.
        replies = raw_get(session, "qpik/kuka/info", None)
        assert len(replies) == 2
        for reply in replies:
            assert json.loads(reply.err.payload.to_bytes())["error"]["code"] == "unknown_robot"
    with Client(connect=[first.endpoint], timeout=10.0) as client:
        # The client meets the second worker through the first (gossip), shortly after opening.
        deadline = time.monotonic() + 10.0
        while (names := [r["name"] for r in client.robots()]) != ["panda", "ur5"]:
            assert time.monotonic() < deadline, f"robots() stayed {names}"
            time.sleep(0.1)
        with pytest.raises(UnknownRobot):
            client.info("kuka")


# -- the command line ------------------------------------------------------------------------


def test_cli_queries_print_json_and_errors_exit_non_zero(worker):
    connect = ["--connect", worker.endpoint]
    q = [0.1, -0.4, 0.2, -2.0, 0.3, 1.6, 0.5]
    result = run_cli("fk", "panda", "--q", *map(str, q), *connect)
    assert result.returncode == 0, result.stderr
    pose = json.loads(result.stdout)["poses"]["panda_hand_tcp"]
    np.testing.assert_allclose(pose_from_json(pose, "pose"), load("panda").fk(q), atol=1e-12)
    result = run_cli("robots", *connect)
    assert result.returncode == 0 and [r["name"] for r in json.loads(result.stdout)["robots"]] == [
        "panda",
        "ur5",
    ]
    result = run_cli("fk", "panda", "--q", "0", *connect)
    assert result.returncode == 1 and result.stdout == ""
    assert (
        result.stderr.strip()
        == "qpik fk: invalid_request: q: expected 7 finite floats, got list of length 1"
    )
    result = run_cli("info", "kuka", *connect)
    assert result.returncode == 1
    assert result.stderr.startswith("qpik info: unknown_robot: robot: unknown robot 'kuka'")


def test_cli_step_and_ik(worker, tmp_path):
    connect = ["--connect", worker.endpoint]
    robot = load("ur5")
    q = robot.middle()
    target = robot.fk(q)
    target[:3, 3] += [0.02, 0.0, -0.01]
    request = {
        "q": q.tolist(),
        "dt": 0.01,
        "tasks": [{"type": "frame", "frame": "tool0", "target": {"matrix": target.tolist()}}],
    }
    expected = DiffIK(robot).step(q, [FrameTask("tool0", target)], 0.01)
    result = run_cli("step", "ur5", "--request", "-", *connect, stdin=json.dumps(request))
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(json.loads(result.stdout)["velocity"], expected.velocity, atol=1e-12)
    path = tmp_path / "step.json"
    path.write_text(json.dumps(request))
    result = run_cli("step", "ur5", "--request", str(path), *connect)
    assert result.returncode == 0 and json.loads(result.stdout)["solver"] == "daqp"
    result = run_cli("step", "ur5", "--request", "-", *connect, stdin="[1, 2]")
    assert result.returncode == 1
    assert result.stderr.strip() == (
        "qpik step: invalid_request: request: expected a JSON object (the step request body), "
        "got list"
    )
    x, y, z = target[:3, 3]
    w, qx, qy, qz = json.loads(json.dumps(pose_to_json(target)))["orientation"].values()
    result = run_cli(
        "ik",
        "ur5",
        "--target",
        *map(str, [x, y, z, w, qx, qy, qz]),
        "--timeout-ms",
        "200",
        "--seed",
        *map(str, q),
        *connect,
    )
    assert result.returncode == 0, result.stderr
    reply = json.loads(result.stdout)
    assert reply["success"] is True
    np.testing.assert_allclose(robot.fk(reply["q"])[:3, 3], target[:3, 3], atol=1e-5)
    result = run_cli("ik", "ur5", "--target", "1", "2", *connect)
    assert result.returncode == 1
    assert (
        result.stderr.strip()
        == "qpik ik: invalid_request: target: expected 3 or 7 numbers (X Y Z [W QX QY QZ]), got 2"
    )
