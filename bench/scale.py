"""A batch of IK targets spread over 1 and 2 worker processes: targets per second.

Two ``qpik serve`` processes on loopback TCP serve the robots, each under its
own key prefix. The client process holds one :class:`qpik.service.Client` per
worker and ``IN_FLIGHT`` threads per worker used; the threads take targets
from one shared queue (whoever is free takes the next), so the work spreads
over the workers in use as fast as each one answers. "1 worker" and
"2 workers" run the same batch against the same two processes (with one, the
other idles); for reference, "in process" solves the same batch with
:func:`qpik.solvers.solve_ik` in the bench process, without the network. Each
round runs the batch on all three, the order rotated per round; the figure is
the median over the rounds.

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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from qpik.robots import QpikError, load
from qpik.service import Client
from qpik.solvers import DeadlineExceeded

from . import common, processes, report
from .common import Row
from .ik import BUDGET_MS, TOLERANCE, Answer, Case, qpik_qp, targets, verify

SUITE = "scale"

BATCH, QUICK_BATCH = 1000, 30
ROUNDS, QUICK_ROUNDS = 5, 1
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
) -> tuple[np.ndarray, list[Answer | None]]:
    """Solve ``cases`` over ``clients`` with ``IN_FLIGHT`` threads each.

    Returns:
        Each target's round-trip time [s], and the answers in target order (None
        where the worker replied ``timeout``: its budget ran out before it started).

    Raises:
        RuntimeError: Some request failed (the count and the first error are given).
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
            except DeadlineExceeded:
                # The worker's budget ran out before it could start (the request waited
                # behind another): a failed target, not a failed run.
                latency[index] = time.perf_counter() - start
                continue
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
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if errors:
        raise RuntimeError(
            f"{len(errors)} of {len(cases)} ik requests failed; first: {errors[0]!r}"
        ) from errors[0]
    return latency, answers


def over(
    clients: Sequence[Client], robot: str
) -> Callable[[Sequence[Case]], tuple[np.ndarray, list[Answer | None]]]:
    """Return a batch runner that spreads targets over ``clients`` (:func:`spread`)."""

    def solve_all(cases: Sequence[Case]) -> tuple[np.ndarray, list[Answer | None]]:
        return spread(clients, robot, cases)

    return solve_all


def in_process(robot_name: str) -> Callable[[Sequence[Case]], tuple[None, list[Answer]]]:
    """Return a batch runner that solves targets one after the other in this process."""
    solve = qpik_qp(load(robot_name), seed=0)

    def solve_all(cases: Sequence[Case]) -> tuple[None, list[Answer]]:
        return None, [solve(case) for case in cases]

    return solve_all


def measure(
    robots: Sequence[str], batch: int, rounds: int, seed: int
) -> tuple[list[Row], dict[str, Any]]:
    """Time the batch over 1 worker, 2 workers and in process, interleaved by round."""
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
                runners: dict[str, Callable[[Sequence[Case]], tuple[Any, list[Any]]]] = {
                    system_name(count): over(clients[:count], name)
                    for count in range(1, WORKERS + 1)
                }
                runners[IN_PROCESS] = in_process(name)
                warm = targets(robot, 4 * WORKERS * IN_FLIGHT, seed + 7)
                for runner in runners.values():
                    runner(warm)
                # Each round runs the whole batch on every system, the order rotated per round.
                timed = common.interleave(
                    [cases] * rounds, runners, desc=f"scale {name} ({rounds} rounds)"
                )
                rates = {}
                for system, (seconds, outcomes) in timed.items():
                    rates[system] = (len(cases) / seconds).tolist()
                    passed = [rate_ok(robot, cases, answers) for _, answers in outcomes]
                    rows.append(
                        common.row(
                            SUITE,
                            system,
                            name,
                            "targets_per_second",
                            float(np.median(rates[system])),
                            "1/s",
                        )
                    )
                    rows.append(
                        common.row(SUITE, system, name, "success_rate", float(np.mean(passed)), "%")
                    )
                    if system != IN_PROCESS:
                        timeouts = [sum(a is None for a in answers) for _, answers in outcomes]
                        rows.append(
                            common.row(
                                SUITE,
                                system,
                                name,
                                "timeout_reply_rate",
                                100.0 * float(np.sum(timeouts)) / (len(cases) * rounds),
                                "%",
                            )
                        )
                        trips = np.concatenate([latency for latency, _ in outcomes]) * 1e3
                        rows += common.summary_rows(
                            SUITE, system, name, "round_trip", trips, "ms", ("median", "p90", "p99")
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
            "targets_per_second is the median over the rounds; success is checked here by "
            "Pinocchio FK. timeout_reply_rate: targets the worker refused with 'timeout' "
            "because the 5 ms budget ran out while the request waited behind another.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
