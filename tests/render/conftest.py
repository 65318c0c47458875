"""Image tests need an OpenCL device: the device fixtures of tests/kernels/devices.py (one parameter
per device found; a failure, not a skip, when none is found and CI=true)."""

import importlib.util
import sys
from pathlib import Path


def _devices():
    mod = sys.modules.get("tessera_test_devices")
    if mod is None:
        spec = importlib.util.spec_from_file_location("tessera_test_devices", Path(__file__).parents[1] / "kernels" / "devices.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["tessera_test_devices"] = mod
        spec.loader.exec_module(mod)
    return mod


_d = _devices()
pytest_generate_tests = _d.pytest_generate_tests
cl_device_index = _d.cl_device_index
cl_device = _d.cl_device
cl_engine = _d.cl_engine
