"""The life of a qpik process's zenoh sessions: opening, receiving, closing at exit.

Three things a worker's and a client's session need beyond ``zenoh.open``:

* :func:`open_session` reports a listen endpoint that another process holds as
  :class:`EndpointInUse`, one line that names it and says how to choose another,
  instead of zenoh's error (which quotes its Rust sources);
* :func:`serve` runs a callback on each query or sample an entity receives, one after
  the other, on a daemon thread of its own. zenoh-python does the same for a Python
  callback (through its default channel, on a thread of its own), but its thread is not a
  daemon and ends only when the entity is undeclared, so a script that ends without
  closing its session would wait for it at exit forever;
* :func:`close_at_exit` closes a worker or client that is still open when the interpreter
  exits, as a ``with`` block would have: after the program's own threads have ended
  (``atexit``), so a thread still using it is never cut off.
"""

from __future__ import annotations

import atexit
import logging
import re
import threading
import time
import weakref
from collections.abc import Callable, Iterable
from typing import Any, Protocol, TypeVar

import zenoh
from qpik.robots.errors import QpikError

from .config import listen_endpoints

logger = logging.getLogger(__name__)

_Entity = TypeVar("_Entity", bound=Iterable[Any])

#: How the operating system words EADDRINUSE in the error zenoh passes on (Linux, macOS, Windows).
_IN_USE = re.compile(r"address already in use|os error (98|48|10048)\b", re.IGNORECASE)

#: The endpoint zenoh names in that error (``... listener bound to tcp/127.0.0.1:7447: [...``).
_BOUND_TO = re.compile(r"bound to (\S+):\s")


class EndpointInUse(QpikError, OSError):
    """A listen endpoint that another process already listens on.

    Attributes:
        endpoint: The endpoint, as configured (e.g. ``"tcp/127.0.0.1:7447"``).
    """

    code = "invalid_request"

    def __init__(self, endpoint: str) -> None:
        host = endpoint.rpartition(":")[0] if re.search(r":\d+$", endpoint) else ""
        choose = (
            f"choose a free port with --listen {host}:<port>, or --listen {host}:0 for one "
            "the system picks (reachable then only through --connect)"
            if host
            else "choose another endpoint with --listen"
        )
        QpikError.__init__(  # super() is OSError's to mypy, which takes no field
            self,
            f"listen: {endpoint} is already in use by another process; {choose}",
            field="listen",
        )
        self.endpoint = endpoint


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a zenoh session, reporting a listen endpoint in use as :class:`EndpointInUse`.

    Raises:
        EndpointInUse: Another process listens on one of the config's listen endpoints.
        zenoh.ZError: zenoh failed otherwise (e.g. a client-mode session that reached
            no router).
    """
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        text = str(exc)
        if _IN_USE.search(text) is None:
            raise
        named = [endpoint for endpoint in listen_endpoints(config) if endpoint in text]
        bound = _BOUND_TO.search(text)
        endpoint = named[0] if named else bound.group(1) if bound else "a listen endpoint"
        raise EndpointInUse(endpoint) from exc


def serve(entity: _Entity, callback: Callable[[Any], None], name: str) -> _Entity:
    """Run ``callback`` on each item ``entity`` receives, in order, on a daemon thread.

    Args:
        entity: A queryable or subscriber declared with zenoh's default handler (a
            FIFO channel); the thread ends when it is undeclared or its session closes.
        callback: Called with each query or sample; an exception it raises is logged
            and the thread goes on.
        name: The thread's name.

    Returns:
        ``entity``, for the caller to keep and undeclare.
    """
    thread = threading.Thread(target=_deliver, args=(entity, callback), name=name, daemon=True)
    thread.start()
    _DELIVERING.add(thread)
    return entity


def _deliver(entity: Iterable[Any], callback: Callable[[Any], None]) -> None:
    for item in entity:  # zenoh's iterator stops when the channel closes
        try:
            callback(item)
        except Exception:
            logger.exception(
                "unexpected error in the callback of %s", threading.current_thread().name
            )


class _Closable(Protocol):
    def close(self) -> None: ...


#: Workers and clients opened and not closed yet (held weakly: one that is collected is gone).
_OPEN: weakref.WeakSet[_Closable] = weakref.WeakSet()

#: The threads of :func:`serve` (held weakly: one that has ended and is collected is gone).
_DELIVERING: weakref.WeakSet[threading.Thread] = weakref.WeakSet()

#: How long the exit waits for the threads of :func:`serve` to leave zenoh [s].
EXIT_JOIN_TIMEOUT = 2.0


def close_at_exit(resource: _Closable) -> None:
    """Have ``resource.close()`` called at interpreter exit unless :func:`closed` says it was."""
    _OPEN.add(resource)


def closed(resource: _Closable) -> None:
    """Forget ``resource``: it was closed (a no-op for one never registered)."""
    _OPEN.discard(resource)


@atexit.register
def _close_open() -> None:
    for resource in list(_OPEN):
        try:
            resource.close()
        except Exception:
            logger.exception("closing %s at exit failed", type(resource).__name__)
    # A daemon thread still inside zenoh's receive when the interpreter finalizes is ended
    # by pthread_exit on its way back to Python, an unwind that the Rust frames stop with an
    # abort ("FATAL: exception not rethrown", exit code -6, once in about fifteen exits of a
    # script that leaves a worker open): the channels are closed now, so wait for them.
    deadline = time.monotonic() + EXIT_JOIN_TIMEOUT
    for thread in list(_DELIVERING):
        if thread is not threading.current_thread():
            thread.join(max(0.0, deadline - time.monotonic()))
