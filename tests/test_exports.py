"""Every subpackage exports a sorted ``__all__`` whose names all resolve."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

ROOTS = ("qpik.robots", "qpik.solvers", "qpik.service")


def packages() -> list[str]:
    names = []
    for root in ROOTS:
        module = importlib.import_module(root)
        names.append(root)
        for info in pkgutil.walk_packages(module.__path__, prefix=root + "."):
            if info.ispkg:
                names.append(info.name)
    return names


@pytest.mark.parametrize("name", packages())
def test_all_is_sorted_and_resolves(name):
    module = importlib.import_module(name)
    exported = module.__all__
    assert list(exported) == sorted(exported), f"{name}.__all__ is not sorted"
    missing = [n for n in exported if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names missing objects: {missing}"


def test_no_generic_top_level_modules(tmp_path):
    """Outside the repository, only ``qpik.*`` is importable (nothing generic installed)."""
    code = (
        "import importlib.util as u, qpik.robots;"
        "print([m for m in ('robots', 'solvers', 'service', 'bench') if u.find_spec(m)])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"
