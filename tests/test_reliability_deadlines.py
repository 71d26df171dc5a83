"""Deadlines and numerical safety: nothing runs past its deadline, nothing returns a NaN.

* ``ik`` spends what is left of its deadline and returns its best iterate with
  ``success: false``; the reply leaves the dispatcher at most
  :data:`DEADLINE_MARGIN_MS` after the deadline, beyond what the machine's
  scheduling adds to any CPU-bound loop that watches the clock: :func:`spin`,
  run alternately with the IK, measures that (on a loaded 2-core machine a
  thread that computes for 5 ms is often preempted and resumes a few ms after
  its deadline, whatever it computes). Medians over repeats; the worst case is
  bounded loosely.
* A request that waits for its robot past its deadline is answered ``timeout``
  without being computed; a long IK for one robot does not delay another's.
* A worker's queue is bounded: past it, requests are refused at once.
* At and near singular configurations (found for every bundled robot by
  minimising the smallest singular value within the limits), the step's
  velocity is finite and within the velocity limits, on several QP backends;
  a start outside the position limits is recovered and the reply says so.
"""

from __future__ import annotations

import json
import statistics
import threading
import time

import numpy as np
import pytest
import zenoh
from qpik.robots import available, load
from qpik.service import Client, Worker
from qpik.service.codec import pose_to_json
from qpik.service.dispatcher import Dispatcher
from qpik.service.executor import Executor, Job
from qpik.solvers import DeadlineExceeded
from service_helpers import (
    free_port,
    session_config,
    worker_fixture,
)
from singular_configurations import near_singular_targets, singular_configuration

#: Documented deadline margin [ms]: how late after its deadline an ``ik`` reply may leave.
DEADLINE_MARGIN_MS = 5.0


def unreachable(robot) -> dict:
    target = np.eye(4)
    target[:3, 3] = [10.0, 0.0, 0.0]  # ten metres away: no IK can converge
    return {"matrix": target.tolist()}


@pytest.fixture(scope="module")
def dispatcher() -> Dispatcher:
    return Dispatcher([load("ur5"), load("panda")])


def spin(budget_ms: float) -> float:
    """Compute until ``budget_ms`` [ms] passed, checking the clock as the IK loops do.

    Returns the overrun [ms]: how late after the deadline the loop saw it, which is
    the machine's scheduling (the IK's own overrun is measured against it).
    """
    deadline = time.perf_counter() + budget_ms * 1e-3
    a = np.eye(6)
    while time.perf_counter() < deadline:
        a = np.cos(a @ a.T)  # a few microseconds of numpy, like an IK iteration (bounded)
    return (time.perf_counter() - deadline) * 1e3


def within_margin(overruns: list[float], machine: list[float]) -> None:
    """The documented margin over the machine's own lateness: the median, and the
    second worst (one preemption of any length is the machine's, not the IK's)."""
    lateness = statistics.median(machine)
    excess = sorted(overrun - lateness for overrun in overruns)
    assert excess[len(excess) // 2] < DEADLINE_MARGIN_MS
    assert excess[-2] < 10 * DEADLINE_MARGIN_MS


def timed(
    dispatcher: Dispatcher, robot: str, endpoint: str, body: dict
) -> tuple[bool, dict, float]:
    received = time.perf_counter()
    reply = dispatcher.handle(robot, endpoint, json.dumps(body).encode(), received)
    return reply.ok, json.loads(reply.payload), (time.perf_counter() - received) * 1e3


@pytest.mark.parametrize("method", ["qp", "pinv", "dls"])
@pytest.mark.parametrize("budget", [5.0, 30.0])
def test_ik_returns_its_best_iterate_at_the_deadline(dispatcher, method, budget):
    robot = load("ur5")
    overruns, machine = [], []
    for _ in range(7):
        machine.append(spin(budget))
        body = {"target": unreachable(robot), "timeout_ms": budget, "method": method}
        ok, reply, elapsed = timed(dispatcher, "ur5", "ik", body)
        assert ok, reply
        assert reply["success"] is False and reply["status"] == "timeout"
        q = np.array(reply["q"])
        assert np.all(np.isfinite(q)) and np.all(robot.lower <= q) and np.all(q <= robot.upper)
        # The best iterate: its error is the reported one, and the target is out of reach.
        position = np.linalg.norm(robot.fk(q)[:3, 3] - [10.0, 0.0, 0.0])
        assert reply["position_error"] == pytest.approx(position, rel=1e-9)
        assert position > 8.0
        assert elapsed >= budget * 0.999
        overruns.append(elapsed - budget)
    print(
        f"\nik {method} {budget:g} ms: overruns {[round(o, 2) for o in overruns]} ms, "
        f"the machine's {[round(o, 2) for o in machine]} ms"
    )
    within_margin(overruns, machine)


def test_a_batch_shares_the_deadline(dispatcher):
    robot = load("ur5")
    reachable = {"matrix": robot.fk(robot.middle() + 0.2).tolist()}
    # The last target is out of reach, so the batch spends the whole budget; a reachable
    # target after an unreachable one still gets its share.
    targets = [reachable, unreachable(robot)] * 5
    budget = 250.0  # 25 ms a target: a near target converges even on a loaded machine
    overruns, machine = [], []
    for _ in range(3):
        machine.append(spin(budget))
        ok, reply, elapsed = timed(
            dispatcher, "ur5", "ik", {"targets": targets, "timeout_ms": budget}
        )
        assert ok, reply
        results = reply["results"]
        assert [r["success"] for r in results] == [True, False] * 5
        assert elapsed >= budget * 0.999
        overruns.append(elapsed - budget)
    within_margin(overruns, machine)


def test_a_request_past_its_deadline_is_not_computed(dispatcher):
    received = time.perf_counter() - 0.2  # it waited 200 ms for its robot
    body = {"q": [0.0] * 6, "timeout_ms": 100.0}
    reply = json.loads(dispatcher.handle("ur5", "fk", json.dumps(body).encode(), received).payload)
    assert reply["error"]["code"] == "timeout" and reply["error"]["field"] == "timeout_ms"
    assert reply["error"]["message"].startswith(
        "timeout_ms: the deadline of 100 ms passed before the request started (2"
    )
    body["timeout_ms"] = 1000.0
    reply = json.loads(dispatcher.handle("ur5", "fk", json.dumps(body).encode(), received).payload)
    assert "poses" in reply


# -- over the wire: queueing ---------------------------------------------------------------------


worker = worker_fixture("--robot", "ur5", "--robot", "panda")


def test_waiting_counts_against_the_deadline_and_robots_do_not_wait_for_each_other(worker):
    ur5 = load("ur5")
    # attempt_margin: the client waits for the worker's refusal rather than trying again.
    with Client(
        connect=worker.endpoint, timeout=10.0, discover=False, attempt_margin=3.0
    ) as client:
        client.fk("ur5", np.zeros(6))  # the session knows the worker
        long_ik = threading.Thread(
            target=lambda: client.ik("ur5", unreachable(ur5), timeout_ms=1000.0)
        )
        long_ik.start()
        # The IK is running (a loaded machine may take a while to deliver and start it;
        # a request arriving before it would be answered at once, not queued behind it).
        time.sleep(0.3)
        refused: list[BaseException] = []

        def short_deadline() -> None:
            try:
                client.request("ur5/fk", {"q": [0.0] * 6, "timeout_ms": 100.0})
            except DeadlineExceeded as exc:
                refused.append(exc)

        behind = threading.Thread(target=short_deadline)
        behind.start()
        start = time.monotonic()
        pose = client.fk("panda", np.zeros(7))  # another robot: its own thread
        other = time.monotonic() - start
        start = time.monotonic()
        # A deadline the wait fits in: queued behind the IK, then computed.
        client.request("ur5/fk", {"q": [0.0] * 6, "timeout_ms": 5000.0})
        waited = time.monotonic() - start
        long_ik.join()
        behind.join()
    np.testing.assert_allclose(pose, load("panda").fk(np.zeros(7)), atol=1e-12)
    print(
        f"\npanda fk during a ur5 IK: {other * 1e3:.1f} ms; ur5 fk behind it: {waited * 1e3:.0f} ms"
    )
    assert other < 0.25  # not the 0.7 s the ur5's IK still had to run
    assert 0.3 < waited < 2.0
    # The 100 ms request waited past its deadline: refused when its turn came, not computed.
    assert len(refused) == 1
    assert str(refused[0]).startswith("timeout_ms: the deadline of 100 ms passed before the")


def test_ik_round_trip_is_within_its_deadline(worker):
    ur5 = load("ur5")
    with Client(connect=worker.endpoint, timeout=10.0) as client:
        client.fk("ur5", np.zeros(6))
        for budget in (10.0, 50.0):
            start = time.monotonic()
            reply = client.ik("ur5", unreachable(ur5), timeout_ms=budget)
            elapsed = (time.monotonic() - start) * 1e3
            assert reply.success is False and reply.status == "timeout"
            # The solver gets what is left after the wait and the parsing (on a loaded machine,
            # milliseconds); the round trip lasts the deadline, plus the network on loopback.
            # One sample, not a median: a descheduled thread on a shared 2-core machine can
            # overrun once (16.6 ms for a 10 ms budget was seen under load), so a single
            # reply gets the worst-case bound the repeated tests above allow.
            assert budget * 0.5 <= reply.time_ms <= budget + 10 * DEADLINE_MARGIN_MS
            assert budget * 0.95 <= elapsed < budget + 100.0


def test_a_full_queue_refuses_at_once():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = session_config([])
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    ur5 = load("ur5")
    with Worker([load("ur5")], config, prefix="queue", max_queued=2) as worker:
        with zenoh.open(session_config([endpoint])) as session:
            deadline = time.monotonic() + 10.0
            while not list(session.liveliness().get(f"queue/@workers/{worker.zid}")):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            body = json.dumps({"target": unreachable(ur5), "timeout_ms": 400.0}).encode()
            handles = [session.get("queue/ur5/ik", payload=body, timeout=10.0) for _ in range(6)]
            outcomes = []
            for handle in handles:
                for reply in handle:
                    if reply.ok is not None:
                        outcomes.append("ok")
                    else:
                        error = json.loads(reply.err.payload.to_bytes())["error"]
                        outcomes.append(error["code"])
                        if "queue" in error["message"]:
                            assert error["message"] == (
                                "timeout_ms: the worker's queue for ur5 is full "
                                "(2 requests waiting)"
                            )
    # One running, two waiting (the second of which times out before its turn), three refused.
    assert len(outcomes) == 6
    assert outcomes.count("ok") >= 1
    assert outcomes.count("timeout") == 6 - outcomes.count("ok")
    assert outcomes.count("ok") <= 3


def test_an_executor_is_idle_only_with_nothing_waiting_or_running():
    # The worker answers a short request on zenoh's thread only when its robot is idle: a job
    # that was taken off the queue but is still running must keep the robot busy.
    started, release, answered = threading.Event(), threading.Event(), []

    def run(job: Job) -> None:
        started.set()
        release.wait(10.0)
        answered.append(job.endpoint)

    executor = Executor("idle-test", run, capacity=4)
    try:
        assert executor.idle()
        assert executor.submit(Job(None, "k", "first", None, time.perf_counter()))
        assert started.wait(10.0)
        assert not executor.idle()  # running, nothing waiting
        assert executor.submit(Job(None, "k", "second", None, time.perf_counter()))
        release.set()
    finally:
        assert executor.close(10.0)
    assert answered == ["first", "second"]
    assert executor.idle()


# -- numerical safety ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def every_robot() -> Dispatcher:
    return Dispatcher([load(name) for name in available()])


@pytest.mark.parametrize("name", available())
def test_steps_at_and_near_singularities_stay_within_the_velocity_limits(every_robot, name):
    robot = load(name)
    q_singular = singular_configuration(robot)
    dt = 0.01
    vmax = np.where(np.isfinite(robot.velocity_limit), robot.velocity_limit, np.inf)
    checked = 0
    for distance, q, target in near_singular_targets(robot, q_singular, (0.0, 1e-6, 1e-3)):
        for solver, damping in (
            ("daqp", 0.0),
            ("daqp", None),
            ("osqp", None),
            ("proxqp", None),
        ):
            body = {
                "q": q.tolist(),
                "dt": dt,
                "tasks": [{"type": "frame", "target": pose_to_json(target)}],
                "solver": solver,
            }
            if damping is not None:
                body["damping"] = damping
            ok, reply, _ = timed(every_robot, name, "step", body)
            assert ok, (distance, solver, reply)
            velocity = np.array(reply["velocity"])
            assert np.all(np.isfinite(velocity))
            assert np.all(np.abs(velocity) <= vmax * (1 + 1e-6) + 1e-9), (solver, velocity)
            np.testing.assert_allclose(reply["q_next"], q + velocity * dt, atol=1e-12)
            pinv = np.array(reply["comparison"]["pinv"]["velocity"])
            assert np.all(np.isfinite(pinv))
            assert reply["singularity"]["sigma_min"] < (1e-8 if distance == 0.0 else 1e-1)
            checked += 1
    assert checked == 24


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_a_start_outside_the_limits_is_recovered_and_said(every_robot, name):
    robot = load(name)
    q = robot.middle()
    q[1] = robot.upper[1] + 0.2  # 0.2 rad beyond the second joint's upper limit
    body = {
        "q": q.tolist(),
        "dt": 0.01,
        "tasks": [{"type": "posture", "target": robot.middle().tolist()}],
        "limits": {"velocity": {"max_velocity": 0.5}},
    }
    ok, reply, _ = timed(every_robot, name, "step", body)
    assert ok, reply
    assert reply["status"] == "recovered"
    assert reply["outside_limits"] == [robot.joint_names[1]]
    velocity = np.array(reply["velocity"])
    assert np.all(np.abs(velocity) <= 0.5 * (1 + 1e-9))
    assert velocity[1] == pytest.approx(-0.5)  # back toward the range, as fast as allowed
    assert reply["q_next"][1] < q[1]
