"""Random-stream keys: one table in corruptkit/rng.py, values frozen, no bare number at a call."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from corruptkit import rng

ROOT = Path(__file__).resolve().parents[1]
#: The frozen values (a changed key changes the bytes of every output drawn from that stream).
FROZEN = {
    "MODALITY_CODES": {"camera": 1, "lidar": 2, "scene": 3, "fusion": 4},
    "POOL_ROOT": 0x636B706F6F6C,
    "SPLIT_CODES": {"train": 0, "eval": 1},
    "HELDOUT_K_CODE": 7,
    "VERIFY_ROOT": 0x636B76726679,
    "SCENE_LAYOUT_INDEX": 0,
    "SCENE_FRAME_OFFSET": 1,
    "SHARD_ORDER_CODE": 0,
    "ROW_ORDER_CODE": 1,
    "TRAIN_PURPOSE_CODES": {"init": 11, "order": 12, "corrupt": 13, "split": 14, "flags": 15, "eval": 16},
    "EVAL_CODE": 77,
    "EVAL_MODALITY_CODES": {"camera": 1, "lidar": 2},
    "EVAL_SCHEME_CODES": {"uniform": 1, "elliptical": 2},
    "EVAL_GENERIC_OFFSET": 100,
}
_STREAM_CALLS = {"make_rng", "sample_rng", "SeedSequence", "default_rng", "PCG64"}


def test_the_table_holds_the_frozen_values():
    assert rng.STREAM_KEYS == FROZEN
    for name, value in FROZEN.items():
        assert getattr(rng, name) == value and name in rng.__all__ and name in (rng.__doc__ or "")
    assert bytes.fromhex(f"{rng.POOL_ROOT:x}") == b"ckpool"


def test_the_users_read_the_table():
    from corruptkit import protocol

    assert protocol._SPLIT_CODES is rng.SPLIT_CODES
    # the pool seed is still the SeedSequence of (POOL_ROOT, split code, seed)
    words = [0x636B706F6F6C, 1, 5]
    low = int(np.random.SeedSequence(words).generate_state(1, np.uint64)[0]) & ((1 << 62) - 1)
    assert protocol.pool_seed("eval", 5) == (1 << 62) | low


def test_the_torch_users_read_the_table():
    pytest.importorskip("torch")
    from corruptkit.torch.evaluate import data as eval_data
    from corruptkit.torch.train import state

    assert state._PURPOSE is rng.TRAIN_PURPOSE_CODES
    assert eval_data._EVAL_CODE == 77 and eval_data._MODALITY_CODES is rng.EVAL_MODALITY_CODES
    assert eval_data._SCHEME_CODES is rng.EVAL_SCHEME_CODES


def _bare_numbers(node: ast.AST) -> list[int]:
    """Int literals used as entropy words: an argument, an element of a list/tuple argument, or an
    operand of arithmetic there (``1 + frame``)."""
    out = []

    def visit(n: ast.AST) -> None:
        if isinstance(n, ast.Constant) and isinstance(n.value, int) and not isinstance(n.value, bool):
            out.append(n.value)
        elif isinstance(n, (ast.List, ast.Tuple)):
            for e in n.elts:
                visit(e)
        elif isinstance(n, ast.BinOp):
            visit(n.left)
            visit(n.right)
        elif isinstance(n, ast.Starred):
            visit(n.value)

    for a in getattr(node, "args", []):
        visit(a)
    return out


def _stream_calls_with_bare_numbers(text: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            if name in _STREAM_CALLS and _bare_numbers(node):
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_no_stream_key_is_a_bare_number_at_the_call():
    bad = []
    for folder in ("corruptkit", "cli", "datasets"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path == ROOT / "corruptkit" / "rng.py":
                continue
            bad += [f"{path.relative_to(ROOT)} {hit}" for hit in _stream_calls_with_bare_numbers(path.read_text("utf-8"))]
    assert not bad, "name the stream key (corruptkit/rng.py, or a constant of the mode's file): " + "; ".join(bad)


def test_the_scan_finds_bare_numbers():
    assert _stream_calls_with_bare_numbers("make_rng([seed, epoch, 0])\n")
    assert _stream_calls_with_bare_numbers("sample_rng(seed, 1 + frame, 'scene')\n")
    assert _stream_calls_with_bare_numbers("np.random.SeedSequence([s, 7])\n")
    assert not _stream_calls_with_bare_numbers("make_rng([seed, epoch, SHARD_ORDER_CODE])\nmake_rng(x[0])\n")


def test_random_bytes_are_the_seeds_stream_and_read_only():
    from corruptkit._kernels import random_bytes, uniform_field

    a, b = random_bytes(1001, 7), random_bytes(1001, 7)
    assert a.dtype == np.uint8 and a.shape == (1001,) and np.array_equal(a, b)
    assert not np.array_equal(a, random_bytes(1001, 8))
    field = uniform_field((3, 5, 7), 7)
    assert np.array_equal(field.ravel(), random_bytes(105, 7))
    for arr in (a, field):
        with pytest.raises(ValueError):
            arr[0] = 1  # documented read-only: a caller that writes takes a copy
