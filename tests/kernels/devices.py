"""The OpenCL device fixtures, shared by tests/kernels/conftest.py and
tests/render/conftest.py (both load this one module, so each device gets one
DeviceRunner, and each kernel variant is built once per device per run).

``cl_device`` is a :class:`~tessera.device.runner.DeviceRunner`; a test that asks for it
(or for ``cl_engine``, an :class:`~tessera.engine.Engine` on that one device) runs once
per OpenCL device that Tessera renders on with ``--devices all``: every platform, every
device (PoCL's CPU device here, a GPU as well where a driver is installed), the host CPU
once even where several platforms expose it (``device/select.duplicate_cpus``).

When no device is found the test is skipped with the reason on a developer's machine,
and fails where ``CI`` is set (``CI=true``, as CI services set it): in CI a missing
device is a broken set-up, never a silent pass.

pyopencl is imported only when a test asks for a device.
"""

from __future__ import annotations

import functools
import os

import pytest


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@functools.cache
def devices() -> tuple:
    from tessera.device.select import list_devices, select_devices
    from tessera.errors import NoDeviceError

    if not list_devices():
        return ()
    try:
        return tuple(select_devices("all"))
    except NoDeviceError:
        return ()


def device_id(info) -> str:
    name = "".join(c if c.isalnum() else "-" for c in info.name).strip("-")[:32]
    return f"dev{info.index}-{info.type}-{name}"


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if not {"cl_device", "cl_engine", "cl_device_index"} & set(metafunc.fixturenames):
        return
    devs = devices()
    params = [info.index for info, _ in devs] or [None]
    ids = [device_id(info) for info, _ in devs] or ["no-opencl-device"]
    metafunc.parametrize("cl_device_index", params, ids=ids, indirect=True, scope="session")


@pytest.fixture(scope="session")
def cl_device_index(request) -> int:
    """Global index of the device under test (parametrized by pytest_generate_tests)."""
    if request.param is None:
        msg = "no OpenCL device found by tessera.device.select.select_devices('all')"
        if in_ci():
            pytest.fail(msg + " (CI is set: a missing device is a failure)", pytrace=False)
        pytest.skip(msg + " (this is a failure when CI=true)")
    return request.param


_runners: dict[int, object] = {}
_engines: dict[int, object] = {}


def runner_for(index: int):
    from tessera.device.runner import DeviceRunner

    if index not in _runners:
        info, dev = next(d for d in devices() if d[0].index == index)
        _runners[index] = DeviceRunner(info, dev)
    return _runners[index]


def engine_for(index: int):
    from tessera.engine import DEFAULT_TILE, Engine
    from tessera.schedule.scheduler import LocalScheduler
    from tessera.schedule.tiles import TilePolicy

    if index not in _engines:
        _engines[index] = Engine(
            scheduler=LocalScheduler([runner_for(index)], policy=TilePolicy(base=DEFAULT_TILE))
        )
    return _engines[index]


def close_engine(index: int) -> None:
    engine = _engines.pop(index, None)
    if engine is not None:
        engine.close()


@pytest.fixture(scope="session")
def cl_device(cl_device_index: int):
    """A DeviceRunner on the device under test (one per device per session)."""
    return runner_for(cl_device_index)


@pytest.fixture(scope="session")
def cl_engine(cl_device_index: int):
    """An Engine whose only device is the device under test (images on one device)."""
    yield engine_for(cl_device_index)
    close_engine(cl_device_index)
