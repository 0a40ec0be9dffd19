"""Run every benchmark script in this folder, one after another, and collect their tables.

    python benchmarks/run_all.py [--out benchmarks/results]

Each script prints a Markdown table and writes its numbers with ``--json``; this runner saves those
files under ``--out`` and prints all tables, so one command re-measures the README's figures
(about 5 minutes on an idle 2-core machine; ``--only bench_camera.py ...`` runs a subset).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

SCRIPTS = ["bench_camera.py", "bench_scaling.py", "bench_lidar.py", "bench_scene.py", "bench_generate.py", "bench_model.py"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results", help="folder for the JSON results")
    parser.add_argument("--only", nargs="*", default=None, help="run only these scripts (e.g. bench_camera.py)")
    args = parser.parse_args()
    here = Path(__file__).parent
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in SCRIPTS if not args.only else [n if n.endswith(".py") else f"{n}.py" for n in args.only]:
        script = here / name
        if not script.exists():
            continue
        print(f"\n## {name}\n", flush=True)
        t = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script), "--json", str(out / f"{script.stem}.json")])
        print(f"\n({name}: {time.perf_counter() - t:.0f} s, exit {rc})", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
