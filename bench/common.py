"""What every benchmark suite shares: timing, statistics, tidy rows, run metadata, progress.

Timing rules, applied here once for every suite:

* warm-up first: :func:`interleave` runs ``warmup`` untimed rounds before the timed ones;
* the same work for every system in the same process and run, interleaved:
  round ``i`` calls every system on case ``i``, in an order rotated by one
  each round, so drift and noise of the machine hit every system alike;
* medians and p90 (p99 for latency) rather than means, which one descheduling spoils;
* ratios to a reference system, or to the fastest configuration of a peer, computed
  from the same run (:func:`ratio_rows`, :func:`ratio_to_fastest_rows`).

A result is a list of tidy rows ``{"suite", "system", "robot", "metric", "value",
"unit"}``, one measured number each (:func:`row`); :mod:`bench.report` writes and
draws them.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from tqdm import tqdm

T = TypeVar("T")
C = TypeVar("C")

Row = dict[str, Any]

#: Keys of a result row, in the order the JSON files list them.
ROW_KEYS = ("suite", "system", "robot", "metric", "value", "unit")

#: Distributions whose versions every suite records: qpik and what it is compared with.
PACKAGES = (
    "qpik",
    "numpy",
    "scipy",
    "pin",
    "mujoco",
    "mink",
    "pin-pink",
    "qpsolvers",
    "daqp",
    "proxsuite",
    "osqp",
    "quadprog",
    "clarabel",
    "piqp",
    "eclipse-zenoh",
    "matplotlib",
    "tqdm",
)

#: Robots a suite runs on when ``--robots`` is not given.
DEFAULT_ROBOTS = ("panda", "ur5")

REPO = Path(__file__).resolve().parent.parent


# -- rows ------------------------------------------------------------------------------------


def row(suite: str, system: str, robot: str, metric: str, value: float | None, unit: str) -> Row:
    """Return one tidy result row; a non-finite ``value`` (nothing to measure) becomes None."""
    number = None if value is None or not math.isfinite(float(value)) else float(value)
    return {
        "suite": suite,
        "system": system,
        "robot": robot,
        "metric": metric,
        "value": number,
        "unit": unit,
    }


def summary_rows(
    suite: str,
    system: str,
    robot: str,
    metric: str,
    samples: Sequence[float] | np.ndarray,
    unit: str,
    statistics: Sequence[str] = ("median", "p90"),
) -> list[Row]:
    """Return one row per statistic of ``samples``, named ``<metric>_<statistic>``."""
    stats = summarize(samples)
    return [row(suite, system, robot, f"{metric}_{name}", stats[name], unit) for name in statistics]


def ratio_rows(
    rows: Sequence[Row], reference: str, metrics: Iterable[str], unit: str = "x"
) -> list[Row]:
    """Return ``<metric>_ratio_to_<reference>`` rows: each system's value over the reference's.

    For a time, a ratio above 1 means slower than ``reference``. Only pairs measured
    on the same robot in ``rows`` (that is, in the same run) are divided.
    """
    wanted = set(metrics)
    base = {
        (r["robot"], r["metric"]): r
        for r in rows
        if r["system"] == reference and r["metric"] in wanted
    }
    return _divided(rows, wanted, base, reference, unit)


def fastest_rows(
    rows: Sequence[Row], peer: str, metrics: Iterable[str]
) -> dict[tuple[str, str], Row]:
    """Return, per ``(robot, metric)``, the row of ``peer``'s fastest configuration.

    A peer's configurations are the systems named ``"<peer> <configuration>"``
    (``mink daqp``, ``mink proxqp tight``); the fastest is the one with the least
    value (the metrics are times) among those measured, so it is found in the run
    rather than named in advance.
    """
    wanted = set(metrics)
    best: dict[tuple[str, str], Row] = {}
    for r in rows:
        if not r["system"].startswith(f"{peer} ") or r["metric"] not in wanted:
            continue
        key = (r["robot"], r["metric"])
        if r["value"] is not None and (key not in best or r["value"] < best[key]["value"]):
            best[key] = r
    return best


def ratio_to_fastest_rows(
    rows: Sequence[Row], peer: str, metrics: Iterable[str], unit: str = "x"
) -> list[Row]:
    """Return ``<metric>_ratio_to_fastest <peer>`` rows: each value over ``peer``'s fastest.

    The denominator is, per robot and metric, :func:`fastest_rows`'s configuration
    of ``peer`` in the same ``rows``; that configuration gets no ratio to itself.
    """
    wanted = set(metrics)
    return _divided(rows, wanted, fastest_rows(rows, peer, wanted), f"fastest {peer}", unit)


def _divided(
    rows: Sequence[Row],
    wanted: set[str],
    base: Mapping[tuple[str, str], Row],
    reference: str,
    unit: str,
) -> list[Row]:
    """Each wanted row over the ``base`` row of its robot and metric, named after ``reference``."""
    out = []
    for r in rows:
        if r["metric"] not in wanted or r["system"] == reference:
            continue
        denominator_row = base.get((r["robot"], r["metric"]))
        if denominator_row is not None and r["system"] == denominator_row["system"]:
            continue
        denominator = None if denominator_row is None else denominator_row["value"]
        value = r["value"]
        ratio = None if not denominator or value is None else value / denominator
        out.append(
            row(
                r["suite"],
                r["system"],
                r["robot"],
                f"{r['metric']}_ratio_to_{reference}",
                ratio,
                unit,
            )
        )
    return out


# -- statistics ------------------------------------------------------------------------------


def summarize(samples: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Return ``mean, median, p90, p99, min, max`` of ``samples`` (NaN for none)."""
    values = np.asarray(samples, dtype=float)
    if values.size == 0:
        nan = float("nan")
        return {"mean": nan, "median": nan, "p90": nan, "p99": nan, "min": nan, "max": nan}
    p50, p90, p99 = np.percentile(values, [50, 90, 99])
    return {
        "mean": float(values.mean()),
        "median": float(p50),
        "p90": float(p90),
        "p99": float(p99),
        "min": float(values.min()),
        "max": float(values.max()),
    }


# -- timing ----------------------------------------------------------------------------------


def interleave(
    cases: Sequence[C],
    systems: Mapping[str, Callable[[C], T]],
    *,
    warmup: int = 0,
    desc: str = "",
) -> dict[str, tuple[np.ndarray, list[T]]]:
    """Time every system on every case, interleaved; return ``{system: (seconds, results)}``.

    Round ``i`` calls each system on ``cases[i]``, the order rotated by ``i`` so
    that no system always runs first (after a cache-cold gap) or last. The first
    ``warmup`` rounds run on ``cases[:warmup]`` (cycled if there are fewer) and
    are not recorded. Each call is timed alone with ``time.perf_counter_ns``.

    Args:
        cases: The inputs; every system gets the same ones.
        systems: Name -> callable taking one case.
        warmup: Untimed rounds before the timed ones.
        desc: Progress-bar label.
    """
    names = list(systems)
    for i in range(warmup):
        case = cases[i % len(cases)]
        for name in names:
            systems[name](case)
    seconds: dict[str, list[float]] = {name: [] for name in names}
    results: dict[str, list[T]] = {name: [] for name in names}
    for i, case in enumerate(progress(cases, desc=desc, total=len(cases))):
        shift = i % len(names)
        for name in names[shift:] + names[:shift]:
            call = systems[name]
            start = time.perf_counter_ns()
            result = call(case)
            seconds[name].append((time.perf_counter_ns() - start) * 1e-9)
            results[name].append(result)
    return {name: (np.asarray(seconds[name]), results[name]) for name in names}


def alone(
    cases: Sequence[C],
    systems: Mapping[str, Callable[[C], object]],
    rounds: int,
    *,
    reset: Callable[[str], None] | None = None,
) -> dict[str, np.ndarray]:
    """Time each system alone over every case in a row, as a loop that calls only it [s].

    :func:`interleave` shares the caches between systems; here each system
    runs all the cases in turn, systems one after another (order rotated every
    round), and each case's time is its median over the ``rounds``.

    Args:
        cases: The inputs, in order; every system gets the same ones.
        systems: Name -> callable taking one case.
        rounds: How many times each system runs over the cases.
        reset: Called with a system's name before each of its runs (to put a
            system that keeps state back at its start), untimed.
    """
    names = list(systems)
    samples: dict[str, list[np.ndarray]] = {name: [] for name in names}
    for k in range(rounds):
        for name in names[k % len(names) :] + names[: k % len(names)]:
            if reset is not None:
                reset(name)
            call = systems[name]
            seconds = np.empty(len(cases))
            for i, case in enumerate(cases):
                start = time.perf_counter_ns()
                call(case)
                seconds[i] = (time.perf_counter_ns() - start) * 1e-9
            samples[name].append(seconds)
    return {name: np.median(np.array(runs), axis=0) for name, runs in samples.items()}


def repeat(
    systems: Mapping[str, Callable[[], object]],
    repetitions: int,
    *,
    warmup: int = 0,
    desc: str = "",
) -> dict[str, np.ndarray]:
    """Time argument-free calls ``repetitions`` times each, interleaved; return seconds."""
    calls = {name: (lambda _case, f=f: f()) for name, f in systems.items()}
    timed = interleave(range(repetitions), calls, warmup=warmup, desc=desc)
    return {name: seconds for name, (seconds, _) in timed.items()}


# -- progress --------------------------------------------------------------------------------


def progress(iterable: Iterable[T], desc: str = "", total: int | None = None) -> Iterator[T]:
    """Wrap a long loop in a tqdm progress bar on stderr."""
    yield from tqdm(
        iterable,
        desc=desc,
        total=total,
        file=sys.stderr,
        leave=False,
        mininterval=0.5,
        dynamic_ncols=True,
    )


# -- metadata --------------------------------------------------------------------------------


def versions(packages: Iterable[str] = PACKAGES) -> dict[str, str | None]:
    """Return the installed version of each distribution (None if not installed)."""
    found: dict[str, str | None] = {}
    for name in packages:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = None
    return found


def cpu_model() -> str:
    """Return the CPU's model name (from ``/proc/cpuinfo`` where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str | None:
    """Return the repository's commit (``+dirty`` with uncommitted changes), or None."""
    try:
        commit = _git("rev-parse", "--short", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10, check=True
    ).stdout.strip()


def meta(suite: str, settings: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    """Return what a reader needs to judge a suite's numbers: versions, machine, date, settings.

    Args:
        suite: The suite's name.
        settings: The parameters of the run (counts, tolerances, budgets, robots, quick).
        **extra: More top-level entries (e.g. ``published`` figures quoted for comparison).
    """
    affinity = getattr(os, "sched_getaffinity", None)
    return {
        "suite": suite,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(affinity(0)) if affinity is not None else os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "commit": git_commit(),
        "settings": dict(settings),
        **extra,
    }
