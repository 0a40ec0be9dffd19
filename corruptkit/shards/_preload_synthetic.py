"""Imported by the fork server of a synthetic-source generation (after :mod:`corruptkit.shards._preload`):
the renderer and open3d's compiled module (about 0.3 s of CPU), which each worker would otherwise
load at its first frame."""

from __future__ import annotations

from corruptkit.datasets import synthetic

synthetic._open3d()  # the renderer's own loader: the compiled module only, not open3d's __init__
