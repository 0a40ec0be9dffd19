"""Run every benchmark script in this folder, one after another, and collect their tables.

    python benchmarks/run_all.py [--out benchmarks/results]

Each script prints a Markdown table and writes its numbers with ``--json``; this runner saves those
files under ``--out`` and prints all tables, so one command re-measures the README's figures.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

SCRIPTS = ["bench_camera.py", "bench_lidar.py", "bench_scene.py", "bench_generate.py", "bench_model.py"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results", help="folder for the JSON results")
    args = parser.parse_args()
    here = Path(__file__).parent
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in SCRIPTS:
        script = here / name
        if not script.exists():
            continue
        print(f"\n## {name}\n", flush=True)
        rc = subprocess.call([sys.executable, str(script), "--json", str(out / f"{script.stem}.json")])
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
