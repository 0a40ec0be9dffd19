"""Where a generation's time goes: CPU and wall time per process, for the ``processes`` list of
:func:`corruptkit.shards.generate`'s summary.

Each process (the parent and every local worker) takes :func:`usage` snapshots around its work; a
snapshot is this process's own CPU time (user + system, all its threads, from ``getrusage``), its
page faults and context switches, and the wall clock. Nothing here changes what is written.
"""

from __future__ import annotations

import os
import time
from typing import Any

__all__ = ["usage", "process_start", "since", "threads"]


def usage() -> dict[str, float]:
    """This process now: ``wall`` (``time.time()``), ``cpu_s`` (user + system), ``user_s``, ``sys_s``,
    ``minflt`` / ``majflt`` (page faults), ``ivcsw`` (involuntary context switches: time taken away)."""
    try:
        import resource
    except ImportError:  # no getrusage on this platform: CPU time only
        cpu = time.process_time()
        return {"wall": time.time(), "cpu_s": cpu, "user_s": cpu, "sys_s": 0.0, "minflt": 0, "majflt": 0, "ivcsw": 0}
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"wall": time.time(), "cpu_s": r.ru_utime + r.ru_stime, "user_s": r.ru_utime, "sys_s": r.ru_stime,
            "minflt": r.ru_minflt, "majflt": r.ru_majflt, "ivcsw": r.ru_nivcsw}


def since(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """What happened between snapshots ``a`` and ``b``: ``wall_s``, ``cpu_s``, ``user_s``, ``sys_s``,
    ``minflt``, ``majflt``, ``ivcsw``."""
    out = {k: b[k] - a[k] for k in ("cpu_s", "user_s", "sys_s", "minflt", "majflt", "ivcsw")}
    return {"wall_s": b["wall"] - a["wall"]} | out


def process_start() -> float | None:
    """Wall-clock time (``time.time()`` scale) this process was started, from ``/proc`` (Linux), or None."""
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22: starttime, clock ticks after boot
        with open("/proc/uptime") as f:
            up = float(f.read().split()[0])  # seconds after boot, same clock
        return time.time() - (up - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def threads() -> int | None:
    """Threads of this process now (``/proc/self/status``), or None where there is no /proc."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("Threads:"))
    except (OSError, ValueError, StopIteration):
        return None


def rounded(d: dict[str, Any], digits: int = 4) -> dict[str, Any]:
    """``d`` with its floats rounded (for a readable summary)."""
    return {k: round(v, digits) if isinstance(v, float) else v for k, v in d.items()}
