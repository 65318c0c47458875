"""Shared by every test group: the OpenCL device fixtures of tests/kernels/devices.py
(one parameter per device found; a failure, not a skip, when none is found and CI=true).
They apply only to tests that ask for ``cl_device``, ``cl_engine`` or ``cl_device_index``;
one module instance, so each device gets one runner and each variant is built once."""

import importlib.util
import sys
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "tessera_test_devices", Path(__file__).parent / "kernels" / "devices.py"
)
_devices = importlib.util.module_from_spec(_spec)
sys.modules["tessera_test_devices"] = _devices
_spec.loader.exec_module(_devices)

pytest_generate_tests = _devices.pytest_generate_tests
cl_device_index = _devices.cl_device_index
cl_device = _devices.cl_device
cl_engine = _devices.cl_engine


def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers",
        "oracle(available, reason): the test needs an outside oracle (POV-Ray, ../shared data); "
        "without it the test skips, except where CI is set (CI=true): there it fails",
    )


def pytest_runtest_setup(item) -> None:
    """``@pytest.mark.oracle(available, reason)``: in CI a missing oracle is a failure, so a
    CI run cannot pass while it skips the comparisons it exists for."""
    import pytest

    for mark in item.iter_markers("oracle"):
        available, reason = mark.args
        if not available:
            if _devices.in_ci():
                pytest.fail(f"{reason} (CI is set: a missing oracle is a failure)", pytrace=False)
            pytest.skip(f"{reason} (a failure when CI=true)")
