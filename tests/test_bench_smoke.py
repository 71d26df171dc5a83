"""Smoke test of the benchmark suite: ``python -m bench all --quick`` writes every file.

The one bench test. It runs the real suites at their quick sizes in a
subprocess (real solvers, real ``qpik serve`` workers on loopback) and checks
the files' form and the sanity of what they say, never a speed: timing is
what ``bench/`` measures, not what tests assert.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# The bench contract, spelled out here rather than imported from bench/: the suites in
# report order, the keys of a result row, and packages whose versions every meta must give.
SUITES = ("step", "collision", "ik", "agreement", "service", "scale")
ROW_KEYS = ("suite", "system", "robot", "metric", "value", "unit")
COMPARED = ("qpik", "mink", "pin-pink", "pin", "mujoco", "qpsolvers", "eclipse-zenoh")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("bench")
    done = subprocess.run(
        [sys.executable, "-m", "bench", "all", "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return out, done


def test_quick_run_succeeds(quick_run: tuple[Path, subprocess.CompletedProcess]) -> None:
    out, done = quick_run
    assert done.returncode == 0, done.stderr[-4000:]
    for suite in SUITES:
        assert f"{suite}: " in done.stdout
    assert f"report: {out / 'report.md'}" in done.stdout


@pytest.mark.parametrize("suite", SUITES)
def test_suite_json_has_rows_and_meta(
    quick_run: tuple[Path, subprocess.CompletedProcess], suite: str
) -> None:
    out, _ = quick_run
    document = json.loads((out / f"{suite}.json").read_text())
    rows = document["results"]
    assert rows, f"{suite}.json has no results"
    for row in rows:
        assert tuple(row) == ROW_KEYS
        assert row["suite"] == suite
        assert isinstance(row["system"], str) and row["system"]
        assert isinstance(row["metric"], str) and row["metric"]
        assert row["value"] is None or (
            isinstance(row["value"], (int, float)) and math.isfinite(row["value"])
        )
    assert any(row["value"] is not None for row in rows)
    for row in rows:
        if row["unit"] == "%" and row["value"] is not None:
            assert 0.0 <= row["value"] <= 100.0, row
    meta = document["meta"]
    assert meta["suite"] == suite
    assert meta["settings"]["quick"] is True
    for package in COMPARED:
        assert meta["versions"][package], f"{suite}.json: no version of {package}"
    assert meta["cpu"] and meta["date"]


@pytest.mark.parametrize("suite", SUITES)
def test_suite_png_is_an_image(
    quick_run: tuple[Path, subprocess.CompletedProcess], suite: str
) -> None:
    out, _ = quick_run
    data = (out / f"{suite}.png").read_bytes()
    assert data[:8] == PNG_SIGNATURE
    width, height = struct.unpack(">II", data[16:24])  # the IHDR chunk comes first
    assert width > 200 and height > 200


def test_report_gathers_every_suite(quick_run: tuple[Path, subprocess.CompletedProcess]) -> None:
    out, _ = quick_run
    text = (out / "report.md").read_text()
    positions = [text.index(f"## {suite}\n") for suite in SUITES]
    assert positions == sorted(positions)
    for suite in SUITES:
        assert f"![{suite}]({suite}.png)" in text
    assert "published (TRAC-IK README v1.5.1), not measured" in text
    assert text.count("| robot | metric | unit |") >= len(SUITES)


def test_a_report_goes_where_asked_even_with_no_results(tmp_path: Path) -> None:
    """A run whose every suite failed still writes its report, into a folder it makes."""
    out = tmp_path / "not" / "made"
    done = subprocess.run(
        [sys.executable, "-c", f"from bench import report; report.write_report({str(out)!r})"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "No suite has written results" in (out / "report.md").read_text()


def summary(folder: Path | None = None) -> str:
    """What ``python -m bench.summary [folder]`` prints: the README's headline tables."""
    command = [sys.executable, "-m", "bench.summary", *([str(folder)] if folder else [])]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def tables(text: str) -> list[list[list[str]]]:
    """The tables of a summary (goals, then figures), each as rows of stripped cells."""
    return [
        [[cell.strip() for cell in line.strip("|").split("|")] for line in part.splitlines()]
        for part in text.split("\n\n")
    ]


def test_the_summary_of_a_quick_run_has_every_goal_and_a_line_of_every_suite(quick_run):
    out, _ = quick_run
    goals, figures = tables(summary(out))
    assert goals[0] == ["goal", "panda", "ur5", "met"]
    assert len(goals) == 2 + 9
    for goal in goals[2:6]:
        assert goal[1] and goal[2], goal  # a quick run measures every goal's figure
        assert goal[3] in ("yes", "**no**", "**no** (panda)", "**no** (ur5)"), goal
    for goal in goals[6:8]:  # the collision scene is the Panda's
        assert goal[0].startswith(("collision step", "smallest distance")), goal
        assert goal[1] and not goal[2], goal
        assert goal[3] in ("yes (not measured on ur5)", "**no** (panda)"), goal
    for goal in goals[8:]:  # servo runs only when named, so not in this one
        assert goal[0].startswith("servo"), goal
        assert goal[1:] == ["", "", "not measured"], goal
    assert figures[0] == ["suite", "what", "system", "panda", "ur5"]
    assert {line[0] for line in figures[2:]} == set(SUITES)


def result(suite: str, system: str, robot: str, metric: str, value: float, unit: str) -> dict:
    return dict(zip(ROW_KEYS, (suite, system, robot, metric, value, unit), strict=True))


def test_the_goals_are_judged_from_the_figures(tmp_path: Path) -> None:
    # On the Panda mink is fastest with ProxQP here, so the headline must find it, not assume
    # DAQP; on the UR5 every goal but fk's misses, the step overhead by 1 us over 150 us.
    alone = "step_time_alone_median"
    step_times = {
        "panda": {"qpik daqp": 9.0, "mink daqp": 100.0, "mink proxqp": 95.0, "pink daqp": 75.0},
        "ur5": {"qpik daqp": 11.0, "mink daqp": 100.0, "mink proxqp": 200.0, "pink daqp": 75.0},
    }
    files = {
        "step": [
            result("step", system, robot, alone, value, "us")
            for robot, times in step_times.items()
            for system, value in times.items()
        ],
        "ik": [
            result("ik", "qpik QP", "panda", "success_rate", 99.95, "%"),
            result("ik", "qpik QP", "ur5", "success_rate", 99.85, "%"),
        ],
        "service": [
            result("service", system, robot, "added_over_echo_median", value, "us")
            for system, robot, value in (
                ("qpik fk", "panda", 50.0),
                ("qpik fk", "ur5", 60.0),
                ("qpik step", "panda", 149.0),
                ("qpik step", "ur5", 151.0),
            )
        ],
    }
    # Collision, on the Panda only: mink is faster with the gain scaled by dt, so the
    # headline divides by that configuration; the smallest distance is 0.1 mm under d_min - 1 mm.
    files["collision"] = [
        result("collision", system, "panda", alone, value, "us")
        for system, value in (
            ("qpik daqp, collision", 40.0),
            ("mink daqp, collision", 1000.0),
            ("mink daqp, collision, gain x dt", 900.0),
        )
    ] + [result("collision", "qpik daqp, collision", "panda", "min_distance", 0.0039, "m")]
    # Servo, on the Panda only: no tick missed, a p99 period 25 % over 2 ms, latency 1.5 periods.
    files["servo"] = [
        result("servo", "1 x 500 Hz", "panda", "missed_ticks", 0.0, "ticks"),
        result("servo", "1 x 500 Hz", "panda", "ticks", 5000.0, "ticks"),
        result("servo", "1 x 500 Hz", "panda", "period_p99", 2.5, "ms"),
        result("servo", "servo 500 Hz", "panda", "latency_p50_in_periods", 1.5, "periods"),
        result("servo", "servo 500 Hz", "panda", "command_to_setpoint_p50", 3.0, "ms"),
    ]
    for suite, rows in files.items():
        (tmp_path / f"{suite}.json").write_text(json.dumps({"results": rows, "meta": {}}))
    goals, figures = tables(summary(tmp_path))
    assert [goal[1:] for goal in goals[2:]] == [
        ["10.56x: 9 us vs mink proxqp 95 us", "9.09x: 11 us vs mink daqp 100 us", "**no** (ur5)"],
        ["99.95 %", "99.85 %", "**no** (ur5)"],
        ["+50 us", "+60 us", "yes"],
        ["+149 us", "+151 us", "**no** (ur5)"],
        [
            "22.50x: 40 us vs mink daqp, collision, gain x dt 900 us",
            "",
            "yes (not measured on ur5)",
        ],
        ["3.90 mm", "", "**no** (panda)"],
        ["0 of 5000 ticks missed", "", "yes (not measured on ur5)"],
        ["2.50 ms", "", "**no** (panda)"],
        ["1.50 periods (3.00 ms)", "", "yes (not measured on ur5)"],
    ]
    assert goals[6][0].startswith("collision step (qpik daqp, collision, alone) >= 20x faster")
    assert goals[7][0].endswith(">= d_min - 1 mm = 4 mm")
    assert goals[2][0].startswith("plain step (qpik daqp, alone) >= 10x faster than mink's fastest")
    headline = [line for line in figures if line[0] == "step" and line[2] == "qpik daqp"][0]
    assert "fastest mink and pink" in headline[1]
    assert headline[3:] == [
        "9 (0.09x mink proxqp, 0.12x pink daqp)",
        "11 (0.11x mink daqp, 0.15x pink daqp)",
    ]


def test_the_readme_shows_the_committed_full_run():
    # The README's tables are bench/results/ as bench.summary prints them, not a copy by hand.
    readme = (REPO / "README.md").read_text()
    start, end = "<!-- python -m bench.summary -->", "<!-- end of python -m bench.summary -->"
    assert start in readme and end in readme
    shown = readme.split(start, 1)[1].split(end, 1)[0].strip()
    assert shown == summary()
