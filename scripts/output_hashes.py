#!/usr/bin/env python
"""Hashes of everything a refactor must leave byte-identical: every mode's data, mask and params
(several seeds and targets, on the synthetic scene's image, BEV and point cloud), the augmentor's
draws, a tiny generated dataset (every shard's bytes and its manifest), and the rendered figures.

Usage::

    scripts/output_hashes.py [--root DIR] [--out hashes.json] [--compare before.json]

``--root`` runs the code of another checkout (e.g. a ``git worktree``) instead of the installed
package: the script lays the user's folders (``corruptkit/``, ``cli/`` -> ``corruptkit.cli``,
``datasets/`` -> ``corruptkit.datasets``, ``catalog/`` -> ``corruptkit.catalog_data``) out as one
package in a temporary folder and puts it first on ``sys.path`` of a child process. Compare two
runs with ``--compare``: it prints every key whose hash differs and exits 1 if any does.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

SEEDS = (0, 1, 2)
MAPPED = {"cli": "cli", "datasets": "datasets", "catalog_data": "catalog"}


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        if hasattr(p, "tobytes"):
            h.update(f"{p.dtype}{p.shape}".encode())
            h.update(p.tobytes())
        elif isinstance(p, bytes):
            h.update(p)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _mode_hashes(out: dict[str, str]) -> None:
    import corruptkit as ck
    from corruptkit.datasets.synthetic import default_frame

    frame = default_frame()
    bev, _ = frame.bev()
    inputs = {"image": frame.image, "bev": bev, "points": frame.points}
    for qualified, cls in ck.modes().items():
        spec = cls.spec
        forms = ["image"] if spec.modality == "camera" else ["bev", "points"]
        lo, hi = spec.train_K
        for form in forms:
            x = inputs[form]
            for K in (None, spec.eval_K, (lo + hi) / 2):
                for seed in SEEDS:
                    key = f"mode/{qualified}/{form}/K={K}/seed={seed}"
                    try:
                        r = ck.corrupt(x, qualified, K=K, seed=seed)
                        extras = {k: v for k, v in sorted(r.extras.items()) if hasattr(v, "tobytes")}
                        out[key] = _digest(r.data, r.mask, r.params, r.K, *extras.values())
                    except Exception as exc:  # an error is an output too: it must stay the same
                        out[key] = f"{type(exc).__name__}: {exc}"
    for modality in ("camera", "lidar"):
        x = inputs["image"] if modality == "camera" else inputs["bev"]
        for phase in (1, 2, 4):
            aug = ck.Augmentor(modality, phase=phase, seed=7)
            for i in range(4):
                r = aug(x, index=i)
                out[f"augmentor/{modality}/phase={phase}/{i}"] = (
                    "clean" if r is None else _digest(r.data, r.mask, r.params, r.mode)
                )


def _shard_hashes(out: dict[str, str], tmp: Path) -> None:
    from corruptkit.shards import GenerateConfig, generate

    configs = {
        "train": GenerateConfig(source="synthetic", split="train", n=6, seed=3, phase=3, rows_per_shard=5),
        "eval": GenerateConfig(source="synthetic", split="eval", n=4, seed=3, rows_per_shard=8, recipe_only=True),
    }
    for name, config in configs.items():
        folder = tmp / f"shards-{name}"
        generate(config, folder, workers=1, progress=False)
        for path in sorted(folder.glob("*.parquet")):
            out[f"shard/{name}/{path.name}"] = _digest(path.read_bytes())
        manifest = json.loads((folder / "_manifest.json").read_text())
        for volatile in ("created", "elapsed_s", "host"):
            manifest.pop(volatile, None)
        out[f"shard/{name}/manifest"] = _digest(manifest)


def _figure_hashes(out: dict[str, str], tmp: Path) -> None:
    for args in (["--catalog", "--seed", "0"], ["--mode", "camera/ghosting", "--seed", "1", "--K", "30%"],
                 ["--mode", "lidar/frustum_occlusion", "--seed", "2"]):
        folder = tmp / ("fig-" + "-".join(a.strip("-%/") for a in args))
        subprocess.run([sys.executable, "-c", "from corruptkit.cli.main import main; main()", "render", *args, "--out", str(folder), "--json"],
                       check=True, capture_output=True, env=os.environ.copy())
        for path in sorted(folder.rglob("*")):
            if path.is_file() and path.suffix in (".png", ".ply", ".npy"):
                out[f"figure/{folder.name}/{path.relative_to(folder)}"] = _digest(path.read_bytes())


def compute() -> dict[str, str]:
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        _mode_hashes(out)
        _shard_hashes(out, Path(tmp))
        _figure_hashes(out, Path(tmp))
    return out


def _layout(root: Path, into: Path) -> None:
    """``into/corruptkit`` = the files of ``root/corruptkit`` plus the mapped folders, as symlinks."""
    pkg = into / "corruptkit"
    pkg.mkdir()
    for entry in (root / "corruptkit").iterdir():
        (pkg / entry.name).symlink_to(entry)
    for name, folder in MAPPED.items():
        (pkg / name).symlink_to(root / folder)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=None, help="run the code of this checkout")
    ap.add_argument("--out", type=Path, default=None, help="write the hashes here (JSON)")
    ap.add_argument("--compare", type=Path, default=None, help="a JSON of earlier hashes to compare with")
    args = ap.parse_args()
    if args.root is not None:
        with tempfile.TemporaryDirectory() as tmp:
            _layout(args.root.resolve(), Path(tmp))
            env = dict(os.environ, PYTHONPATH=tmp + os.pathsep + os.environ.get("PYTHONPATH", ""))
            rest = [a for a in sys.argv[1:] if a not in ("--root", str(args.root))]
            return subprocess.run([sys.executable, __file__, *rest], env=env, check=False).returncode
    import corruptkit

    print(f"corruptkit from {Path(corruptkit.__file__).parent.resolve()}", file=sys.stderr)
    hashes = compute()
    if args.out is not None:
        args.out.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print(f"{len(hashes)} hashes; digest of all {_digest(hashes)}")
    if args.compare is not None:
        before = json.loads(args.compare.read_text())
        diff = sorted(k for k in set(before) | set(hashes) if before.get(k) != hashes.get(k))
        for k in diff:
            print(f"DIFFERS {k}: {before.get(k)} -> {hashes.get(k)}")
        print(f"{len(diff)} of {len(hashes)} differ")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
