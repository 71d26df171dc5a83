"""``PinocchioRobot``: a serial chain's kinematics on Pinocchio's frame placements."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .collision_pairs import CollisionPairCounts
from .collision_shape import CollisionShape
from .errors import ModelError
from .jacobian import JointAxes
from .obstacles import Obstacle
from .pair_distance import PairDistance
from .robot import Robot
from .spatial import inverse_transform, rotation_6d, twist_transform
from .urdf_collision import CollisionSource, LazyCollisionModel, PinocchioCollision

#: Frame types, most preferred first, when several frames share a name.
_FRAME_PREFERENCE = (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME)


class PinocchioRobot(Robot):
    """A :class:`Robot` computed by Pinocchio from a (reduced) model.

    The model holds only the joints of the chain; all other joints were
    locked when it was loaded (see :func:`qpik.robots.load_urdf`).

    Attributes:
        model: The reduced Pinocchio model (do not modify).
        data: This robot's own Pinocchio workspace.
        transform_world_base: Pose of the base frame in Pinocchio's world (constant).
        urdf: The URDF text the model was built from (continuous joints
            already bounded), or None.
        locked_joints: Values [rad or m] of the joints locked off the chain.
        collision: The robot's collision geometry (built on first
            :meth:`distances`, shared with its copies), or None.
    """

    backend = "pinocchio"

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        tip_frame: str,
        base_frame: str,
        urdf: str | None = None,
        locked_joints: dict[str, float] | None = None,
        collision: CollisionSource | LazyCollisionModel | None = None,
    ) -> None:
        self.model = model
        if isinstance(collision, CollisionSource):
            collision = LazyCollisionModel(collision)
        self.collision = collision
        self._collision_workspace: PinocchioCollision | None = None
        self.data = model.createData()
        self.urdf = urdf
        self.locked_joints = dict(locked_joints or {})
        self._local_axes, prismatic = _local_joint_axes(model, self.data)
        super().__init__(
            name=name,
            joint_names=tuple(model.names[1:]),
            lower=np.array(model.lowerPositionLimit),
            upper=np.array(model.upperPositionLimit),
            velocity_limit=np.array(model.velocityLimit),
            prismatic=prismatic,
            frame_ids=_index_frames(model),
            tip_frame=tip_frame,
            base_frame=base_frame,
        )
        base_id = self.frame_id(base_frame)
        pin.framesForwardKinematics(model, self.data, pin.neutral(model))
        self.transform_world_base = self.data.oMf[base_id].homogeneous.copy()
        self._base_is_world = bool(np.array_equal(self.transform_world_base, np.eye(4)))
        self._transform_base_world = inverse_transform(self.transform_world_base)
        self._rotation_base_world_6d = rotation_6d(self._transform_base_world[:3, :3])
        self._twist_base_world = twist_transform(self._transform_base_world)

    def copy(self) -> PinocchioRobot:
        """Return a robot on the same model with its own ``pinocchio.Data``."""
        return PinocchioRobot(
            self.model,
            name=self.name,
            tip_frame=self.tip_frame,
            base_frame=self.base_frame,
            urdf=self.urdf,
            locked_joints=self.locked_joints,
            collision=self.collision,
        )

    def _to_base(self, transform_world_frame: np.ndarray) -> np.ndarray:
        if self._base_is_world:
            return transform_world_frame
        return self._transform_base_world @ transform_world_frame

    def unchecked_pose(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        """Return the pose of a frame in the base frame (one forward-kinematics pass)."""
        pin.forwardKinematics(self.model, self.data, q)
        return self._to_base(pin.updateFramePlacement(self.model, self.data, frame_id).homogeneous)

    def unchecked_jacobian_and_pose(
        self, q: np.ndarray, frame_id: int, reference: pin.ReferenceFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(pose, J)`` from ``pinocchio.computeFrameJacobian`` (about 2 us)."""
        J = pin.computeFrameJacobian(self.model, self.data, q, frame_id, reference)
        pose = self._to_base(self.data.oMf[frame_id].homogeneous)
        if not self._base_is_world:
            if reference == pin.ReferenceFrame.WORLD:
                J = self._twist_base_world @ J
            elif reference == pin.ReferenceFrame.LOCAL_WORLD_ALIGNED:
                J = self._rotation_base_world_6d @ J
        return pose, J

    def unchecked_distances(
        self,
        q: np.ndarray,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        max_distance: float,
        *,
        per_geometry: bool = False,
    ) -> list[PairDistance]:
        """Return the pair distances from coal on the URDF's collision geometry."""
        return self._workspace().distances(
            self.model, self.data, q, obstacles, self_collision, max_distance, per_geometry
        )

    def collision_shapes(self) -> list[CollisionShape]:
        """Return each collision geometry's link, kind and size (see :class:`CollisionShape`)."""
        return list(self._workspace().model.shapes)

    def collision_pair_counts(self) -> CollisionPairCounts:
        """Return how many link pairs are checked, adjacent and disabled."""
        return self._workspace().model.pair_counts

    def collision_workspace(self) -> PinocchioCollision:
        """Return this robot's collision workspace (its coal geometry), built on first use.

        Raises:
            ModelError: The robot has no collision geometry, or it cannot be built.
        """
        return self._workspace()

    def _workspace(self) -> PinocchioCollision:
        """Return this robot's collision workspace, building the shared model the first time.

        Raises:
            ModelError: The robot has no collision geometry, or it cannot be built.
        """
        if self._collision_workspace is None:
            if self.collision is None:
                raise ModelError(
                    f"robot {self.name!r} has no collision geometry (load it from a URDF)",
                    field="robot",
                )
            shared = self.collision.get(self.model, self.locked_joints, self.name)
            self._collision_workspace = PinocchioCollision(
                shared, self.transform_world_base, self.data
            )
        return self._collision_workspace

    def unchecked_joint_axes(self, q: np.ndarray) -> JointAxes:
        """Return the joint axes: each joint's motion-subspace axis rotated by its placement."""
        pin.forwardKinematics(self.model, self.data, q)
        axes = np.empty((self.dof, 3))
        origins = np.empty((self.dof, 3))
        for i in range(self.dof):
            placement = self._to_base(self.data.oMi[i + 1].homogeneous)
            axes[i] = placement[:3, :3] @ self._local_axes[i]
            origins[i] = placement[:3, 3]
        return JointAxes(axes=axes, origins=origins, prismatic=self.prismatic.copy())

    def carriers(self, frame_id: int) -> np.ndarray:
        """Return the mask of joints supporting the frame's parent joint."""
        support = set(self.model.supports[self.model.frames[frame_id].parentJoint])
        return np.array([i + 1 in support for i in range(self.dof)], dtype=bool)


def _index_frames(model: pin.Model) -> dict[str, int]:
    """Map each frame name to one frame id, preferring bodies where names repeat."""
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
