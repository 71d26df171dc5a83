"""``Robot``: a serial arm's kinematics on top of Pinocchio's frame placements."""

from __future__ import annotations

import logging
from typing import Literal

import numpy as np
import pinocchio as pin

from .errors import InvalidInput, UnknownFrame
from .jacobian import JointAxes, geometric_jacobian
from .spatial import inverse_transform, rotation_6d, shift_reference_point, twist_transform
from .validation import as_vector

logger = logging.getLogger(__name__)

Reference = Literal["world", "local", "world_aligned"]

_REFERENCES: dict[str, pin.ReferenceFrame] = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}

#: Frame types, most preferred first, when several frames share a name.
_FRAME_PREFERENCE = (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME)

#: Range sampled by :meth:`Robot.random` for a joint without position limits [rad or m].
UNBOUNDED_SAMPLING_RANGE = np.pi


class Robot:
    """Kinematics of one serial chain from ``base_frame`` to ``tip_frame``.

    Every pose and Jacobian is expressed in ``base_frame`` ("world" below means
    the base frame). The model holds only the joints of that chain; all other
    joints were locked when it was loaded (see :func:`qpik.robots.load_urdf`).

    A ``Robot`` owns one ``pinocchio.Data`` workspace, so it is not safe to use
    from two threads at once: give each thread its own :meth:`copy`.

    Attributes:
        name: Robot name.
        model: The reduced Pinocchio model (do not modify).
        dof: Number of joints (``nq == nv``).
        joint_names: Joint names, in ``q`` order.
        lower, upper: Position limits [rad or m]; ``-inf`` / ``inf`` where unlimited.
        velocity_limit: Velocity limits [rad/s or m/s]; ``inf`` where the model has none.
        tip_frame, base_frame: Default tip frame and the frame of expression.
        frames: Names of all frames of the model.
        prismatic: ``(dof,)`` True where the joint is prismatic.
        urdf: The URDF text the model was built from (continuous joints
            already bounded), or None.
        locked_joints: Values [rad or m] of the joints locked off the chain.
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        tip_frame: str,
        base_frame: str,
        backend: str = "pinocchio",
        urdf: str | None = None,
        locked_joints: dict[str, float] | None = None,
    ) -> None:
        self.name = name
        self.urdf = urdf
        self.locked_joints = dict(locked_joints or {})
        self.model = model
        self.backend = backend
        self.data = model.createData()
        self.dof = int(model.nv)
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        unlimited = ~(self.lower < self.upper)
        self.lower[unlimited] = -np.inf
        self.upper[unlimited] = np.inf
        velocity = np.array(model.velocityLimit, dtype=float)
        self.velocity_limit = np.where(velocity > 0.0, velocity, np.inf)
        self._local_axes, self.prismatic = _local_joint_axes(model, self.data)
        self._frame_ids = self._index_frames(model)
        self.frames: tuple[str, ...] = tuple(self._frame_ids)
        self.tip_frame = tip_frame
        self.base_frame = base_frame
        self._tip_id = self.frame_id(tip_frame, field="tip_frame")
        self._base_id = self.frame_id(base_frame, field="base_frame")
        pin.framesForwardKinematics(model, self.data, pin.neutral(model))
        self.transform_world_base = self.data.oMf[self._base_id].homogeneous.copy()
        self._base_is_world = bool(np.allclose(self.transform_world_base, np.eye(4), atol=0.0))
        self._transform_base_world = inverse_transform(self.transform_world_base)
        self._rotation_base_world_6d = rotation_6d(self._transform_base_world[:3, :3])
        self._twist_base_world = twist_transform(self._transform_base_world)

    # -- model facts -------------------------------------------------------------------------

    @staticmethod
    def _index_frames(model: pin.Model) -> dict[str, int]:
        ids: dict[str, int] = {}
        rank: dict[str, int] = {}
        for frame_id, frame in enumerate(model.frames):
            preference = (
                _FRAME_PREFERENCE.index(frame.type)
                if frame.type in _FRAME_PREFERENCE
                else len(_FRAME_PREFERENCE)
            )
            if frame.name not in ids or preference < rank[frame.name]:
                ids[frame.name] = frame_id
                rank[frame.name] = preference
        return ids

    def frame_id(self, frame: str | None, field: str = "frame") -> int:
        """Return the Pinocchio id of ``frame`` (None: the tip frame).

        Raises:
            UnknownFrame: The model has no frame of that name.
        """
        if frame is None:
            return self._tip_id
        try:
            return self._frame_ids[frame]
        except (KeyError, TypeError) as exc:
            raise UnknownFrame(str(frame), self.name, field=field) from exc

    def copy(self) -> Robot:
        """Return a Robot on the same model with its own workspace (for another thread)."""
        return Robot(
            self.model,
            name=self.name,
            tip_frame=self.tip_frame,
            base_frame=self.base_frame,
            backend=self.backend,
            urdf=self.urdf,
            locked_joints=self.locked_joints,
        )

    def check_configuration(self, q: object, field: str = "q") -> np.ndarray:
        """Return ``q`` as a finite vector of length ``dof`` or raise :class:`InvalidInput`."""
        return as_vector(q, self.dof, field)

    def neutral(self) -> np.ndarray:
        """Return the model's neutral configuration (zeros), clipped into the limits."""
        return np.clip(np.zeros(self.dof), self.lower, self.upper)

    def middle(self) -> np.ndarray:
        """Return the middle of each joint range (0 for an unlimited joint)."""
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        return np.where(finite, 0.5 * (self.lower + self.upper), 0.0)

    def random(self, rng: np.random.Generator) -> np.ndarray:
        """Return a configuration drawn uniformly within the position limits.

        Unlimited joints are sampled in ``[-pi, pi]``.
        """
        lower = np.where(np.isfinite(self.lower), self.lower, -UNBOUNDED_SAMPLING_RANGE)
        upper = np.where(np.isfinite(self.upper), self.upper, UNBOUNDED_SAMPLING_RANGE)
        return rng.uniform(lower, upper)

    # -- kinematics --------------------------------------------------------------------------

    def _placements(self, q: np.ndarray) -> None:
        pin.forwardKinematics(self.model, self.data, q)

    def _frame_world(self, frame_id: int) -> np.ndarray:
        return pin.updateFramePlacement(self.model, self.data, frame_id).homogeneous

    def _to_base(self, transform_world_frame: np.ndarray) -> np.ndarray:
        if self._base_is_world:
            return transform_world_frame
        return self._transform_base_world @ transform_world_frame

    def fk(self, q: object, frame: str | None = None) -> np.ndarray:
        """Return the 4x4 pose of ``frame`` (default: tip) in the base frame [m].

        Raises:
            InvalidInput: ``q`` has the wrong length or a non-finite entry.
            UnknownFrame: No such frame.
        """
        q = self.check_configuration(q)
        frame_id = self.frame_id(frame)
        self._placements(q)
        return self._to_base(self._frame_world(frame_id)).copy()

    def fk_many(self, q: object, frames: list[str]) -> dict[str, np.ndarray]:
        """Return the poses of several frames in the base frame, one kinematics pass."""
        q = self.check_configuration(q)
        ids = [self.frame_id(f, field="frames") for f in frames]
        self._placements(q)
        poses = (self._to_base(self._frame_world(i)).copy() for i in ids)
        return dict(zip(frames, poses, strict=True))

    def _check_reference(self, reference: str) -> pin.ReferenceFrame:
        try:
            return _REFERENCES[reference]
        except (KeyError, TypeError) as exc:
            raise InvalidInput(
                "reference", f"one of {sorted(_REFERENCES)}", repr(reference)
            ) from exc

    def jacobian(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> np.ndarray:
        """Return the 6 x dof frame Jacobian (Pinocchio's fast path), rows linear then angular.

        ``reference`` has Pinocchio's meaning with the base frame as "world":

        * ``world_aligned``: velocity of the frame origin, base axes;
        * ``local``: velocity of the frame origin, the frame's own axes;
        * ``world``: spatial velocity, i.e. of the point at the base origin, base axes.

        Equal to :meth:`geometric_jacobian` (the first-principles computation);
        the tests hold the two together.
        """
        J, _ = self.jacobian_and_pose(q, frame, reference)
        return J

    def jacobian_and_pose(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(J, pose)`` of ``frame`` from one kinematics pass (the solvers' hot path)."""
        pin_reference = self._check_reference(reference)
        q = self.check_configuration(q)
        frame_id = self.frame_id(frame)
        pose, J = self.unchecked_jacobian_and_pose(q, frame_id, pin_reference)
        return J, pose

    def unchecked_jacobian_and_pose(
        self, q: np.ndarray, frame_id: int, reference: pin.ReferenceFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(pose, J)`` for an already validated ``q`` and frame id.

        For callers that checked their input once (the solvers' inner loops).
        """
        J = pin.computeFrameJacobian(self.model, self.data, q, frame_id, reference)
        pose = self._to_base(self.data.oMf[frame_id].homogeneous)
        if not self._base_is_world:
            if reference == pin.ReferenceFrame.WORLD:
                J = self._twist_base_world @ J
            elif reference == pin.ReferenceFrame.LOCAL_WORLD_ALIGNED:
                J = self._rotation_base_world_6d @ J
        return pose, J

    def joint_axes(self, q: object) -> JointAxes:
        """Return each joint's axis and origin in the base frame at ``q``.

        The axis is read from the joint's motion subspace ``S`` (its unit
        twist in the joint frame), rotated into the base frame by the joint
        placement; the origin is the joint frame's origin.
        """
        q = self.check_configuration(q)
        self._placements(q)
        axes = np.empty((self.dof, 3))
        origins = np.empty((self.dof, 3))
        for i in range(self.dof):
            placement = self._to_base(self.data.oMi[i + 1].homogeneous)
            local_axis = self._local_axes[i]
            axes[i] = placement[:3, :3] @ local_axis
            origins[i] = placement[:3, 3]
        return JointAxes(axes=axes, origins=origins, prismatic=self.prismatic.copy())

    def geometric_jacobian(
        self, q: object, frame: str | None = None, reference: Reference = "world_aligned"
    ) -> np.ndarray:
        """Return the frame Jacobian built column by column from the joint axes.

        ``[z x (p - o); z]`` per revolute joint, ``[z; 0]`` per prismatic joint
        (see :mod:`qpik.robots.jacobian`), then changed to ``reference``: the
        ``world`` Jacobian moves the reference point to the base origin
        (``[[I, -[r x]], [0, I]]`` with ``r = -p``), the ``local`` one rotates
        the axes into the frame (``blockdiag(R^T, R^T)``).
        """
        self._check_reference(reference)
        joints = self.joint_axes(q)
        pose = self.fk(q, frame)
        J = geometric_jacobian(joints, pose[:3, 3])
        # Joints downstream of the frame's body do not move it: zero columns.
        carriers = set(self.model.supports[self.model.frames[self.frame_id(frame)].parentJoint])
        J[:, [i for i in range(self.dof) if i + 1 not in carriers]] = 0.0
        if reference == "world":
            return shift_reference_point(-pose[:3, 3]) @ J
        if reference == "local":
            return rotation_6d(pose[:3, :3].T) @ J
        return J


def _local_joint_axes(model: pin.Model, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
    """Return each joint's unit axis in its own frame and whether it is prismatic.

    Read from the motion subspace ``S = [v; w]`` of each one-dof joint.
    """
    pin.forwardKinematics(model, data, pin.neutral(model))
    axes = np.empty((model.nv, 3))
    prismatic = np.empty(model.nv, dtype=bool)
    for i in range(model.nv):
        S = np.asarray(data.joints[i + 1].S).reshape(6)
        prismatic[i] = bool(np.linalg.norm(S[3:]) < 1e-12)
        axes[i] = S[:3] if prismatic[i] else S[3:]
    return axes, prismatic
