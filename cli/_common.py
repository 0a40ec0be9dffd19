"""Shared CLI pieces: the --K parameter type and one-line runtime errors (exit 1, no traceback)."""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from typing import Any

import click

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


def atomic_write(path: "os.PathLike[str] | str", payload: bytes) -> None:
    """Write ``payload`` to a temporary file beside ``path`` and rename it into place, so a reader
    never sees a half-written file under the final name."""
    import os
    import tempfile

    path = os.fspath(path)
    directory = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def png_bytes(rgb: "Any") -> bytes:
    """Encode a uint8 RGB array as PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
