"""``MujocoRobot``: a serial chain's kinematics computed by MuJoCo, through mink.

The same :class:`~qpik.robots.robot.Robot` interface as the Pinocchio
backend, on a ``mujoco.MjModel`` (from an MJCF file, or a bundled URDF
compiled by MuJoCo). Frames are the model's sites, bodies and geoms, by name
(a site wins over a body or geom of the same name, a body over a geom).

Joints that are not on the chain from ``base_frame`` to ``tip_frame`` (the
joints of the tip's body and its ancestors, less those of the base's body and
its ancestors) are locked, as :func:`~qpik.robots.load_urdf` locks a URDF's:
at the value given in ``locked_joints``, else at 0 clipped into the joint's
range. The MuJoCo model keeps every joint; the robot computes on the full
``qpos`` with the locked joints at their values and reports Jacobian columns
for the chain's joints only.

What MJCF models do not say:

* velocity limits: MJCF has none. ``load_mjcf(velocity_limits=...)`` gives
  them by joint name; joints without one get ``inf`` (no velocity limit).
* position limits: a joint with ``limited="false"`` (or no range) is unlimited
  (``-inf``/``inf``), and :meth:`Robot.random` samples it in [-pi, pi].

Only hinge and slide joints are supported; free and ball joints raise
:class:`~qpik.robots.errors.ModelError`. MuJoCo compiles the model, which
opens its mesh and texture files, so they must exist (``docs/robots.md``
shows how to strip them).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import TypeVar

import mink
import mujoco
import numpy as np
import pinocchio as pin

from .collision_pairs import CollisionPairCounts
from .collision_shape import CollisionShape
from .errors import InvalidInput, ModelError, UnknownFrame
from .jacobian import JointAxes
from .mujoco_collision import MujocoCollision
from .obstacles import Obstacle
from .pair_distance import PairDistance
from .robot import Robot
from .spatial import rotation_6d, shift_reference_point

_SITE, _BODY, _GEOM = 0, 1, 2

#: What MuJoCo reads an MJCF source into (an ``MjModel`` or an ``MjSpec``).
_Read = TypeVar("_Read")


class MujocoRobot(Robot):
    """A :class:`Robot` computed by MuJoCo on a ``mink.Configuration``.

    Attributes:
        mj_model: The compiled MuJoCo model, locked joints included (do not modify).
        configuration: This robot's own ``mink.Configuration`` (holds the ``MjData``);
            its ``q`` is the full model's ``qpos``, locked joints at their values.
        locked_joints: Values [rad or m] of the joints locked off the chain.
        mjcf: The MJCF path or text the model was compiled from, or None;
            :meth:`distances` re-reads it to add obstacles to the model.
        spec: The spec the model was compiled from, or None; :meth:`distances`
            copies it to add obstacles when there is no ``mjcf``.
        geom_frames: Whether named geoms are frames too (False for a model
            compiled from a URDF, whose geoms are its collision geometry).
    """

    backend = "mujoco"

    def __init__(
        self,
        mj_model: mujoco.MjModel,
        *,
        name: str,
        tip_frame: str,
        base_frame: str | None = None,
        velocity_limits: Mapping[str, float] | None = None,
        locked_joints: Mapping[str, float] | None = None,
        mjcf: str | None = None,
        spec: mujoco.MjSpec | None = None,
        geom_frames: bool = True,
    ) -> None:
        self.mj_model = mj_model
        self.mjcf = mjcf
        self.spec = spec
        self.geom_frames = geom_frames
        self._collision: MujocoCollision | None = None
        self.configuration = mink.Configuration(mj_model)
        model_joints, prismatic, lower, upper = _joints(mj_model)
        velocity = dict(velocity_limits or {})
        unknown = sorted(set(velocity) - set(model_joints))
        if unknown:
            raise InvalidInput("velocity_limits", f"joint names of the model, got {unknown}")
        self._velocity_limits = velocity
        self._frames, frame_ids = _index_frames(mj_model, geom_frames)
        base = base_frame if base_frame is not None else mj_model.body(0).name or "world"
        if base_frame is None and base not in frame_ids:  # the world body may be nameless
            frame_ids[base] = len(self._frames)
            self._frames.append((_BODY, 0))
        for frame, field in ((tip_frame, "tip_frame"), (base, "base_frame")):
            if frame not in frame_ids:
                raise UnknownFrame(frame, name, field=field)
        chain = _chain_joints(
            mj_model,
            tip_body=self._body(frame_ids[tip_frame]),
            base_body=self._body(frame_ids[base]),
        )
        if chain.size == 0:
            raise ModelError(
                f"tip_frame: no joint moves {tip_frame!r} relative to {base!r}", field="tip_frame"
            )
        self._qpos = _locked_qpos(model_joints, lower, upper, chain, locked_joints)
        off_chain = np.setdiff1d(np.arange(mj_model.njnt), chain)
        self.locked_joints = {model_joints[j]: float(self._qpos[j]) for j in off_chain}
        self._locks = off_chain.size > 0
        # A contiguous chain (the usual case) is a slice: q and the Jacobian
        # columns are views, not fancy-indexed copies, on the solvers' hot path.
        self._chain = _as_slice(chain)
        chain_joints = tuple(model_joints[j] for j in chain)
        super().__init__(
            name=name,
            joint_names=chain_joints,
            lower=lower[chain],
            upper=upper[chain],
            velocity_limit=np.array([velocity.get(j, np.inf) for j in chain_joints]),
            prismatic=prismatic[chain],
            frame_ids=frame_ids,
            tip_frame=tip_frame,
            base_frame=base,
        )
        # the base is moved by locked joints at most: its pose is constant
        self.configuration.update(self._qpos)
        world_base = self._pose_world(self.frame_id(base))
        self._rotation_base_world = world_base[:3, :3].T.copy()
        self._position_base_world = -self._rotation_base_world @ world_base[:3, 3]
        self._base_is_world = bool(np.array_equal(world_base, np.eye(4)))
        self._jacp = np.zeros((3, mj_model.nv))
        self._jacr = np.zeros((3, mj_model.nv))
        self._pose = np.eye(4)

    def copy(self) -> MujocoRobot:
        """Return a robot on the same MuJoCo model with its own ``MjData``."""
        return MujocoRobot(
            self.mj_model,
            name=self.name,
            tip_frame=self.tip_frame,
            base_frame=self.base_frame,
            velocity_limits=self._velocity_limits,
            locked_joints=self.locked_joints,
            mjcf=self.mjcf,
            spec=self.spec,
            geom_frames=self.geom_frames,
        )

    # -- MuJoCo primitives -------------------------------------------------------------------

    def _update(self, q: np.ndarray) -> None:
        """Run MuJoCo's kinematics on the full ``qpos``: ``q`` on the chain, locked values off."""
        if not self._locks:  # q is the whole qpos: saves a copy into it (0.3 us)
            self.configuration.update(q)
            return
        self._qpos[self._chain] = q
        self.configuration.update(self._qpos)

    def _body(self, frame_id: int) -> int:
        """Return the id of the body that carries a frame (a site's or geom's body)."""
        kind, index = self._frames[frame_id]
        if kind == _SITE:
            return int(self.mj_model.site_bodyid[index])
        if kind == _GEOM:
            return int(self.mj_model.geom_bodyid[index])
        return index

    def _pose_world(self, frame_id: int) -> np.ndarray:
        kind, index = self._frames[frame_id]
        data = self.configuration.data
        if kind == _SITE:
            position, rotation = data.site_xpos[index], data.site_xmat[index]
        elif kind == _BODY:
            position, rotation = data.xpos[index], data.xmat[index]
        else:
            position, rotation = data.geom_xpos[index], data.geom_xmat[index]
        pose = np.eye(4)
        pose[:3, :3] = rotation.reshape(3, 3)
        pose[:3, 3] = position
        return pose

    def _to_base(self, pose_world: np.ndarray) -> np.ndarray:
        if self._base_is_world:
            return pose_world
        pose = np.eye(4)
        pose[:3, :3] = self._rotation_base_world @ pose_world[:3, :3]
        pose[:3, 3] = self._rotation_base_world @ pose_world[:3, 3] + self._position_base_world
        return pose

    def unchecked_pose(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        """Return the pose of a frame in the base frame (``mj_kinematics`` through mink)."""
        self._update(q)
        return self._to_base(self._pose_world(frame_id))

    def unchecked_jacobian_and_pose(
        self, q: np.ndarray, frame_id: int, reference: pin.ReferenceFrame
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(pose, J)`` from ``mj_jacSite`` / ``mj_jacBody`` / ``mj_jacGeom``.

        MuJoCo gives the frame origin's velocity in world axes (``world_aligned``)
        for every dof of the model; the locked joints' columns are dropped. The
        other references follow by the transforms of :mod:`qpik.robots.spatial`.
        """
        self._update(q)
        kind, index = self._frames[frame_id]
        data = self.configuration.data
        jac = (mujoco.mj_jacSite, mujoco.mj_jacBody, mujoco.mj_jacGeom)[kind]
        jac(self.mj_model, data, self._jacp, self._jacr, index)
        jacp, jacr = self._jacp, self._jacr
        if self._locks:  # else J has every column already: saves two slices (0.5 us)
            jacp, jacr = jacp[:, self._chain], jacr[:, self._chain]
        J = np.vstack([self._rotation_base_world @ jacp, self._rotation_base_world @ jacr])
        pose = self._to_base(self._pose_world(frame_id))
        if reference == pin.ReferenceFrame.LOCAL:
            J = rotation_6d(pose[:3, :3].T) @ J
        elif reference == pin.ReferenceFrame.WORLD:
            J = shift_reference_point(-pose[:3, 3]) @ J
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
        """Return the pair distances from ``mj_geomDistance`` on the colliding geoms."""
        collision = self._workspace()
        self._update(q)
        return collision.distances(
            self.configuration.data.qpos,
            self.configuration.data,
            obstacles,
            self_collision,
            max_distance,
            per_geometry,
        )

    def collision_shapes(self) -> list[CollisionShape]:
        """Return each colliding geom's link, kind and size (see :class:`CollisionShape`)."""
        return list(self._workspace().shapes)

    def collision_pair_counts(self) -> CollisionPairCounts:
        """Return how many body pairs are checked, adjacent and disabled."""
        return self._workspace().pair_counts

    def _workspace(self) -> MujocoCollision:
        """Return this robot's collision workspace, built the first time.

        Raises:
            ModelError: The model has no colliding geom.
        """
        if self._collision is None:
            self._collision = MujocoCollision(
                self.mj_model, self._spec_reader(), self._transform_base_world(), self.name
            )
        if not self._collision.geoms:
            raise ModelError(
                f"robot {self.name!r} has no colliding geoms on the MuJoCo backend "
                "(contype or conaffinity non-zero)",
                field="robot",
            )
        return self._collision

    def _spec_reader(self) -> Callable[[], mujoco.MjSpec] | None:
        """Return how to re-read the model as a spec, or None when it came compiled."""
        source, spec = self.mjcf, self.spec
        if source is None:
            return None if spec is None else spec.copy
        return lambda: _read_mjcf(
            source, mujoco.MjSpec.from_string, mujoco.MjSpec.from_file, "parse"
        )

    def _transform_base_world(self) -> np.ndarray:
        """Return the 4x4 pose of MuJoCo's world in the base frame [m]."""
        transform = np.eye(4)
        transform[:3, :3] = self._rotation_base_world
        transform[:3, 3] = self._position_base_world
        return transform

    def unchecked_joint_axes(self, q: np.ndarray) -> JointAxes:
        """Return the chain joints' axes from MuJoCo's ``xaxis`` and ``xanchor``."""
        self._update(q)
        data = self.configuration.data
        R = self._rotation_base_world
        axes = data.xaxis[self._chain] @ R.T
        origins = data.xanchor[self._chain] @ R.T + self._position_base_world
        return JointAxes(axes=axes, origins=origins, prismatic=self.prismatic.copy())

    def carriers(self, frame_id: int) -> np.ndarray:
        """Return the mask of chain joints on the path from the world to the frame's body."""
        ancestors = _ancestors(self.mj_model, self._body(frame_id))
        bodies = self.mj_model.jnt_bodyid[self._chain]
        return np.array([int(body) in ancestors for body in bodies], dtype=bool)


def _joints(model: mujoco.MjModel) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    names, prismatic, lower, upper = [], [], [], []
    for j in range(model.njnt):
        joint = model.joint(j)
        kind = int(model.jnt_type[j])
        if kind not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise ModelError(
                f"joint {joint.name!r}: free and ball joints are not supported, "
                "only hinge and slide",
                field="source",
            )
        if model.jnt_qposadr[j] != j or model.jnt_dofadr[j] != j:
            raise ModelError(f"joint {joint.name!r}: joints must be in qpos order", field="source")
        names.append(joint.name)
        prismatic.append(kind == mujoco.mjtJoint.mjJNT_SLIDE)
        limited = bool(model.jnt_limited[j]) and model.jnt_range[j, 0] < model.jnt_range[j, 1]
        lower.append(model.jnt_range[j, 0] if limited else -np.inf)
        upper.append(model.jnt_range[j, 1] if limited else np.inf)
    return tuple(names), np.array(prismatic, bool), np.array(lower), np.array(upper)


def _ancestors(model: mujoco.MjModel, body: int) -> set[int]:
    """Return a body and its ancestors, the world body excluded."""
    bodies = set()
    while body != 0:
        bodies.add(int(body))
        body = int(model.body_parentid[body])
    return bodies


def _chain_joints(model: mujoco.MjModel, *, tip_body: int, base_body: int) -> np.ndarray:
    """Return the ids of the joints that move the tip's body relative to the base's body."""
    tip_path = _ancestors(model, tip_body)
    base_path = _ancestors(model, base_body)
    moving = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) in tip_path - base_path]
    return np.array(moving, dtype=int)


def _locked_qpos(
    joint_names: tuple[str, ...],
    lower: np.ndarray,
    upper: np.ndarray,
    chain: np.ndarray,
    locked_joints: Mapping[str, float] | None,
) -> np.ndarray:
    """Return the full ``qpos`` [rad or m]: given values, else 0 clipped into range.

    Raises:
        InvalidInput: A name of ``locked_joints`` is not a joint of the model,
            or is a joint of the chain.
    """
    locked = dict(locked_joints or {})
    unknown = sorted(set(locked) - set(joint_names))
    if unknown:
        raise InvalidInput("locked_joints", f"joint names of the model, got {unknown}")
    on_chain = [joint_names[j] for j in chain if joint_names[j] in locked]
    if on_chain:
        raise InvalidInput("locked_joints", f"joints off the chain, {on_chain[0]!r} is on it")
    qpos = np.clip(np.zeros(len(joint_names)), lower, upper)
    for j, joint in enumerate(joint_names):
        if joint in locked:
            qpos[j] = float(locked[joint])
    return qpos


def _as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """Return consecutive indices as the equal slice, other indices unchanged."""
    first, last = int(indices[0]), int(indices[-1])
    if last - first + 1 == indices.size:
        return slice(first, last + 1)
    return indices


def _index_frames(
    model: mujoco.MjModel, geom_frames: bool
) -> tuple[list[tuple[int, int]], dict[str, int]]:
    frames: list[tuple[int, int]] = []
    ids: dict[str, int] = {}
    for kind, count, accessor in (
        (_SITE, model.nsite, model.site),
        (_BODY, model.nbody, model.body),
        (_GEOM, model.ngeom if geom_frames else 0, model.geom),
    ):
        for index in range(count):
            name = accessor(index).name
            if name and name not in ids:
                ids[name] = len(frames)
                frames.append((kind, index))
    return frames, ids


def load_mjcf(
    source: str | os.PathLike[str],
    tip_frame: str,
    base_frame: str | None = None,
    velocity_limits: Mapping[str, float] | None = None,
    name: str | None = None,
    locked_joints: Mapping[str, float] | None = None,
) -> MujocoRobot:
    """Load a MuJoCo (MJCF) model as a :class:`MujocoRobot`.

    Args:
        source: Path to an ``.xml`` file, or the MJCF text itself.
        tip_frame: Site, body or geom at the end of the chain.
        base_frame: Body or site in which poses are expressed (default: the world body).
        velocity_limits: Joint velocity limits [rad/s or m/s] by joint name
            (MJCF has none; default: unlimited).
        name: Robot name (default: the model's name).
        locked_joints: Values [rad or m] for joints off the chain (default 0,
            clipped into range).

    Raises:
        ModelError: MuJoCo cannot compile the model, it has free or ball
            joints, or no joint moves the tip relative to the base.
        UnknownFrame: ``tip_frame`` or ``base_frame`` does not exist.
        InvalidInput: ``locked_joints`` or ``velocity_limits`` names a joint
            the model does not have (or, for ``locked_joints``, one on the chain).
    """
    model = _read_mjcf(
        source, mujoco.MjModel.from_xml_string, mujoco.MjModel.from_xml_path, "compile"
    )
    return MujocoRobot(
        model,
        name=name or _model_name(model),
        tip_frame=tip_frame,
        base_frame=base_frame,
        velocity_limits=velocity_limits,
        locked_joints=locked_joints,
        mjcf=str(source),
    )


def mjcf_tip_candidates(source: str | os.PathLike[str]) -> list[str]:
    """Return the MJCF's sites and leaf bodies that a joint moves, in model order.

    These are likely tip frames. The model is parsed, not compiled, so mesh
    files need not exist. Unnamed sites and bodies cannot be addressed and are
    left out.

    Raises:
        ModelError: MuJoCo cannot parse the model.
    """
    spec = _read_mjcf(source, mujoco.MjSpec.from_string, mujoco.MjSpec.from_file, "parse")
    candidates: list[str] = []
    pending = [(body, False) for body in spec.worldbody.bodies]
    while pending:
        body, moved = pending.pop(0)
        moved = moved or len(body.joints) > 0
        if moved:
            candidates += [site.name for site in body.sites if site.name]
            if not body.bodies and body.name:
                candidates.append(body.name)
        pending[:0] = [(child, moved) for child in body.bodies]
    return list(dict.fromkeys(candidates))


def _read_mjcf(
    source: str | os.PathLike[str],
    from_text: Callable[[str], _Read],
    from_path: Callable[[str], _Read],
    action: str,
) -> _Read:
    """Return what MuJoCo reads from an MJCF source; its refusal as a :class:`ModelError`.

    Args:
        source: Path to an ``.xml`` file, or the MJCF text itself.
        from_text: MuJoCo's reader of MJCF text.
        from_path: MuJoCo's reader of an MJCF file.
        action: What the reader does, for the message (``"compile"``, ``"parse"``).
    """
    text = str(source)
    try:
        return from_text(text) if text.lstrip().startswith("<") else from_path(text)
    except ValueError as exc:
        message = f"source: MuJoCo cannot {action} the model: {exc}"
        raise ModelError(message, field="source") from exc


def _model_name(model: mujoco.MjModel) -> str:
    raw = bytes(model.names)
    return raw[: raw.index(b"\0")].decode() or "mujoco"
