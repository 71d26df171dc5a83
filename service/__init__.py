"""The zenoh service: protocol, worker, client and command line."""

__all__: list[str] = []
