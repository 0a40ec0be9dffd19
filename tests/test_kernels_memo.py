"""corruptkit._kernels.last_result: the one-entry per-thread memo the local camera modes' kernels
share with their samplers."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from corruptkit._kernels import last_result


def test_hits_on_the_same_objects_and_an_equal_key_only():
    calls: list[int] = []

    def compute() -> np.ndarray:
        calls.append(1)
        return np.arange(4, dtype=np.float32)

    a, b = np.zeros(3), np.zeros(3)  # equal values, different objects
    first = last_result("test.memo", (a,), (1.0, b"x"), compute)
    assert last_result("test.memo", (a,), (1.0, b"x"), compute) is first and len(calls) == 1
    assert last_result("test.memo", (b,), (1.0, b"x"), compute) is not first  # another object: a miss
    assert last_result("test.memo", (b,), (2.0, b"x"), compute) is not None and len(calls) == 3  # another key
    assert last_result("test.memo", (b, a), (2.0, b"x"), compute) is not None and len(calls) == 4  # another arity
    assert last_result("test.other", (b, a), (2.0, b"x"), compute) is not None and len(calls) == 5  # slots apart


def test_results_are_read_only_and_kept_per_thread():
    out = last_result("test.ro", (), "k", lambda: np.ones(2))
    with pytest.raises(ValueError):
        out[0] = 2.0
    seen = []
    t = threading.Thread(target=lambda: seen.append(last_result("test.ro", (), "k", lambda: np.zeros(2))))
    t.start()
    t.join()
    assert seen[0] is not out and not seen[0].any()  # another thread computes its own
    assert last_result("test.ro", (), "k", lambda: np.zeros(2)) is out
