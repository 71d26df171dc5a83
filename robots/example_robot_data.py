"""Where the installed ``example-robot-data`` package keeps its robots and meshes."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

from .errors import ModelError


def robots_folder() -> Path:
    """Return the ``robots`` folder that the installed example-robot-data ships."""
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelError("example-robot-data is not installed") from exc
    for file in distribution.files or ():
        parts = Path(str(file)).parts
        if "example-robot-data" in parts and "robots" in parts:
            cut = parts.index("robots", parts.index("example-robot-data"))
            return Path(str(distribution.locate_file(Path(*parts[: cut + 1]))))
    raise ModelError("example-robot-data ships no robots folder")


def package_folder() -> Path | None:
    """Return the folder that holds ``example-robot-data/`` (resolves its ``package://``).

    None when the package is not installed: a user's URDF then needs its own
    ``package_dirs``.
    """
    try:
        return robots_folder().parent.parent
    except ModelError:
        return None
