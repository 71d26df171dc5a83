"""Worker and router failures under a steady stream of requests: nothing is lost.

Real ``qpik serve`` workers and a real ``qpik router`` on loopback. A client
streams requests whose answers are checked against the library; a worker is
SIGKILLed, SIGSTOPped (it hangs, its socket stays open) or SIGTERMed in the
middle, or the router is SIGKILLed and restarted. Every request must be
answered exactly once, correctly, from the caller's point of view. Each test
prints the figures a deployment is judged by (lost requests, worst latency during
the failure, reconnection time); ``pytest -s`` shows them.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
import zenoh
from qpik.robots import load
from qpik.service import Client
from service_helpers import (
    LEASE_MS,
    kill,
    peer_config_file,
    start_router,
    start_worker,
    stop_worker,
)


def client_mode_config(endpoint: str) -> zenoh.Config:
    """A zenoh *client* session connected to a router, retrying it every 100-500 ms."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5(
        "connect/retry",
        '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}',
    )
    return config


@dataclass
class Stream:
    """What a stream of checked ``fk`` requests saw."""

    answered: int = 0
    lost: list[str] = field(default_factory=list)
    wrong: int = 0
    latencies: list[tuple[float, float]] = field(default_factory=list)  # (sent at, seconds)

    def worst_between(self, start: float, end: float) -> float:
        inside = [seconds for sent, seconds in self.latencies if start <= sent <= end]
        return max(inside, default=0.0)


def stream_fk(
    client: Client,
    count: int,
    event: Callable[[int], None] | None = None,
    *,
    more: Callable[[], bool] = lambda: False,
    period: float = 0.0,
) -> Stream:
    """Send fk requests one after the other, checking each answer against the library.

    ``count`` requests, and more while ``more()`` is true; ``event(i)`` runs before
    request ``i``; ``period`` [s] paces the stream (a control loop's tick).
    """
    robot = load("panda")
    rng = np.random.default_rng(7)
    seen = Stream()
    i = 0
    while i < count or more():
        if event is not None:
            event(i)
        i += 1
        time.sleep(period)
        q = robot.random(rng)
        sent = time.monotonic()
        try:
            pose = client.fk("panda", q)
        except Exception as exc:  # a lost request: recorded, asserted on below
            seen.lost.append(f"{i}: {type(exc).__name__}: {exc}")
            continue
        seen.latencies.append((sent, time.monotonic() - sent))
        seen.answered += 1
        if not np.allclose(pose, robot.fk(q), rtol=0.0, atol=1e-12):
            seen.wrong += 1
    return seen


def answered_by(worker_log: str) -> int:
    """Requests a worker answered, from its DEBUG log (one line per ok reply)."""
    return sum(1 for line in worker_log.splitlines() if " on panda/fk: ok" in line)


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> float:
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout, f"{what}: not within {timeout} s"
        time.sleep(0.01)
    return time.monotonic() - start


def test_sigkill_of_a_worker_loses_no_request(tmp_path):
    config = peer_config_file(tmp_path, "peer")
    args = ("--robot", "panda", "--config", str(config), "--log-level", "DEBUG")
    first = start_worker(tmp_path, *args)
    second = start_worker(tmp_path, *args, connect=first.endpoint)
    try:
        with Client(connect=[first.endpoint, second.endpoint], timeout=10.0) as client:
            directory = client.directory
            assert directory is not None
            wait_for(lambda: len(directory.serving("panda")) == 2, 10.0, "both workers seen")
            assert directory.workers() == {first.zid: ("panda",), second.zid: ("panda",)}
            killed_at: list[float] = []

            def kill_first(i: int) -> None:
                if i == 300:
                    killed_at.append(time.monotonic())
                    kill(first.process)

            seen = stream_fk(client, 600, kill_first)
            # The client learns from the liveliness token that the worker is gone.
            wait_for(lambda: directory.serving("panda") == (second.zid,), 5.0, "token gone")
        worst = seen.worst_between(killed_at[0], killed_at[0] + 2.0)
        print(
            f"\nSIGKILL failover: {seen.answered}/600 answered, {len(seen.lost)} lost, "
            f"worst latency in the 2 s after the kill {worst * 1e3:.1f} ms"
        )
        assert seen.lost == [] and seen.answered == 600 and seen.wrong == 0
        assert worst < 2.0
        # Before the kill the client spread its requests over both workers.
        before = answered_by(first.log_text())
        print(f"spreading: the first worker answered {before} of the 300 requests before the kill")
        assert 100 <= before <= 200, f"the first worker answered {before} of the first 300"
        assert answered_by(second.log_text()) == 600 - before
    finally:
        kill(first.process)
        stop_worker(second)


def test_a_hung_worker_is_left_after_the_attempt_timeout_then_by_its_lease(tmp_path):
    config = peer_config_file(tmp_path, "peer")
    args = ("--robot", "panda", "--config", str(config))
    first = start_worker(tmp_path, *args)
    second = start_worker(tmp_path, *args, connect=first.endpoint)
    try:
        # Each attempt waits the request's 50 ms deadline plus 0.2 s before trying elsewhere.
        with Client(
            connect=[first.endpoint, second.endpoint],
            timeout=10.0,
            deadline_ms=50.0,
            attempt_margin=0.2,
        ) as client:
            directory = client.directory
            assert directory is not None
            wait_for(lambda: len(directory.serving("panda")) == 2, 10.0, "both workers seen")
            stopped_at: list[float] = []

            def stop_first(i: int) -> None:
                if i == 50:
                    stopped_at.append(time.monotonic())
                    first.process.send_signal(signal.SIGSTOP)

            seen = stream_fk(client, 250, stop_first)
            gone = wait_for(lambda: directory.serving("panda") == (second.zid,), 10.0, "lease")
            # Before the client closes: zenoh's TCP reconnection to a stopped process succeeds
            # (the kernel accepts), and closing would wait for its handshake to time out (10 s).
            kill(first.process)
        worst = seen.worst_between(stopped_at[0], stopped_at[0] + 5.0)
        print(
            f"\nSIGSTOP failover: {seen.answered}/250 answered, {len(seen.lost)} lost, "
            f"worst latency {worst * 1e3:.0f} ms (attempt timeout 250 ms, lease {LEASE_MS} ms)"
        )
        assert seen.lost == [] and seen.answered == 250 and seen.wrong == 0
        # A request sent to the hung worker waited one attempt (0.25 s), then went elsewhere.
        assert 0.25 <= worst < 1.5
        slow = [s for sent, s in seen.latencies if sent >= stopped_at[0] and s >= 0.25]
        # Only while the token lived could the client pick the hung worker (about 1 s).
        assert 1 <= len(slow) <= 10
        assert gone < 10.0
    finally:
        kill(first.process)
        stop_worker(second)


def test_sigterm_answers_the_queries_already_queued(tmp_path):
    worker = start_worker(tmp_path, "--robot", "ur5")
    robot = load("ur5")
    target = np.eye(4)
    target[:3, 3] = [5.0, 0.0, 0.0]  # out of reach: the IK spends its whole budget
    try:
        with Client(connect=worker.endpoint, timeout=20.0) as client:
            replies: list = []
            thread = threading.Thread(
                target=lambda: replies.append(client.ik("ur5", target, timeout_ms=1500.0))
            )
            thread.start()
            time.sleep(0.5)  # the IK is running
            worker.process.send_signal(signal.SIGTERM)
            thread.join(20.0)
            assert worker.process.wait(20.0) == 0
        assert len(replies) == 1
        reply = replies[0]
        assert reply.success is False and reply.status == "timeout"
        assert 1400.0 <= reply.time_ms <= 1600.0
        np.testing.assert_array_less(robot.lower - 1e-12, reply.q)
    finally:
        stop_worker(worker)
    log = worker.log_text()
    assert log.index("received SIGTERM") < log.index(f"qpik worker {worker.zid} stopped")


def test_clients_reconnect_when_the_router_comes_back(tmp_path):
    router = start_router(tmp_path)
    endpoint = router.endpoint
    worker_config = tmp_path / "client.json5"
    worker_config.write_text(
        "{ mode: 'client', scouting: { multicast: { enabled: false } },\n"
        "  connect: { retry: { period_init_ms: 100, period_max_ms: 500, "
        "period_increase_factor: 2 } } }\n"
    )
    worker = start_worker(
        tmp_path,
        "--robot",
        "panda",
        "--config",
        str(worker_config),
        connect=endpoint,
        listen=False,
        probe=client_mode_config(endpoint),
    )
    try:
        with Client(config=client_mode_config(endpoint), timeout=30.0) as client:
            assert client.info("panda")["name"] == "panda"
            state: dict[str, float] = {}
            routers = [router]

            def outage() -> None:
                kill(routers[0].process)
                state["killed"] = time.monotonic()
                time.sleep(1.0)  # requests go on being sent into the outage
                state["restarted"] = time.monotonic()
                routers.append(start_router(tmp_path, endpoint=endpoint))
                state["ready"] = time.monotonic()  # its start-up line is written (polled)

            restarter = threading.Thread(target=outage)

            def start_outage(i: int) -> None:
                if i == 20:
                    restarter.start()

            seen = stream_fk(
                client, 20, start_outage, more=lambda: "ready" not in state, period=0.01
            )
            seen_after = stream_fk(client, 20, period=0.01)
            state["after"] = seen_after.latencies[0][0] + seen_after.latencies[0][1]
            restarter.join()
            router = routers[-1]
            # No answer while the router is down: the first one after the kill (to the request
            # that was in flight then, or sent into the outage) comes through the new router.
            done = [*(sent + s for sent, s in seen.latencies), state["after"]]
            first = min(t for t in done if t >= state["killed"])
            reconnection = first - state["restarted"]
        print(
            f"\nrouter restart: {seen.answered + seen_after.answered} answered, "
            f"{len(seen.lost) + len(seen_after.lost)} lost, "
            f"router down {(state['restarted'] - state['killed']) * 1e3:.0f} ms, first answer "
            f"{reconnection * 1e3:.0f} ms after the new router process started (its own "
            f"start-up: {(state['ready'] - state['restarted']) * 1e3:.0f} ms to its log line)"
        )
        assert seen.lost == seen_after.lost == [] and seen.wrong == seen_after.wrong == 0
        assert 0.0 < reconnection < 5.0
    finally:
        stop_worker(worker)
        kill(router.process)


@pytest.mark.parametrize("discover", [True, False])
def test_a_client_with_no_worker_left_raises_deadline_exceeded(tmp_path, discover):
    worker = start_worker(tmp_path, "--robot", "ur5")
    with Client(connect=worker.endpoint, timeout=1.0, discover=discover) as client:
        assert client.info("ur5")["dof"] == 6
        kill(worker.process)
        start = time.monotonic()
        with pytest.raises(Exception) as info:
            client.info("ur5")
        elapsed = time.monotonic() - start
    assert type(info.value).__name__ == "DeadlineExceeded"
    assert str(info.value).startswith("qpik/ur5/info: no worker")
    assert 0.9 <= elapsed < 3.0
