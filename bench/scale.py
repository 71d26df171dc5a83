"""A batch of IK targets spread over 1 and 2 worker processes, through discovery: targets/s.

Three ``qpik serve`` processes on loopback TCP serve the robots: one alone
under the prefix ``bench-scale-1``, two together under ``bench-scale-2``. The
bench process holds one discovering :class:`qpik.service.Client` per prefix
(connected to that prefix's workers, following their liveliness tokens) and
solves the whole batch with one :meth:`~qpik.service.Client.ik_many` call,
``spread=True``: the client cuts it into chunks (its default size) and keeps
each worker it found busy with two chunks in flight. "1 worker" and "2
workers" thus run the very same client code, discovery included, and differ
only in how many workers the directory finds. "1 worker, one request" sends
the batch unsplit to the lone worker (``spread=False``, the cost of chunking);
"in process" solves the same targets with :func:`qpik.solvers.solve_ik` in the
bench process, without the network. Each round runs the batch on every
system, the order rotated per round; the figure is the median over the rounds.

The targets follow the ``ik`` suite's protocol (FK poses of random
configurations within the limits, 1e-5, 5 ms per target): the batch's budget
is 5 ms times the targets over the workers, so that each target's share is
5 ms, as in process. Each answer is checked here by Pinocchio FK, not by the
worker's word.

The machine's cores bound what two workers can add: the bench process (JSON,
zenoh) and the workers share them, with whatever else runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from qpik.robots import load
from qpik.service import Client
from qpik.service.client import DEFAULT_IN_FLIGHT
from qpik.solvers import DeadlineExceeded

from . import common, processes, report
from .common import Row
from .ik import BUDGET_MS, TOLERANCE, Answer, Case, qpik_qp, targets, verify

SUITE = "scale"

BATCH, QUICK_BATCH = 1000, 30
ROUNDS, QUICK_ROUNDS = 5, 1
WORKERS = 2
PREFIX = "bench-scale"
TIMEOUT_S = 30.0
#: How long the clients may take to see every worker's token [s].
DISCOVERY_TIMEOUT_S = 30.0

IN_PROCESS = "qpik QP in process"
ONE_REQUEST = "qpik service, 1 worker, one request"


def system_name(count: int) -> str:
    """Return the row's system name for a batch spread over ``count`` workers."""
    return f"qpik service, {count} worker{'s' if count > 1 else ''}"


def prefix(count: int) -> str:
    """Return the key prefix of the ``count`` workers that serve together."""
    return f"{PREFIX}-{count}"


def over(
    client: Client, robot: str, workers: int, spread: bool = True
) -> Callable[[Sequence[Case]], list[Answer | None]]:
    """Return a batch runner: one ``ik_many`` call on ``client`` (None: the batch timed out).

    The batch's budget is ``BUDGET_MS`` per target over ``workers``: a 5 ms share each.
    """

    def solve_all(cases: Sequence[Case]) -> list[Answer | None]:
        try:
            replies = client.ik_many(
                robot,
                [case.transform_base_target for case in cases],
                tolerance=TOLERANCE,
                timeout_ms=BUDGET_MS * len(cases) / workers,
                spread=spread,
            )
        except DeadlineExceeded:  # the budget ran out before some target started
            return [None] * len(cases)
        return [Answer(reply.q, reply.iterations) for reply in replies]

    return solve_all


def in_process(robot_name: str) -> Callable[[Sequence[Case]], list[Answer | None]]:
    """Return a batch runner that solves targets one after the other in this process."""
    solve = qpik_qp(load(robot_name), seed=0)

    def solve_all(cases: Sequence[Case]) -> list[Answer | None]:
        return [solve(case) for case in cases]

    return solve_all


def await_workers(clients: dict[int, Client], robots: Sequence[str]) -> None:
    """Return once each client's directory lists its prefix's workers for every robot."""
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    for count, client in clients.items():
        directory = client.directory
        assert directory is not None  # the clients discover
        for robot in robots:
            while len(directory.serving(robot)) < count:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{prefix(count)}: fewer than {count} workers serve {robot}")
                directory.wait(0.1)


def measure(
    robots: Sequence[str], batch: int, rounds: int, seed: int
) -> tuple[list[Row], dict[str, Any]]:
    """Time the batch over 1 worker, 2 workers and in process, interleaved by round."""
    counts = (1, WORKERS)
    prefixes = [prefix(count) for count in counts for _ in range(count)]
    rows: list[Row] = []
    series: dict[str, Any] = {}
    with processes.workers(robots, prefixes) as endpoints:
        clients = {
            count: Client(
                connect=[e for e, p in zip(endpoints, prefixes, strict=True) if p == prefix(count)],
                prefix=prefix(count),
                timeout=TIMEOUT_S,
            )
            for count in counts
        }
        try:
            await_workers(clients, robots)
            for offset, name in enumerate(robots):
                robot = load(name)
                cases = targets(robot, batch, seed + 100 * offset)
                runners = {
                    system_name(count): over(clients[count], name, count) for count in counts
                }
                runners[ONE_REQUEST] = over(clients[1], name, 1, spread=False)
                runners[IN_PROCESS] = in_process(name)
                warm = targets(robot, 8 * WORKERS * DEFAULT_IN_FLIGHT, seed + 7)
                for runner in runners.values():
                    runner(warm)
                # Each round runs the whole batch on every system, the order rotated per round.
                timed = common.interleave(
                    [cases] * rounds, runners, desc=f"scale {name} ({rounds} rounds)"
                )
                rates = {}
                for system, (seconds, outcomes) in timed.items():
                    rates[system] = (len(cases) / seconds).tolist()
                    passed = [rate_ok(robot, cases, answers) for answers in outcomes]
                    timed_out = [all(a is None for a in answers) for answers in outcomes]
                    rows += [
                        common.row(
                            SUITE,
                            system,
                            name,
                            "targets_per_second",
                            float(np.median(rates[system])),
                            "1/s",
                        ),
                        common.row(
                            SUITE, system, name, "success_rate", float(np.mean(passed)), "%"
                        ),
                        common.row(
                            SUITE,
                            system,
                            name,
                            "batch_timeout_rate",
                            100.0 * float(np.mean(timed_out)),
                            "%",
                        ),
                    ]
                series[name] = {"rates": rates}
        finally:
            for client in clients.values():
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
        f"batch IK throughput, Client.ik_many through discovery "
        f"({DEFAULT_IN_FLIGHT} chunks in flight per worker, loopback TCP)",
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
            "in_flight_per_worker": DEFAULT_IN_FLIGHT,
            "chunk_size": "the client's default: ceil(batch / (16 x workers))",
            "tolerance": TOLERANCE,
            "budget_ms_per_target": BUDGET_MS,
            "rng_seed": seed,
        },
        notes=[
            "One Client.ik_many call per batch and system, through the client's worker "
            "discovery: 1 worker alone under one prefix, 2 workers together under another; "
            "the client cuts the batch into chunks and keeps two in flight per worker. "
            "'1 worker, one request' sends the batch unsplit (spread=False).",
            "The batch's budget is 5 ms per target over the workers (a 5 ms share per target, "
            "as in process). targets_per_second is the median over the rounds; success is "
            "checked here by Pinocchio FK. batch_timeout_rate: rounds whose call raised "
            "DeadlineExceeded (the budget ran out before a target started).",
            "Client, workers and whatever else runs share the machine's cores.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
