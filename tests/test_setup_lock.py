"""The Makefile's set-up is safe when `make serve` and `make test` start at once.

The real Makefile runs in a scratch folder holding a package with no
dependencies, so the set-up is fast but every step is the real one: two
``make setup`` at the same moment create one virtualenv, install into it, and
both succeed; a third finds the stamp fresh and installs nothing.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PYPROJECT = """\
[build-system]
requires = ["setuptools"]
build-backend = "setuptools.build_meta"

[project]
name = "setup-lock-probe"
version = "0"

[project.optional-dependencies]
test = []

[tool.setuptools]
py-modules = []
"""


def test_two_setups_started_together_both_succeed(tmp_path: Path) -> None:
    shutil.copy(REPO / "Makefile", tmp_path / "Makefile")
    (tmp_path / "pyproject.toml").write_text(PYPROJECT)
    command = ["make", "--no-print-directory", "setup", f"PYTHON={sys.executable}"]
    runs = [
        subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for _ in range(2)
    ]
    outputs = [run.communicate(timeout=600)[0].decode() for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    venv_python = tmp_path / ".venv" / "bin" / "python"
    pip = subprocess.run(
        [venv_python, "-m", "pip", "show", "setup-lock-probe"], capture_output=True
    )
    assert pip.returncode == 0, pip.stderr.decode()
    stamp = tmp_path / ".venv" / ".installed"
    assert stamp.is_file()
    installed_at = stamp.stat().st_mtime_ns

    again = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stdout + again.stderr
    assert stamp.stat().st_mtime_ns == installed_at  # nothing was installed again
