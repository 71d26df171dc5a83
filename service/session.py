"""The life of a qpik process's zenoh sessions: opening them.

What a worker's and a client's session need beyond ``zenoh.open``:

* :func:`open_session` reports a listen endpoint that another process holds as
  :class:`EndpointInUse`, one line that names it and says how to choose another,
  instead of zenoh's error (which quotes its Rust sources).
"""

from __future__ import annotations

import logging
import re

import zenoh
from qpik.robots.errors import QpikError

from .config import listen_endpoints

logger = logging.getLogger(__name__)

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
