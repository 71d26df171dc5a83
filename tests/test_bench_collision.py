"""The collision suite at a tiny size: it runs both systems on the scene and writes real numbers.

The quick run is the suite's own code end to end (qpik's ``CollisionLimit``
and mink's ``CollisionAvoidanceLimit`` on the same Panda scene, the check that
the two models' distances agree, the time split), over the sweep squeezed into
a few ticks, so that the tool still reaches the obstacles. It asserts what the
numbers must be whatever the machine, never a speed.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
ROW_KEYS = ("suite", "system", "robot", "metric", "value", "unit")
QPIK = "qpik daqp, collision"
MINK = ("mink daqp, collision", "mink daqp, collision, gain x dt")
FREE = ("qpik daqp, no collision", "mink daqp, no collision")
MINIMUM_DISTANCE = 0.005  # [m], the suite's d_min
MARGIN = 1e-3  # [m]: what a first-order damper may end below d_min


@pytest.fixture(scope="module")
def document(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("collision")
    done = subprocess.run(
        [sys.executable, "-m", "bench", "collision", "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    assert (out / "collision.png").read_bytes()[:4] == b"\x89PNG"
    return json.loads((out / "collision.json").read_text())


def values(document: dict) -> dict[tuple[str, str], float | None]:
    rows = document["results"]
    for row in rows:
        assert tuple(row) == ROW_KEYS and row["suite"] == "collision" and row["robot"] == "panda"
    return {(row["system"], row["metric"]): row["value"] for row in rows}


def test_qpik_keeps_the_minimum_distance_and_both_systems_are_measured(document: dict) -> None:
    found = values(document)
    for system in (QPIK, *MINK, *FREE):
        distance = found[(system, "min_distance")]
        assert distance is not None and math.isfinite(distance), system
        assert found[(system, "failed_steps")] == 0.0, system
        for metric in ("step_time_median", "step_time_p90", "step_time_alone_median"):
            assert found[(system, metric)] > 0.0, (system, metric)
    assert found[(QPIK, "min_distance")] >= MINIMUM_DISTANCE - MARGIN
    assert found[(QPIK, "penetrating_ticks")] == 0.0
    # The sweep goes through the obstacles: without the limit, both systems overlap them.
    for system in FREE:
        assert found[(system, "min_distance")] < 0.0, system


def test_the_ratio_and_the_time_split_come_from_the_same_run(document: dict) -> None:
    found = values(document)
    headline = "step_time_alone_median_ratio_to_fastest mink"
    fastest = min(found[(system, "step_time_alone_median")] for system in MINK)
    assert found[(QPIK, headline)] == pytest.approx(
        found[(QPIK, "step_time_alone_median")] / fastest
    )
    for part in ("distances", "kernel", "python"):  # not rows_and_qp, a difference
        assert found[(QPIK, f"{part}_time_median")] > 0.0, part
    for system in MINK:
        assert found[(system, "collision_limit_time_median")] > 0.0


def test_mink_checks_qpiks_pairs_on_the_same_geometry(document: dict) -> None:
    found = values(document)
    pairs = found[(QPIK, "geometry_pairs")]
    for system in MINK:
        kept = found[(system, "geometry_pairs")]
        assert kept == pairs - found[(MINK[0], "geometry_pairs_dropped_by_mink")]
    assert 0 < found[(MINK[0], "geometry_pairs_dropped_by_mink")] < 0.1 * pairs
    assert found[(MINK[0], "scene_distance_gap_max")] <= 1e-5
    settings = document["meta"]["settings"]
    assert settings["quick"] is True
    assert settings["mink_solver"] == "daqp"
    assert (settings["gain"], settings["minimum_distance_m"]) == (0.85, MINIMUM_DISTANCE)
