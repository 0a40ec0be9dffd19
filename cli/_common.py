"""Shared CLI pieces: the --K parameter type and one-line runtime errors (exit 1, no traceback)."""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from typing import Any

import click

from corruptkit.fileio import atomic_write, png_bytes

__all__ = ["KType", "runtime_errors", "echo_json", "atomic_write", "png_bytes"]


class KType(click.ParamType):
    """``--K 0.6`` (a fraction) or ``--K 60%`` (a percentage); returns K in percent."""

    name = "K"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        if isinstance(value, float):
            return value
        text = str(value).strip()
        percent = text.endswith("%")
        try:
            number = float(text[:-1] if percent else text)
        except ValueError:
            self.fail(f"{value!r} is not a severity; write a fraction such as 0.6 or a percentage such as 60%", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite severity", param, ctx)
        if not percent and number > 1.0:
            self.fail(
                f"{value!r} is ambiguous: K is a fraction in [0, 1] (0.6) or a percentage with a % sign (60%)",
                param,
                ctx,
            )
        K = number if percent else 100.0 * number
        if not 0.0 <= K <= 100.0:
            self.fail(f"{value!r} is outside 0-100%", param, ctx)
        return K


def runtime_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn runtime failures (bad files, unreachable K, unwritable output) into one line and exit 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except (OSError, ValueError, TypeError, KeyError, RuntimeError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
                msg = f"{exc.filename}: {msg}"
            raise click.ClickException(msg) from None

    return wrapper


def echo_json(obj: Any) -> None:
    click.echo(json.dumps(obj, indent=2, sort_keys=False))

