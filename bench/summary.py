"""The README's headline tables, made from a results folder: ``python -m bench.summary [DIR]``.

``python -m bench.summary --readme`` writes the tables of ``bench/results/``
into ``README.md``, between its two marker comments (:data:`START`, :data:`END`).

The README shows the project's headline goals, each with the figure of the
latest full run (``bench/results/``, the default folder) and whether it meets
the goal, then a few figures of each suite. Written by hand, such tables drift
from the JSON they quote and a missed goal is easy to leave out; made here, they
are the JSON's, whether a goal is met is computed from its figures, and a test
checks that the README holds exactly what this prints for ``bench/results/``.

In the second table each line names a suite, what is shown, a system and its
value per robot; a ratio to the suite's reference, measured in the same run,
follows in brackets where the suite has one. The step suite's headline ratio
divides by the fastest configuration of each peer (mink, pink) in the same run,
named in the cell: :func:`bench.step.ratio_rows` derives those rows, here too
for a results file written before the suite recorded them. The collision suite's
divides qpik's collision step by mink's faster configuration with its collision
limit (:func:`bench.collision.ratio_rows`, derived the same way). The servo suite
(run only when named, :mod:`bench.servo`) is read too when its file is there. A
figure missing from the folder is left blank; the collision and servo figures are
the Panda's only.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from . import collision, common, ik, report, service, servo, step
from .common import Row
from .ik import PUBLISHED, PUBLISHED_SOURCE

DEFAULT_FOLDER = Path(__file__).resolve().parent / "results"
README = Path(__file__).resolve().parent.parent / "README.md"

#: The README's comments around the tables.
START = "<!-- python -m bench.summary -->"
END = "<!-- end of python -m bench.summary -->"

#: The robots whose columns the tables have.
ROBOTS = ("panda", "ur5")

Values = Mapping[tuple[str, str, str], float | None]  # (system, robot, metric) -> value


@dataclass(frozen=True)
class Results:
    """A results folder's figures.

    Attributes:
        values: Every row's value by (system, robot, metric), with the derived ratios
            and the published figures quoted for comparison.
        rows: Per suite found, its rows with the derived ratios.
    """

    values: Values
    rows: Mapping[str, Sequence[Row]]

    def value(self, system: str, robot: str, metric: str) -> float | None:
        """The value of a row, or None when the folder has none."""
        return self.values.get((system, robot, metric))

    def fastest(self, peer: str, robot: str, metric: str) -> Row | None:
        """The row of ``peer``'s fastest step configuration on ``robot``, or None."""
        found = common.fastest_rows(self.rows.get(step.SUITE, ()), peer, [metric])
        return found.get((robot, metric))


Cell = Callable[[Results, str], str]


@dataclass(frozen=True)
class Line:
    """One line: ``cell(results, robot)`` gives the text of a robot's column."""

    suite: str
    what: str
    system: str
    cell: Cell


@dataclass(frozen=True)
class Goal:
    """One headline goal of the project and how a run's figures are held to it.

    Attributes:
        text: The goal, as the table states it.
        figure: ``figure(results, robot)``, the number judged (None when not measured).
        shown: ``shown(results, robot, figure)``, the cell's text.
        met: Whether one robot's figure meets the goal.
    """

    text: str
    figure: Callable[[Results, str], float | None]
    shown: Callable[[Results, str, float], str]
    met: Callable[[float], bool]


def number(value: float | None) -> str:
    """A value as the report prints it, or blank when missing."""
    return "" if value is None else report._format(value)


def metric(name: str, ratio: str | None = None) -> Callable[[str], Cell]:
    """A cell showing ``name``, and ``name_ratio_to_<ratio>`` in brackets when present."""

    def for_system(system: str) -> Cell:
        def cell(results: Results, robot: str) -> str:
            text = number(results.value(system, robot, name))
            if ratio is not None and text:
                factor = results.value(system, robot, f"{name}_ratio_to_{ratio}")
                if factor is not None:
                    text += f" ({factor:.2f}x)"
            return text

        return cell

    return for_system


def versus_fastest(name: str) -> Callable[[str], Cell]:
    """A cell showing ``name`` and its ratio to each peer's fastest configuration, named."""

    def for_system(system: str) -> Cell:
        def cell(results: Results, robot: str) -> str:
            text = number(results.value(system, robot, name))
            ratios = []
            for peer in step.PEERS:
                fastest = results.fastest(peer, robot, name)
                factor = results.value(system, robot, f"{name}_ratio_to_fastest {peer}")
                if text and fastest is not None and factor is not None:
                    ratios.append(f"{factor:.2f}x {fastest['system']}")
            return f"{text} ({', '.join(ratios)})" if ratios else text

        return cell

    return for_system


def pair(first: str, second: str) -> Callable[[str], Cell]:
    """A cell showing two metrics as ``first / second``."""

    def for_system(system: str) -> Cell:
        def cell(results: Results, robot: str) -> str:
            a, b = results.value(system, robot, first), results.value(system, robot, second)
            return "" if a is None else f"{number(a)} / {number(b)}"

        return cell

    return for_system


def millimetres(name: str) -> Callable[[str], Cell]:
    """A cell showing a metric given in metres, in millimetres."""

    def for_system(system: str) -> Cell:
        def cell(results: Results, robot: str) -> str:
            value = results.value(system, robot, name)
            return "" if value is None else f"{value * 1e3:.2f}"

        return cell

    return for_system


def clock(system: str) -> Cell:
    """A servo clock's cell: period p50 / p99 [ms], then missed ticks of all."""

    def cell(results: Results, robot: str) -> str:
        p50, p99 = (results.value(system, robot, f"period_{q}") for q in ("p50", "p99"))
        missed, ticks = (results.value(system, robot, m) for m in ("missed_ticks", "ticks"))
        if p50 is None or p99 is None or missed is None or ticks is None:
            return ""
        return f"{p50:.2f} / {p99:.2f}, {missed:g} / {ticks:g}"

    return cell


def split_cell(system: str) -> Cell:
    """The medians of a collision step's parts: distances / rows and QP / Python."""

    def cell(results: Results, robot: str) -> str:
        parts = [
            results.value(system, robot, f"{part}_time_median")
            for part in ("distances", "rows_and_qp", "python")
        ]
        return "" if parts[0] is None else " / ".join(number(part) for part in parts)

    return cell


def ik_cell(system: str) -> Cell:
    """Success rate, then mean / median time, and the mean's ratio to qpik QP."""

    def cell(results: Results, robot: str) -> str:
        success = results.value(system, robot, "success_rate")
        if success is None:
            return ""
        text = f"{number(success)} %, {number(results.value(system, robot, 'time_mean'))}"
        median = results.value(system, robot, "time_median")
        if median is not None:
            text += f" / {number(median)}"
        ratio = results.value(system, robot, "time_mean_ratio_to_qpik QP")
        if ratio is not None:
            text += f" ({ratio:.2f}x)"
        return text

    return cell


def goals() -> list[Goal]:
    """The project's headline goals, in the table's order."""
    alone = "step_time_alone_median"
    peer = step.PEERS[0]

    def speedup(results: Results, robot: str) -> float | None:
        factor = results.value(step.REFERENCE, robot, f"{alone}_ratio_to_fastest {peer}")
        return None if not factor else 1 / factor

    def speedup_shown(results: Results, robot: str, figure: float) -> str:
        fastest = results.fastest(peer, robot, alone)
        ours = number(results.value(step.REFERENCE, robot, alone))
        theirs = "?" if fastest is None else f"{fastest['system']} {number(fastest['value'])}"
        return f"{figure:.2f}x: {ours} us vs {theirs} us"

    def success(results: Results, robot: str) -> float | None:
        return results.value(ik.QP, robot, "success_rate")

    def added(system: str) -> Callable[[Results, str], float | None]:
        return lambda results, robot: results.value(system, robot, "added_over_echo_median")

    overhead = "service overhead over a bare zenoh echo (median)"
    floor = collision.MINIMUM_DISTANCE - collision.GOAL_MARGIN
    return [
        Goal(
            f"plain step ({step.REFERENCE}, alone) >= {step.GOAL_SPEEDUP:g}x faster than "
            f"{peer}'s fastest configuration in the same run",
            speedup,
            speedup_shown,
            lambda figure: figure >= step.GOAL_SPEEDUP,
        ),
        Goal(
            f"IK success within {ik.BUDGET_MS:g} ms >= {ik.GOAL_SUCCESS:g} % "
            f"(TRAC-IK protocol, {ik.QP})",
            success,
            lambda results, robot, figure: f"{number(figure)} %",
            lambda figure: figure >= ik.GOAL_SUCCESS,
        ),
        Goal(
            f"{overhead} < {service.GOAL_ADDED_US:g} us: fk",
            added(service.FK),
            lambda results, robot, figure: f"+{number(figure)} us",
            lambda figure: figure < service.GOAL_ADDED_US,
        ),
        Goal(
            f"{overhead} <= {service.GOAL_STEP_ADDED_US:g} us: step",
            added(service.STEP),
            lambda results, robot, figure: f"+{number(figure)} us",
            lambda figure: figure <= service.GOAL_STEP_ADDED_US,
        ),
        Goal(
            f"collision step ({collision.QPIK}, alone) >= {collision.GOAL_SPEEDUP:g}x faster "
            "than mink's fastest collision configuration in the same run",
            collision_speedup,
            collision_speedup_shown,
            lambda figure: figure >= collision.GOAL_SPEEDUP,
        ),
        Goal(
            f"smallest distance over the collision sweep ({collision.QPIK}) >= d_min - "
            f"{collision.GOAL_MARGIN * 1e3:g} mm = {floor * 1e3:g} mm",
            lambda results, robot: results.value(collision.QPIK, robot, "min_distance"),
            lambda results, robot, figure: f"{figure * 1e3:.2f} mm",
            lambda figure: figure >= floor,
        ),
        Goal(
            "servo session at 500 Hz: no missed tick over 10 s",
            lambda results, robot: results.value("1 x 500 Hz", robot, "missed_ticks"),
            lambda results, robot, figure: (
                f"{figure:g} of {number(results.value('1 x 500 Hz', robot, 'ticks'))} ticks missed"
            ),
            lambda figure: figure == 0,
        ),
        Goal(
            f"servo session at 500 Hz: setpoint period p99 within "
            f"{servo.GOAL_PERIOD_P99_TOLERANCE:.0%} of 2 ms",
            lambda results, robot: results.value("1 x 500 Hz", robot, "period_p99"),
            lambda results, robot, figure: f"{figure:.2f} ms",
            lambda figure: figure <= 2.0 * (1 + servo.GOAL_PERIOD_P99_TOLERANCE),
        ),
        Goal(
            f"servo command-to-setpoint latency p50 <= {servo.GOAL_LATENCY_PERIODS:g} "
            "periods at 500 Hz",
            lambda results, robot: results.value("servo 500 Hz", robot, "latency_p50_in_periods"),
            lambda results, robot, figure: (
                f"{figure:.2f} periods "
                f"({results.value('servo 500 Hz', robot, 'command_to_setpoint_p50') or 0:.2f} ms)"
            ),
            lambda figure: figure <= servo.GOAL_LATENCY_PERIODS,
        ),
    ]


def collision_speedup(results: Results, robot: str) -> float | None:
    """How many times faster qpik's collision step is than mink's fastest, alone (median)."""
    factor = results.value(collision.QPIK, robot, collision.HEADLINE)
    return None if not factor else 1 / factor


def collision_speedup_shown(results: Results, robot: str, figure: float) -> str:
    """The speed-up and the two times it divides, naming mink's configuration."""
    alone = "step_time_alone_median"
    ours = number(results.value(collision.QPIK, robot, alone))
    theirs = [
        (value, system)
        for system in collision.MINK_SYSTEMS
        if (value := results.value(system, robot, alone)) is not None
    ]
    if not theirs:
        return f"{figure:.2f}x: {ours} us vs ? us"
    value, system = min(theirs)
    return f"{figure:.2f}x: {ours} us vs {system} {number(value)} us"


def verdict(figures: Mapping[str, float | None], goal: Goal) -> str:
    """``yes`` when every robot meets ``goal``, ``**no**`` (naming the robots) when one misses."""
    missed = [
        robot for robot, figure in figures.items() if figure is not None and not goal.met(figure)
    ]
    missing = [robot for robot, figure in figures.items() if figure is None]
    if missed:
        return "**no**" if len(missed) == len(figures) else f"**no** ({', '.join(missed)})"
    if len(missing) == len(figures):
        return "not measured"
    return "yes" if not missing else f"yes (not measured on {', '.join(missing)})"


def lines() -> list[Line]:
    """The second table's lines, in order."""
    alone = versus_fastest("step_time_alone_median")
    together = versus_fastest("step_time_median")
    alone_secondary = metric("step_time_alone_median", "mink proxqp")
    together_secondary = metric("step_time_median", "mink proxqp")
    ik_systems = ("qpik QP", "qpik closed form", "mink", "TRAC-IK", ik.COLLISION_FREE)
    ik_what = "success [%], mean / median time [ms] (mean x qpik QP)"
    violations = metric("violation_rate")
    speed = metric("velocity_norm_max_w_1e-06..0.0001")
    trip = pair("round_trip_median", "round_trip_p99")
    added = metric("added_over_echo_median")
    rate = metric("targets_per_second", "qpik service, 1 worker")
    fastest = f"x the fastest {' and '.join(step.PEERS)} configurations of the run"
    collision_alone = metric("step_time_alone_median", "fastest mink")
    free_alone = metric("step_time_alone_median", collision.MINK_FREE)
    closest = millimetres("min_distance")
    overlapping = metric("collision_rate")
    latency = pair("command_to_setpoint_p50", "command_to_setpoint_p99")
    servo_trip = pair("round_trip_p50", "round_trip_p99")
    return [
        *(
            Line("step", f"median step time, each system alone [us] ({fastest})", s, alone(s))
            for s in (
                "qpik daqp",
                "qpik proxqp",
                "closed form",
                "mink daqp",
                "mink proxqp",
                "pink daqp",
            )
        ),
        *(
            Line("step", f"median step time, interleaved [us] ({fastest})", s, together(s))
            for s in ("qpik daqp", "mink daqp", "mink proxqp", "pink daqp")
        ),
        Line(
            "step",
            "median step time, each system alone [us] (secondary: x mink proxqp)",
            "qpik daqp",
            alone_secondary("qpik daqp"),
        ),
        Line(
            "step",
            "median step time, interleaved [us] (secondary: x mink proxqp)",
            "qpik daqp",
            together_secondary("qpik daqp"),
        ),
        *(
            Line(
                "collision",
                "median step time, each system alone [us] (x mink's fastest with collision)",
                s,
                collision_alone(s),
            )
            for s in (collision.QPIK, *collision.MINK_SYSTEMS)
        ),
        *(
            Line(
                "collision",
                "median step time without collision, alone [us] (x mink's)",
                s,
                free_alone(s),
            )
            for s in (collision.QPIK_FREE, collision.MINK_FREE)
        ),
        Line(
            "collision",
            "qpik's step, median [us]: distance query / rows, QP and check / Python",
            collision.QPIK,
            split_cell(collision.QPIK),
        ),
        *(
            Line("collision", "smallest distance over the sweep [mm]", s, closest(s))
            for s in collision.SYSTEMS
        ),
        *(Line("ik", ik_what, s, ik_cell(s)) for s in ik_systems),
        *(
            Line("agreement", "random steps breaking a limit [%]", s, violations(s))
            for s in ("qpik QP", "pinv (damped, as compared)", "pinv (undamped, numpy)")
        ),
        *(
            Line(
                "agreement",
                "collision sweep: steps that would make bodies overlap [%]",
                s,
                overlapping(s),
            )
            for s in ("qpik QP", "pinv (damped, as compared)")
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
            Line("servo", "command to setpoint p50 / p99 [ms]", s, latency(s))
            for s in ("servo 100 Hz", "servo 500 Hz")
        ),
        Line(
            "servo",
            "round trip p50 / p99 [ms], the same run",
            "qpik step (request/reply)",
            servo_trip("qpik step (request/reply)"),
        ),
        *(
            Line("servo", "setpoint period p50 / p99 [ms], missed / ticks", s, clock(s))
            for s in (f"{k} x {rate:g} Hz" for k in servo.SESSIONS for rate in servo.RATES)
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


def results_of(folder: Path) -> Results:
    """Every suite's rows in ``folder``, the step suite's ratios derived where missing."""
    values: dict[tuple[str, str, str], float | None] = {}
    rows: dict[str, list[Row]] = {}
    for suite in (*report.SUITES, servo.SUITE):
        path = folder / f"{suite}.json"
        if not path.exists():
            continue
        rows[suite] = list(report.load(path)["results"])
        for row in rows[suite]:
            values[(row["system"], row["robot"], row["metric"])] = row["value"]
    for suite, ratios in ((step.SUITE, step.ratio_rows), (collision.SUITE, collision.ratio_rows)):
        if suite not in rows:
            continue
        # A file written before the suite recorded a ratio gets it from its own rows.
        for row in ratios(rows[suite]):
            key = (row["system"], row["robot"], row["metric"])
            if key not in values:
                values[key] = row["value"]
                rows[suite].append(row)
    for system, robot, name, value, _unit in PUBLISHED:
        values.setdefault((system, robot, name), value)
    return Results(values, rows)


def goals_table(results: Results, robots: Sequence[str] = ROBOTS) -> str:
    """Return the Markdown table of the headline goals: figure per robot, and whether met."""
    lines = [
        "| goal | " + " | ".join(robots) + " | met |",
        "|---|" + "---:|" * len(robots) + "---|",
    ]
    for goal in goals():
        figures = {robot: goal.figure(results, robot) for robot in robots}
        cells = [
            "" if figure is None else goal.shown(results, robot, figure)
            for robot, figure in figures.items()
        ]
        lines.append(f"| {goal.text} | " + " | ".join(cells) + f" | {verdict(figures, goal)} |")
    return "\n".join(lines)


def figures_table(results: Results, robots: Sequence[str] = ROBOTS) -> str:
    """Return the Markdown table of a few figures of each suite found."""
    rows = [
        "| suite | what | system | " + " | ".join(robots) + " |",
        "|---|---|---|" + "---:|" * len(robots),
    ]
    for line in lines():
        if line.suite not in results.rows:
            continue
        system = line.system
        if system == "TRAC-IK":
            system = f"TRAC-IK ({PUBLISHED_SOURCE.split(' (')[0]}, not measured)"
        cells = [line.cell(results, robot) for robot in robots]
        if any(cells):
            rows.append(f"| {line.suite} | {line.what} | {system} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def table(folder: Path = DEFAULT_FOLDER, robots: Sequence[str] = ROBOTS) -> str:
    """Return ``folder``'s two Markdown tables: the goals, then the figures of each suite."""
    results = results_of(folder)
    return f"{goals_table(results, robots)}\n\n{figures_table(results, robots)}"


def write_readme(folder: Path = DEFAULT_FOLDER, readme: Path = README) -> None:
    """Replace the tables between ``readme``'s markers by ``folder``'s."""
    text = readme.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{readme}: no {START} ... {END} block")
    before, rest = text.split(START, 1)
    after = rest.split(END, 1)[1]
    readme.write_text(f"{before}{START}\n{table(folder)}\n{END}{after}")


def main(argv: Sequence[str] | None = None) -> int:
    """Print the tables of the folder given (default ``bench/results``), or write the README's."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args == ["--readme"]:
        write_readme()
        return 0
    folder = Path(args[0]) if args else DEFAULT_FOLDER
    print(table(folder))
    return 0


if __name__ == "__main__":
    sys.exit(main())
