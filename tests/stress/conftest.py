"""Stress tests (the OpenCL device fixtures come from tests/conftest.py). Hypothesis settings
are per test (``stress_helpers.stress_settings``), never a global profile."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # stress_helpers
