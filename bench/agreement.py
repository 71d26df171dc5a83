"""The QP step against the pseudo-inverse: how far apart, which limits the latter breaks, where.

Two sets of configurations per robot, one frame task each (the tip to a target
pose, unit costs, gain 1), ``dt`` = 10 ms, qpik's default limits (joint
positions with gain 0.95, joint velocities) and default damping ``lambda``:

* **random**: ``q`` uniform within the limits, the target the tip's pose moved
  by a random translation of log-uniform length (0.1 mm to 5 cm) and a random
  rotation of log-uniform angle (1e-4 to 0.2 rad), so that the limits bind on
  some steps and not on others;
* **singular**: configurations found by minimising ``sigma_min(J)`` within the
  limits, then approached along random joint-space lines,
  ``q(t) = q_s + t d`` for ``t`` from 1e-6 to 1, with a fixed task velocity
  (0.1 m/s and 0.1 rad/s along a random direction), so that the manipulability
  ``w = prod sigma_i`` goes to zero.

On the robot of the collision suite (:mod:`bench.collision`), a third set:

* **collision**: that suite's sweep through its obstacles, qpik with the
  :class:`~qpik.solvers.CollisionLimit` following it from the start (frame and
  posture tasks, the suite's limits and damping); at each tick, whether the QP's
  step and the pseudo-inverse's (from the same ``q``) leave two bodies
  overlapping at ``q + dq`` (``StepResult.collision``,
  ``comparison.pinv.collision``).

Three answers at each: the QP (:class:`qpik.solvers.DiffIK`), the
pseudo-inverse qpik sets beside it (:attr:`StepResult.comparison`: the damped
``J^T (J J^T + lambda I)^-1 e``, same damping, no limits), and the undamped
pseudo-inverse ``numpy.linalg.pinv(J) e``. Before anything is counted, the
comparison's answer is checked against numpy's damped solve, and the QP's
against it where no limit is active (they must then coincide).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from matplotlib.figure import Figure
from qpik.robots import Robot, analyze, load
from qpik.solvers import DiffIK, FrameTask
from qpik.solvers.comparison import limit_violations
from scipy.optimize import minimize

from . import collision, common, report
from .common import Row

SUITE = "agreement"

DT = 0.01  # [s]
RANDOM_SAMPLES, QUICK_RANDOM_SAMPLES = 3000, 60
SINGULAR_PATHS, QUICK_SINGULAR_PATHS = 12, 2
PATH_POINTS, QUICK_PATH_POINTS = 40, 12
#: Random step sizes: log-uniform between these [m] and [rad].
TRANSLATION = (1e-4, 5e-2)
ROTATION = (1e-4, 2e-1)
#: Task velocity on the singular paths [m/s] and [rad/s].
SINGULAR_SPEED = 0.1
#: Path parameter range of the singular approach (joint-space distance [rad]).
PATH_T = (1e-6, 1.0)
#: The damped pseudo-inverse must match numpy's to this [rad] (relative to ||dq||).
AGREEMENT_RTOL = 1e-7
#: Manipulability bins of the singular rows.
BINS = ((0.0, 1e-6), (1e-6, 1e-4), (1e-4, 1e-2), (1e-2, math.inf))

QP = "qpik QP"
PINV = "pinv (damped, as compared)"
PINV_UNDAMPED = "pinv (undamped, numpy)"


class Sample:
    """The three answers at one configuration, and what they break."""

    __slots__ = (
        "manipulability",
        "pinv_position",
        "pinv_undamped_velocity",
        "pinv_velocity",
        "pinv_velocity_limit",
        "qp_active",
        "qp_velocity",
        "qp_violations",
        "sigma_min",
        "undamped_position",
        "undamped_velocity_limit",
        "velocity_difference",
    )

    def __init__(self, robot: Robot, ik: DiffIK, q: np.ndarray, target: np.ndarray) -> None:
        result = ik.step(q, [FrameTask(robot.tip_frame, target)], DT, compare=True)
        comparison = result.comparison
        assert comparison is not None  # asked for
        A, b = result.evaluated[0].residual()
        check_damped(A, b, result.damping, comparison.pinv.dq)
        undamped = np.linalg.pinv(A) @ b
        analysis = analyze(robot.jacobian(q))
        self.manipulability = analysis.manipulability
        self.sigma_min = analysis.sigma_min
        self.qp_velocity = float(np.linalg.norm(result.velocity))
        self.pinv_velocity = float(np.linalg.norm(comparison.pinv.velocity))
        self.pinv_undamped_velocity = float(np.linalg.norm(undamped / DT))
        self.velocity_difference = comparison.velocity_difference
        self.qp_active = bool(result.active_limits)
        if not self.qp_active:
            check_same(result.dq, comparison.pinv.dq)
        self.qp_violations = len(comparison.qp_limit_violations)
        self.pinv_position, self.pinv_velocity_limit = excess(comparison.pinv.limit_violations)
        self.undamped_position, self.undamped_velocity_limit = excess(
            limit_violations(robot, q + undamped, undamped / DT)
        )


def excess(violations: Sequence[Any]) -> tuple[float, float]:
    """Return the largest position [rad] and velocity [rad/s] excess over the limits (0: none)."""
    position = max((v.amount for v in violations if v.limit == "position"), default=0.0)
    velocity = max((v.amount for v in violations if v.limit == "velocity"), default=0.0)
    return position, velocity


def check_damped(A: np.ndarray, b: np.ndarray, damping: float, dq: np.ndarray) -> None:
    """Raise unless ``dq = A^T (A A^T + lambda I)^-1 b`` (numpy's solve, not qpik's SVD)."""
    expected = A.T @ np.linalg.solve(A @ A.T + damping * np.eye(A.shape[0]), b)
    gap = float(np.linalg.norm(dq - expected))
    if gap > AGREEMENT_RTOL * max(1.0, float(np.linalg.norm(expected))):
        raise RuntimeError(f"qpik's damped pseudo-inverse differs from numpy's by {gap:g}")


def check_same(dq_qp: np.ndarray, dq_pinv: np.ndarray) -> None:
    """Raise unless the QP, with no active limit, equals the damped pseudo-inverse."""
    gap = float(np.linalg.norm(dq_qp - dq_pinv))
    if gap > 1e-5 * max(1e-3, float(np.linalg.norm(dq_pinv))):
        raise RuntimeError(f"QP without active limits differs from the pseudo-inverse by {gap:g}")


# -- configurations --------------------------------------------------------------------------


def displaced(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Return ``pose`` moved by a random translation and rotation of log-uniform size."""
    target = pose.copy()
    direction = rng.normal(size=3)
    axis = rng.normal(size=3)
    length = math.exp(rng.uniform(math.log(TRANSLATION[0]), math.log(TRANSLATION[1])))
    angle = math.exp(rng.uniform(math.log(ROTATION[0]), math.log(ROTATION[1])))
    target[:3, 3] += length * direction / np.linalg.norm(direction)
    target[:3, :3] = pin.exp3(angle * axis / np.linalg.norm(axis)) @ pose[:3, :3]
    return target


def singular_configuration(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    """Return ``q`` within the limits where ``J`` is (numerically) rank deficient.

    Minimises ``lambda_min(J J^T) = sigma_min^2`` (smooth where ``sigma_min``'s
    square root is not) by L-BFGS-B from a random start, within the limits.
    """
    lower, upper = robot.lower, robot.upper

    def objective(q: np.ndarray) -> float:
        J = robot.jacobian(q)
        return float(np.linalg.eigvalsh(J @ J.T)[0])

    best = None
    for _ in range(3):
        start = robot.random(rng)
        found = minimize(
            objective,
            start,
            method="L-BFGS-B",
            bounds=list(zip(lower, upper, strict=True)),
            options={"maxiter": 300, "ftol": 1e-30, "gtol": 1e-14},
        )
        if best is None or found.fun < best.fun:
            best = found
    assert best is not None
    return np.clip(best.x, lower, upper)


def singular_path(
    robot: Robot, q_s: np.ndarray, points: int, rng: np.random.Generator
) -> list[np.ndarray]:
    """Return ``q_s + t d`` for log-spaced ``t`` (nearest first), clipped to the limits."""
    d = rng.normal(size=robot.dof)
    d /= np.linalg.norm(d)
    # Point away from any limit that q_s sits on, so the path stays inside.
    d = np.where(q_s <= robot.lower + 1e-9, np.abs(d), d)
    d = np.where(q_s >= robot.upper - 1e-9, -np.abs(d), d)
    return [
        np.clip(q_s + t * d, robot.lower, robot.upper)
        for t in np.logspace(math.log10(PATH_T[0]), math.log10(PATH_T[1]), points)
    ]


def twist_target(robot: Robot, q: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Return the tip's pose moved by ``direction * SINGULAR_SPEED * DT`` (linear, angular)."""
    pose = robot.fk(q)
    step = direction * SINGULAR_SPEED * DT
    target = pose.copy()
    target[:3, 3] += step[:3]
    target[:3, :3] = pin.exp3(step[3:]) @ pose[:3, :3]
    return target


# -- the suite -------------------------------------------------------------------------------


def measure(
    name: str, random_count: int, paths: int, points: int, seed: int, sweep_ticks: int
) -> tuple[list[Row], dict[str, Any]]:
    """Sample one robot; return its rows and the series behind the plot."""
    robot = load(name)
    ik = DiffIK(robot)
    rng = np.random.default_rng(seed)
    random_samples = []
    for _ in common.progress(range(random_count), desc=f"agreement {name} random"):
        q = robot.random(rng)
        random_samples.append(Sample(robot, ik, q, displaced(robot.fk(q), rng)))
    singular_samples = []
    for _ in common.progress(range(paths), desc=f"agreement {name} singular"):
        q_s = singular_configuration(robot, rng)
        direction = rng.normal(size=6)
        direction /= np.linalg.norm(direction)
        for q in singular_path(robot, q_s, points, rng):
            singular_samples.append(Sample(robot, ik, q, twist_target(robot, q, direction)))
    rows = random_rows(name, random_samples) + singular_rows(name, singular_samples)
    if name == collision.ROBOT:
        rows += collision_rows(name, sweep_ticks)
    series = {
        "velocity_difference": _rounded(s.velocity_difference for s in random_samples),
        "singular": {
            "manipulability": _rounded(s.manipulability for s in singular_samples),
            "sigma_min": _rounded(s.sigma_min for s in singular_samples),
            QP: _rounded(s.qp_velocity for s in singular_samples),
            PINV: _rounded(s.pinv_velocity for s in singular_samples),
            PINV_UNDAMPED: _rounded(s.pinv_undamped_velocity for s in singular_samples),
        },
    }
    return rows, series


def random_rows(robot: str, samples: Sequence[Sample]) -> list[Row]:
    """Rows of the random set: velocity gap, how often and how far each answer breaks a limit."""
    rows: list[Row] = []
    gaps = [s.velocity_difference for s in samples]
    rows += common.summary_rows(
        SUITE,
        f"{QP} vs {PINV}",
        robot,
        "velocity_difference",
        gaps,
        "rad/s",
        ("median", "p90", "max"),
    )
    free = [s.velocity_difference for s in samples if not s.qp_active]
    rows.append(
        common.row(
            SUITE,
            f"{QP} vs {PINV}",
            robot,
            "velocity_difference_max_no_active_limit",
            max(free) if free else None,
            "rad/s",
        )
    )
    rows.append(
        common.row(
            SUITE,
            QP,
            robot,
            "limit_active_rate",
            100.0 * np.mean([s.qp_active for s in samples]),
            "%",
        )
    )
    rows.append(
        common.row(
            SUITE,
            QP,
            robot,
            "violation_rate",
            100.0 * np.mean([s.qp_violations > 0 for s in samples]),
            "%",
        )
    )
    for system, position, velocity in (
        (PINV, "pinv_position", "pinv_velocity_limit"),
        (PINV_UNDAMPED, "undamped_position", "undamped_velocity_limit"),
    ):
        p = np.array([getattr(s, position) for s in samples])
        v = np.array([getattr(s, velocity) for s in samples])
        rows += [
            common.row(
                SUITE, system, robot, "violation_rate", 100.0 * np.mean((p > 0) | (v > 0)), "%"
            ),
            common.row(
                SUITE, system, robot, "position_violation_rate", 100.0 * np.mean(p > 0), "%"
            ),
            common.row(
                SUITE, system, robot, "velocity_violation_rate", 100.0 * np.mean(v > 0), "%"
            ),
            common.row(
                SUITE,
                system,
                robot,
                "position_excess_median_when_violated",
                float(np.median(p[p > 0])) if (p > 0).any() else None,
                "rad",
            ),
            common.row(
                SUITE,
                system,
                robot,
                "velocity_excess_median_when_violated",
                float(np.median(v[v > 0])) if (v > 0).any() else None,
                "rad/s",
            ),
        ]
    return rows


def singular_rows(robot: str, samples: Sequence[Sample]) -> list[Row]:
    """Rows of the singular set: the largest joint speed of each answer per manipulability bin."""
    rows: list[Row] = []
    for low, high in BINS:
        chosen = [s for s in samples if low <= s.manipulability < high]
        label = f"velocity_norm_max_w_{_bin(low, high)}"
        for system, attribute in (
            (QP, "qp_velocity"),
            (PINV, "pinv_velocity"),
            (PINV_UNDAMPED, "pinv_undamped_velocity"),
        ):
            values = [getattr(s, attribute) for s in chosen]
            rows.append(
                common.row(SUITE, system, robot, label, max(values) if values else None, "rad/s")
            )
    for system, position, velocity in (
        (PINV, "pinv_position", "pinv_velocity_limit"),
        (PINV_UNDAMPED, "undamped_position", "undamped_velocity_limit"),
    ):
        broken = [(getattr(s, position) > 0) or (getattr(s, velocity) > 0) for s in samples]
        rows.append(
            common.row(
                SUITE, system, robot, "violation_rate_singular", 100.0 * np.mean(broken), "%"
            )
        )
    rows.append(
        common.row(
            SUITE,
            QP,
            robot,
            "violation_rate_singular",
            100.0 * np.mean([s.qp_violations > 0 for s in samples]),
            "%",
        )
    )
    return rows


def collision_rows(name: str, ticks: int) -> list[Row]:
    """Rows of the collision sweep: how often each step would leave two bodies overlapping.

    The QP follows the sweep under its collision limit; at each of its steps the
    pseudo-inverse step from the same ``q`` is checked at ``q + dq_pinv`` by
    the limit's own distances. Steps without a solution are left out.
    """
    robot = load(name)
    limit = collision.collision_limit(robot, collision.scene())
    loop = collision.Loop(collision.qpik_system(robot, limit, compare=True), keep=True)
    for target in common.progress(collision.sweep(robot, ticks), desc=f"agreement {name} sweep"):
        loop(target)
    checks = []
    for result in loop.results:
        if result is None:
            continue
        after, comparison = result.collision, result.comparison
        assert after is not None and comparison is not None  # a collision limit, compared
        pinv = comparison.pinv.collision
        assert pinv is not None
        checks.append((after, pinv))
    rows = []
    for system, index in ((QP, 0), (PINV, 1)):
        found = [check[index] for check in checks]
        overlapping = [bool(c.penetrating) for c in found]
        rows += [
            common.row(
                SUITE, system, name, "collision_rate", 100.0 * float(np.mean(overlapping)), "%"
            ),
            common.row(
                SUITE,
                system,
                name,
                "collision_min_distance",
                min(c.min_distance for c in found),
                "m",
            ),
        ]
    return rows


def _rounded(values: Iterable[float]) -> list[float]:
    """Return the values to 4 significant digits (what a plot shows; keeps the JSON small)."""
    return [float(f"{v:.4g}") for v in values]


def _bin(low: float, high: float) -> str:
    if low == 0.0:
        return f"<{high:g}"
    if math.isinf(high):
        return f">={low:g}"
    return f"{low:g}..{high:g}"


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Velocity gap histogram, limit-violation rates, and joint speed against manipulability."""
    gap_ax, rate_ax, speed_ax = figure.subplots(1, 3)
    values = [v for s in series.values() for v in s["velocity_difference"] if v > 0]
    low = max(min(values, default=1e-12), 1e-12)
    high = max(values, default=1.0)
    bins = np.logspace(math.log10(low), math.log10(high) + 0.1, 50)
    for robot, s in series.items():
        gap_ax.hist(
            np.maximum(s["velocity_difference"], low), bins=bins, histtype="step", label=robot
        )
    gap_ax.set_xscale("log")
    gap_ax.set_xlabel("||v_QP - v_pinv|| [rad/s]")
    gap_ax.set_ylabel("configurations")
    gap_ax.set_title("random: QP vs damped pinv", fontsize=9)
    gap_ax.legend(fontsize=7)
    report.grouped_bars(
        rate_ax,
        [r for r in rows if r["metric"] == "violation_rate" and r["system"] != f"{QP} vs {PINV}"],
    )
    rate_ax.set_ylabel("steps breaking a limit [%]")
    rate_ax.set_title("random: limit violations", fontsize=9)
    rate_ax.legend(fontsize=7)
    markers = {QP: "o", PINV: "^", PINV_UNDAMPED: "x"}
    for k, (robot, s) in enumerate(series.items()):
        singular = s["singular"]
        w = np.maximum(np.asarray(singular["manipulability"]), 1e-18)
        for system, marker in markers.items():
            speed_ax.scatter(
                w,
                singular[system],
                s=9,
                marker=marker,
                color=f"C{k}",
                alpha=0.6,
                linewidths=0.8,
                label=f"{robot}: {system}",
            )
    speed_ax.set_xscale("log")
    speed_ax.set_yscale("log")
    speed_ax.set_xlabel("manipulability w")
    speed_ax.set_ylabel("||v|| [rad/s]")
    speed_ax.set_title(f"near singularities ({SINGULAR_SPEED:g} m/s, rad/s asked)", fontsize=9)
    speed_ax.legend(fontsize=6)


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 6) -> list[Row]:
    """Sample every robot; write ``agreement.json``, ``agreement.png`` and the report."""
    random_count = QUICK_RANDOM_SAMPLES if quick else RANDOM_SAMPLES
    paths = QUICK_SINGULAR_PATHS if quick else SINGULAR_PATHS
    points = QUICK_PATH_POINTS if quick else PATH_POINTS
    rows: list[Row] = []
    series: dict[str, Any] = {}
    sweep_ticks = collision.QUICK_TICKS if quick else collision.TICKS
    for offset, name in enumerate(robots):
        robot_rows, series[name] = measure(
            name, random_count, paths, points, seed + offset, sweep_ticks
        )
        rows += robot_rows
    meta = common.meta(
        SUITE,
        {
            "robots": list(robots),
            "quick": quick,
            "dt_s": DT,
            "random_configurations": random_count,
            "translation_m": list(TRANSLATION),
            "rotation_rad": list(ROTATION),
            "singular_paths": paths,
            "points_per_path": points,
            "singular_task_speed": SINGULAR_SPEED,
            "path_t": list(PATH_T),
            "damping": "qpik default",
            "limits": "qpik default (configuration gain 0.95, velocity)",
            "collision_sweep": f"{collision.ROBOT}, {sweep_ticks} ticks of bench.collision's",
            "rng_seed": seed,
        },
        notes=[
            "The damped pinv (what StepResult.comparison reports) was checked against numpy's "
            "J^T (J J^T + lambda I)^-1 e at every sample, and the QP against it wherever no "
            "limit was active.",
            "A violation is a joint position beyond its range after the step, or a joint speed "
            "above its limit, by more than 1e-6.",
            "collision_rate: the share of the collision sweep's steps after which two bodies "
            "overlap (negative signed distance); the pseudo-inverse is taken from the QP's q.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot, figsize=(14.0, 4.5))
    return rows
