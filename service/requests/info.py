"""The requests without fields: ``info`` (one robot) and ``robots`` (every served robot)."""

from __future__ import annotations

from typing import Any

from qpik.robots import Robot

from .fields import Fields

#: The fields of an ``info`` or ``robots`` request: none.
EMPTY_FIELDS = Fields(())


def parse_empty(body: dict[str, Any], robot: Robot | None = None) -> None:
    """Check a request that takes no fields: ``{}`` or no payload."""
    EMPTY_FIELDS.read(robot, body)  # type: ignore[arg-type]
