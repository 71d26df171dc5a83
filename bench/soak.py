"""Soak: 100,000 queries against one ``qpik serve`` worker; its resident memory before and after.

A reliability run rather than a speed benchmark, so not part of
``python -m bench all``: ``python -m bench soak`` (``--quick``: 2,000 queries).

One worker serving the robots (default panda and ur5) on a free loopback port;
:data:`CLIENTS` client threads, each with its own zenoh session and
:class:`qpik.service.Client`, send a fixed mix of requests back to back: ``fk``,
``jacobian``, ``step`` (a frame task and a posture task), ``ik`` (a reachable
target, a 50 ms deadline: two clients share each robot's queue, and a deadline
counts from arrival), and one malformed request in ten (an error reply: the
error path must not leak either). Every ``fk`` answer is checked against the
library. The worker's resident set size (``VmRSS`` of ``/proc/<pid>/status``)
is read after a warm-up of :data:`WARMUP` queries (the start) and then every
:data:`SAMPLE_EVERY` queries, up to the end.

Rows (system ``qpik serve``, robot the robots joined by ``+``): ``queries``,
``error_replies`` (structured error replies: the malformed requests'
``invalid_request``, and the ``timeout`` of an IK that waited past its deadline
behind another; by code in the series), ``unexpected_failures`` (no reply at
all, an ``internal`` error, any other exception, or a wrong ``fk`` answer),
``rss_start``, ``rss_end``, ``rss_peak`` [MiB], ``rss_growth`` [%] (end over
start), ``throughput`` [queries/s]. The bar: growth under a few percent.
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from qpik.robots import InvalidInput, QpikError, load
from qpik.service import Client
from qpik.service.codec import pose_to_json

from . import common, processes, report
from .common import Row

SUITE = "soak"
SYSTEM = "qpik serve"
PREFIX = "bench-soak"

QUERIES, QUICK_QUERIES = 100_000, 2_000
WARMUP, QUICK_WARMUP = 2_000, 200
SAMPLE_EVERY, QUICK_SAMPLE_EVERY = 5_000, 200
CLIENTS = 4
MALFORMED_EVERY = 10
IK_DEADLINE_MS = 50.0


def rss_mib(pid: int) -> float:
    """Resident set size of process ``pid`` [MiB] (Linux ``/proc``)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for process {pid}")


def requests(robot_name: str, count: int, seed: int) -> list[tuple[str, dict[str, Any]]]:
    """Return ``count`` (path, body) pairs cycling through the endpoints of one robot."""
    robot = load(robot_name)
    rng = np.random.default_rng(seed)
    out: list[tuple[str, dict[str, Any]]] = []
    for i in range(count):
        q = robot.random(rng)
        target = robot.fk(q)
        target[:3, 3] += rng.uniform(-0.02, 0.02, 3)
        pose = pose_to_json(target)
        kind = i % 4
        if kind == 0:
            out.append((f"{robot_name}/fk", {"q": q.tolist()}))
        elif kind == 1:
            out.append((f"{robot_name}/jacobian", {"q": q.tolist()}))
        elif kind == 2:
            tasks = [
                {"type": "frame", "target": pose},
                {"type": "posture", "target": robot.middle().tolist(), "cost": 1e-2},
            ]
            out.append((f"{robot_name}/step", {"q": q.tolist(), "dt": 0.01, "tasks": tasks}))
        else:
            body = {"target": pose, "seed": q.tolist(), "timeout_ms": IK_DEADLINE_MS}
            out.append((f"{robot_name}/ik", body))
    return out


def run(robots: Sequence[str], quick: bool, out: Path) -> list[Row]:
    """Soak one worker; write ``soak.json`` and ``soak.png``; return the rows."""
    total = QUICK_QUERIES if quick else QUERIES
    warmup = QUICK_WARMUP if quick else WARMUP
    every = QUICK_SAMPLE_EVERY if quick else SAMPLE_EVERY
    endpoint = f"tcp/127.0.0.1:{processes.free_port()}"
    # Not processes.start_worker: its WARNING level would log every malformed request.
    command = [str(processes.QPIK), "serve", "--listen", endpoint, "--prefix", PREFIX]
    command += [arg for robot in robots for arg in ("--robot", robot)]
    worker = subprocess.Popen([*command, "--log-level", "ERROR"], stdin=subprocess.DEVNULL)
    try:
        with zenoh.open(processes.peer_config(connect=[endpoint])) as session:
            processes.wait_for_token(session, f"{PREFIX}/@workers/*", worker)
        series = soak(robots, endpoint, worker.pid, total, warmup, every)
    finally:
        processes.stop([worker])
    name = "+".join(robots)
    rss = np.array(series["rss_mib"])
    start, end = float(rss[0]), float(rss[-1])
    rows = [
        common.row(SUITE, SYSTEM, name, "queries", float(series["sent"]), "count"),
        common.row(
            SUITE, SYSTEM, name, "unexpected_failures", float(series["failure_count"]), "count"
        ),
        common.row(
            SUITE,
            SYSTEM,
            name,
            "error_replies",
            float(sum(series["error_replies"].values())),
            "count",
        ),
        common.row(SUITE, SYSTEM, name, "rss_start", start, "MiB"),
        common.row(SUITE, SYSTEM, name, "rss_end", end, "MiB"),
        common.row(SUITE, SYSTEM, name, "rss_peak", float(rss.max()), "MiB"),
        common.row(SUITE, SYSTEM, name, "rss_growth", 100.0 * (end - start) / start, "%"),
        common.row(SUITE, SYSTEM, name, "throughput", series["throughput"], "queries/s"),
    ]
    settings = {
        "queries": total,
        "warmup": warmup,
        "sample_every": every,
        "clients": CLIENTS,
        "malformed_every": MALFORMED_EVERY,
        "ik_deadline_ms": IK_DEADLINE_MS,
        "robots": list(robots),
        "quick": quick,
    }
    report.write_suite(
        out, SUITE, rows, common.meta(SUITE, settings), series=series, plot=plot, figsize=(8, 4)
    )
    return rows


def soak(
    robots: Sequence[str], endpoint: str, pid: int, total: int, warmup: int, every: int
) -> dict[str, Any]:
    """Send ``warmup`` then ``total`` queries from :data:`CLIENTS` threads; sample the RSS."""
    plans = [requests(robots[i % len(robots)], 256, seed=i) for i in range(CLIENTS)]
    lock = threading.Lock()
    state: dict[str, Any] = {"sent": -warmup, "error_replies": {}, "failures": []}
    samples: list[tuple[int, float]] = []
    started = threading.Event()
    began = [0.0]

    def next_index() -> int | None:
        with lock:
            if state["sent"] >= total:
                return None
            state["sent"] += 1
            sent = state["sent"]
            if sent == 0:
                samples.append((0, rss_mib(pid)))
                began[0] = time.perf_counter()
                started.set()
            elif sent > 0 and sent % every == 0:
                samples.append((sent, rss_mib(pid)))
            return sent

    def count(code: str) -> None:
        with lock:
            state["error_replies"][code] = state["error_replies"].get(code, 0) + 1

    def fail(sent: int, path: str, exc: BaseException) -> None:
        with lock:
            state["failures"].append(f"{sent} {path}: {type(exc).__name__}: {exc}")

    def client_thread(index: int) -> None:
        plan = plans[index]
        robot = load(robots[index % len(robots)])
        with Client(connect=endpoint, prefix=PREFIX, timeout=30.0) as client:
            k = 0
            while (sent := next_index()) is not None:
                path, body = plan[k % len(plan)]
                k += 1
                try:
                    if sent % MALFORMED_EVERY == 0:
                        try:
                            client.request(path, {**body, "q": "not a configuration"})
                        except InvalidInput:
                            count("invalid_request")
                        continue
                    reply = client.request(path, body)
                    if path.endswith("/fk"):
                        pose = next(iter(reply["poses"].values()))
                        expected = pose_to_json(robot.fk(body["q"]))
                        if not np.allclose(pose["position"], expected["position"], atol=1e-12):
                            raise AssertionError(f"wrong fk answer at query {sent}")
                except QpikError as exc:
                    # A worker's structured reply is an answer (an IK queued behind another
                    # past its deadline says timeout); no reply at all, or internal, is not.
                    if exc.code == "internal" or str(exc).startswith(f"{PREFIX}/"):
                        fail(sent, path, exc)
                    else:
                        count(exc.code)
                except Exception as exc:  # noqa: BLE001 - counted and reported, not fatal
                    fail(sent, path, exc)

    threads = [threading.Thread(target=client_thread, args=(i,)) for i in range(CLIENTS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - began[0]
    samples.append((total, rss_mib(pid)))
    return {
        "sent": total,
        "error_replies": state["error_replies"],
        "failure_count": len(state["failures"]),
        "failures": state["failures"][:20],
        "queries": [s[0] for s in samples],
        "rss_mib": [s[1] for s in samples],
        "throughput": total / elapsed if elapsed > 0 else None,
    }


def plot(figure: Any, rows: Sequence[Row], series: dict[str, Any]) -> None:
    """The worker's RSS [MiB] against the number of queries answered."""
    ax = figure.add_subplot(1, 1, 1)
    ax.plot(series.get("queries", []), series.get("rss_mib", []), marker=".")
    ax.set_xlabel("queries answered (after warm-up)")
    ax.set_ylabel("worker RSS [MiB]")
    ax.grid(True, alpha=0.3)
