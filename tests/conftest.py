"""Test configuration: make the helpers in tests/ importable under --import-mode=importlib, and run
hypothesis deterministically on CI (same examples every run, so a red build is reproducible)."""

import os
import sys
from pathlib import Path

from hypothesis import settings

sys.path.insert(0, str(Path(__file__).parent))

settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
