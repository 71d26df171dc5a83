"""Servo sessions over real zenoh on loopback: a ``qpik serve`` worker, the client, raw sessions.

The machine these run on may be loaded (two shared cores): a tick may start
late, and a late tick is skipped, never made up. So the motion is checked per
step (two setpoints are consecutive steps when ``q' - q = v' dt`` holds
exactly), speeds against the setpoints' own ``dt``, and waits are bounded
generously; what is timed is compared with what the machine itself measured.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pinocchio as pin
import pytest
import zenoh
from jsonschema import Draft202012Validator
from qpik.robots import Sphere, load
from qpik.service import Client
from qpik.service.schemas import COMMON, SCHEMAS
from qpik.service.servo_client import Servo, Setpoint
from qpik.service.worker import Worker
from qpik.solvers import AccelerationLimit, BrakingLimit, DiffIK, PostureTask, VelocityLimit
from referencing import Registry, Resource
from service_helpers import (
    client_fixture,
    free_port,
    kill,
    only_reply,
    rss_bytes,
    run_cli,
    session_config,
    session_fixture,
    worker_fixture,
)

REGISTRY = Registry().with_resource("urn:qpik:common", Resource.from_contents(COMMON))

#: Start configurations away from singularities and joint limits.
START = {
    "panda": np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
    "ur5": np.array([0.0, -1.2, 1.2, -1.57, -1.57, 0.0]),
}

#: Commands are re-sent this often [s]; the tests' watchdog is generous (a loaded machine
#: may pause the sending thread), except where the watchdog is what is tested.
RESEND = 0.02
TIMEOUT_MS = 1000.0

worker = worker_fixture("--robot", "panda", "--robot", "ur5")
client = client_fixture()
session = session_fixture()


def validate(schema: str, body: dict) -> None:
    validator = Draft202012Validator(SCHEMAS[schema], registry=REGISTRY)
    errors = [e.message for e in validator.iter_errors(body)]
    assert not errors, f"{schema}: {errors}"


class Sender:
    """Re-sends one command every :data:`RESEND` s on a thread, until changed or stopped."""

    def __init__(self, servo: Servo) -> None:
        self.servo = servo
        self.send = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def set(self, send) -> None:
        send()
        self.send = send

    def _run(self) -> None:
        while not self._stop.wait(RESEND):
            if self.send is not None and not self.servo.closed:
                self.send()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def collect(servo: Servo, seconds: float) -> list[Setpoint]:
    """The setpoints that arrive within ``seconds``."""
    end = time.monotonic() + seconds
    out = []
    for setpoint in servo.setpoints(timeout=5.0):
        out.append(setpoint)
        if time.monotonic() > end:
            break
    return out


def consecutive(setpoints: list[Setpoint], dt: float) -> list[tuple[Setpoint, Setpoint]]:
    """Pairs of setpoints that are two successive steps (``q' - q = v' dt``)."""
    return [
        (a, b)
        for a, b in zip(setpoints, setpoints[1:], strict=False)
        if np.allclose(b.q - a.q, b.velocity * dt, rtol=0, atol=1e-12)
    ]


def assert_limits_hold(robot, setpoints: list[Setpoint], dt: float, acceleration: float) -> None:
    """Each setpoint within the position and velocity limits, each step within ``acceleration``."""
    pairs = consecutive(setpoints, dt)
    assert len(pairs) >= 0.5 * len(setpoints), "too few consecutive setpoints to check"
    for s in setpoints:
        assert np.all(s.q >= robot.lower - 1e-9) and np.all(s.q <= robot.upper + 1e-9), s.q
        assert np.all(np.abs(s.velocity) <= robot.velocity_limit * (1 + 1e-9)), s.velocity
    worst = max(np.max(np.abs(b.velocity - a.velocity)) / dt for a, b in pairs)
    assert worst <= acceleration * (1 + 1e-6), worst


# -- the library piece: the braking bound --------------------------------------------------


def test_braking_limit_stops_every_joint_inside_its_range(panda):
    """Driven at each limit at full speed, every joint stops inside it within the acceleration."""
    dt, a_max = 0.002, 8.0
    limits = [VelocityLimit(panda), AccelerationLimit(panda, a_max), BrakingLimit(panda, a_max)]
    ik = DiffIK(panda, limits=limits, compare=False)
    push = np.where(np.arange(panda.dof) % 2 == 0, 50.0, -50.0)
    q, v = START["panda"].copy(), np.zeros(panda.dof)
    for _ in range(2500):
        result = ik.step(q, [PostureTask(q + push * dt)], dt, velocity_previous=v)
        assert not result.relaxed_limits
        assert np.max(np.abs(result.velocity - v)) <= a_max * dt * (1 + 1e-9)
        q, v = result.q_next, result.velocity
        assert np.all(q <= panda.upper + 1e-12) and np.all(q >= panda.lower - 1e-12)
    # An independent bound: a joint at speed v stops within v^2 / (2 a) of where it is.
    at_limit = np.where(push > 0, panda.upper, panda.lower)
    np.testing.assert_allclose(q, at_limit, atol=1e-6)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)


def test_braking_limit_is_its_formula(panda, rng):
    """The bounds are ``a dt^2 (sqrt(1 + 2 D / (a dt^2)) - 1)``, ``D`` itself for ``a = inf``."""
    a = np.array([8.0, 8.0, 3.0, np.inf, 8.0, 1.0, 20.0])
    limit = BrakingLimit(panda, a, margin=0.01)
    for dt in (0.01, 0.002, 0.01):
        q = panda.random(rng)
        lower, upper = limit.compute_bounds(q, dt, None)
        for bound, room in ((upper, panda.upper - 0.01 - q), (-lower, q - panda.lower - 0.01)):
            room = np.maximum(room, 0.0)
            with np.errstate(invalid="ignore"):
                plain = a * dt**2 * (np.sqrt(1.0 + 2.0 * room / (a * dt**2)) - 1.0)
            plain[np.isinf(a)] = room[np.isinf(a)]
            np.testing.assert_allclose(bound, plain, rtol=1e-12, atol=1e-15)


# -- commands ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "axes"), [("panda", "base"), ("ur5", "base"), ("panda", "tool")])
def test_a_constant_twist_moves_the_tool_along_it_at_its_speed(client, name, axes):
    robot = load(name)
    twist = np.array([0.03, -0.02, 0.03])
    twist *= 0.05 / np.linalg.norm(twist)
    rotation0 = robot.fk(START[name])[:3, :3]
    # The orientation stays, so a twist in the tool's axes is a constant one in the base's.
    expected = twist if axes == "base" else rotation0 @ twist
    with client.servo(name, START[name], rate_hz=100, command_timeout_ms=TIMEOUT_MS) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_twist(twist, frame=axes))
        setpoints = collect(servo, 1.5)
        sender.stop()
    dt = 1.0 / servo.rate_hz
    moving = [s for s in setpoints if s.command_seq is not None][30:]  # after the ramp-up
    pairs = consecutive(moving, dt)
    assert len(pairs) > 40
    for a, b in pairs:
        velocity = (robot.fk(b.q)[:3, 3] - robot.fk(a.q)[:3, 3]) / dt
        np.testing.assert_allclose(velocity, expected, atol=2e-4)
    assert {s.status for s in moving} == {"ok"}
    angle = np.linalg.norm(pin.log3(robot.fk(moving[-1].q)[:3, :3] @ rotation0.T))
    assert angle < 1e-3
    validate("servo.setpoint", json_of(moving[-1]))


def json_of(s: Setpoint) -> dict:
    return {
        "tick": s.tick,
        "command_seq": s.command_seq,
        "q": s.q.tolist(),
        "velocity": s.velocity.tolist(),
        "status": s.status,
        "stamp": s.stamp,
    }


def test_a_pose_command_converges(client, panda):
    target = panda.fk(START["panda"]).copy()
    target[:3, 3] += [0.08, -0.05, 0.04]
    target[:3, :3] = pin.exp3(np.array([0.0, 0.0, 0.25])) @ target[:3, :3]
    with client.servo(
        "panda", START["panda"], command="pose", rate_hz=100, command_timeout_ms=TIMEOUT_MS
    ) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_pose(target))
        error = np.inf
        deadline = time.monotonic() + 20.0
        for setpoint in servo.setpoints(timeout=5.0):
            pose = panda.fk(setpoint.q)
            error = np.linalg.norm(pose[:3, 3] - target[:3, 3])
            angle = np.linalg.norm(pin.log3(target[:3, :3] @ pose[:3, :3].T))
            if (error < 1e-4 and angle < 1e-3) or time.monotonic() > deadline:
                break
        sender.stop()
    assert error < 1e-4 and angle < 1e-3, (error, angle)


def test_joint_velocities_are_followed_and_clipped(client, ur5):
    wanted = np.array([0.2, -0.1, 0.0, 0.15, 0.0, 0.3])
    with client.servo(
        "ur5", START["ur5"], command="joint_velocity", rate_hz=100, command_timeout_ms=TIMEOUT_MS
    ) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_joint_velocity(wanted))
        followed = collect(servo, 0.6)[-10:]
        too_fast = wanted + np.array([0.0, 0.0, 0.0, 0.0, 20.0, 0.0])
        sender.set(lambda: servo.send_joint_velocity(too_fast))
        clipped = collect(servo, 1.5)
        sender.stop()
    # Followed up to the QP's damping (1e-6 of the velocity).
    for s in followed:
        np.testing.assert_allclose(s.velocity, wanted, rtol=1e-5)
    last = clipped[-1]
    assert last.velocity[4] == pytest.approx(ur5.velocity_limit[4], rel=1e-9)
    np.testing.assert_allclose(np.delete(last.velocity, 4), np.delete(wanted, 4), rtol=1e-5)
    assert_limits_hold(ur5, clipped, 1.0 / servo.rate_hz, 10.0)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_limits_hold_on_every_setpoint_under_an_absurd_twist(client, name):
    robot = load(name)
    acceleration = 6.0
    with client.servo(
        name,
        START[name],
        rate_hz=100,
        command_timeout_ms=TIMEOUT_MS,
        acceleration_limit=acceleration,
    ) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_twist([10.0, 0.0, -10.0], [0.0, 5.0, 0.0]))
        setpoints = collect(servo, 2.5)
        sender.stop()
    assert_limits_hold(robot, setpoints, 1.0 / servo.rate_hz, acceleration)
    # Driven hard: some joint at its velocity limit; the panda also at a position limit (the
    # UR5's span two turns; it reaches a singularity first).
    assert max(np.max(np.abs(s.velocity) / robot.velocity_limit) for s in setpoints) > 0.99
    if name == "panda":
        assert "joint_limit" in {s.status for s in setpoints}


# -- slowing down ---------------------------------------------------------------------------


def test_a_singularity_slows_then_halts_and_the_arm_backs_out(client, ur5):
    """UR5 pushed outwards straightens its elbow: it slows, halts, then goes back at full speed."""
    p = ur5.fk(START["ur5"])[:3, 3]
    out = np.array([p[0], p[1], 0.0]) / np.linalg.norm(p[:2]) * 0.1
    with client.servo("ur5", START["ur5"], rate_hz=100, command_timeout_ms=TIMEOUT_MS) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_twist(out))
        pushed = []
        for setpoint in servo.setpoints(timeout=5.0):
            pushed.append(setpoint)
            if setpoint.status == "halt_for_singularity" and len(pushed) > 50:
                break
            assert len(pushed) < 1500, "no halt"
        halted = collect(servo, 0.5)
        sender.set(lambda: servo.send_twist(-out))
        back = collect(servo, 1.0)
        sender.stop()
    statuses = [s.status for s in pushed]
    first_slow = statuses.index("decelerate_for_singularity")
    assert "ok" in statuses[:first_slow] and statuses[-1] == "halt_for_singularity"
    speeds = [
        np.linalg.norm(ur5.fk(b.q)[:3, 3] - ur5.fk(a.q)[:3, 3]) * 100
        for a, b in consecutive(halted, 0.01)
    ]
    assert max(speeds) < 0.1 * 0.05
    assert {s.status for s in halted} <= {"halt_for_singularity", "decelerate_for_singularity"}
    tail = back[-20:]
    assert {s.status for s in tail} == {"ok"}
    for a, b in consecutive(tail, 0.01):
        velocity = (ur5.fk(b.q)[:3, 3] - ur5.fk(a.q)[:3, 3]) * 100
        np.testing.assert_allclose(velocity, -out, atol=2e-3)


def test_an_obstacle_halts_the_arm_and_is_never_entered(client, panda):
    p = panda.fk(START["panda"])[:3, 3]
    sphere = Sphere(center=(p[0] + 0.2, p[1], p[2]), radius=0.08, name="ball")
    with client.servo(
        "panda",
        START["panda"],
        rate_hz=100,
        command_timeout_ms=TIMEOUT_MS,
        obstacles=[sphere],
    ) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_twist([0.15, 0.0, 0.0]))
        setpoints = collect(servo, 1.5)
        sender.stop()
    statuses = [s.status for s in setpoints]
    assert "halt_for_collision" in statuses
    first = statuses.index("halt_for_collision")
    assert "ok" in statuses[:first]
    least = min(
        min(d.distance for d in panda.distances(s.q, [sphere], self_collision=False))
        for s in setpoints
    )
    assert least >= 0.005 - 2e-4, least
    assert_limits_hold(panda, setpoints, 0.01, 10.0)


# -- the watchdog and the end of a session ---------------------------------------------------


def test_the_watchdog_stops_the_arm_within_the_acceleration_limit(client, panda):
    with client.servo("panda", START["panda"], rate_hz=100, command_timeout_ms=100) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_twist([0.0, 0.1, 0.0]))
        moving = collect(servo, 1.0)
        sender.stop()
        stopped_at = time.perf_counter()
        after = collect(servo, 1.5)
    assert moving[-1].status == "ok" and np.linalg.norm(moving[-1].velocity) > 0.05
    statuses = [s.status for s in after]
    stale = statuses.index("stale_command")
    # The watchdog fires within the timeout, late by no more than the delivery and the
    # scheduling the machine showed meanwhile (the latest setpoints' own lateness).
    lateness = max(s.received - stopped_at for s in after[: stale + 1]) - 0.1
    assert lateness < 0.5, lateness
    assert set(statuses[stale:]) == {"stale_command"}
    assert np.allclose(after[-1].velocity, 0.0, atol=1e-12)
    assert_limits_hold(panda, moving[-5:] + after, 0.01, 10.0)


def test_a_client_that_vanishes_has_its_session_closed(worker, session, panda):
    """A raw client opens a session, holds its token, then closes zenoh without a close request."""
    ok, reply = only_reply(
        session, "qpik/panda/servo", {"q": START["panda"].tolist(), "command_timeout_ms": 100}
    )
    assert ok, reply
    validate("servo.reply", reply)
    keys = reply["keys"]
    statuses: list[dict] = []
    watcher = session.declare_subscriber(
        keys["status"], lambda sample: statuses.append(json.loads(sample.payload.to_bytes()))
    )
    try:
        with zenoh.open(session_config([worker.endpoint])) as vanishing:
            vanishing.liveliness().declare_token(keys["client"])
            publisher = vanishing.declare_publisher(keys["command"])
            for seq in range(20):
                publisher.put(json.dumps({"seq": seq, "linear": [0.01, 0, 0]}))
                time.sleep(0.01)
            gone = time.perf_counter()
        deadline = gone + 5.0
        while time.perf_counter() < deadline and not any(s["status"] == "closed" for s in statuses):
            time.sleep(0.01)
        took = time.perf_counter() - gone
    finally:
        watcher.undeclare()
    closed = [s for s in statuses if s["status"] == "closed"]
    assert closed and closed[0]["reason"] == "the client's liveliness token is gone", statuses
    validate("servo.status", closed[0])
    assert took < 0.1 + 1.0, took  # the command timeout plus the liveliness delay, generously


def test_sessions_opened_and_abandoned_leave_no_thread_or_memory_behind():
    """Two rounds of 100 sessions, half closed, half dropped: nothing stays, nothing grows."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = session_config([])
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    # A prefix of its own: zenoh's gossip may link this worker with the module's, which
    # serves panda too, and the client would spread the sessions over both.
    prefix = "servo-leaks"
    with (
        Worker([load("panda")], config, prefix=prefix) as worker,
        Client(connect=endpoint, prefix=prefix) as client,
    ):
        q = START["panda"]
        with client.servo("panda", q, rate_hz=50):
            pass  # the first opens the client's queriers
        time.sleep(0.2)
        before = {t.ident for t in threading.enumerate()}
        resident = []
        for _ in range(2):
            # A slow clock: 100 sessions ticking at 100 Hz in this process would slow the
            # opening of the last ones past the 10 s after which the first close, idle.
            servos = [client.servo("panda", q, rate_hz=5) for _ in range(100)]
            assert len(worker._servo) == 100
            for index, servo in enumerate(servos):
                if index % 2:
                    servo.close()  # a close request
                else:  # the client vanishes: its token goes, no close request
                    servo._entities[0].undeclare()
            deadline = time.monotonic() + 20.0
            while len(worker._servo) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(worker._servo) == 0
            for servo in servos:
                servo.close()
            del servos
            time.sleep(0.3)
            left = [t.name for t in threading.enumerate() if t.ident not in before]
            assert not left, left
            resident.append(rss_bytes(os.getpid()))
        # A worker that closes closes the sessions still open, and says so.
        last = client.servo("panda", q, rate_hz=5)
        worker.close()
        assert last.wait_closed(5.0)
        assert last.statuses[-1].reason == "the worker is closing"
        last.close()
    # A leaked session holds a robot, its solver and its zenoh entities (about a megabyte):
    # 100 of them would show.
    assert resident[1] - resident[0] < 30e6, resident


def test_a_bad_command_is_refused_by_field_and_the_session_goes_on(client, session, panda):
    with client.servo("panda", START["panda"], rate_hz=100, command_timeout_ms=TIMEOUT_MS) as servo:
        raw = session.declare_publisher(servo.keys["command"])
        try:
            servo.send_twist([0.0, 0.0, 0.02])
            collect(servo, 0.3)
            for body in (
                b'{"seq": 100, "linear": [NaN, 0, 0]}',
                b'{"seq": 101, "linear": [0, 0]}',
                b'{"seq": 102, "frame": "elbow"}',
                b'{"seq": 103, "target": 1}',
            ):
                raw.put(body)
                time.sleep(0.05)
            servo.send_twist([0.0, 0.0, -0.02])
            after = collect(servo, 0.5)
        finally:
            raw.undeclare()
    errors = [s for s in servo.statuses if s.status == "error"]
    assert [(e.key, e.field) for e in errors] == [
        ("command", "linear"),
        ("command", "linear"),
        ("command", "frame"),
        ("command", "target"),
    ]
    assert "NaN" in errors[0].message or "finite" in errors[0].message
    assert after[-1].command_seq == 2 and after[-1].velocity[2] != 0.0
    assert not any(s.status == "closed" for s in servo.statuses[:-1])


def test_the_command_line_prints_setpoints_as_json_lines(worker):
    q = [str(x) for x in START["panda"]]
    done = run_cli(
        "servo", "panda", "--connect", worker.endpoint, "--twist", "0.05", "0", "0", "0", "0",
        "0", "--duration", "1", "--rate", "200", "--q", *q,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    setpoints = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(setpoints) > 50
    for body in setpoints[-3:]:
        validate("servo.setpoint", body)
    assert setpoints[-1]["status"] == "ok" and setpoints[-1]["velocity"] != [0.0] * 7
    refused = run_cli(
        "servo", "panda", "--connect", worker.endpoint, "--joint-velocity", "0.1",
        "--duration", "0.3",
    )  # fmt: skip
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines() == [
        "qpik servo: invalid_request: velocity: expected 7 finite floats, got list of length 1"
    ]


def test_the_measured_state_reseeds_and_the_horizon_predicts(client, ur5):
    wanted = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    with client.servo(
        "ur5",
        START["ur5"],
        command="joint_velocity",
        rate_hz=100,
        command_timeout_ms=TIMEOUT_MS,
        horizon=4,
    ) as servo:
        sender = Sender(servo)
        sender.set(lambda: servo.send_joint_velocity(wanted))
        before = collect(servo, 0.5)
        measured = before[-1].q + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])  # the arm lagged
        servo.send_state(measured)
        after = collect(servo, 0.5)
        sender.stop()
    assert all(len(s.future) == 3 for s in before + after)
    # The first setpoint after the state is one step from it: no jump back to the old path.
    first = next(s for s in after if abs(s.q[0] - measured[0]) < 1e-9)
    np.testing.assert_allclose(first.q, measured + first.velocity * 0.01, atol=1e-12)
    # A setpoint's first future one is the next setpoint, the command having stayed.
    for a, b in consecutive(before[-20:], 0.01):
        np.testing.assert_allclose(a.future[0][0], b.q, atol=1e-9)
        np.testing.assert_allclose(a.future[0][1], b.velocity, atol=1e-6)


#: A client process that opens a session, prints its keys, and streams until it is killed.
STREAMING_CLIENT = """
import json, sys, time
from qpik.service import Client
client = Client(connect=sys.argv[1])
servo = client.servo("panda", json.loads(sys.argv[2]), command_timeout_ms=100)
print(json.dumps(servo.keys), flush=True)
while True:
    servo.send_twist([0.01, 0.0, 0.0])
    time.sleep(0.02)
"""


def test_a_killed_client_process_has_its_session_closed(worker, session):
    process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            STREAMING_CLIENT,
            worker.endpoint,
            json.dumps(START["panda"].tolist()),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    statuses: list[dict] = []
    try:
        assert process.stdout is not None
        keys = json.loads(process.stdout.readline())
        watcher = session.declare_subscriber(
            keys["status"], lambda sample: statuses.append(json.loads(sample.payload.to_bytes()))
        )
        time.sleep(0.5)  # streaming
        process.kill()
        killed = time.perf_counter()
        deadline = killed + 10.0
        while time.perf_counter() < deadline and not any(s["status"] == "closed" for s in statuses):
            time.sleep(0.005)
        took = time.perf_counter() - killed
        watcher.undeclare()
    finally:
        kill(process)
    closed = [s for s in statuses if s["status"] == "closed"]
    assert closed and closed[0]["reason"] == "the client's liveliness token is gone", statuses
    # The socket closes with the process, so zenoh drops the token at once: no lease to wait
    # for. Generously bounded: the command timeout plus a second for a loaded machine.
    assert took < 0.1 + 1.0, took
