"""One differential-IK step, timed: qpik on each backend, the closed form, mink and pink.

The problem, identical for every system: a frame task on the tip (position and
orientation costs 1), a posture task toward the middle of the joint ranges
(cost 1e-2), position limits (gain 0.95) and velocity limits (the URDF's), Tikhonov
damping 1e-6, ``dt = 10 ms``. The cases are the ticks of a control loop, in
order: a smooth joint trajectory ``q(t)`` inside the limits (each joint a
sinusoid over a third of its range, 0.1 to 0.4 Hz), the target at each tick the
tip's pose ``LEAD`` ahead on it, so that the tip must catch up and some velocity
limits are active. Every system gets the same ticks in the same order, which
is what a warm start may use. A step is everything a control loop does per
tick: set the new target, update the kinematics at ``q``, build and solve the
QP, return the velocity.

Systems:

* ``qpik <solver>``: :class:`qpik.solvers.DiffIK` ``.step`` with ``compare=False``
  (the planner's path), for the direct backends and two through qpsolvers;
* ``qpik daqp + pinv``: the same with the pseudo-inverse comparison (the service's path),
  its reports left unread (they are computed when first read);
* ``qpik daqp + pinv + reports``: the same, every report of the result and of the
  comparison read, as the service does before it encodes the reply;
* ``qpik daqp strict``: strict priorities, the posture task a second level (a
  cascade of two QPs; another problem, so timed but not held to the others);
* ``qpik daqp, mujoco backend``: the same step on the MuJoCo kinematics backend;
* ``closed form``: the damped least squares of the same weighted tasks
  (:func:`qpik.solvers.closed_form.step_checked`), which ignores the limits;
* ``mink <solver>``: ``mink.solve_ik`` on the MuJoCo model compiled from the same
  URDF (``qpik.robots.mujoco_model``), tip as a site;
* ``pink <solver>``: ``pink.solve_ik`` on the same Pinocchio model (its own ``Data``).

Agreement is checked, not assumed, twice. On the timed ticks every answer is
compared with ``qpik daqp``'s: qpik's frame error is ``[p_t - p; log3(R_t R^T)]``
in base axes, mink's and pink's the SE(3) logarithm in the tip frame, equal to
first order only, so there they differ by second-order terms of the error (the
``velocity_difference`` rows say how much). Then, untimed, on ``AGREEMENT_CASES``
targets a hair away (``|u_i| <= 1e-4 rad`` and ``1e-5 rad``), where the two
errors coincide to first order, every system must match ``qpik daqp`` to
``AGREE`` at the first offset (``agrees`` rows); for mink and pink the gap falls
about tenfold at the second, the signature of a second-order difference in the
formulation rather than of a different answer.

The headline ratios divide each time by the fastest configuration of each of
:data:`PEERS` on the same robot in the same run (``<time>_ratio_to_fastest
<peer>`` rows), whichever solver that is; the ratios to the fixed
:data:`RATIO_REFERENCES` stay as secondary rows.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pink
import pinocchio as pin
from matplotlib.figure import Figure
from qpik.robots import PinocchioRobot, Robot, load, mujoco_model
from qpik.solvers import DiffIK, FrameTask, PostureTask, StepResult, closed_form
from qpik.solvers.kinematics import Kinematics

from . import common, report
from .common import Row

logger = logging.getLogger(__name__)

SUITE = "step"

#: Timed cases per robot, and untimed warm-up rounds before them.
CASES = 3000
QUICK_CASES = 100
WARMUP = 200
QUICK_WARMUP = 20
#: Rounds of the "alone" timing, each system over the whole trajectory per round.
ALONE_ROUNDS = 3

DT = 0.01  # [s]
DAMPING = 1e-6  # the QP's lambda: 1/2 lambda ||dq||^2 (mink's and pink's ``damping``)
POSTURE_COST = 1e-2
CONFIGURATION_GAIN = 0.95
LEAD = 0.02  # [s]: the target is the pose of the trajectory this far ahead
AMPLITUDE = 1 / 6  # of each joint range, around a centre inside the limits
FREQUENCIES = (0.1, 0.4)  # [Hz]
AGREEMENT_CASES = 50
AGREEMENT_OFFSETS = (1e-4, 1e-5)  # [rad]

#: Label of the mink run with ProxQP at qpik's tolerance (see QPSOLVERS_OPTIONS).
TIGHT = "tight"

QPIK_SOLVERS = ("daqp", "proxqp", "osqp", "qpsolvers:daqp", "qpsolvers:quadprog")
QUICK_QPIK_SOLVERS = ("daqp", "proxqp", "osqp")
MINK_SOLVERS = ("daqp", "proxqp", f"proxqp {TIGHT}")
PINK_SOLVERS = ("daqp", "proxqp")

REFERENCE = "qpik daqp"
#: The strict-priority cascade answers another problem (posture strictly second):
#: timed, but not held to the weighted answer.
STRICT = "qpik daqp strict"
#: The plain step and the fully reported one on the Python kernel, the compiled one's reference.
PYTHON_KERNEL = "qpik daqp (Python kernel)"
PYTHON_KERNEL_REPORTS = "qpik daqp + pinv + reports (Python kernel)"
#: The libraries compared with. The headline ratios divide by each one's fastest
#: configuration in the same run, found from the rows: dividing by a slow solver of a
#: peer would flatter qpik.
PEERS = ("mink", "pink")
#: Fixed references, secondary rows beside the headline: mink with DAQP, and with
#: ProxQP at qpsolvers' defaults (what mink's users get without choosing a solver).
RATIO_REFERENCES = ("mink daqp", "mink proxqp")
#: The times that ratios are given for.
TIMES = ("step_time_median", "step_time_p90", "step_time_alone_median")
#: The project's goal: the plain step (``qpik daqp``, alone) at least this many times
#: faster than mink's fastest configuration, on the Panda and the UR5.
GOAL_SPEEDUP = 10.0

#: Largest relative velocity difference to ``qpik daqp`` on the agreement cases at
#: the first offset (max over joints, relative to ``qpik daqp``'s largest speed).
AGREE = 1e-2

#: mink and pink run at qpsolvers' defaults (what their users get), and mink once
#: more with ProxQP at qpik's tolerance: qpsolvers' ProxQP default (eps_abs 1e-5)
#: stops far from the optimum of this problem, whose Hessian has eigenvalues down to 1e-4.
QPSOLVERS_OPTIONS: dict[str, dict[str, Any]] = {
    TIGHT: {"eps_abs": 1e-12, "eps_rel": 0.0},
}


@dataclass(frozen=True)
class Case:
    """One step: where the robot is and where its tip should go (base frame)."""

    q: np.ndarray
    transform_base_target: np.ndarray
    posture_target: np.ndarray


def trajectory(robot: Robot, count: int, seed: int) -> list[Case]:
    """Return ``count`` consecutive ticks of a smooth trajectory and its leading target."""
    rng = np.random.default_rng(seed)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    upper = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    amplitude = AMPLITUDE * (upper - lower)
    centre = rng.uniform(lower + amplitude, upper - amplitude)
    frequency = rng.uniform(*FREQUENCIES, robot.dof)
    phase = rng.uniform(0.0, 2 * np.pi, robot.dof)

    def at(t: float) -> np.ndarray:
        return centre + amplitude * np.sin(2 * np.pi * frequency * t + phase)

    middle = robot.middle()
    return [Case(at(k * DT), robot.fk(at(k * DT + LEAD)), middle) for k in range(count)]


def near_cases(robot: Robot, count: int, offset: float, seed: int) -> list[Case]:
    """Targets a hair away from random configurations: every formulation agrees there.

    The posture target is the configuration itself, so no limit is active and the
    closed form (which ignores limits) has the same answer too.
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        q = robot.random(rng)
        u = rng.uniform(-offset, offset, robot.dof)
        out.append(Case(q, robot.fk(np.clip(q + u, robot.lower, robot.upper)), q))
    return out


# -- systems ---------------------------------------------------------------------------------


def qpik_step(
    robot: Robot,
    solver: str,
    compare: bool,
    mode: str = "weighted",
    reports: bool = False,
    kernel: str | None = None,
) -> Callable[[Case], np.ndarray]:
    """``DiffIK.step`` with the suite's tasks, limits and damping.

    In ``strict`` mode the posture task is the second priority level (a cascade
    of two QPs) instead of a weighted term: another problem, timed for its cost.
    With ``reports`` every report is read after the step (:func:`read_reports`).
    ``kernel`` as ``DiffIK`` takes it (None: the compiled kernel where it runs).
    """
    ik = DiffIK(
        robot,
        solver,
        damping=DAMPING,
        compare=compare,
        mode=mode,  # type: ignore[arg-type]
        kernel=kernel,
    )
    frame = FrameTask(robot.tip_frame, np.eye(4), position_cost=1.0, orientation_cost=1.0)
    posture = PostureTask(robot.middle(), cost=POSTURE_COST, priority=1 if mode == "strict" else 0)
    tasks = [frame, posture]

    def step(case: Case) -> np.ndarray:
        frame.set_target(case.transform_base_target)
        posture.set_target(case.posture_target)
        result = ik.step(case.q, tasks, DT)
        if reports:
            read_reports(result)
        return result.velocity

    return step


def read_reports(result: StepResult) -> None:
    """Read every report a step computes on first access (what the service sends)."""
    _ = (result.tasks, result.active_limits, result.singularity, result.levels)
    comparison = result.comparison
    if comparison is not None:
        pinv = comparison.pinv
        _ = (pinv.task_errors, pinv.limit_violations, pinv.residuals)
        _ = (
            comparison.qp_task_errors,
            comparison.qp_limit_violations,
            comparison.active_constraints,
        )


def closed_form_step(robot: Robot) -> Callable[[Case], np.ndarray]:
    """The damped least squares of the same weighted tasks (no limits)."""
    frame = FrameTask(robot.tip_frame, np.eye(4), position_cost=1.0, orientation_cost=1.0)
    posture = PostureTask(robot.middle(), cost=POSTURE_COST)
    damping = math.sqrt(DAMPING)

    def step(case: Case) -> np.ndarray:
        frame.set_target(case.transform_base_target)
        posture.set_target(case.posture_target)
        kinematics = Kinematics(robot, case.q)
        A_f, b_f = frame.compute_qp_residual(*frame.compute_error_and_jacobian(kinematics))
        A_p, b_p = posture.compute_qp_residual(*posture.compute_error_and_jacobian(kinematics))
        dq = closed_form.step_checked(
            np.vstack([A_f, A_p]), np.concatenate([b_f, b_p]), damping=damping
        )
        return dq / DT

    return step


class MinkStep:
    """``mink.solve_ik`` on the robot's MuJoCo model: the same tasks, limits and damping.

    Args:
        robot: The robot whose chain the model holds.
        solver: A qpsolvers name, optionally followed by a :data:`QPSOLVERS_OPTIONS` label.
        model: The MuJoCo model (default: ``qpik.robots.mujoco_model(robot)``).
        limits: mink limits added to the position and velocity limits.
    """

    def __init__(
        self,
        robot: Robot,
        solver: str,
        model: mujoco.MjModel | None = None,
        limits: Sequence[mink.Limit] = (),
    ) -> None:
        self.solver, _, variant = solver.partition(" ")
        self.options = QPSOLVERS_OPTIONS.get(variant, {})
        if model is None:
            model = mujoco_model(robot)
        self.configuration = mink.Configuration(model)
        self.frame = mink.FrameTask(
            robot.tip_frame, "site", position_cost=1.0, orientation_cost=1.0
        )
        self.posture = mink.PostureTask(model, cost=POSTURE_COST)
        self.posture.set_target(robot.middle())
        self.limits = [
            mink.ConfigurationLimit(model, gain=CONFIGURATION_GAIN),
            mink.VelocityLimit(
                model, dict(zip(robot.joint_names, robot.velocity_limit, strict=True))
            ),
            *limits,
        ]
        self.configuration.update(robot.middle())
        self.transform_world_base = self.configuration.get_transform_frame_to_world(
            robot.base_frame, "site"
        ).as_matrix()

    def __call__(self, case: Case) -> np.ndarray:
        self.configuration.update(case.q)
        target = self.transform_world_base @ case.transform_base_target
        self.frame.set_target(mink.SE3.from_matrix(target))
        self.posture.set_target(case.posture_target)
        return mink.solve_ik(
            self.configuration,
            [self.frame, self.posture],
            DT,
            self.solver,
            damping=DAMPING,
            limits=self.limits,
            **self.options,
        )


class PinkStep:
    """``pink.solve_ik`` on the same Pinocchio model, with its own ``Data``."""

    def __init__(self, robot: PinocchioRobot, solver: str) -> None:
        self.solver = solver
        model = robot.model
        self.configuration = pink.Configuration(model, model.createData(), robot.middle())
        self.frame = pink.tasks.FrameTask(robot.tip_frame, position_cost=1.0, orientation_cost=1.0)
        self.posture = pink.tasks.PostureTask(cost=POSTURE_COST)
        self.posture.set_target(robot.middle())
        self.limits = [
            pink.limits.ConfigurationLimit(model, config_limit_gain=CONFIGURATION_GAIN),
            pink.limits.VelocityLimit(model),
        ]
        self.transform_world_base = robot.transform_world_base

    def __call__(self, case: Case) -> np.ndarray:
        self.configuration.update(case.q)
        target = self.transform_world_base @ case.transform_base_target
        self.frame.set_target(pin.SE3(target[:3, :3], target[:3, 3]))
        self.posture.set_target(case.posture_target)
        return pink.solve_ik(
            self.configuration,
            [self.frame, self.posture],
            DT,
            self.solver,
            damping=DAMPING,
            limits=self.limits,
            safety_break=False,
        )


def systems(robot: Robot, quick: bool) -> dict[str, Callable[[Case], np.ndarray]]:
    """Every system of the suite for one robot."""
    found: dict[str, Callable[[Case], np.ndarray]] = {}
    for solver in QUICK_QPIK_SOLVERS if quick else QPIK_SOLVERS:
        found[f"qpik {solver}"] = qpik_step(robot.copy(), solver, compare=False)
    found[PYTHON_KERNEL] = qpik_step(robot.copy(), "daqp", compare=False, kernel="python")
    found["qpik daqp + pinv"] = qpik_step(robot.copy(), "daqp", compare=True)
    found["qpik daqp + pinv + reports"] = qpik_step(
        robot.copy(), "daqp", compare=True, reports=True
    )
    found[PYTHON_KERNEL_REPORTS] = qpik_step(
        robot.copy(), "daqp", compare=True, reports=True, kernel="python"
    )
    found[STRICT] = qpik_step(robot.copy(), "daqp", compare=False, mode="strict")
    found["qpik daqp, mujoco backend"] = qpik_step(
        load(robot.name, backend="mujoco"), "daqp", compare=False
    )
    found["closed form"] = closed_form_step(robot.copy())
    for solver in MINK_SOLVERS:
        found[f"mink {solver}"] = MinkStep(robot, solver)
    if isinstance(robot, PinocchioRobot):
        for solver in PINK_SOLVERS:
            found[f"pink {solver}"] = PinkStep(robot, solver)
    return found


# -- the suite -------------------------------------------------------------------------------


def gaps(velocities: dict[str, list[np.ndarray]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per system, ``max_j |v_j - v_j(qpik daqp)|`` per case, absolute and relative."""
    reference = np.array(velocities[REFERENCE])
    scale = np.maximum(np.max(np.abs(reference), axis=1), 1e-12)
    out = {}
    for system, answers in velocities.items():
        if system != REFERENCE:
            gap = np.max(np.abs(np.array(answers) - reference), axis=1)
            out[system] = (gap, gap / scale)
    return out


def agreement_rows(
    robot: str,
    timed: dict[str, list[np.ndarray]],
    near: Sequence[dict[str, list[np.ndarray]]],
    limited: np.ndarray,
) -> list[Row]:
    """The gap to ``qpik daqp`` on the timed ticks, and agreement on the near cases.

    The closed form ignores the limits, so on the timed ticks it is compared only
    where no velocity of ``qpik daqp`` is at its limit.
    """
    rows = []
    for system, (gap, _) in gaps(timed).items():
        if system == STRICT:
            continue
        if system == "closed form":
            gap = gap[~limited] if (~limited).any() else np.array([math.nan])
        rows += common.summary_rows(
            SUITE, system, robot, "velocity_difference", gap, "rad/s", ("median", "max")
        )
    for index, (offset, answers) in enumerate(zip(AGREEMENT_OFFSETS, near, strict=True)):
        for system, (_, relative) in gaps(answers).items():
            if system == STRICT:
                continue
            worst = float(np.max(relative))
            metric = f"relative_difference_max_at_{offset:g}_rad"
            rows.append(common.row(SUITE, system, robot, metric, worst, "1"))
            if index == 0:
                if not worst <= AGREE:
                    logger.warning("%s on %s: relative gap %.3g > %g", system, robot, worst, AGREE)
                rows.append(
                    common.row(SUITE, system, robot, "agrees", float(worst <= AGREE), "bool")
                )
    return rows


def measure(name: str, count: int, warmup: int, quick: bool, seed: int) -> tuple[list[Row], dict]:
    """Time every system on the same cases of one robot; return rows and plot series."""
    robot = load(name)
    found = systems(robot, quick)
    ticks = trajectory(robot, count + warmup, seed)
    for case in ticks[:warmup]:  # warm-up on the first ticks, then time the rest in order
        for system in found.values():
            system(case)
    timed = common.interleave(ticks[warmup:], found, desc=f"step {name}")
    alone = common.alone(ticks[warmup:], found, ALONE_ROUNDS)
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for system, (seconds, _) in timed.items():
        us = seconds * 1e6
        rows += common.summary_rows(SUITE, system, name, "step_time", us, "us", ("median", "p90"))
        rows.append(common.row(SUITE, system, name, "step_time_min", float(np.min(us)), "us"))
        rows += common.summary_rows(
            SUITE, system, name, "step_time_alone", alone[system] * 1e6, "us", ("median", "p90")
        )
        series[f"{name}/{system}"] = np.percentile(us, np.arange(0, 101, 2)).round(3).tolist()
    velocities = {system: answers for system, (_, answers) in timed.items()}
    reference = np.array(velocities[REFERENCE])
    limited = np.any(np.abs(reference) >= robot.velocity_limit * (1 - 1e-6), axis=1)
    rows.append(
        common.row(
            SUITE, REFERENCE, name, "ticks_at_a_velocity_limit", 100 * float(limited.mean()), "%"
        )
    )
    near = []
    for k, offset in enumerate(AGREEMENT_OFFSETS):
        targets = near_cases(robot, AGREEMENT_CASES, offset, seed + 1 + k)
        near.append({system: [solve(case) for case in targets] for system, solve in found.items()})
    rows += agreement_rows(name, velocities, near, limited)
    return rows, series


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Median step time per system and robot, and the ratio to mink's fastest configuration."""
    left, right = figure.subplots(1, 2, width_ratios=[3, 2])
    report.grouped_bars(left, [r for r in rows if r["metric"] == "step_time_median"], log=True)
    left.set_ylabel("median step time [us]")
    left.set_title("one step (frame + posture, position and velocity limits)", fontsize=9)
    left.legend(fontsize=6, ncol=2)
    metric = f"step_time_alone_median_ratio_to_fastest {PEERS[0]}"
    report.grouped_bars(right, [r for r in rows if r["metric"] == metric], log=True)
    right.axhline(1.0, color="grey", lw=0.8)
    right.axhline(
        1 / GOAL_SPEEDUP,
        color="black",
        ls=":",
        lw=1.0,
        label=f"goal: {GOAL_SPEEDUP:g}x faster than {PEERS[0]}'s fastest",
    )
    right.set_ylabel(f"median time alone / fastest {PEERS[0]}")
    right.legend(fontsize=6)
    right.set_title(f"ratio to {PEERS[0]}'s fastest configuration (same run)", fontsize=9)


def ratio_rows(rows: Sequence[Row]) -> list[Row]:
    """Every ratio of the suite's :data:`TIMES`, from the rows of one run.

    First the headline, to each of :data:`PEERS`' fastest configuration
    (``<time>_ratio_to_fastest <peer>``), then to the fixed :data:`RATIO_REFERENCES`.
    :mod:`bench.summary` derives the same rows from a results file that lacks them.
    """
    out: list[Row] = []
    for peer in PEERS:
        out += common.ratio_to_fastest_rows(rows, peer, TIMES)
    for reference in RATIO_REFERENCES:
        out += common.ratio_rows(rows, reference, TIMES)
    return out


def fastest_note(rows: Sequence[Row]) -> str:
    """Name, per robot, each peer's fastest configuration that the headline ratio divides by."""
    metric = "step_time_alone_median"
    fastest = [
        f"{robot} {row['system']}"
        for peer in PEERS
        for (robot, _), row in common.fastest_rows(rows, peer, [metric]).items()
    ]
    return (
        "<time>_ratio_to_fastest <peer> divides by the peer's fastest configuration in this "
        f"run, per robot and time (for {metric}: {', '.join(fastest)}); the ratios to "
        f"{' and '.join(RATIO_REFERENCES)} are secondary rows."
    )


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 4) -> list[Row]:
    """Measure every system on every robot; write ``step.json``, ``step.png`` and the report."""
    count = QUICK_CASES if quick else CASES
    warmup = QUICK_WARMUP if quick else WARMUP
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for offset, name in enumerate(robots):
        robot_rows, robot_series = measure(name, count, warmup, quick, seed + 100 * offset)
        rows += robot_rows
        series.update(robot_series)
    rows += ratio_rows(rows)
    notes = [
        "A step includes setting the new targets, the kinematics at q, building and "
        "solving the QP; qpik daqp + pinv also computes the pseudo-inverse comparison "
        "(its reports are computed when read: + reports reads them all, as the service does).",
        "step_time: all systems interleaved tick by tick (they share the caches); "
        "step_time_alone: each system alone over the whole trajectory, as a control loop "
        "that calls only its solver, three rounds, median per tick.",
        "velocity_difference: max_j |v_j - v_j(qpik daqp)| per tick; mink and pink "
        "use the SE(3) log error in the tip frame, qpik [p_t - p; log3(R_t R^T)] in the base, "
        "equal to first order, so they differ by second-order terms of the error.",
        "closed form: damped least squares of the same weighted tasks without limits, "
        "compared on the cases where no velocity limit is active.",
        fastest_note(rows),
    ]
    meta = common.meta(
        SUITE,
        {
            "robots": list(robots),
            "quick": quick,
            "cases_per_robot": count,
            "warmup_rounds": warmup,
            "dt_s": DT,
            "damping": DAMPING,
            "posture_cost": POSTURE_COST,
            "configuration_gain": CONFIGURATION_GAIN,
            "trajectory": f"sinusoids, amplitude {AMPLITUDE:.3g} of each range, "
            f"{FREQUENCIES[0]:g}-{FREQUENCIES[1]:g} Hz",
            "target_lead_s": LEAD,
            "agreement_cases": AGREEMENT_CASES,
            "agreement_offsets_rad": list(AGREEMENT_OFFSETS),
            "agreement_tolerance": AGREE,
            "qpsolvers_options": QPSOLVERS_OPTIONS,
            "rng_seed": seed,
            "ratio_to_fastest_of": list(PEERS),
            "ratio_references": list(RATIO_REFERENCES),
        },
        notes=notes,
    )
    series["percentiles"] = list(range(0, 101, 2))
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
