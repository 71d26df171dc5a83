"""zenoh configuration of workers and clients: the embedded default and its overrides.

A worker's configuration is built in three layers, later ones winning:

1. the embedded default :data:`DEFAULT_CONFIG` (peer mode, listening on
   ``tcp/127.0.0.1:7447``, multicast scouting off), or instead a zenoh config
   file given with ``--config`` (passed through untouched, so TLS, user/password
   authentication and access control work as zenoh documents them; keys the
   file omits take zenoh's own defaults);
2. ``--mode``, ``--listen`` and ``--connect`` when given, written with
   ``zenoh.Config.insert_json5``. ``--mode client`` without ``--listen`` also
   empties the listen endpoints: zenoh listens in client mode too, and two
   client-mode workers on one host must not both take the default endpoint.

A client's default is the same without listening: peer mode, connected to
``tcp/127.0.0.1:7447``, multicast scouting off. ``qpik router``'s default is
:data:`ROUTER_CONFIG`: a zenoh router on the same endpoint, multicast scouting off.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh
from qpik.robots.errors import InvalidInput

#: Where ``qpik serve`` listens and where a :class:`~qpik.service.Client` connects by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: Key expression prefix of every qpik key (``<prefix>/<robot>/<endpoint>``).
DEFAULT_PREFIX = "qpik"

#: zenoh modes accepted by ``--mode``.
MODES = ("peer", "client", "router")

#: The worker's embedded default zenoh configuration (JSON5).
DEFAULT_CONFIG = f"""{{
  // qpik worker default: a peer on loopback, found only by explicit endpoints.
  mode: "peer",
  listen: {{ endpoints: ["{DEFAULT_ENDPOINT}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
}}"""


#: ``qpik router``'s embedded default zenoh configuration (JSON5).
ROUTER_CONFIG = f"""{{
  // qpik router default: a zenoh router on loopback, found only by explicit endpoints.
  mode: "router",
  listen: {{ endpoints: ["{DEFAULT_ENDPOINT}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
}}"""


def _endpoints(values: Sequence[str], field: str) -> str:
    for value in values:
        if not isinstance(value, str) or "/" not in value:
            raise InvalidInput(field, "zenoh endpoints such as 'tcp/127.0.0.1:7447'", repr(value))
    return json.dumps(list(values))


def build_config(
    *,
    config_file: str | Path | None = None,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    default: str = DEFAULT_CONFIG,
) -> zenoh.Config:
    """Return a zenoh config: ``config_file`` (else ``default``), then the overrides.

    Args:
        config_file: A zenoh JSON5 config file, used instead of ``default``.
        mode: ``"peer"``, ``"client"`` or ``"router"`` (None: keep the base's).
        listen: Endpoints to listen on, replacing the base's (None: keep them).
        connect: Endpoints to connect to, replacing the base's (None: keep them).
        default: The JSON5 text used when no file is given.

    Raises:
        InvalidInput: Unreadable or invalid config file, unknown mode, or a
            malformed endpoint.
    """
    if config_file is not None:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh raises ZError or OSError-like errors from Rust
            raise InvalidInput(
                "config", "a readable zenoh JSON5 config file", f"{config_file}: {exc}"
            ) from exc
    else:
        config = zenoh.Config.from_json5(default)
    if mode is not None:
        if mode not in MODES:
            raise InvalidInput("mode", f"one of {list(MODES)}", repr(mode))
        config.insert_json5("mode", json.dumps(mode))
        if mode == "client" and listen is None:
            listen = []
    if listen is not None:
        config.insert_json5("listen/endpoints", _endpoints(listen, "listen"))
    if connect is not None:
        config.insert_json5("connect/endpoints", _endpoints(connect, "connect"))
    return config


def client_config(
    *,
    connect: str | Sequence[str] | None = None,
    config: zenoh.Config | str | Path | None = None,
) -> zenoh.Config:
    """Return a client session's config.

    Args:
        connect: Endpoint or endpoints of workers or routers (default:
            :data:`DEFAULT_ENDPOINT` when no ``config`` is given).
        config: A ``zenoh.Config``, or a zenoh JSON5 config file, instead of
            the default peer set-up; ``connect`` still overrides its endpoints.
    """
    endpoints = [connect] if isinstance(connect, str) else connect
    if isinstance(config, zenoh.Config):
        if endpoints is not None:
            config.insert_json5("connect/endpoints", _endpoints(endpoints, "connect"))
        return config
    if config is None and endpoints is None:
        endpoints = [DEFAULT_ENDPOINT]
    return build_config(
        config_file=config,
        connect=endpoints,
        listen=[] if config is None else None,
        default=DEFAULT_CONFIG,
    )


def listen_endpoints(config: zenoh.Config) -> list[str]:
    """Return the endpoints a config listens on, in its mode (for log lines and errors)."""
    return _configured_endpoints(config, "listen")


def connect_endpoints(config: zenoh.Config) -> list[str]:
    """Return the endpoints a config connects to, in its mode (for error messages)."""
    return _configured_endpoints(config, "connect")


def _configured_endpoints(config: zenoh.Config, section: str) -> list[str]:
    # zenoh stores endpoints as a list, or as one list per mode ({"router": [...], "peer":
    # [...]}: its own defaults, where a mode missing from the object has none).
    try:
        mode = json.loads(config.get_json("mode")) or "peer"  # null: zenoh's default mode
        value = json.loads(config.get_json(f"{section}/endpoints"))
    except Exception:  # zenoh raises ZError for a key it does not hold
        return []
    if isinstance(value, dict):
        value = value.get(mode)
    return [str(endpoint) for endpoint in value or []]
