"""Packaging: the user's layout installs under the corruptkit name only, with every sub-package listed."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"corruptkit": "corruptkit", "cli": "corruptkit.cli", "datasets": "corruptkit.datasets", "catalog": "corruptkit.catalog_data"}


def _config():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_subpackage_is_listed():
    listed = set(_config()["packages"])
    found = set()
    for folder, name in FOLDERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join([name, *rel.parts]) if rel.parts else name)
    assert found <= listed, f"add to pyproject [tool.setuptools] packages: {sorted(found - listed)}"


def test_folders_map_into_the_package():
    mapping = _config()["package-dir"]
    assert mapping["corruptkit.cli"] == "cli" and mapping["corruptkit.datasets"] == "datasets"
    assert not any(name in ("cli", "datasets", "catalog") for name in _config()["packages"])


def test_import_is_light():
    code = "import sys, corruptkit; print(sorted(m for m in ('torch', 'open3d', 'pyarrow', 'ray', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    assert out.stdout.strip() == "[]"


def test_console_script():
    out = subprocess.run([str(Path(sys.executable).parent / "corruptkit"), "--version"], capture_output=True, text=True, check=True)
    assert "corruptkit" in out.stdout
