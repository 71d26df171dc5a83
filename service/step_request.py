"""Where ``bench/service.py`` imports the ``step`` parser from: :mod:`qpik.service.requests.step`.

The request, its fields and its parser live in that module; this name stays while
the benchmark still imports it.
"""

from .requests.step import parse_step

__all__ = ["parse_step"]
