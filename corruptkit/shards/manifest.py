"""The manifest beside the shards (``_manifest.json``): config, versions, and each finished shard.

It is rewritten atomically as shards finish (at most once a second, see
:data:`corruptkit.shards.generate.MANIFEST_INTERVAL_S`, and always at the end), so after a kill it
lists exactly the shards that were complete when it was last written (a shard renamed into place
after that is picked up again by checking the file itself, see :mod:`corruptkit.shards.generate`).
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

from corruptkit.shards.schema import LAYOUT
from corruptkit.shards.writer import atomic_write

__all__ = ["MANIFEST", "FORMAT", "versions", "new_manifest", "read_manifest", "write_manifest", "find_manifests"]

# the leading underscore keeps pyarrow.dataset / pandas folder discovery from reading it as a shard
MANIFEST = "_manifest.json"
FORMAT = "corruptkit-shards/1"


def versions() -> dict[str, str]:
    """Versions that decide the bytes of a dataset: corruptkit, numpy, pyarrow, the BitGenerator."""
    import numpy
    import pyarrow

    from corruptkit._version import __version__
    from corruptkit.rng import BIT_GENERATOR

    return {
        "corruptkit": __version__,
        "numpy": numpy.__version__,
        "pyarrow": pyarrow.__version__,
        "bit_generator": BIT_GENERATOR,
        "python": platform.python_version(),
    }


#: The versions a resumed run must share with the run it continues (python may differ).
BINDING_VERSIONS = ("corruptkit", "numpy", "bit_generator")


def new_manifest(config: dict[str, Any], shard_names: list[str], rows: int, columns: list[str]) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "layout": LAYOUT,
        "status": "in_progress",
        "config": config,
        "versions": versions(),
        "rows": rows,
        "shard_count": len(shard_names),
        "columns": columns,
        "shards": [],
    }


def read_manifest(folder: str | Path) -> dict[str, Any]:
    path = Path(folder) / MANIFEST
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no manifest; is this a corruptkit dataset folder?") from None
    try:
        m = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if m.get("format") != FORMAT:
        raise ValueError(f"{path}: unknown manifest format {m.get('format')!r}; expected {FORMAT!r}")
    return m


def write_manifest(folder: str | Path, manifest: dict[str, Any]) -> None:
    manifest["shards"] = sorted(manifest["shards"], key=lambda s: s["index"])
    data = (json.dumps(manifest, indent=2, sort_keys=False) + "\n").encode("utf-8")
    atomic_write(Path(folder) / MANIFEST, lambda f: f.write(data))


def find_manifests(path: str | Path) -> list[Path]:
    """Dataset folders at ``path``: itself if it holds a manifest, else its sub-folders that do."""
    p = Path(path)
    if not p.is_dir():
        raise FileNotFoundError(f"{p}: not a folder")
    if (p / MANIFEST).exists():
        return [p]
    found = sorted(d for d in p.iterdir() if d.is_dir() and (d / MANIFEST).exists())
    if not found:
        raise FileNotFoundError(f"{p}: no {MANIFEST} here or in its sub-folders; is this a corruptkit dataset?")
    return found
