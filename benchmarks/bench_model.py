"""CPU forward time and parameter counts of the VG-SAF reference model, for every config.

Run: ``.venv/bin/python benchmarks/bench_model.py [--repeat N] [--threads T] [--json PATH]``.
Each config is built (weights from a fixed torch.Generator), put in eval mode and run under
``torch.inference_mode`` on one frame at the paper's resolution (RGB 3 x 160 x 704, BEV 2 x 256 x 256,
goal 2); the figure is the median (and minimum) wall time of ``--repeat`` forwards after two warm-ups.
The table is Markdown, ready for the README.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from corruptkit.torch import VGSAF, configs


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def bench(name: str, repeat: int, batch: int) -> dict[str, Any]:
    cfg = configs[name]
    t0 = time.perf_counter()
    model = VGSAF(name, generator=torch.Generator().manual_seed(0)).eval()
    build_s = time.perf_counter() - t0
    g = torch.Generator().manual_seed(1)
    rgb = torch.rand(batch, 3, *cfg.rgb_size, generator=g)
    bev = torch.rand(batch, 2, *cfg.bev_size, generator=g)
    goal = torch.randn(batch, 2, generator=g)
    times = []
    with torch.inference_mode():
        for _ in range(2):
            model(rgb, bev, goal)
        for _ in range(repeat):
            t = time.perf_counter()
            model(rgb, bev, goal)
            times.append(time.perf_counter() - t)
    return {
        "config": name,
        "batch": batch,
        "params_total": count(model),
        "params_camera": count(model.camera),
        "params_lidar": count(model.lidar),
        "params_fusion": count(model.fusion),
        "build_s": build_s,
        "median_ms_per_frame": 1e3 * statistics.median(times) / batch,
        "min_ms_per_frame": 1e3 * min(times) / batch,
        "runs": repeat,
    }


def table(results: list[dict[str, Any]], threads: int) -> str:
    lines = [
        "| config | params (total) | camera | LiDAR | fusion | forward / frame, median (min) | batch | threads |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['config']} | {r['params_total'] / 1e6:.2f} M | {r['params_camera'] / 1e6:.2f} M | "
            f"{r['params_lidar'] / 1e6:.2f} M | {r['params_fusion'] / 1e6:.3f} M | "
            f"{r['median_ms_per_frame']:.1f} ms ({r['min_ms_per_frame']:.1f}) | {r['batch']} | {threads} |"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=0, help="timed forwards per config (default: 30 tiny, 7 paper)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--batch", type=int, default=1, help="frames per forward (the figure is per frame)")
    ap.add_argument("--configs", nargs="+", default=sorted(configs, key=lambda n: n != "tiny"))
    ap.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    for name in args.configs:
        repeat = args.repeat or (30 if name == "tiny" else 7)
        results.append(bench(name, repeat, args.batch))
    print(table(results, args.threads))
    print(f"\ntorch {torch.__version__}, CPU, inference_mode, RGB 3x160x704 + BEV 2x256x256")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"threads": args.threads, "torch": torch.__version__, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
