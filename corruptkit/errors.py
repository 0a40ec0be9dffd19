"""Exceptions raised by corruptkit."""

from __future__ import annotations

__all__ = ["SeverityError"]


class SeverityError(ValueError):
    """A requested severity K cannot be reached on this frame.

    Attributes:
        K_target: the requested severity, percent.
        feasible: (K_min, K_max), the severities this mode can reach on this frame, percent.
        mode: the qualified mode name.
    """

    def __init__(self, mode: str, K_target: float, feasible: tuple[float, float], why: str = "") -> None:
        self.mode = mode
        self.K_target = float(K_target)
        self.feasible = (float(feasible[0]), float(feasible[1]))
        msg = (
            f"K={self.K_target:g}% is not reachable for {mode} on this frame; "
            f"feasible range is {self.feasible[0]:.2f}-{self.feasible[1]:.2f}%"
        )
        if why:
            msg += f" ({why})"
        super().__init__(msg)
