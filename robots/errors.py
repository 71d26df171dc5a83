"""The one exception hierarchy of qpik.

Every error that qpik raises on purpose derives from :class:`QpikError`. Each
class carries a ``code``, the error code the service puts on the wire, so a
library user and a network client see the same story. The solvers add their
own subclasses (``qpik.solvers.errors``); the service maps ``code`` onto its
replies and adds nothing but the transport.
"""

from __future__ import annotations

from typing import Any


class QpikError(Exception):
    """Root of every error qpik raises on purpose.

    Attributes:
        code: Machine-readable error code, as the service sends it.
        field: Name of the offending input field, when one is to blame.
    """

    code = "internal"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def to_dict(self) -> dict[str, Any]:
        """Return the error as the service's ``{"code", "message", "field"?}`` body."""
        body: dict[str, Any] = {"code": self.code, "message": self.message}
        if self.field is not None:
            body["field"] = self.field
        return body


class InvalidInput(QpikError, ValueError):
    """An input has the wrong type, shape or value.

    Attributes:
        expected: What the field should have been (e.g. ``"7 finite floats"``).
    """

    code = "invalid_request"

    def __init__(self, field: str, expected: str, got: str | None = None) -> None:
        message = f"{field}: expected {expected}"
        if got is not None:
            message += f", got {got}"
        super().__init__(message, field=field)
        self.expected = expected
        self.got = got


class UnknownRobot(QpikError, LookupError):
    """A robot name that is not bundled or not served."""

    code = "unknown_robot"

    def __init__(self, name: str, known: list[str] | tuple[str, ...], field: str = "robot") -> None:
        super().__init__(
            f"{field}: unknown robot {name!r}; expected one of {sorted(known)}", field=field
        )
        self.name = name
        self.known = tuple(known)


class UnknownFrame(QpikError, LookupError):
    """A frame name that the robot model does not have."""

    code = "unknown_frame"

    def __init__(self, name: str, robot: str, field: str = "frame") -> None:
        super().__init__(
            f"{field}: robot {robot!r} has no frame {name!r} (see Robot.frames)", field=field
        )
        self.name = name
        self.robot = robot


class ModelError(QpikError):
    """A robot model could not be built (bad URDF, missing frame, unsupported joint)."""

    code = "invalid_request"


class MissingTipFrame(ModelError):
    """A URDF or MJCF file named without the tip frame that ends its chain.

    Attributes:
        source: The model file's path, as given.
        kind: ``"URDF"`` or ``"MJCF"``.
        candidates: Frames that can end a chain (a URDF's leaf links, an MJCF's
            sites and leaf bodies, each moved by a joint), or None when the file
            could not be read to list them.
    """

    #: Per kind: the loader a library user calls, and what the candidates are.
    KINDS = {"URDF": ("load_urdf", "leaf links"), "MJCF": ("load_mjcf", "sites and leaf bodies")}

    def __init__(
        self,
        source: str,
        kind: str,
        candidates: list[str] | tuple[str, ...] | None,
        field: str = "robot",
        unreadable: str | None = None,
    ) -> None:
        loader, what = self.KINDS[kind]
        message = (
            f"{field}: {kind} file {source!r} needs its tip frame: give it as "
            f"{source + ':TIP'!r} (in Python: {loader}(path, tip_frame))"
        )
        if candidates:
            message += f"; candidate tips, its {what}: {list(candidates)}"
        elif candidates is not None:
            message += f"; it has no {what} moved by a joint"
        else:
            message += f"; its {what} cannot be listed: {unreadable}"
        super().__init__(message, field=field)
        self.source = source
        self.kind = kind
        self.candidates = None if candidates is None else tuple(candidates)


class RepresentationSingularity(QpikError, ArithmeticError):
    """An orientation representation is singular here (e.g. ZYZ Euler at sin(theta) = 0).

    Attributes:
        representation: Name of the representation (``"zyz"``, ``"rpy"``).
        value: The measure that vanished (``sin(theta)`` or ``cos(theta)``).
    """

    code = "invalid_request"

    def __init__(self, representation: str, value: float, field: str = "angles") -> None:
        super().__init__(
            f"{field}: {representation} angles are at a representation singularity "
            f"(|{value:.3e}| below tolerance); use another representation",
            field=field,
        )
        self.representation = representation
        self.value = value
