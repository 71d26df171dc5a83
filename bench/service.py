"""Round-trip time of a ``step`` query against a bare zenoh echo queryable, in the same run.

Three processes on loopback TCP: this one (the client), a ``qpik serve``
worker, and a bare zenoh-python peer whose queryable replies with the query's
own payload, the same JSON request bytes the worker gets (the echo: what zenoh
and Python cost with no qpik in the way). Every round sends each system the
same case, in an order rotated each round (:func:`bench.common.interleave`).

Systems:

* ``zenoh echo``: a declared querier (no consolidation) on the echo key, the
  payload the step request's JSON.
* ``qpik step``: :meth:`qpik.service.Client.request` of that step request
  (client JSON encoding, the worker's parsing, ``DiffIK.step`` with its
  diagnostics and pseudo-inverse comparison, the reply's JSON, and decoding).
* ``qpik step, no comparison``: the same request with ``"compare": false``
  (the pseudo-inverse comparison is on by default and costs more than the QP).
* ``qpik fk``: the same for an ``fk`` request: the service's cost around a
  trivial computation.
* ``qpik ik``: an ``ik`` request for a reachable target (position IK on the
  worker, a budget of :data:`IK_BUDGET_MS`), the third query kind clients make.
* ``library step``: ``DiffIK.step`` and the same diagnostics in this process,
  no network: how much of ``qpik step`` is the step itself.

In process too, no network, the worker's own time on the same step requests
(with and without the comparison), stage by stage: ``decode`` (the JSON
request), ``parse`` (checks and the solver objects), ``step``
(``DiffIK.step``), ``reply`` (the reports the reply carries and its dict),
``encode`` (the reply's JSON), and ``handle``, the whole of
:meth:`qpik.service.dispatcher.Dispatcher.handle` timed on the same case
(rows ``worker_<stage>_median``, systems ``worker stages, ...``).

Then throughput: 1, 2, 4 and 8 concurrent clients (threads, each with its own
zenoh session and client) send ``step`` requests back to back for a fixed
time; ``throughput`` is completed requests per second over all of them, and
each level's latency median and p99 are reported too.

What qpik adds is the difference of the medians, ``qpik step`` minus ``zenoh
echo`` (rows ``added_over_echo_median``); the project's goals are under
:data:`GOAL_ADDED_US` for ``fk`` and at most :data:`GOAL_STEP_ADDED_US` for ``step``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from qpik.robots import load
from qpik.service import Client
from qpik.service.codec import decode, encode, pose_from_json, pose_to_json
from qpik.service.dispatcher import Dispatcher
from qpik.service.handlers import solve_step
from qpik.service.replies import step_to_json
from qpik.service.requests.step import parse_step
from qpik.service.served_robot import ServedRobot
from qpik.solvers import DiffIK, FrameTask, PostureTask

from . import common, processes, report
from .common import Row

SUITE = "service"

SAMPLES, QUICK_SAMPLES = 2000, 40
WARMUP, QUICK_WARMUP = 200, 10
DT = 0.01  # [s]
OFFSET = 0.02  # [m]: the frame target is the current pose moved this far
POSTURE_COST = 1e-2
#: The ``ik`` request's budget [ms]: this suite times the round trip, not the 5 ms protocol
#: (the ``ik`` suite does that). A loaded machine can hold a request in the worker's queue
#: past 5 ms, which would be refused with ``timeout`` and end the run.
IK_BUDGET_MS = 200.0
PREFIX = "bench-service"
ECHO_KEY = "bench/echo"
ECHO_TOKEN = "bench/@echo"

ECHO = "zenoh echo"
STEP = "qpik step"
STEP_ALONE = "qpik step, no comparison"
FK = "qpik fk"
IK = "qpik ik"
LIBRARY = "library step"

CLIENT_COUNTS = (1, 2, 4, 8)
#: The goals for what ``qpik fk`` and ``qpik step`` add over the echo, median [us].
GOAL_ADDED_US = 100.0
GOAL_STEP_ADDED_US = 150.0
THROUGHPUT_SECONDS, QUICK_THROUGHPUT_SECONDS = 3.0, 0.3


# -- the echo process ------------------------------------------------------------------------


def echo_server(endpoint: str) -> None:
    """Serve ``bench/echo`` (reply = the query's payload) until SIGTERM or SIGINT."""
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.append(signum))
    signal.signal(signal.SIGINT, lambda signum, frame: stop.append(signum))

    def on_query(query: zenoh.Query) -> None:
        with query:
            payload = query.payload
            body = payload.to_bytes() if payload is not None else b""
            query.reply(ECHO_KEY, body, encoding=zenoh.Encoding.APPLICATION_JSON)

    with zenoh.open(processes.peer_config(listen=[endpoint])) as session:
        queryable = session.declare_queryable(ECHO_KEY, on_query, complete=True)
        token = session.liveliness().declare_token(ECHO_TOKEN)
        while not stop:
            time.sleep(0.05)
        token.undeclare()
        queryable.undeclare()


def start_echo(endpoint: str) -> subprocess.Popen:
    """Start :func:`echo_server` in its own process."""
    return subprocess.Popen(
        [sys.executable, "-m", "bench.service", endpoint],
        cwd=common.REPO,
        stdin=subprocess.DEVNULL,
    )


# -- the cases -------------------------------------------------------------------------------


def cases(robot_name: str, count: int, seed: int) -> list[dict[str, Any]]:
    """Return ``count`` step requests: a random start, the tip 2 cm away, a posture task."""
    robot = load(robot_name)
    rng = np.random.default_rng(seed)
    requests = []
    for _ in range(count):
        q = robot.random(rng)
        target = robot.fk(q)
        direction = rng.normal(size=3)
        target[:3, 3] += OFFSET * direction / np.linalg.norm(direction)
        requests.append(
            {
                "q": q.tolist(),
                "dt": DT,
                "ik_target": pose_to_json(robot.fk(robot.random(rng))),
                "tasks": [
                    {"type": "frame", "frame": robot.tip_frame, "target": pose_to_json(target)},
                    {
                        "type": "posture",
                        "target": robot.middle().tolist(),
                        "cost": POSTURE_COST,
                        "priority": 1,
                    },
                ],
            }
        )
    return requests


def library_step(robot_name: str) -> Any:
    """Return a callable doing, in process, what the worker does for one step request."""
    robot = load(robot_name)
    ik = DiffIK(robot)
    middle = robot.middle()

    def call(request: dict[str, Any]) -> Any:
        tasks = [
            FrameTask(robot.tip_frame, pose_from_json(request["tasks"][0]["target"], "target")),
            PostureTask(middle, cost=POSTURE_COST, priority=1),
        ]
        result = ik.step(np.array(request["q"]), tasks, DT)
        return result.tasks, result.singularity, result.active_limits

    return call


def worker_stages(robot_name: str, requests: Sequence[dict[str, Any]], warmup: int) -> list[Row]:
    """Time the worker's stages of each step request in this process; return median rows.

    The stages are the calls :func:`qpik.service.handlers.step` and the
    dispatcher make, in their order (the same functions), on a robot of their own; ``handle`` is a
    whole :meth:`Dispatcher.handle` of the same payload right after (its own
    robot, so the two warm the same caches the same way).
    """
    robot = load(robot_name)
    served = ServedRobot(robot)
    dispatcher = Dispatcher([load(robot_name)])
    dispatcher.warm_up()
    rows: list[Row] = []
    for system, compare in (("worker stages, step", True), ("worker stages, step alone", False)):
        payloads = [json.dumps({**r, "compare": compare}).encode() for r in requests]
        stages: dict[str, list[float]] = {
            name: [] for name in ("decode", "parse", "step", "reply", "encode", "handle")
        }
        for index, payload in enumerate(payloads):
            t0 = time.perf_counter_ns()
            body = decode(payload)
            t1 = time.perf_counter_ns()
            request = parse_step(robot, body, served.tasks)
            t2 = time.perf_counter_ns()
            result = solve_step(served, request)
            t3 = time.perf_counter_ns()
            reply = step_to_json(result)
            t4 = time.perf_counter_ns()
            encode(reply)
            t5 = time.perf_counter_ns()
            if not dispatcher.handle(robot_name, "step", payload).ok:
                raise RuntimeError(f"step request {index} was refused")
            t6 = time.perf_counter_ns()
            if index < warmup:
                continue
            for name, (begin, end) in zip(
                stages, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t5, t6)), strict=True
            ):
                stages[name].append((end - begin) * 1e-3)
        for name, values in stages.items():
            rows += common.summary_rows(
                SUITE, system, robot_name, f"worker_{name}", values, "us", ("median",)
            )
    return rows


# -- measuring -------------------------------------------------------------------------------


def measure(
    robot_name: str,
    client: Client,
    echo: zenoh.Querier,
    count: int,
    warmup: int,
    seed: int,
) -> tuple[list[Row], dict[str, Any]]:
    """Time every system on ``count`` cases of one robot; return rows and raw samples [us]."""
    with_targets = cases(robot_name, count + warmup, seed)
    ik_targets = {id(r): r.pop("ik_target") for r in with_targets}
    requests = with_targets
    payloads = [json.dumps(r).encode() for r in requests]
    bodies = {id(r): p for r, p in zip(requests, payloads, strict=True)}

    def query_echo(request: dict[str, Any]) -> None:
        for reply in echo.get(payload=bodies[id(request)], encoding="application/json"):
            if reply.ok is None:
                raise RuntimeError("the echo replied with an error")
            reply.ok.payload.to_bytes()
            return
        raise RuntimeError("the echo did not reply")

    systems = {
        ECHO: query_echo,
        STEP: lambda request: client.request(f"{robot_name}/step", request),
        STEP_ALONE: lambda request: client.request(
            f"{robot_name}/step", {**request, "compare": False}
        ),
        FK: lambda request: client.request(f"{robot_name}/fk", {"q": request["q"]}),
        IK: lambda request: client.request(
            f"{robot_name}/ik", {"target": ik_targets[id(request)], "timeout_ms": IK_BUDGET_MS}
        ),
        LIBRARY: library_step(robot_name),
    }
    # Warm-up on its own cases, then the timed ones.
    common.interleave(requests[:warmup], systems, desc=f"{robot_name} warm-up")
    timed = common.interleave(requests[warmup:], systems, desc=f"service {robot_name}")
    samples = {name: seconds * 1e6 for name, (seconds, _) in timed.items()}
    rows: list[Row] = []
    for name, values in samples.items():
        rows += common.summary_rows(
            SUITE, name, robot_name, "round_trip", values, "us", ("median", "p90", "p99")
        )
    echo_median = float(np.median(samples[ECHO]))
    for name in (STEP, STEP_ALONE, FK, IK):
        added = float(np.median(samples[name])) - echo_median
        rows.append(common.row(SUITE, name, robot_name, "added_over_echo_median", added, "us"))
    rows += worker_stages(robot_name, requests, warmup)
    series: dict[str, Any] = {name: values.tolist() for name, values in samples.items()}
    solve_times = [reply["solve_time_us"] for reply in timed[STEP][1]]
    series["worker_solve_time_us"] = solve_times
    rows += common.summary_rows(
        SUITE, STEP, robot_name, "worker_solve_time", solve_times, "us", ("median",)
    )
    return rows, series


def throughput(
    robot_name: str, endpoint: str, clients: int, seconds: float, seed: int
) -> list[Row]:
    """Step requests per second with ``clients`` concurrent clients, each its own session."""
    requests = cases(robot_name, 64, seed)
    for request in requests:
        request.pop("ik_target")
    latencies: list[list[float]] = [[] for _ in range(clients)]
    failures = [0] * clients
    start = threading.Barrier(clients + 1)

    def worker(index: int) -> None:
        with Client(connect=endpoint, prefix=PREFIX, timeout=10.0) as client:
            client.request(f"{robot_name}/step", requests[0])  # connected and warm
            start.wait()
            deadline = time.perf_counter() + seconds
            k = index
            while time.perf_counter() < deadline:
                begin = time.perf_counter()
                try:
                    client.request(f"{robot_name}/step", requests[k % len(requests)])
                except Exception:  # noqa: BLE001 - a failed request is counted, not fatal
                    failures[index] += 1
                    continue
                latencies[index].append(time.perf_counter() - begin)
                k += clients

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    for thread in threads:
        thread.start()
    start.wait()
    began = time.perf_counter()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - began
    done = np.concatenate([np.array(x) for x in latencies]) * 1e6
    system = f"qpik step, {clients} client{'s' if clients > 1 else ''}"
    rows = [
        common.row(SUITE, system, robot_name, "throughput", done.size / elapsed, "req/s"),
        common.row(SUITE, system, robot_name, "failed_requests", float(sum(failures)), "count"),
    ]
    rows += common.summary_rows(
        SUITE, system, robot_name, "concurrent_latency", done, "us", ("median", "p99")
    )
    return rows


def plot(figure: Any, rows: Sequence[Row], series: Any) -> None:
    """Round-trip medians and p99 per system and robot, and what qpik adds over the echo."""
    axes = figure.subplots(1, 4)
    for ax, metric in zip(
        axes[:3], ("round_trip_median", "round_trip_p99", "added_over_echo_median"), strict=True
    ):
        selected = [r for r in rows if r["metric"] == metric]
        report.grouped_bars(ax, selected)
        ax.set_title(metric, fontsize=9)
        ax.set_ylabel("us")
    axes[2].axhline(GOAL_ADDED_US, color="k", lw=0.8, ls="--", label=f"goal: {GOAL_ADDED_US:g} us")
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    for robot in sorted({r["robot"] for r in rows if r["metric"] == "throughput"}):
        points = [
            (int(r["system"].split(", ")[1].split()[0]), r["value"])
            for r in rows
            if r["metric"] == "throughput" and r["robot"] == robot
        ]
        counts, values = zip(*sorted(points), strict=True)
        axes[3].plot(counts, values, marker="o", label=robot)
    axes[3].set_xscale("log", base=2)
    axes[3].set_xlabel("concurrent clients")
    axes[3].set_ylabel("req/s")
    axes[3].set_title("step throughput", fontsize=9)
    axes[3].legend(fontsize=7)


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 6) -> list[Row]:
    """Measure every robot; write ``service.json``, ``service.png`` and the report."""
    count = QUICK_SAMPLES if quick else SAMPLES
    warmup = QUICK_WARMUP if quick else WARMUP
    echo_endpoint = f"tcp/127.0.0.1:{processes.free_port()}"
    echo_process = start_echo(echo_endpoint)
    rows: list[Row] = []
    series: dict[str, Any] = {}
    try:
        with processes.workers(robots, [PREFIX]) as (worker_endpoint,):
            with zenoh.open(processes.peer_config(connect=[echo_endpoint])) as session:
                processes.wait_for_token(session, ECHO_TOKEN, echo_process)
                echo = session.declare_querier(
                    ECHO_KEY, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0
                )
                with Client(connect=worker_endpoint, prefix=PREFIX, timeout=10.0) as client:
                    for offset, name in enumerate(robots):
                        robot_rows, series[name] = measure(
                            name, client, echo, count, warmup, seed + offset
                        )
                        rows += robot_rows
                echo.undeclare()
            seconds = QUICK_THROUGHPUT_SECONDS if quick else THROUGHPUT_SECONDS
            for offset, name in enumerate(robots):
                for clients in common.progress(CLIENT_COUNTS, desc=f"throughput {name}"):
                    rows += throughput(name, worker_endpoint, clients, seconds, seed + offset)
    finally:
        processes.stop([echo_process])
    meta = common.meta(
        SUITE,
        {
            "robots": list(robots),
            "quick": quick,
            "samples": count,
            "warmup": warmup,
            "dt_s": DT,
            "target_offset_m": OFFSET,
            "posture_cost": POSTURE_COST,
            "solver": "qpik default (daqp)",
            "ik_timeout_ms": IK_BUDGET_MS,
            "compare": "qpik default (on)",
            "transport": "zenoh peer, loopback TCP, no multicast scouting, no consolidation",
            "rng_seed": seed,
            "throughput_clients": list(CLIENT_COUNTS),
            "throughput_seconds": QUICK_THROUGHPUT_SECONDS if quick else THROUGHPUT_SECONDS,
        },
        notes=[
            "Client, worker and echo are three processes on the same two-core machine; "
            "a round trip includes each side waking up.",
            "added_over_echo_median = median(qpik) - median(zenoh echo), from the same run; "
            f"the project's goals: under {GOAL_ADDED_US:g} us for qpik fk, at most "
            f"{GOAL_STEP_ADDED_US:g} us for qpik step.",
            "library step is DiffIK.step plus the diagnostics the reply carries, in the client "
            "process: the part of qpik step that is the step itself.",
            "worker_<stage>_median: the worker's code on the same step requests in the client "
            "process (decode, parse, step, reply = the reports and the reply dict, encode); "
            "worker_handle is a whole Dispatcher.handle of the same payload, no zenoh and no "
            "thread hand-over.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot, figsize=(17.0, 4.5))
    return rows


if __name__ == "__main__":
    # ``python -m bench.service ENDPOINT``: the echo process of this suite.
    echo_server(sys.argv[1])
