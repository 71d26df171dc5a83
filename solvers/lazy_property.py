"""``lazy_property``: a value computed on first access, then an ordinary attribute.

``functools.cached_property`` does the same, but on Python 3.11 it takes a lock
on every first access (removed in 3.12), which costs about a microsecond: more
than some of the step reports it would cache. A :class:`~qpik.solvers.StepResult`
belongs to one thread, so the lock buys nothing here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar, overload

T = TypeVar("T")


class lazy_property(Generic[T]):  # noqa: N801 - named like the decorator it replaces
    """A non-data descriptor: the first ``obj.name`` calls ``func(obj)`` and stores the value.

    The value goes into ``obj.__dict__`` under the same name, so later reads find
    it there and never reach the descriptor again (like ``cached_property``).
    """

    def __init__(self, func: Callable[[Any], T]) -> None:
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> lazy_property[T]: ...

    @overload
    def __get__(self, obj: object, owner: type | None = None) -> T: ...

    def __get__(self, obj: object | None, owner: type | None = None) -> T | lazy_property[T]:
        if obj is None:
            return self
        value = self.func(obj)
        obj.__dict__[self.name] = value
        return value
