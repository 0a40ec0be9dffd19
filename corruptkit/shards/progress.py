"""A small progress bar on stderr: done/total, samples/s and ETA (no tqdm dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


def _hms(seconds: float) -> str:
    s = int(max(0, seconds) + 0.5)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """``update(n)`` after each unit of work; ``close()`` prints the final line.

    On a terminal the bar redraws in place; elsewhere (logs, CI) it prints a line every
    ``log_interval`` seconds. ``enabled=False`` makes every call a no-op.
    """

    def __init__(self, total: int, label: str, *, stream: TextIO | None = None, enabled: bool = True,
                 log_interval: float = 5.0, unit: str = "samples") -> None:
        self.total, self.label, self.unit = int(total), label, unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = 0.2 if self.tty else log_interval
        self.done = 0
        self.start = time.perf_counter()
        self._last = -1e9
        self._base = 0  # work already done before this run (a resumed generation)

    def skip(self, n: int) -> None:
        """Count ``n`` units as already done (not part of the rate)."""
        self.done += n
        self._base += n

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if self.enabled and (now - self._last >= self.interval or (self.tty and self.done >= self.total)):
            self._last = now
            self._draw(now, final=False)

    def rate(self) -> float:
        dt = time.perf_counter() - self.start
        return (self.done - self._base) / dt if dt > 0 else 0.0

    def _draw(self, now: float, final: bool) -> None:
        dt = now - self.start
        rate = (self.done - self._base) / dt if dt > 0 else 0.0
        left = self.total - self.done
        eta = _hms(left / rate) if rate > 0 else "?"
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        text = (f"{self.label} [{bar}] {self.done}/{self.total} {self.unit}  {rate:.1f} {self.unit}/s  "
                f"{'elapsed ' + _hms(dt) if final else 'ETA ' + eta}")
        end = "\n" if (final or not self.tty) else ""
        self.stream.write(("\r" if self.tty else "") + text + end)
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(time.perf_counter(), final=True)
