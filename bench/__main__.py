"""``python -m bench SUITE [--robots panda,ur5,...] [--quick] [--out DIR]``.

Suites: ``step``, ``collision``, ``ik``, ``agreement``, ``service``, ``scale``, or ``all``
(each in turn); ``soak`` (100,000 queries, the worker's memory) and ``servo`` (servo
sessions' latency and clock) run only when named.
Every suite is a module ``bench/<suite>.py`` with ``run(robots, quick, out) -> rows``
that measures, then writes ``DIR/SUITE.json`` and ``DIR/SUITE.png`` and rewrites
``DIR/report.md`` through
:func:`bench.report.write_suite`. ``--quick`` is the smoke test (all suites in
well under two minutes on two cores); without it, the full run the README reports.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from qpik.robots import available

from . import report
from .common import DEFAULT_ROBOTS

logger = logging.getLogger("bench")

#: Suites that ``all`` leaves out: reliability runs, and ``servo``'s minute of real-time clocks.
EXTRA_SUITES = ("soak", "servo")

#: Where results go when ``--out`` is not given (the README links the report there).
DEFAULT_OUT = Path(__file__).resolve().parent / "results"


def parse_robots(text: str | None) -> tuple[str, ...]:
    """Return the robots of ``--robots a,b`` (default: :data:`DEFAULT_ROBOTS`)."""
    if text is None:
        return DEFAULT_ROBOTS
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    known = available()
    unknown = [name for name in names if name not in known]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"--robots: unknown {unknown or 'empty list'}; bundled robots are {', '.join(known)}"
        )
    return names


def main(argv: Sequence[str] | None = None) -> int:
    """Run the suites asked for; return 0 if every one wrote its results, else 1."""
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    parser.add_argument("suite", choices=(*report.SUITES, *EXTRA_SUITES, "all"))
    parser.add_argument("--robots", help=f"comma-separated (default: {','.join(DEFAULT_ROBOTS)})")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: the CI smoke test")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default: {DEFAULT_OUT}")
    args = parser.parse_args(argv)
    try:
        robots = parse_robots(args.robots)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    suites = report.SUITES if args.suite == "all" else (args.suite,)
    failed = []
    for suite in suites:
        start = time.perf_counter()
        try:
            module = importlib.import_module(f"bench.{suite}")
            module.run(robots, args.quick, args.out)
        except Exception:
            logger.exception("suite %s failed", suite)
            failed.append(suite)
            continue
        print(
            f"{suite}: {time.perf_counter() - start:.1f} s -> {args.out / suite}.json", flush=True
        )
    path = report.write_report(args.out)
    print(f"report: {path}", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
