"""corruptkit: physically grounded camera and LiDAR corruptions with honest damage masks.

>>> import corruptkit as ck
>>> r = ck.corrupt(frame, "camera/motion_blur", K=60.0, seed=3)   # doctest: +SKIP
>>> r.data, r.mask, r.K, r.params                                 # doctest: +SKIP
>>> ck.replay(frame, r.params)                                    # bit-identical, no RNG  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from corruptkit._version import __version__
from corruptkit.catalog import ModeSpec, catalog
from corruptkit.core import Corruption, corrupt, replay
from corruptkit.errors import SeverityError
from corruptkit.registry import get_mode, modes, resolve_name

__all__ = [
    "__version__",
    "Augmentor",
    "Corruption",
    "ModeSpec",
    "SeverityError",
    "catalog",
    "corrupt",
    "get_mode",
    "modes",
    "replay",
    "resolve_name",
]


def __getattr__(name: str) -> Any:
    # The curriculum sampler lives in its own module; import it on first use to keep `import` light.
    if name == "Augmentor":
        from corruptkit.curriculum import Augmentor

        return Augmentor
    raise AttributeError(f"module 'corruptkit' has no attribute {name!r}")
