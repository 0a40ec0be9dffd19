"""Crash-safe file writing, shared by the CLI, the shard writer and the trainer.

Every final name appears only once its bytes are complete and on disk: the payload goes to a hidden
temporary sibling (``.<name>.<pid>.tmp``), is flushed and fsync'ed, then :func:`os.replace`'d onto
the final name and the folder fsync'ed. A kill at any moment leaves the old state or the new one,
plus at most a stray temporary that :func:`remove_stale_temporaries` deletes. On any error the
temporary is removed and the error re-raised.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

__all__ = ["TMP_SUFFIX", "atomic_write", "png_bytes", "remove_stale_temporaries"]

TMP_SUFFIX = ".tmp"


def _tmp_path(final: Path) -> Path:
    return final.with_name(f".{final.name}.{os.getpid()}{TMP_SUFFIX}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some platforms cannot open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(final: str | os.PathLike[str], payload: bytes | Callable[[BinaryIO], Any]) -> None:
    """Write ``final`` atomically.

    Args:
        final: the file's final path; its folder must exist.
        payload: the bytes to write, or a function that writes into the open binary file object
            (e.g. ``lambda f: torch.save(obj, f)`` or a Parquet writer).

    Raises:
        OSError: the folder is missing, unwritable or full (nothing is left under ``final``).
    """
    final = Path(final)
    tmp = _tmp_path(final)
    try:
        with open(tmp, "wb") as f:
            if isinstance(payload, (bytes, bytearray, memoryview)):
                f.write(payload)
            else:
                payload(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(final.parent)


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[str]:
    """Delete temporaries a killed writer left in ``folder``; returns their names."""
    removed = []
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        p.unlink(missing_ok=True)
        removed.append(p.name)
    return removed


def png_bytes(rgb: Any) -> bytes:
    """Encode a uint8 RGB array (H, W, 3) as PNG bytes."""
    import cv2
    import numpy as np

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
