"""Stress tests: the OpenCL device fixtures of tests/kernels/devices.py (shared, so each
device gets one runner and each kernel variant is built once per run). Hypothesis settings
are per test (``stress_helpers.stress_settings``), never a global profile."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # stress_helpers


def _devices():
    mod = sys.modules.get("tessera_test_devices")
    if mod is None:
        path = Path(__file__).parents[1] / "kernels" / "devices.py"
        spec = importlib.util.spec_from_file_location("tessera_test_devices", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["tessera_test_devices"] = mod
        spec.loader.exec_module(mod)
    return mod


_d = _devices()
pytest_generate_tests = _d.pytest_generate_tests
cl_device_index = _d.cl_device_index
cl_device = _d.cl_device
cl_engine = _d.cl_engine

