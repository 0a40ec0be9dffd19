"""How honest the masks are: the camera part (``fidelity_camera.py``) and, where present, the LiDAR
part (``fidelity_lidar.py``), one after the other.

Run: ``.venv/bin/python benchmarks/fidelity.py [camera options, see fidelity_camera.py --help]``.
Each part prints its Markdown table and writes its JSON under ``benchmarks/results/``
(``fidelity_camera.json``, and the LiDAR part's own file).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent


def _load(name: str) -> ModuleType | None:
    path = HERE / f"{name}.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(f"_fidelity_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    camera = _load("fidelity_camera")
    assert camera is not None, "benchmarks/fidelity_camera.py is missing"
    print("## Camera\n", flush=True)
    rc = int(camera.main(argv) or 0)
    lidar = _load("fidelity_lidar")
    if lidar is not None:
        print("\n## LiDAR\n", flush=True)
        saved, sys.argv = sys.argv, [str(HERE / "fidelity_lidar.py")]
        try:
            rc = max(rc, int(lidar.main() or 0))
        finally:
            sys.argv = saved
    return rc


if __name__ == "__main__":
    sys.exit(main())
