r"""A frame's linear speed limit, as the faces of a dodecahedron inscribed in the speed ball.

The linear displacement of a frame over a step is, to first order, ``J_v dq``
(``J_v`` the linear rows of its Jacobian, base axes). ``||J_v dq|| <= v dt`` is
a ball, not linear; :class:`FrameVelocityLimit` keeps ``J_v dq`` in the
regular dodecahedron inscribed in that ball (its 20 vertices on the sphere):

.. math:: a_i^T J_v\,dq \le \rho\, v\, dt, \qquad i = 1 \dots 12,

with ``a_i`` the unit face normals (the directions of the icosahedron's
vertices, cyclic permutations of ``(0, \pm 1, \pm\varphi) / \sqrt{1 + \varphi^2}``)
and ``rho`` the dodecahedron's inradius over its circumradius,

.. math:: \rho = \frac{\varphi^2}{\sqrt 3 \sqrt{1 + \varphi^2}}
   = \sqrt{\frac{5 + 2\sqrt 5}{15}} \approx 0.7947.

Face distance ``rho v dt`` puts every vertex at distance ``v dt``: the
polytope lies inside the ball, so the speed never exceeds ``v``, and contains
the ball of radius ``rho v dt``, so at least ``0.795 v`` is allowed in every
direction (the full ``v`` towards a vertex). A cube would give ``1/sqrt 3 = 0.577``
with 6 rows; the icosahedron's 20 faces give the same 0.795 as these 12.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput

from ..checks import as_scalar
from ..kinematics import Kinematics
from .limit import Constraint, RowLimit

_PHI = (1.0 + math.sqrt(5.0)) / 2.0

#: The speed guaranteed in every direction, as a fraction of the limit: the
#: regular dodecahedron's inradius over its circumradius.
INSCRIBED_FRACTION = math.sqrt((5.0 + 2.0 * math.sqrt(5.0)) / 15.0)


def dodecahedron_normals() -> np.ndarray:
    """Return the 12 unit face normals (12, 3) of a regular dodecahedron centred at 0."""
    normals = []
    for s1 in (1.0, -1.0):
        for s2 in (_PHI, -_PHI):
            v = (0.0, s1, s2)
            normals.extend([v, (v[2], v[0], v[1]), (v[1], v[2], v[0])])
    return np.array(normals) / math.sqrt(1.0 + _PHI * _PHI)


_NORMALS = dodecahedron_normals()

#: The rows of one active limit: one per face.
FACES = _NORMALS.shape[0]


class FrameVelocityLimit(RowLimit):
    """``||v_frame|| <= max_linear_speed``, kept by 12 rows ``a_i^T J_v dq <= rho v dt``.

    See the module docstring for the rows and their ratio ``rho``
    (:data:`INSCRIBED_FRACTION`): the frame's linear speed (of its origin, to
    first order) never exceeds ``max_linear_speed`` and may reach at least
    ``rho max_linear_speed`` in every direction.

    Args:
        robot: The robot.
        frame: The frame whose origin is limited (default: the robot's tip frame).
        max_linear_speed: Largest linear speed of the frame [m/s], ``> 0``;
            ``inf`` gives no rows (the limit is inactive).

    Raises:
        InvalidInput: ``robot`` is not a Robot, ``frame`` not a string, or
            ``max_linear_speed`` non-positive, NaN or not a number.
        UnknownFrame: The robot has no such frame.
    """

    name = "frame_velocity"

    def __init__(self, robot: Robot, frame: str | None = None, *, max_linear_speed: Any) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInput("robot", "a qpik.robots.Robot", type(robot).__name__)
        super().__init__(robot.dof)
        if frame is None:
            frame = robot.tip_frame
        elif not isinstance(frame, str):
            raise InvalidInput("frame", "a frame name (str) or None", type(frame).__name__)
        robot.frame_id(frame, field="frame")
        self.frame = frame
        if isinstance(max_linear_speed, (float, np.floating)) and max_linear_speed == math.inf:
            self.max_linear_speed = math.inf
        else:
            self.max_linear_speed = as_scalar(
                max_linear_speed, "max_linear_speed", minimum=0.0, strict_minimum=True
            )
        self._last: tuple[float, float, np.ndarray] | None = None

    def __repr__(self) -> str:
        return (
            f"FrameVelocityLimit(frame={self.frame!r}, max_linear_speed={self.max_linear_speed!r})"
        )

    @property
    def face_speed(self) -> float:
        """The rows' speed ``rho v`` [m/s] (``inf``: no rows)."""
        return INSCRIBED_FRACTION * self.max_linear_speed

    def compute_constraint(
        self, kinematics: Kinematics, dt: float, velocity_previous: np.ndarray | None
    ) -> Constraint:
        """Return ``a_i^T J_v dq <= rho v dt`` (12 rows; none when ``v`` is ``inf``) [m]."""
        speed = self.face_speed
        if speed == math.inf:
            return Constraint()
        _, jacobian = kinematics.frame(self.frame)
        last = self._last
        if last is None or last[0] != dt or last[1] != speed:  # a control loop: one dt, keep h
            h = np.full(_NORMALS.shape[0], speed * dt)
            h.setflags(write=False)  # shared by every step of this dt and speed
            last = self._last = (dt, speed, h)
        return Constraint(_NORMALS @ jacobian[:3], last[2])
