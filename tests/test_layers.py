"""The layers (docs/developing.md), enforced: the import-linter contracts in pyproject.toml.

Reference: import-linter (independent tool, reads function-level imports too). The contract
must pass on the tree, and must fail when a layer is broken on purpose (a copy of the
package with one upward import added), so the test cannot pass vacuously.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    return subprocess.run([str(LINT), str(root / "pyproject.toml"), "--no-cache"],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300)


def _copy_tree(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    shutil.copytree(REPO / "src", root / "src", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
    return root


def test_layer_contracts_hold():
    r = _lint(REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


@pytest.mark.parametrize(
    "module, bad_import",
    [
        ("geometry/camera.py", "from monostereo.pipeline import stages"),  # core importing the pipeline
        ("products/ortho.py", "from monostereo.io import raster"),  # a domain package doing file I/O
        ("pipeline/stages.py", "from monostereo.cli import common"),  # the pipeline importing the CLI
    ],
)
def test_an_upward_import_breaks_the_layer_contract(tmp_path, module, bad_import):
    root = _copy_tree(tmp_path)
    path = root / "src" / "monostereo" / module
    path.write_text(path.read_text() + f"\n\ndef _upward():  # deliberate layer violation\n    {bad_import}\n")
    r = _lint(root)
    assert r.returncode != 0
    assert "monostereo layers BROKEN" in r.stdout


def test_an_import_cycle_inside_a_package_breaks_the_acyclic_contract(tmp_path):
    root = _copy_tree(tmp_path)
    path = root / "src" / "monostereo" / "planet" / "frames.py"
    path.write_text(path.read_text() + "\n\ndef _cycle():\n    from monostereo.planet import crs\n")
    r = _lint(root)
    assert r.returncode != 0
    assert "no import cycles between the modules of a package BROKEN" in r.stdout
