"""``CollisionShape``: one geometry of a robot's collision model, as a URDF states it."""

from __future__ import annotations

from typing import Literal, NamedTuple

#: The kinds of collision geometry.
ShapeKind = Literal["sphere", "box", "capsule", "cylinder", "convex", "mesh"]


class CollisionShape(NamedTuple):
    """One collision geometry of a robot.

    Attributes:
        link: The link it belongs to.
        kind: ``"sphere"``, ``"box"``, ``"capsule"``, ``"cylinder"``,
            ``"convex"`` (a mesh collided as its convex hull, as both backends
            collide meshes) or ``"mesh"`` (a triangle mesh collided as it is).
        size: In metres, as URDF gives them: a sphere's ``(radius,)``, a
            box's full edge lengths ``(x, y, z)``, a capsule's or cylinder's
            ``(radius, length)`` (a capsule's length that of its cylindrical
            part); for a convex hull or a mesh, the full edge lengths of its
            bounding box along the axes of the frame the URDF places it in
            (its mesh file's axes, scaled).
    """

    link: str
    kind: ShapeKind
    size: tuple[float, ...]
