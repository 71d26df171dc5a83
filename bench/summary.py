"""The README's headline table, made from a results folder: ``python -m bench.summary [DIR]``.

``python -m bench.summary --readme`` writes the table of ``bench/results/``
into ``README.md``, between its two marker comments (:data:`START`, :data:`END`).

The README shows a few figures of each suite from the latest full run
(``bench/results/``, the default folder). Written by hand, such a table drifts
from the JSON it quotes; made here, it is the JSON's, and a test checks that
the README holds exactly what this prints for ``bench/results/``.

Each line names a suite, what is shown, a system and its value per robot; a
ratio to the suite's reference, measured in the same run, follows in brackets
where the suite has one. A figure missing from the folder is left blank.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from . import report
from .ik import PUBLISHED, PUBLISHED_SOURCE

DEFAULT_FOLDER = Path(__file__).resolve().parent / "results"
README = Path(__file__).resolve().parent.parent / "README.md"

#: The README's comments around the table.
START = "<!-- python -m bench.summary -->"
END = "<!-- end of python -m bench.summary -->"

#: The robots whose columns the table has.
ROBOTS = ("panda", "ur5")

Values = Mapping[tuple[str, str, str], float | None]  # (system, robot, metric) -> value


@dataclass(frozen=True)
class Line:
    """One line: ``cell(values, robot)`` gives the text of a robot's column."""

    suite: str
    what: str
    system: str
    cell: Callable[[Values, str], str]


def number(value: float | None) -> str:
    """A value as the report prints it, or blank when missing."""
    return "" if value is None else report._format(value)


def metric(name: str, ratio: str | None = None) -> Callable[[str], Callable[[Values, str], str]]:
    """A cell showing ``name``, and ``name_ratio_to_<ratio>`` in brackets when present."""

    def for_system(system: str) -> Callable[[Values, str], str]:
        def cell(values: Values, robot: str) -> str:
            text = number(values.get((system, robot, name)))
            if ratio is not None and text:
                factor = values.get((system, robot, f"{name}_ratio_to_{ratio}"))
                if factor is not None:
                    text += f" ({factor:.2f}x)"
            return text

        return cell

    return for_system


def pair(first: str, second: str) -> Callable[[str], Callable[[Values, str], str]]:
    """A cell showing two metrics as ``first / second``."""

    def for_system(system: str) -> Callable[[Values, str], str]:
        def cell(values: Values, robot: str) -> str:
            a, b = values.get((system, robot, first)), values.get((system, robot, second))
            return "" if a is None else f"{number(a)} / {number(b)}"

        return cell

    return for_system


def ik_cell(system: str) -> Callable[[Values, str], str]:
    """Success rate, then mean / median time, and the mean's ratio to qpik QP."""

    def cell(values: Values, robot: str) -> str:
        success = values.get((system, robot, "success_rate"))
        if success is None:
            return ""
        text = f"{number(success)} %, {number(values.get((system, robot, 'time_mean')))}"
        median = values.get((system, robot, "time_median"))
        if median is not None:
            text += f" / {number(median)}"
        ratio = values.get((system, robot, "time_mean_ratio_to_qpik QP"))
        if ratio is not None:
            text += f" ({ratio:.2f}x)"
        return text

    return cell


def lines() -> list[Line]:
    """The table's lines, in order."""
    step = metric("step_time_alone_median", "mink proxqp")
    step_together = metric("step_time_median", "mink proxqp")
    ik_systems = ("qpik QP", "qpik closed form", "mink", "TRAC-IK")
    ik_what = "success [%], mean / median time [ms] (mean x qpik QP)"
    violations = metric("violation_rate")
    speed = metric("velocity_norm_max_w_1e-06..0.0001")
    trip = pair("round_trip_median", "round_trip_p99")
    added = metric("added_over_echo_median")
    rate = metric("targets_per_second", "qpik service, 1 worker")
    step_what = "median step time, each system alone [us] (x mink proxqp)"
    return [
        *(
            Line("step", step_what, s, step(s))
            for s in ("qpik daqp", "qpik proxqp", "closed form", "mink daqp", "mink proxqp")
        ),
        Line("step", step_what, "pink daqp", step("pink daqp")),
        *(
            Line("step", "median step time, interleaved [us] (x mink proxqp)", s, step_together(s))
            for s in ("qpik daqp", "mink proxqp")
        ),
        *(Line("ik", ik_what, s, ik_cell(s)) for s in ik_systems),
        *(
            Line("agreement", "random steps breaking a limit [%]", s, violations(s))
            for s in ("qpik QP", "pinv (damped, as compared)", "pinv (undamped, numpy)")
        ),
        *(
            Line(
                "agreement",
                "largest joint speed at manipulability 1e-6..1e-4 [rad/s]",
                s,
                speed(s),
            )
            for s in ("qpik QP", "pinv (damped, as compared)", "pinv (undamped, numpy)")
        ),
        *(
            Line("service", "round trip median / p99 [us]", s, trip(s))
            for s in (
                "zenoh echo",
                "qpik fk",
                "qpik step",
                "qpik step, no comparison",
                "qpik ik",
                "library step",
            )
        ),
        *(
            Line("service", "added over the echo, median [us]", s, added(s))
            for s in ("qpik fk", "qpik step", "qpik step, no comparison", "qpik ik")
        ),
        *(
            Line("scale", "IK targets per second (x 1 worker)", s, rate(s))
            for s in (
                "qpik service, 1 worker",
                "qpik service, 2 workers",
                "qpik QP in process",
            )
        ),
    ]


def values_of(folder: Path) -> tuple[dict[tuple[str, str, str], float | None], list[str]]:
    """Every suite's rows in ``folder`` by (system, robot, metric), and the suites found."""
    values: dict[tuple[str, str, str], float | None] = {}
    found = []
    for suite in report.SUITES:
        path = folder / f"{suite}.json"
        if not path.exists():
            continue
        found.append(suite)
        for row in report.load(path)["results"]:
            values[(row["system"], row["robot"], row["metric"])] = row["value"]
    for system, robot, name, value, _unit in PUBLISHED:
        values.setdefault((system, robot, name), value)
    return values, found


def table(folder: Path = DEFAULT_FOLDER, robots: Sequence[str] = ROBOTS) -> str:
    """Return the Markdown table of ``folder``'s headline figures."""
    values, found = values_of(folder)
    rows = [
        "| suite | what | system | " + " | ".join(robots) + " |",
        "|---|---|---|" + "---:|" * len(robots),
    ]
    for line in lines():
        if line.suite not in found:
            continue
        system = line.system
        if system == "TRAC-IK":
            system = f"TRAC-IK ({PUBLISHED_SOURCE.split(' (')[0]}, not measured)"
        cells = [line.cell(values, robot) for robot in robots]
        if any(cells):
            rows.append(f"| {line.suite} | {line.what} | {system} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def write_readme(folder: Path = DEFAULT_FOLDER, readme: Path = README) -> None:
    """Replace the table between ``readme``'s markers by ``folder``'s."""
    text = readme.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{readme}: no {START} ... {END} block")
    before, rest = text.split(START, 1)
    after = rest.split(END, 1)[1]
    readme.write_text(f"{before}{START}\n{table(folder)}\n{END}{after}")


def main(argv: Sequence[str] | None = None) -> int:
    """Print the table of the folder given (default ``bench/results``), or write the README's."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args == ["--readme"]:
        write_readme()
        return 0
    folder = Path(args[0]) if args else DEFAULT_FOLDER
    print(table(folder))
    return 0


if __name__ == "__main__":
    sys.exit(main())
