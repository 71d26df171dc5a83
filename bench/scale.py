"""A batch of IK targets spread over 1 and 2 worker processes: targets per second.

Two ``qpik serve`` processes on loopback TCP serve the robots, each under its
own key prefix. The client process holds one :class:`qpik.service.Client` per
worker and ``IN_FLIGHT`` threads per worker used; the threads take targets
from one shared queue (whoever is free takes the next), so the work spreads
over the workers in use as fast as each one answers. "1 worker" and
"2 workers" run the same batch against the same two processes (with one, the
other idles), alternating over the rounds; the figure is the median over the
rounds. For reference, the same batch solved by :func:`qpik.solvers.solve_ik`
in this process, without the network.

The targets follow the ``ik`` suite's protocol (FK poses of random
configurations within the limits, 1e-5, 5 ms budget), and each answer is
checked here by Pinocchio FK, not by the worker's word.

What this is not (yet): the issue asks for the spreading to go "through the
client's worker discovery" (issue 7), which the service does not have. Here the
client addresses each worker explicitly by its prefix; a zenoh query to one
shared prefix goes to a single worker (``BEST_MATCHING``), which would not
spread anything.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from qpik.robots import QpikError, load
from qpik.service import Client

from . import common, processes, report
from .common import Row
from .ik import BUDGET_MS, TOLERANCE, Answer, Case, targets, verify

SUITE = "scale"

BATCH, QUICK_BATCH = 2000, 30
ROUNDS, QUICK_ROUNDS = 3, 1
#: Requests each worker has outstanding: one computing, one on the wire.
IN_FLIGHT = 2
WORKERS = 2
PREFIX = "bench-scale"
TIMEOUT_S = 10.0

IN_PROCESS = "qpik QP in process"


def system_name(count: int) -> str:
    """Return the row's system name for ``count`` workers."""
    return f"qpik service, {count} worker{'s' if count > 1 else ''}"


def spread(
    clients: Sequence[Client], robot: str, cases: Sequence[Case]
) -> tuple[float, np.ndarray, list[Answer | None]]:
    """Solve ``cases`` over ``clients`` with ``IN_FLIGHT`` threads each.

    Returns:
        Wall time of the batch [s], each target's round-trip time [s], and the
        answers in target order (None where the request failed).
    """
    answers: list[Answer | None] = [None] * len(cases)
    latency = np.full(len(cases), np.nan)
    taken = iter(range(len(cases)))
    lock = threading.Lock()
    errors: list[BaseException] = []

    def work(client: Client) -> None:
        while True:
            with lock:
                index = next(taken, None)
            if index is None:
                return
            start = time.perf_counter()
            try:
                reply = client.ik(
                    robot,
                    cases[index].transform_base_target,
                    tolerance=TOLERANCE,
                    timeout_ms=BUDGET_MS,
                )
            except QpikError as exc:  # reported below, with the count
                errors.append(exc)
                continue
            latency[index] = time.perf_counter() - start
            answers[index] = Answer(reply.q, reply.iterations)

    threads = [
        threading.Thread(target=work, args=(client,), daemon=True)
        for client in clients
        for _ in range(IN_FLIGHT)
    ]
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall = time.perf_counter() - start
    if errors:
        raise RuntimeError(
            f"{len(errors)} of {len(cases)} ik requests failed; first: {errors[0]!r}"
        ) from errors[0]
    return wall, latency, answers


def in_process(robot_name: str, cases: Sequence[Case]) -> tuple[float, list[Answer]]:
    """Solve ``cases`` one after the other in this process; return wall time [s] and answers."""
    from qpik.solvers import solve_ik

    robot = load(robot_name)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    answers = []
    for case in cases:
        result = solve_ik(
            robot, case.transform_base_target, tolerance=TOLERANCE, timeout_ms=BUDGET_MS, rng=rng
        )
        answers.append(Answer(np.asarray(result.q), int(result.iterations)))
    return time.perf_counter() - start, answers


def measure(
    robots: Sequence[str], batch: int, rounds: int, seed: int
) -> tuple[list[Row], dict[str, Any]]:
    """Run the batch over 1 and 2 workers (alternating) and in process, per robot."""
    prefixes = [f"{PREFIX}-{i}" for i in range(WORKERS)]
    rows: list[Row] = []
    series: dict[str, Any] = {}
    with processes.workers(robots, prefixes) as endpoints:
        clients = [
            Client(connect=[endpoint], prefix=prefix, timeout=TIMEOUT_S)
            for endpoint, prefix in zip(endpoints, prefixes, strict=True)
        ]
        try:
            for offset, name in enumerate(robots):
                robot = load(name)
                cases = targets(robot, batch, seed + 100 * offset)
                spread(clients, name, targets(robot, 4 * WORKERS * IN_FLIGHT, seed + 7))  # warm-up
                rates: dict[str, list[float]] = {system_name(1): [], system_name(2): []}
                latencies: dict[str, list[float]] = {system_name(1): [], system_name(2): []}
                success: dict[str, list[float]] = {system_name(1): [], system_name(2): []}
                order = [1, 2]
                for _ in common.progress(range(rounds), desc=f"scale {name}"):
                    for count in order:
                        wall, latency, answers = spread(clients[:count], name, cases)
                        system = system_name(count)
                        rates[system].append(len(cases) / wall)
                        latencies[system] += (latency * 1e3).tolist()
                        success[system].append(rate_ok(robot, cases, answers))
                    order.reverse()
                wall, answers_local = in_process(name, cases)
                rates[IN_PROCESS] = [len(cases) / wall]
                success[IN_PROCESS] = [rate_ok(robot, cases, answers_local)]
                for system, values in rates.items():
                    rows.append(
                        common.row(
                            SUITE,
                            system,
                            name,
                            "targets_per_second",
                            float(np.median(values)),
                            "1/s",
                        )
                    )
                    rows.append(
                        common.row(
                            SUITE,
                            system,
                            name,
                            "success_rate",
                            float(np.mean(success[system])),
                            "%",
                        )
                    )
                for system, values in latencies.items():
                    rows += common.summary_rows(
                        SUITE, system, name, "round_trip", values, "ms", ("median", "p90", "p99")
                    )
                series[name] = {"rates": rates}
        finally:
            for client in clients:
                client.close()
    rows += common.ratio_rows(rows, system_name(1), ["targets_per_second"])
    return rows, series


def rate_ok(robot: Any, cases: Sequence[Case], answers: Sequence[Answer | None]) -> float:
    """Return the percentage of answers that pass the ``ik`` suite's independent check."""
    passed = [a is not None and verify(robot, c, a)[0] for c, a in zip(cases, answers, strict=True)]
    return 100.0 * float(np.mean(passed))


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Targets per second per robot: in process, over 1 worker, over 2 workers."""
    ax = figure.subplots()
    report.grouped_bars(ax, [r for r in rows if r["metric"] == "targets_per_second"])
    ax.set_ylabel("IK targets per second")
    ax.set_title(
        f"batch IK throughput ({IN_FLIGHT} requests in flight per worker, loopback TCP)",
        fontsize=9,
    )
    ax.legend(fontsize=7)


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 6) -> list[Row]:
    """Measure throughput on every robot; write ``scale.json``, ``scale.png`` and the report."""
    batch = QUICK_BATCH if quick else BATCH
    rounds = QUICK_ROUNDS if quick else ROUNDS
    rows, series = measure(robots, batch, rounds, seed)
    meta = common.meta(
        SUITE,
        {
            "robots": list(robots),
            "quick": quick,
            "batch": batch,
            "rounds": rounds,
            "in_flight_per_worker": IN_FLIGHT,
            "tolerance": TOLERANCE,
            "budget_ms": BUDGET_MS,
            "rng_seed": seed,
        },
        notes=[
            "Workers are addressed explicitly, one key prefix each: the service has no "
            "worker discovery yet (issue 7), so this measures explicit spreading, not it.",
            "targets_per_second is the median over the rounds; the in-process figure is one "
            "pass of solve_ik in the bench process (no network).",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
