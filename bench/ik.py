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
* ``qpik QP, collision-free``: the same, with self-collision and the collision
  suite's five obstacles (:func:`bench.collision.scene`), on targets drawn from
  configurations at least ``minimum_distance`` clear (:func:`collision_free_rows`);
  a success must also be collision-free, checked by ``Robot.distances`` over every pair.
* ``mink``: ``mink.solve_ik`` + ``Configuration.integrate_inplace`` iterated on
  the MuJoCo model compiled from the same URDF until within tolerance, posed
  exactly as ``qpik QP`` poses it (:class:`MinkIK`), restarts inside the same
  budget. (With mink's example settings instead, a constant damping of 1e-3 and
  no trust region, it succeeded on 50 to 66 % of the targets in a full run.)

TRAC-IK's own figures are quoted from its README (v1.5.1), labelled as
published and not measured here: TRAC-IK is C++ on ROS, not installed.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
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
from qpik.solvers import iterative_ik, pose_error, position_ik, solve_ik

from . import collision, common, report
from .common import Row

logger = logging.getLogger(__name__)

SUITE = "ik"

#: Targets per robot: the full run is TRAC-IK's 10,000; ``--quick`` is a smoke test.
TARGETS = 10_000
QUICK_TARGETS = 20

TOLERANCE = 1e-5  # [m] and [rad]
BUDGET_MS = 5.0
#: The goal for ``qpik QP``: at least this share of the targets solved within the budget [%].
GOAL_SUCCESS = 99.9
#: Targets solved untimed first, by every system (imports, caches, JIT-free warm-up).
WARMUP = 20
QUICK_WARMUP = 3

#: mink's QP solver (qpik's default backend, through qpsolvers) and step duration.
MINK_SOLVER = "daqp"
MINK_DT = 1.0  # [s]: a trust region in rad is then a velocity limit in rad/s.

#: Bins of the time histograms the plot draws (kept in ``ik.json``'s series) [ms].
TIME_BINS = np.logspace(math.log10(0.05), math.log10(4 * BUDGET_MS), 61)
HISTOGRAM_RANGE = (float(TIME_BINS[0]), float(TIME_BINS[-1]) * (1 - 1e-12))

#: The untimed pass of ``qpik QP`` (iterations do not depend on the machine's load): a
#: budget no target needs, and the iteration counts its rows report success within.
UNTIMED_BUDGET_MS = 2000.0

#: A failure after fewer iterations than this was starved of the CPU, not beaten by the
#: target: 5 ms hold about 250 iterations of qpik QP on an idle core.
STARVED = 50
ITERATION_BUDGETS = (100, 150, 200, 250)

#: A returned configuration may lie this far outside the joint limits and still count [rad].
LIMIT_TOLERANCE = 1e-9

QP = "qpik QP"
QP_PYTHON = "qpik QP, Python kernel"
COLLISION_FREE = "qpik QP, collision-free"

#: Targets per robot of the collision-free run (each target's start is checked clear).
COLLISION_TARGETS = 1_000
QUICK_COLLISION_TARGETS = 10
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


def qpik_qp(robot: Robot, seed: int, kernel: str | None = None) -> Callable[[Case], Answer]:
    """Return qpik's QP position IK (:func:`qpik.solvers.solve_ik`) on ``robot``.

    ``kernel`` as ``solve_ik`` takes it: None (the compiled kernel where it is built)
    or ``"python"``, the reference the compiled search mirrors.
    """
    rng = np.random.default_rng(seed)

    def solve(case: Case) -> Answer:
        result = solve_ik(
            robot,
            case.transform_base_target,
            tolerance=TOLERANCE,
            timeout_ms=BUDGET_MS,
            rng=rng,
            kernel=kernel,
        )
        return Answer(result.q, result.iterations)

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

    Posed as qpik's QP position IK poses it (:mod:`qpik.solvers.position_ik`), so
    that the two differ in implementation, not in algorithm: a frame task of gain 1
    with Levenberg-Marquardt damping ``lambda_0 + mu ||e||^2`` (mink's ``lm_damping``
    is ``mu``), position limits with gain 1, a trust region ``|dq_i| <= max_step``
    (mink's ``VelocityLimit`` with ``dt = 1``), the same restart rule and the same
    DAQP solver (through qpsolvers). Targets arrive in the robot's base frame; mink
    works in MuJoCo's world frame, so each target is mapped by the base frame's
    world pose (fixed: no joint moves it).
    """

    def __init__(self, robot: Robot, seed: int) -> None:
        self.robot = robot
        self.model = mujoco_model(robot)
        self.configuration = mink.Configuration(self.model)
        self.task = mink.FrameTask(
            robot.tip_frame,
            "site",
            position_cost=1.0,
            orientation_cost=1.0,
            gain=1.0,
            lm_damping=position_ik.LM_SCALE,
        )
        self.limits = [
            mink.ConfigurationLimit(self.model, gain=1.0),
            mink.VelocityLimit(self.model, {j: position_ik.MAX_STEP for j in robot.joint_names}),
        ]
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, robot.tip_frame)
        self.configuration.update(robot.middle())
        self.transform_world_base = self.configuration.get_transform_frame_to_world(
            robot.base_frame, "site"
        ).as_matrix()
        self.rng = np.random.default_rng(seed)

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
        """Iterate from the middle of the ranges, restarting like ``solve_ik``, until done."""
        deadline = time.perf_counter() + BUDGET_MS * 1e-3
        target_world = self.transform_world_base @ case.transform_base_target
        self.task.set_target(mink.SE3.from_matrix(target_world))
        self.configuration.update(self.robot.middle())
        best_q, best_size = self.configuration.q.copy(), math.inf
        iterations = attempt = stalled = 0
        previous = math.inf
        while True:
            position, orientation = self.errors(target_world)
            iterations += 1
            size = math.hypot(position, orientation)
            if size < best_size:
                best_q, best_size = self.configuration.q.copy(), size
            if position <= TOLERANCE and orientation <= TOLERANCE:
                break
            if time.perf_counter() >= deadline:
                break
            stalled = stalled + 1 if size > position_ik.STALL_RATIO * previous else 0
            attempt += 1
            velocity = None
            if (
                stalled < position_ik.STALL_ITERATIONS
                and attempt < position_ik.MAX_ATTEMPT_ITERATIONS
            ):
                previous = size
                try:
                    velocity = mink.solve_ik(
                        self.configuration,
                        [self.task],
                        MINK_DT,
                        MINK_SOLVER,
                        damping=position_ik.LM_BASE,
                        limits=self.limits,
                    )
                except mink.NoSolutionFound:
                    velocity = None  # a failed attempt: restart, as after a stall
            if velocity is None:
                self.configuration.update(self.robot.random(self.rng))
                attempt = stalled = 0
                previous = math.inf
                continue
            self.configuration.integrate_inplace(velocity, MINK_DT)
        return Answer(best_q, iterations)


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
    systems: dict[str, Callable[[Case], Answer]] = {
        QP: qpik_qp(robot.copy(), seed + 1),
        QP_PYTHON: qpik_qp(robot.copy(), seed + 1, kernel="python"),
        CLOSED_FORM: qpik_closed_form(robot.copy(), seed + 3),
        MINK: mink_ik,
    }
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
        if system == QP:
            # Failures whose budget held fewer than STARVED iterations (a fifth of what 5 ms
            # hold on an idle core): the process was descheduled, on a shared machine.
            starved = 100.0 * float(np.mean(~success & (iterations < STARVED)))
            rows.append(
                common.row(
                    SUITE, system, robot_name, f"failed_within_{STARVED}_iterations", starved, "%"
                )
            )
        solved, _ = np.histogram(np.clip(ms[success], *HISTOGRAM_RANGE), TIME_BINS)
        failed, _ = np.histogram(np.clip(ms[~success], *HISTOGRAM_RANGE), TIME_BINS)
        series[f"{robot_name}/{system}"] = {"solved": solved.tolist(), "failed": failed.tolist()}
    rows += untimed_rows(robot, robot_name, cases, seed + 1)
    return rows, series


def collision_free_rows(robot_name: str, count: int, seed: int) -> list[Row]:
    """``solve_ik`` with self-collision and the collision suite's obstacles, same budget.

    Targets are the tip's poses at configurations drawn within the limits and kept
    when every pair is at least ``minimum_distance`` apart (so a collision-free
    answer exists); a success must pass :func:`verify` and keep every pair,
    measured by ``Robot.distances`` without cut-off, at least that far apart.
    """
    robot = load(robot_name)
    obstacles = collision.scene()
    d_min = collision.MINIMUM_DISTANCE
    rng = np.random.default_rng(seed)

    def clearance(q: np.ndarray) -> float:
        return min(pair.distance for pair in robot.distances(q, obstacles))

    cases: list[Case] = []
    while len(cases) < count:
        q = robot.random(rng)
        if clearance(q) >= d_min:
            cases.append(Case(q, robot.fk(q)))
    seconds, successes, statuses = [], [], {"collision": 0, "timeout": 0}
    for index, case in enumerate(cases):
        start = time.perf_counter()
        result = solve_ik(
            robot,
            case.transform_base_target,
            tolerance=TOLERANCE,
            timeout_ms=BUDGET_MS,
            rng=seed + index,
            obstacles=obstacles,
            self_collision=True,
            minimum_distance=d_min,
        )
        seconds.append(time.perf_counter() - start)
        ok = verify(robot, case, Answer(result.q, result.iterations))[0]
        successes.append(ok and clearance(result.q) >= d_min)
        if result.status in statuses:
            statuses[result.status] += 1
    ms = np.array(seconds) * 1e3
    stats = common.summarize(ms)
    return [
        common.row(
            SUITE, COLLISION_FREE, robot_name, "success_rate", 100 * np.mean(successes), "%"
        ),
        common.row(SUITE, COLLISION_FREE, robot_name, "time_mean", stats["mean"], "ms"),
        common.row(SUITE, COLLISION_FREE, robot_name, "time_median", stats["median"], "ms"),
        common.row(SUITE, COLLISION_FREE, robot_name, "time_p90", stats["p90"], "ms"),
        *(
            common.row(SUITE, COLLISION_FREE, robot_name, f"ended_{k}", 100 * v / count, "%")
            for k, v in statuses.items()
        ),
    ]


def untimed_rows(robot: Robot, robot_name: str, cases: Sequence[Case], seed: int) -> list[Row]:
    """``qpik QP`` once more on the same targets, untimed: success within N iterations.

    Each target gets ``UNTIMED_BUDGET_MS``, so every one converges and its iteration
    count says how it would fare with any budget: success within ``N`` iterations is
    the share converged (and verified) within ``N``, whatever the machine's load.
    """
    rng = np.random.default_rng(seed)
    iterations = np.empty(len(cases))
    for k, case in enumerate(cases):
        result = solve_ik(
            robot,
            case.transform_base_target,
            tolerance=TOLERANCE,
            timeout_ms=UNTIMED_BUDGET_MS,
            rng=rng,
        )
        ok, _, _ = verify(robot, case, Answer(result.q, result.iterations))
        iterations[k] = result.iterations if ok else math.inf
    rows = [
        common.row(
            SUITE,
            QP,
            robot_name,
            f"success_within_{budget}_iterations",
            100.0 * float(np.mean(iterations <= budget)),
            "%",
        )
        for budget in ITERATION_BUDGETS
    ]
    solved = iterations[np.isfinite(iterations)]
    rows.append(
        common.row(SUITE, QP, robot_name, "iterations_untimed_mean", float(solved.mean()), "1")
    )
    return rows


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Success rate per system, and the distribution of solve times (successes and failures)."""
    left, right = figure.subplots(1, 2, width_ratios=[1, 2])
    report.grouped_bars(left, [r for r in rows if r["metric"] == "success_rate"])
    left.set_ylabel("success rate [%]")
    left.set_ylim(0, 105)
    left.axhline(100, color="grey", lw=0.5)
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    for name, value in series.get("published_success", {}).items():
        if name in robots:
            i = robots.index(name)
            left.hlines(value, i - 0.45, i + 0.45, color="black", ls=":", lw=1.2)
    left.plot([], [], color="black", ls=":", label="TRAC-IK (published, not measured)")
    left.legend(fontsize=7, loc="lower left")
    left.set_title(f"success (tolerance {TOLERANCE:g}, {BUDGET_MS:g} ms budget)", fontsize=9)
    for name, counts in series.items():
        if name in ("time_bins_ms", "published_success"):
            continue
        total = np.add(counts["solved"], counts["failed"])
        right.stairs(total, TIME_BINS, label=name)
    right.set_xscale("log")
    right.set_xlabel("time per target [ms]")
    right.set_ylabel("targets")
    right.axvline(BUDGET_MS, color="grey", ls="--", lw=0.8)
    right.legend(fontsize=7)
    right.set_title("time per target (all targets)", fontsize=9)


def run(
    robots: Sequence[str],
    quick: bool,
    out: Path,
    seed: int = 6,
    targets_per_robot: int | None = None,
) -> list[Row]:
    """Measure every system on every robot; write ``ik.json``, ``ik.png`` and the report.

    ``targets_per_robot`` overrides the count of targets (``TARGETS``, or ``QUICK_TARGETS``).
    """
    count = targets_per_robot or (QUICK_TARGETS if quick else TARGETS)
    warmup = QUICK_WARMUP if quick else WARMUP
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for offset, name in enumerate(robots):
        robot_rows, robot_series = measure(name, count, warmup, seed + 100 * offset)
        rows += robot_rows
        series.update(robot_series)
        collision_count = QUICK_COLLISION_TARGETS if quick else COLLISION_TARGETS
        rows += collision_free_rows(name, collision_count, seed + 100 * offset + 7)
    rows += common.ratio_rows(rows, QP, ["time_mean", "time_median"])
    notes = [
        "Success is checked by Pinocchio FK of each returned q (both errors <= "
        f"{TOLERANCE:g}, q within limits), the same test for every system.",
        f"mink: solve_ik({MINK_SOLVER}) + integrate_inplace, posed as qpik QP poses it: "
        f"lm_damping={position_ik.LM_SCALE:g}, damping={position_ik.LM_BASE:g}, "
        f"ConfigurationLimit(gain=1), VelocityLimit({position_ik.MAX_STEP:g} rad per "
        "iteration), the same restart rule, inside the same budget.",
    ]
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
            "collision_free_targets_per_robot": (
                QUICK_COLLISION_TARGETS if quick else COLLISION_TARGETS
            ),
            "warmup_targets": warmup,
            "tolerance": TOLERANCE,
            "budget_ms": BUDGET_MS,
            "seed": "middle of the joint ranges",
            "rng_seed": seed,
            "ratio_reference": QP,
        },
        published=published,
        published_source=PUBLISHED_SOURCE,
        notes=notes,
    )
    series["time_bins_ms"] = TIME_BINS.tolist()
    series["published_success"] = {
        r["robot"]: r["value"]
        for r in published
        if r["system"] == "TRAC-IK" and r["metric"] == "success_rate"
    }
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m bench.ik [--robots a,b] [--quick] [--targets N] [--out DIR]``."""
    from .__main__ import DEFAULT_OUT, parse_robots

    parser = argparse.ArgumentParser(prog="python -m bench.ik", description=__doc__.split("\n")[0])
    parser.add_argument("--robots", help="comma-separated (default: the bench's robots)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: the CI smoke test")
    parser.add_argument("--targets", type=int, help=f"targets per robot (default {TARGETS:,})")
    parser.add_argument("--seed", type=int, default=6, help="seed of the targets and restarts")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default: {DEFAULT_OUT}")
    args = parser.parse_args(argv)
    if args.targets is not None and args.targets < 1:
        parser.error("--targets: at least 1")
    try:
        robots = parse_robots(args.robots)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    run(robots, args.quick, args.out, seed=args.seed, targets_per_robot=args.targets)
    print(f"report: {report.write_report(args.out)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
