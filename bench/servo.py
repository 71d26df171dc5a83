"""Servo sessions: command-to-setpoint latency and the setpoint clock, beside a ``step`` round trip.

One ``qpik serve`` worker (panda) and this process, the client, on loopback TCP.

* **Latency**, at 100 and 500 Hz: the client publishes twist commands, each
  with a new ``seq``, at random phases of the clock (every 15 to 25 ms); a
  command's latency runs from just before its publication to the arrival of
  the first setpoint whose ``command_seq`` is its own (both read from this
  process's ``time.perf_counter``). Beside it, in the same run, the
  request/reply way of getting one step: :meth:`qpik.service.Client.request`
  of a ``step`` with the same frame task (``"compare": false``), timed from
  call to reply.
* **Rate**, at 100, 500 and 1000 Hz, with one session and with four sessions on
  the one worker, for :data:`RATE_SECONDS` each: the setpoint period is the
  difference of the worker's ``stamp`` of two setpoints one tick apart (the
  worker's clock, not the network's), and the missed ticks are the gaps in
  ``tick`` (a tick the worker skipped because it started more than a period
  late, or a setpoint dropped on the way: either way one the robot never got).

The goals (on a quiet machine): at 500 Hz, no missed tick over 10 s and a
period p99 within 20 % of 2 ms; a latency p50 of at most two periods.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from qpik.robots import load
from qpik.service import Client
from qpik.service.codec import pose_to_json
from qpik.service.servo_client import Servo, Setpoint

from . import common, processes, report
from .common import Row

SUITE = "servo"

ROBOT = "panda"

#: The start of every session, away from singularities and joint limits.
START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

LATENCY_RATES = (100.0, 500.0)
RATES = (100.0, 500.0, 1000.0)
SESSIONS = (1, 4)

LATENCY_COMMANDS, QUICK_LATENCY_COMMANDS = 400, 20
RATE_SECONDS, QUICK_RATE_SECONDS = 10.0, 1.0
STEP_SAMPLES, QUICK_STEP_SAMPLES = 400, 20

#: Twist speeds commanded [m/s]: small, alternating in sign, so the arm stays near its start.
SPEED = 0.01

#: The sessions' command timeout [ms]: commands come every 15 to 25 ms, and the rate runs
#: re-send theirs every :data:`RESEND` s.
COMMAND_TIMEOUT_MS = 1000.0
RESEND = 0.5

#: Goals, on a quiet machine.
GOAL_PERIOD_P99_TOLERANCE = 0.2
GOAL_LATENCY_PERIODS = 2.0


def latency(client: Client, rate_hz: float, count: int, seed: int) -> np.ndarray:
    """Command-to-setpoint latencies [s] of ``count`` commands at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    sent: dict[int, float] = {}
    seen: dict[int, float] = {}
    lock = threading.Lock()

    def on_setpoint(setpoint: Setpoint) -> None:
        seq = setpoint.command_seq
        if seq is not None and seq not in seen:
            with lock:
                seen[seq] = setpoint.received

    with client.servo(
        ROBOT,
        START,
        rate_hz=rate_hz,
        command_timeout_ms=COMMAND_TIMEOUT_MS,
        on_setpoint=on_setpoint,
    ) as servo:
        for index in range(count):
            time.sleep(rng.uniform(0.015, 0.025))
            sign = 1.0 if index % 40 < 20 else -1.0
            start = time.perf_counter()
            seq = servo.send_twist([SPEED * sign, 0.0, 0.0])
            sent[seq] = start
        time.sleep(0.2)
    with lock:
        return np.array([seen[seq] - sent[seq] for seq in sent if seq in seen])


def step_round_trips(client: Client, count: int) -> np.ndarray:
    """Round trips [s] of ``count`` ``step`` requests with the latency's frame task."""
    robot = load(ROBOT)
    target = robot.fk(START)
    target[:3, 3] += [SPEED * 0.01, 0.0, 0.0]
    body = {
        "q": START.tolist(),
        "dt": 0.01,
        "tasks": [{"type": "frame", "target": pose_to_json(target)}],
        "compare": False,
    }
    for _ in range(min(count, 20)):
        client.request(f"{ROBOT}/step", body)
    seconds = []
    for _ in range(count):
        start = time.perf_counter()
        client.request(f"{ROBOT}/step", body)
        seconds.append(time.perf_counter() - start)
    return np.array(seconds)


def clock(client: Client, rate_hz: float, sessions: int, seconds: float) -> dict[str, Any]:
    """Run ``sessions`` sessions at ``rate_hz`` for ``seconds``; their periods and missed ticks."""
    received: list[list[tuple[int, float]]] = [[] for _ in range(sessions)]

    def collector(index: int) -> Any:
        return lambda setpoint: received[index].append((setpoint.tick, setpoint.stamp))

    servos: list[Servo] = []
    try:
        for index in range(sessions):
            servos.append(
                client.servo(
                    ROBOT,
                    START,
                    rate_hz=rate_hz,
                    command_timeout_ms=COMMAND_TIMEOUT_MS,
                    on_setpoint=collector(index),
                )
            )
        time.sleep(0.3)  # the sessions' subscribers settle; the first ticks are not counted
        for samples in received:
            samples.clear()
        end = time.monotonic() + seconds
        sign = 1.0
        while time.monotonic() < end:
            for servo in servos:
                servo.send_twist([SPEED * sign, 0.0, 0.0])
            sign = -sign
            time.sleep(min(RESEND, max(end - time.monotonic(), 0.0)))
    finally:
        for servo in servos:
            servo.close()
    periods: list[float] = []
    missed = 0
    ticks = 0
    for samples in received:
        if len(samples) < 2:
            continue
        tick = np.array([t for t, _ in samples])
        stamp = np.array([s for _, s in samples])
        gaps = np.diff(tick)
        periods += list(np.diff(stamp)[gaps == 1])
        missed += int(np.sum(gaps - 1))
        ticks += int(tick[-1] - tick[0] + 1)
    return {"periods": np.array(periods), "missed": missed, "ticks": ticks}


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 14) -> list[Row]:
    """Measure the servo sessions of one worker; write ``servo.json``, ``servo.png``, the report."""
    commands = QUICK_LATENCY_COMMANDS if quick else LATENCY_COMMANDS
    seconds = QUICK_RATE_SECONDS if quick else RATE_SECONDS
    samples = QUICK_STEP_SAMPLES if quick else STEP_SAMPLES
    rows: list[Row] = []
    series: dict[str, Any] = {}
    with processes.workers([ROBOT], ["qpik"]) as (endpoint,):
        with Client(connect=endpoint, timeout=10.0) as client:
            trips = step_round_trips(client, samples)
            for offset, rate in enumerate(LATENCY_RATES):
                waits = latency(client, rate, commands, seed + offset)
                system = f"servo {rate:g} Hz"
                series[f"latency {system}"] = np.round(waits * 1e3, 3).tolist()
                rows += _percentiles(system, "command_to_setpoint", waits * 1e3, "ms")
                rows.append(common.row(SUITE, system, ROBOT, "period", 1e3 / rate, "ms"))
                rows.append(
                    common.row(
                        SUITE,
                        system,
                        ROBOT,
                        "latency_p50_in_periods",
                        float(np.median(waits)) * rate,
                        "periods",
                    )
                )
            series["round trip qpik step"] = np.round(trips * 1e3, 3).tolist()
            rows += _percentiles("qpik step (request/reply)", "round_trip", trips * 1e3, "ms")
            for sessions in SESSIONS:
                for rate in common.progress(RATES, desc=f"clock, {sessions} session(s)"):
                    measured = clock(client, rate, sessions, seconds)
                    system = f"{sessions} x {rate:g} Hz"
                    periods = measured["periods"] * 1e3
                    # To the microsecond: the stamps' own resolution is about that.
                    series[f"period {system}"] = np.round(periods, 3).tolist()
                    rows += _percentiles(system, "period", periods, "ms")
                    rows.append(
                        common.row(
                            SUITE, system, ROBOT, "missed_ticks", measured["missed"], "ticks"
                        )
                    )
                    rows.append(
                        common.row(SUITE, system, ROBOT, "ticks", measured["ticks"], "ticks")
                    )
    meta = common.meta(
        SUITE,
        {
            "robot": ROBOT,
            "quick": quick,
            "latency_commands": commands,
            "latency_rates_hz": list(LATENCY_RATES),
            "rates_hz": list(RATES),
            "sessions": list(SESSIONS),
            "rate_seconds": seconds,
            "step_samples": samples,
            "command": "twist, base axes, +-0.01 m/s along x",
            "transport": "zenoh peer, loopback TCP, no multicast scouting",
        },
        notes=[
            "The worker and this client are two processes on the same machine; the latency "
            "includes zenoh both ways and the wait for the session's next tick (half a period "
            "on average).",
            "period: the worker's stamps of setpoints one tick apart; missed_ticks: gaps in "
            "tick over the run (ticks the worker skipped, or setpoints dropped on the way).",
            "Goals on a quiet machine: at 500 Hz, no missed tick over 10 s and a period p99 "
            f"within {GOAL_PERIOD_P99_TOLERANCE:.0%} of 2 ms; command-to-setpoint p50 at most "
            f"{GOAL_LATENCY_PERIODS:g} periods.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot, figsize=(12.0, 4.5))
    return rows


def _percentiles(system: str, metric: str, values: np.ndarray, unit: str) -> list[Row]:
    stats = common.summarize(values)
    return [
        common.row(SUITE, system, ROBOT, f"{metric}_p50", stats["median"], unit),
        common.row(SUITE, system, ROBOT, f"{metric}_p99", stats["p99"], unit),
    ]


def plot(figure: Any, rows: Sequence[Row], series: Mapping[str, Any]) -> None:
    """Latency distributions beside the step round trip; period p50/p99 per clock run."""
    left, right = figure.subplots(1, 2)
    names = [name for name in series if name.startswith(("latency", "round trip"))]
    left.boxplot([series[name] for name in names], whis=(1, 99), showfliers=False)
    labels = [name.removeprefix("latency ").replace("round trip ", "") for name in names]
    left.set_xticks(range(1, len(names) + 1), labels)
    left.set_ylabel("ms (whiskers: p1, p99)")
    left.set_title("command to setpoint, and a step's round trip")
    runs = [name for name in series if name.startswith("period")]
    left_x = np.arange(len(runs))
    for offset, (stat, label) in enumerate(((50, "p50"), (99, "p99"))):
        values = [np.percentile(series[name], stat) if series[name] else np.nan for name in runs]
        right.bar(left_x + 0.4 * offset, values, width=0.4, label=label)
    right.set_xticks(left_x + 0.2, [name.split(" ", 1)[1] for name in runs], rotation=20)
    right.set_yscale("log")
    right.set_ylabel("setpoint period [ms]")
    right.legend()
    right.set_title("the setpoint clock")
