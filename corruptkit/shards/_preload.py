"""Imported once by the fork server local generate workers start from (never by corruptkit itself):
everything a worker needs before its first row, so each forked worker has it already, and the
worker processes of one run start in milliseconds instead of each paying the imports
(:func:`corruptkit.shards.generate._context`)."""

from __future__ import annotations

import pyarrow.parquet  # noqa: F401  - the shard writer

import corruptkit.datasets  # noqa: F401  - the frame sources open their own readers
import corruptkit.shards.generate  # noqa: F401  - the worker functions
from corruptkit.registry import modes

modes()  # imports every mode module (the registry loads them on its first query)
