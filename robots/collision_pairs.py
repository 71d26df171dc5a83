"""Which pairs of links are checked for self-collision.

Every pair of links that are not adjacent, less the pairs an SRDF's
``<disable_collisions>`` names. Links are compared by the joint that moves
them (after locking, a link fixed to another moves with the same joint):
two links are adjacent when they move with the same joint (they never move
apart) or with joints of which one is the other's parent (they touch at the
joint that connects them).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from typing import NamedTuple

from .errors import ModelError

LinkPair = tuple[str, str]


class CollisionPairCounts(NamedTuple):
    """How a robot's pairs of links with collision geometry divide.

    ``checked + adjacent + disabled`` is every pair of such links.

    Attributes:
        checked: The pairs checked for self-collision.
        adjacent: The pairs left out as adjacent.
        disabled: The pairs that are not adjacent but are left out: by the
            SRDF's ``disable_collisions`` (MuJoCo: by the model's
            ``<exclude>``, or because no geom pair of theirs passes
            ``contype``/``conaffinity``).
    """

    checked: int
    adjacent: int
    disabled: int


def pair_counts(
    link_joints: Mapping[str, int],
    parents: Sequence[int],
    checked: Sequence[LinkPair],
) -> CollisionPairCounts:
    """Return how the pairs of ``link_joints``' links divide, given the ``checked`` ones.

    Args:
        link_joints: Each link that has collision geometry, and the joint that moves it.
        parents: Each joint's parent joint id.
        checked: The link pairs that are checked.
    """
    links = list(link_joints)
    adjacent_count = sum(
        adjacent(link_joints[a], link_joints[b], parents)
        for i, a in enumerate(links)
        for b in links[i + 1 :]
    )
    total = len(links) * (len(links) - 1) // 2
    return CollisionPairCounts(len(checked), adjacent_count, total - adjacent_count - len(checked))


def adjacent(joint_a: int, joint_b: int, parents: Sequence[int]) -> bool:
    """Return whether links moved by ``joint_a`` and ``joint_b`` are adjacent.

    Args:
        joint_a: Id of the joint that moves the first link (0: the world).
        joint_b: Id of the joint that moves the second link.
        parents: Each joint's parent joint id (``pinocchio.Model.parents``).
    """
    return (
        joint_a == joint_b
        or (joint_a != 0 and parents[joint_a] == joint_b)
        or (joint_b != 0 and parents[joint_b] == joint_a)
    )


def srdf_disabled_pairs(srdf: str | os.PathLike[str]) -> frozenset[frozenset[str]]:
    """Return the link pairs of an SRDF's ``<disable_collisions>``, each as an unordered set.

    Raises:
        ModelError: The file cannot be read or is not valid XML (field ``srdf``).
    """
    try:
        root = ET.parse(os.fspath(srdf)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"srdf: cannot read SRDF {str(srdf)!r}: {exc}", field="srdf") from exc
    return frozenset(
        frozenset((element.get("link1", ""), element.get("link2", "")))
        for element in root.iter("disable_collisions")
    )


def self_collision_pairs(
    link_joints: Mapping[str, int],
    parents: Sequence[int],
    disabled: frozenset[frozenset[str]] = frozenset(),
) -> list[LinkPair]:
    """Return the link pairs to check, in the order of ``link_joints``.

    Args:
        link_joints: Each link that has collision geometry, and the joint that moves it.
        parents: Each joint's parent joint id.
        disabled: Unordered link pairs never to check (from an SRDF); names of
            links the model does not have are ignored, as SRDFs often cover a
            larger robot than the loaded chain.
    """
    links = list(link_joints)
    return [
        (a, b)
        for i, a in enumerate(links)
        for b in links[i + 1 :]
        if not adjacent(link_joints[a], link_joints[b], parents)
        and frozenset((a, b)) not in disabled
    ]
