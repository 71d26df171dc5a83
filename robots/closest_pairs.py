"""The pairs that ``distances`` reports, from the geometry pairs it measured.

Both collision backends measure candidate geometry pairs in an order where
the pairs of one group (a link pair, or a link and an obstacle) come one
after another, and report either every pair within ``max_distance`` or, per
group, the closest one (the first of equals, as ``min`` picks).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Iterator
from typing import TypeVar

Item = TypeVar("Item")
Group = TypeVar("Group", bound=Hashable)
Result = TypeVar("Result")


def closest_per_group(
    candidates: Iterable[tuple[Group, Item]],
    measure: Callable[[Item], tuple[float, Result]],
    max_distance: float,
    per_geometry: bool,
) -> Iterator[tuple[Group, Result]]:
    """Yield ``(group, result)`` for the measured pairs within ``max_distance`` [m].

    Args:
        candidates: ``(group, item)`` in order, a group's items consecutive.
        measure: Returns an item's distance [m] and result. A result may live
            in storage that measuring an item of a later group reuses: a
            group's closest is yielded before the next group is measured.
        max_distance: Pairs farther apart are left out [m].
        per_geometry: Whether every pair within reach is yielded, rather than
            each group's closest.
    """
    best: tuple[Group, Result] | None = None
    best_distance = 0.0
    for group, item in candidates:
        if best is not None and group != best[0]:
            yield best
            best = None
        distance, result = measure(item)
        if distance > max_distance:
            continue
        if per_geometry:
            yield group, result
        elif best is None or distance < best_distance:
            best, best_distance = (group, result), distance
    if best is not None:
        yield best
