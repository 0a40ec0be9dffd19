"""Exceptions raised by corruptkit."""

from __future__ import annotations

__all__ = ["SeverityError"]


class SeverityError(ValueError):
    """A requested severity K cannot be reached on this frame.

    Attributes:
        K_target: the requested severity, percent.
        feasible: (K_min, K_max), the severities this mode can reach on this frame, percent.
        mode: the qualified mode name.
        level: the benchmark level (1-5) the target came from, or None when K was given directly.
        frame: the frame's id where the caller knows it (an export, ``render --input``), else None.
        why: extra explanation from the solver (else empty).
    """

    def __init__(
        self,
        mode: str,
        K_target: float,
        feasible: tuple[float, float],
        why: str = "",
        *,
        level: int | None = None,
        frame: str | None = None,
    ) -> None:
        self.mode = mode
        self.K_target = float(K_target)
        self.feasible = (float(feasible[0]), float(feasible[1]))
        self.why = why
        self.level = None if level is None else int(level)
        self.frame = None if frame is None else str(frame)
        where = "this frame" if self.frame is None else f"frame {self.frame}"
        asked = f"K={self.K_target:g}%" if self.level is None else f"level {self.level} (K={self.K_target:g}%)"
        msg = f"{asked} is not reachable for {mode} on {where}; feasible range is {self.feasible[0]:.2f}-{self.feasible[1]:.2f}%"
        if why:
            msg += f" ({why})"
        super().__init__(msg)

    def __reduce__(self):  # picklable across worker processes, context included
        return (_rebuild, (self.mode, self.K_target, self.feasible, self.why, self.level, self.frame))

    def with_context(self, *, level: int | None = None, frame: str | None = None) -> SeverityError:
        """The same error naming ``level`` and/or ``frame`` as well (fields already set are kept)."""
        return SeverityError(
            self.mode,
            self.K_target,
            self.feasible,
            self.why,
            level=self.level if level is None else level,
            frame=self.frame if frame is None else frame,
        )


def _rebuild(mode: str, K_target: float, feasible: tuple[float, float], why: str, level: int | None, frame: str | None) -> SeverityError:
    return SeverityError(mode, K_target, feasible, why, level=level, frame=frame)
