"""``Robot``: the kinematics interface of one serial chain, whatever computes it.

Two backends implement it: :class:`~qpik.robots.pinocchio_robot.PinocchioRobot`
(URDF through Pinocchio, the default) and
:class:`~qpik.robots.mujoco_robot.MujocoRobot` (MJCF or URDF through MuJoCo and
mink). The solvers and the service see only this interface.
"""

from __future__ import annotations

import abc
from collections.abc import Iterable
from typing import Literal, cast

import numpy as np
import pinocchio as pin

from .collision_pairs import CollisionPairCounts
from .collision_shape import CollisionShape
from .errors import InvalidInput, ModelError, UnknownFrame
from .jacobian import JointAxes, geometric_jacobian
from .obstacles import OBSTACLE_TYPES, Obstacle
from .pair_distance import PairDistance
from .spatial import rotation_6d, shift_reference_point
from .validation import as_vector

Reference = Literal["world", "local", "world_aligned"]

#: The three references, named as Pinocchio names them (both backends take these).
REFERENCES: dict[str, pin.ReferenceFrame] = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}

#: Range sampled by :meth:`Robot.random` for a joint without position limits [rad or m].
UNBOUNDED_SAMPLING_RANGE = np.pi


class Robot(abc.ABC):
    """Kinematics of one serial chain from ``base_frame`` to ``tip_frame``.

    Every pose and Jacobian is expressed in ``base_frame`` ("world" below means
    the base frame). A robot owns its backend's workspace, so it is not safe
    to use from two threads at once: give each thread its own :meth:`copy`.

    Attributes:
        name: Robot name.
        backend: ``"pinocchio"`` or ``"mujoco"``.
        dof: Number of joints (one coordinate each).
        joint_names: Joint names, in ``q`` order.
        lower, upper: Position limits [rad or m]; ``-inf`` / ``inf`` where unlimited
            (the model gives no range, or ``lower >= upper``, as a URDF revolute
            joint without bounds reads ``0, 0``).
        velocity_limit: Velocity limits [rad/s or m/s]; ``inf`` where the model has none.
        tip_frame, base_frame: Default tip frame and the frame of expression.
        frames: Names of all frames of the model.
        prismatic: ``(dof,)`` True where the joint is prismatic.
    """

    backend: str

    def __init__(
        self,
        *,
        name: str,
        joint_names: tuple[str, ...],
        lower: np.ndarray,
        upper: np.ndarray,
        velocity_limit: np.ndarray,
        prismatic: np.ndarray,
        frame_ids: dict[str, int],
        tip_frame: str,
        base_frame: str,
    ) -> None:
        self.name = name
        self.joint_names = joint_names
        self.dof = len(joint_names)
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        unlimited = ~(self.lower < self.upper)
        self.lower[unlimited] = -np.inf
        self.upper[unlimited] = np.inf
        velocity = np.array(velocity_limit, dtype=float)
        self.velocity_limit = np.where(velocity > 0.0, velocity, np.inf)
        self.prismatic = np.array(prismatic, dtype=bool)
        self._frame_ids = dict(frame_ids)
        self.frames: tuple[str, ...] = tuple(frame_ids)
        self.tip_frame = tip_frame
        self.base_frame = base_frame
        self._tip_id = self.frame_id(tip_frame, field="tip_frame")
        self.frame_id(base_frame, field="base_frame")

    # -- what a backend provides ---------------------------------------------------------------

    @abc.abstractmethod
    def copy(self) -> Robot:
        """Return a robot on the same model with its own workspace (for another thread)."""

    @abc.abstractmethod
    def unchecked_pose(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        """Return the 4x4 pose of a frame in the base frame for a validated ``q``."""

    @abc.abstractmethod
    def unchecked_jacobian_and_pose(
        self, q: np.ndarray, frame_id: int, reference: pin.ReferenceFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(pose, J)`` for an already validated ``q`` and frame id.

        For callers that checked their input once (the solvers' inner loops).
        The returned arrays may be the workspace's own: copy them to keep them.
        """

    @abc.abstractmethod
    def unchecked_joint_axes(self, q: np.ndarray) -> JointAxes:
        """Return each joint's axis and origin in the base frame for a validated ``q``."""

    @abc.abstractmethod
    def carriers(self, frame_id: int) -> np.ndarray:
        """Return a ``(dof,)`` mask of the joints whose motion moves the frame."""

    def unchecked_distances(
        self,
        q: np.ndarray,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        max_distance: float,
        *,
        per_geometry: bool = False,
    ) -> list[PairDistance]:
        """Return the pair distances for validated input (see :meth:`distances`).

        For callers that checked their input once (the solvers' collision
        limit, each step). With ``per_geometry``, one :class:`PairDistance`
        per *geometry* pair within ``max_distance`` [m] instead of one per
        link pair at its closest geometries: a link made of several spheres
        gets one entry per sphere near an obstacle, each naming the link
        (``a``) and the other link or obstacle (``b``), so several entries
        may share ``(a, b)``. The minimum over a link pair's entries is the
        link pair's own entry.

        Raises:
            ModelError: The backend or the model has no collision geometry.
        """
        raise self._no_collision()

    def collision_shapes(self) -> list[CollisionShape]:
        """Return the link, kind and size [m] of each collision geometry, in model order.

        The geometry that :meth:`distances` measures; see :class:`CollisionShape`.
        Builds the collision model on the first call, as :meth:`distances` does.

        Raises:
            ModelError: The backend or the model has no collision geometry.
        """
        raise self._no_collision()

    def collision_pair_counts(self) -> CollisionPairCounts:
        """Return how many link pairs are checked for self-collision, adjacent and disabled.

        Raises:
            ModelError: The backend or the model has no collision geometry.
        """
        raise self._no_collision()

    def _no_collision(self) -> ModelError:
        return ModelError(
            f"robot {self.name!r}: the {self.backend} backend computes no collision distances",
            field="backend",
        )

    # -- shared by every backend ---------------------------------------------------------------

    def frame_id(self, frame: str | None, field: str = "frame") -> int:
        """Return the backend's id of ``frame`` (None: the tip frame).

        Raises:
            UnknownFrame: The model has no frame of that name.
        """
        if frame is None:
            return self._tip_id
        try:
            return self._frame_ids[frame]
        except (KeyError, TypeError) as exc:
            raise UnknownFrame(str(frame), self.name, field=field) from exc

    def check_configuration(self, q: object, field: str = "q") -> np.ndarray:
        """Return ``q`` as a finite vector of length ``dof`` or raise :class:`InvalidInput`."""
        return as_vector(q, self.dof, field)

    @staticmethod
    def check_reference(reference: str, field: str = "reference") -> pin.ReferenceFrame:
        """Return the reference's enum or raise :class:`InvalidInput`."""
        try:
            return REFERENCES[reference]
        except (KeyError, TypeError) as exc:
            raise InvalidInput(field, f"one of {sorted(REFERENCES)}", repr(reference)) from exc

    def neutral(self) -> np.ndarray:
        """Return the zero configuration, clipped into the limits."""
        return np.clip(np.zeros(self.dof), self.lower, self.upper)

    def middle(self) -> np.ndarray:
        """Return the middle of each joint range [rad or m]: ``(lower + upper) / 2``.

        A joint unlimited on a side (``lower = -inf`` or ``upper = inf``) has no
        middle: it gets the neutral value, 0 clipped into its range. The infinite
        bound is replaced before the sum, since ``-inf + inf`` is NaN (and a
        RuntimeWarning).
        """
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        lower = np.where(finite, self.lower, 0.0)
        upper = np.where(finite, self.upper, 0.0)
        return np.clip(0.5 * (lower + upper), self.lower, self.upper)

    def random(self, rng: np.random.Generator) -> np.ndarray:
        """Return a configuration drawn uniformly within the position limits.

        Unlimited joints are sampled in ``[-pi, pi]``.
        """
        lower = np.where(np.isfinite(self.lower), self.lower, -UNBOUNDED_SAMPLING_RANGE)
        upper = np.where(np.isfinite(self.upper), self.upper, UNBOUNDED_SAMPLING_RANGE)
        return rng.uniform(lower, upper)

    @staticmethod
    def integrate(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Return ``q (+) dq``; every supported joint has one Euclidean coordinate: ``q + dq``."""
        return q + dq

    def fk(self, q: object, frame: str | None = None) -> np.ndarray:
        """Return the 4x4 pose of ``frame`` (default: tip) in the base frame [m].

        Raises:
            InvalidInput: ``q`` has the wrong length or a non-finite entry.
            UnknownFrame: No such frame.
        """
        q = self.check_configuration(q)
        return self.unchecked_pose(q, self.frame_id(frame)).copy()

    def fk_many(self, q: object, frames: list[str]) -> dict[str, np.ndarray]:
        """Return the poses of several frames in the base frame."""
        q = self.check_configuration(q)
        ids = [self.frame_id(f, field="frames") for f in frames]
        return {f: self.unchecked_pose(q, i).copy() for f, i in zip(frames, ids, strict=True)}

    def jacobian(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> np.ndarray:
        """Return the 6 x dof frame Jacobian, rows linear then angular.

        ``reference`` has Pinocchio's meaning with the base frame as "world":

        * ``world_aligned``: velocity of the frame origin, base axes;
        * ``local``: velocity of the frame origin, the frame's own axes;
        * ``world``: spatial velocity, i.e. of the point at the base origin, base axes.

        Computed by the backend (fast); :meth:`geometric_jacobian` is the
        first-principles computation the tests hold it against.
        """
        J, _ = self.jacobian_and_pose(q, frame, reference)
        return J

    def jacobian_and_pose(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(J, pose)`` of ``frame`` from one kinematics pass."""
        enum = self.check_reference(reference)
        q = self.check_configuration(q)
        pose, J = self.unchecked_jacobian_and_pose(q, self.frame_id(frame), enum)
        return J.copy(), pose.copy()

    def joint_axes(self, q: object) -> JointAxes:
        """Return each joint's axis ``z_{i-1}`` and origin ``p_{i-1}`` in the base frame."""
        return self.unchecked_joint_axes(self.check_configuration(q))

    def geometric_jacobian(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> np.ndarray:
        """Return the frame Jacobian built column by column from the joint axes.

        ``[z x (p - o); z]`` per revolute joint, ``[z; 0]`` per prismatic joint
        (see :mod:`qpik.robots.jacobian`), zero for joints downstream of the
        frame, then changed to ``reference``: ``world`` moves the reference
        point to the base origin (``[[I, -[r x]], [0, I]]`` with ``r = -p``),
        ``local`` rotates the axes into the frame (``blockdiag(R^T, R^T)``).
        """
        self.check_reference(reference)
        q = self.check_configuration(q)
        frame_id = self.frame_id(frame)
        pose = self.unchecked_pose(q, frame_id).copy()
        J = geometric_jacobian(self.unchecked_joint_axes(q), pose[:3, 3])
        J[:, ~self.carriers(frame_id)] = 0.0
        if reference == "world":
            return shift_reference_point(-pose[:3, 3]) @ J
        if reference == "local":
            return rotation_6d(pose[:3, :3].T) @ J
        return J

    def distances(
        self,
        q: object,
        obstacles: object = (),
        self_collision: bool = True,
        max_distance: float = np.inf,
    ) -> list[PairDistance]:
        """Return the signed distances [m] between links, and links and obstacles.

        One :class:`PairDistance` per pair within ``max_distance``: each
        self-collision pair of links (all pairs that are not adjacent, less an
        SRDF's ``disable_collisions``), then each link against each obstacle,
        every pair at its closest geometries. Distances are negative where the
        bodies overlap (the penetration depth); points and normals are in the
        base frame.

        Args:
            q: Configuration [rad or m].
            obstacles: Obstacles in the base frame (:mod:`qpik.robots.obstacles`).
            self_collision: Whether to report link-link pairs.
            max_distance: Pairs farther apart than this [m] are left out.

        Raises:
            InvalidInput: ``q``, an obstacle or ``max_distance`` is malformed.
            ModelError: The collision geometry cannot be built (a missing mesh
                file, named in the message), or the backend has none.
        """
        q = self.check_configuration(q)
        checked = check_obstacles(obstacles)
        if not isinstance(self_collision, (bool, np.bool_)):
            raise InvalidInput("self_collision", "a bool", type(self_collision).__name__)
        if isinstance(max_distance, bool) or not isinstance(
            max_distance, (int, float, np.floating, np.integer)
        ):
            raise InvalidInput("max_distance", "a float [m]", type(max_distance).__name__)
        if np.isnan(max_distance):
            raise InvalidInput("max_distance", "a float [m]", "nan")
        return self.unchecked_distances(q, checked, bool(self_collision), float(max_distance))


def check_obstacles(obstacles: object, field: str = "obstacles") -> tuple[Obstacle, ...]:
    """Return the obstacles as a tuple, each one of the obstacle types, or raise InvalidInput."""
    expected = "a sequence of Sphere, Box, Capsule, Cylinder or HalfSpace"
    if isinstance(obstacles, OBSTACLE_TYPES):
        raise InvalidInput(field, expected, f"a single {type(obstacles).__name__}")
    try:
        items = tuple(cast(Iterable[object], obstacles))
    except TypeError as exc:
        raise InvalidInput(field, expected, type(obstacles).__name__) from exc
    checked: list[Obstacle] = []
    for index, obstacle in enumerate(items):
        if not isinstance(obstacle, OBSTACLE_TYPES):
            raise InvalidInput(
                f"{field}[{index}]",
                "a Sphere, Box, Capsule, Cylinder or HalfSpace",
                type(obstacle).__name__,
            )
        checked.append(obstacle)
    return tuple(checked)
