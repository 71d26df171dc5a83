"""Position IK with the TRAC-IK protocol: qpik QP, qpik closed form, and mink iterated.

The protocol of TRAC-IK's evaluation (Beeson & Ames, "TRAC-IK: An open-source
library for improved solving of generic inverse kinematics", Humanoids 2015):
random joint configurations drawn uniformly within the limits, the tip's FK
pose at each as the target, the seed at the middle of every joint range, a 6D
tolerance of 1e-5 (position [m] and orientation [rad]), a 5 ms budget per
target with random restarts inside it. Every system gets the same targets in
the same process, interleaved target by target, and every answer is checked
afterwards by the same independent test (Pinocchio FK of the returned ``q``,
within the joint limits), not by the solver's own claim.

Systems:

* ``qpik QP``: :func:`qpik.solvers.solve_ik` (the QP step iterated, restarts).
* ``qpik closed form``: :func:`qpik.solvers.iterative_ik`, damped Newton
  (``"dls"``) with joint clamping and random restarts until the budget.
* ``mink``: ``mink.solve_ik`` + ``Configuration.integrate_inplace`` iterated on
  the MuJoCo model compiled from the same URDF, until within tolerance, with
  the same restart rule as qpik's closed form (an attempt ends after 100
  iterations or when the cost has not fallen by 1 % in 5) inside the same budget.

TRAC-IK's own figures are quoted from its README (v1.5.1), labelled as
published and not measured here: TRAC-IK is C++ on ROS, not installed.
"""

from __future__ import annotations

import importlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pinocchio as pin
from matplotlib.figure import Figure
from qpik.robots import Robot, load, mujoco_model
from qpik.solvers import iterative_ik, pose_error
from qpik.solvers.iterative_ik import STALL_FACTOR, STALL_ITERATIONS

from . import common, report
from .common import Row

logger = logging.getLogger(__name__)

SUITE = "ik"

#: Targets per robot: the full run is TRAC-IK's 10,000; ``--quick`` is a smoke test.
TARGETS = 10_000
QUICK_TARGETS = 20

TOLERANCE = 1e-5  # [m] and [rad]
BUDGET_MS = 5.0
#: Targets solved untimed first, by every system (imports, caches, JIT-free warm-up).
WARMUP = 20
QUICK_WARMUP = 3

#: mink settings: the damping of mink's examples that iterate ``solve_ik`` to convergence.
MINK_SOLVER = "daqp"
MINK_DAMPING = 1e-3
MINK_DT = 1.0  # [s]; mink's QP variable is dq = v dt, so dt only scales v.
#: An attempt's iteration cap, shared with qpik's closed form (its default).
MAX_ITERATIONS = 100

#: A returned configuration may lie this far outside the joint limits and still count [rad].
LIMIT_TOLERANCE = 1e-9

QP = "qpik QP"
CLOSED_FORM = "qpik closed form"
MINK = "mink"

#: TRAC-IK README v1.5.1, same protocol (10,000 random targets, 1e-5, 5 ms).
PUBLISHED_SOURCE = "published (TRAC-IK README v1.5.1), not measured"
PUBLISHED = (
    ("TRAC-IK", "ur5", "success_rate", 99.17, "%"),
    ("TRAC-IK", "ur5", "time_mean", 0.37, "ms"),
    ("TRAC-IK", "panda", "success_rate", 99.88, "%"),
    ("TRAC-IK", "panda", "time_mean", 0.37, "ms"),
    ("KDL", "ur5", "success_rate", 16.52, "%"),
    ("KDL", "panda", "success_rate", 62.02, "%"),
)


@dataclass(frozen=True)
class Case:
    """One target: the configuration it was drawn from and the tip's pose there."""

    q: np.ndarray
    transform_base_target: np.ndarray


@dataclass(frozen=True)
class Answer:
    """What a system returned: a configuration and the iterations it took."""

    q: np.ndarray
    iterations: int


# -- systems ---------------------------------------------------------------------------------


def qpik_qp(robot: Robot, seed: int) -> Callable[[Case], Answer] | None:
    """Return qpik's QP position IK on ``robot``, or None if this checkout has no ``solve_ik``."""
    solvers = importlib.import_module("qpik.solvers")
    solve_ik = getattr(solvers, "solve_ik", None)
    if solve_ik is None:
        return None
    rng = np.random.default_rng(seed)

    def solve(case: Case) -> Answer:
        result = solve_ik(
            robot,
            case.transform_base_target,
            tolerance=TOLERANCE,
            timeout_ms=BUDGET_MS,
            rng=rng,
        )
        return Answer(np.asarray(result.q), int(result.iterations))

    return solve


def qpik_closed_form(robot: Robot, seed: int) -> Callable[[Case], Answer]:
    """Return qpik's damped Newton IK with restarts until the budget (method ``"dls"``)."""
    rng = np.random.default_rng(seed)

    def solve(case: Case) -> Answer:
        result = iterative_ik(
            robot,
            case.transform_base_target,
            method="dls",
            tolerance=(TOLERANCE, TOLERANCE),
            timeout_ms=BUDGET_MS,
            restarts=None,
            rng=rng,
        )
        return Answer(result.q, result.iterations)

    return solve


class MinkIK:
    """``mink.solve_ik`` iterated to convergence on the robot's MuJoCo model, with restarts.

    Targets arrive in the robot's base frame; mink works in MuJoCo's world frame,
    so each target is mapped by the base frame's world pose (fixed: no joint moves it).
    """

    def __init__(self, robot: Robot, seed: int) -> None:
        self.robot = robot
        self.model = mujoco_model(robot)
        self.configuration = mink.Configuration(self.model)
        self.task = mink.FrameTask(robot.tip_frame, "site", position_cost=1.0, orientation_cost=1.0)
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.tip_frame)
        self.configuration.update(robot.middle())
        self.transform_world_base = self.configuration.get_transform_frame_to_world(
            robot.base_frame, "site"
        ).as_matrix()
        self.rng = np.random.default_rng(seed)
        self.stall = STALL_ITERATIONS["dls"]

    def pose_world(self) -> np.ndarray:
        """Return the tip's pose in the world at the configuration's current ``q``."""
        data = self.configuration.data
        pose = np.eye(4)
        pose[:3, :3] = data.site_xmat[self.site].reshape(3, 3)
        pose[:3, 3] = data.site_xpos[self.site]
        return pose

    def errors(self, target_world: np.ndarray) -> tuple[float, float]:
        """Return ``(||p_t - p||, ||log3(R_t R^T)||)`` [m, rad] at the current ``q``."""
        pose = self.pose_world()
        position = float(np.linalg.norm(target_world[:3, 3] - pose[:3, 3]))
        orientation = float(np.linalg.norm(pin.log3(target_world[:3, :3] @ pose[:3, :3].T)))
        return position, orientation

    def __call__(self, case: Case) -> Answer:
        deadline = time.perf_counter() + BUDGET_MS * 1e-3
        target_world = self.transform_world_base @ case.transform_base_target
        self.task.set_target(mink.SE3.from_matrix(target_world))
        q = self.robot.middle()
        best_q, best_cost = q, math.inf
        iterations = 0
        while True:
            self.configuration.update(q)
            reference, since = math.inf, 0
            for iteration in range(MAX_ITERATIONS + 1):
                position, orientation = self.errors(target_world)
                cost = 0.5 * (position * position + orientation * orientation)
                if cost < best_cost:
                    best_q, best_cost = self.configuration.q.copy(), cost
                if position <= TOLERANCE and orientation <= TOLERANCE:
                    return Answer(best_q, iterations)
                if iteration == MAX_ITERATIONS or time.perf_counter() >= deadline:
                    break
                if cost < STALL_FACTOR * reference:
                    reference, since = cost, 0
                else:
                    since += 1
                    if since >= self.stall:
                        break
                try:
                    velocity = mink.solve_ik(
                        self.configuration,
                        [self.task],
                        MINK_DT,
                        MINK_SOLVER,
                        damping=MINK_DAMPING,
                    )
                except mink.NoSolutionFound:
                    break  # counts as a failed attempt: restart, as for a stall
                self.configuration.integrate_inplace(velocity, MINK_DT)
                iterations += 1
            if time.perf_counter() >= deadline:
                return Answer(best_q, iterations)
            q = self.robot.random(self.rng)


# -- the suite -------------------------------------------------------------------------------


def targets(robot: Robot, count: int, seed: int) -> list[Case]:
    """Return ``count`` targets: FK poses of configurations drawn uniformly within the limits."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(count):
        q = robot.random(rng)
        cases.append(Case(q, robot.fk(q)))
    return cases


def check_frames(robot: Robot, solver: MinkIK, cases: Sequence[Case]) -> None:
    """Raise unless mink's model puts the tip where qpik does (the targets mean the same)."""
    for case in cases:
        solver.configuration.update(case.q)
        world = solver.transform_world_base @ case.transform_base_target
        gap = float(np.max(np.abs(solver.pose_world() - world)))
        if gap > 1e-9:
            raise RuntimeError(f"{robot.name}: MuJoCo and Pinocchio tip poses differ by {gap:g}")


def verify(robot: Robot, case: Case, answer: Answer) -> tuple[bool, float, float]:
    """Return ``(success, position error [m], orientation error [rad])`` of an answer.

    The same test for every system: Pinocchio FK of the returned ``q`` against the
    target, both errors within the tolerance, and ``q`` within the joint limits.
    """
    q = np.asarray(answer.q, dtype=float)
    if q.shape != (robot.dof,) or not np.all(np.isfinite(q)):
        return False, math.inf, math.inf
    e = pose_error(robot.fk(q), case.transform_base_target)
    position, orientation = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    within = bool(
        np.all(q >= robot.lower - LIMIT_TOLERANCE) and np.all(q <= robot.upper + LIMIT_TOLERANCE)
    )
    return within and position <= TOLERANCE and orientation <= TOLERANCE, position, orientation


def measure(robot_name: str, count: int, warmup: int, seed: int) -> tuple[list[Row], dict]:
    """Run every system on ``count`` targets of one robot; return rows and plot series."""
    robot = load(robot_name)
    cases = targets(robot, count, seed)
    mink_ik = MinkIK(robot.copy(), seed + 2)
    check_frames(robot, mink_ik, cases[: min(len(cases), 50)])
    systems: dict[str, Callable[[Case], Answer]] = {}
    qp = qpik_qp(robot.copy(), seed + 1)
    if qp is not None:
        systems[QP] = qp
    systems[CLOSED_FORM] = qpik_closed_form(robot.copy(), seed + 3)
    systems[MINK] = mink_ik
    warm = targets(robot, warmup, seed + 1000)
    for case in warm:
        for solve in systems.values():
            solve(case)
    timed = common.interleave(cases, systems, desc=f"ik {robot_name}")
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for system, (seconds, answers) in timed.items():
        checked = [verify(robot, case, answer) for case, answer in zip(cases, answers, strict=True)]
        success = np.array([ok for ok, _, _ in checked])
        ms = seconds * 1e3
        iterations = np.array([a.iterations for a in answers], dtype=float)
        stats = common.summarize(ms)
        rows += [
            common.row(SUITE, system, robot_name, "success_rate", 100.0 * success.mean(), "%"),
            common.row(SUITE, system, robot_name, "time_mean", stats["mean"], "ms"),
            common.row(SUITE, system, robot_name, "time_median", stats["median"], "ms"),
            common.row(SUITE, system, robot_name, "time_p90", stats["p90"], "ms"),
            common.row(
                SUITE,
                system,
                robot_name,
                "time_mean_success",
                float(ms[success].mean()) if success.any() else None,
                "ms",
            ),
            common.row(SUITE, system, robot_name, "iterations_mean", iterations.mean(), "1"),
        ]
        series[f"{robot_name}/{system}"] = {
            "time_ms": [round(float(t), 5) for t in ms],
            "success": success.astype(int).tolist(),
        }
    return rows, series


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Success rate per system, and the distribution of solve times (successes and failures)."""
    left, right = figure.subplots(1, 2, width_ratios=[1, 2])
    report.grouped_bars(left, [r for r in rows if r["metric"] == "success_rate"])
    left.set_ylabel("success rate [%]")
    left.set_ylim(0, 105)
    left.axhline(100, color="grey", lw=0.5)
    left.legend(fontsize=7, loc="lower left")
    left.set_title(f"success (tolerance {TOLERANCE:g}, {BUDGET_MS:g} ms budget)", fontsize=9)
    upper = max((max(s["time_ms"], default=0.0) for s in series.values()), default=1.0)
    bins = np.logspace(-2, math.log10(max(upper, BUDGET_MS) * 1.2), 60)
    for name, values in series.items():
        right.hist(values["time_ms"], bins=bins, histtype="step", label=name)
    right.set_xscale("log")
    right.set_xlabel("time per target [ms]")
    right.set_ylabel("targets")
    right.axvline(BUDGET_MS, color="grey", ls="--", lw=0.8)
    right.legend(fontsize=7)
    right.set_title("time per target (all targets)", fontsize=9)


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 6) -> list[Row]:
    """Measure every system on every robot; write ``ik.json``, ``ik.png`` and the report."""
    count = QUICK_TARGETS if quick else TARGETS
    warmup = QUICK_WARMUP if quick else WARMUP
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for offset, name in enumerate(robots):
        robot_rows, robot_series = measure(name, count, warmup, seed + 100 * offset)
        rows += robot_rows
        series.update(robot_series)
    systems = {r["system"] for r in rows}
    reference = QP if QP in systems else CLOSED_FORM
    rows += common.ratio_rows(rows, reference, ["time_mean", "time_median"])
    notes = [
        "Success is checked by Pinocchio FK of each returned q (both errors <= "
        f"{TOLERANCE:g}, q within limits), the same test for every system.",
        f"mink: solve_ik({MINK_SOLVER}, damping={MINK_DAMPING:g}) + integrate_inplace, "
        f"restart after {MAX_ITERATIONS} iterations or a stall, inside the same budget.",
    ]
    if QP not in systems:
        notes.append(
            "qpik QP (qpik.solvers.solve_ik) is absent from this checkout: not measured; "
            "ratios are to qpik closed form."
        )
    published = [
        common.row(SUITE, system, robot, metric, value, unit)
        for system, robot, metric, value, unit in PUBLISHED
        if robot in robots
    ]
    meta = common.meta(
        SUITE,
        {
            "robots": list(robots),
            "quick": quick,
            "targets_per_robot": count,
            "warmup_targets": warmup,
            "tolerance": TOLERANCE,
            "budget_ms": BUDGET_MS,
            "seed": "middle of the joint ranges",
            "rng_seed": seed,
            "ratio_reference": reference,
        },
        published=published,
        published_source=PUBLISHED_SOURCE,
        notes=notes,
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
