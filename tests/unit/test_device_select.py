"""The host CPU through several OpenCL platforms (``device/select.duplicate_cpus``): the
type selectors take it from the first platform whose compiler builds here, an index or
a name still chooses any device. Devices here are stand-ins with a probe result."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import tessera.device.select as sel
from tessera.device.info import DeviceInfo
from tessera.device.program import build_hint

POCL = "Portable Computing Language"


def _dev(version: str):
    return SimpleNamespace(platform=SimpleNamespace(version=version))


def _machine(*platforms: tuple[str, str, list[str]]):
    """(platform version, probe result "ok"/error, device types) per platform."""
    devices, probes = [], {}
    for version, probe, types in platforms:
        for t in types:
            info = DeviceInfo(
                len(devices), f"pthread-{version}-{t}", POCL, t, 2, True, driver=version
            )
            devices.append((info, _dev(version)))
        probes[f"{POCL}|{version}"] = None if probe == "ok" else probe
    return devices, probes


@pytest.fixture
def machine(monkeypatch):
    def install(*platforms):
        devices, probes = _machine(*platforms)
        monkeypatch.setattr(sel, "_probe", lambda key, name, dev: probes[key])
        monkeypatch.setattr(sel, "list_devices", lambda: devices)
        return devices

    return install


def _chosen(spec: str) -> list[int]:
    return [i.index for i, _ in sel.select_devices(spec)]


def test_the_first_platform_that_builds_renders_the_host_cpu(machine) -> None:
    machine(
        ("PoCL 3.0", "error: unknown target CPU 'generic'", ["cpu"]), ("PoCL 3.1", "ok", ["cpu"])
    )
    assert _chosen("cpu") == [1]
    assert _chosen("all") == [1]
    assert _chosen("0") == [0]  # asked for by index: used as asked
    assert _chosen("3.0") == [0]  # or by a name only it has
    assert _chosen("pthread") == [1]  # a name both platforms' devices have: the kept one


def test_platform_order_decides_when_both_build(machine) -> None:
    machine(("PoCL 3.1", "ok", ["cpu", "cpu"]), ("PoCL 3.0", "ok", ["cpu"]))
    assert _chosen("cpu") == [0, 1]  # one platform's devices (basic + pthread), not both


def test_one_platform_is_never_probed(machine, monkeypatch) -> None:
    machine(("PoCL 3.0", "ok", ["cpu", "cpu"]))
    monkeypatch.setattr(sel, "_probe", lambda *a: pytest.fail("probed with one platform"))
    assert _chosen("cpu") == [0, 1]


def test_when_none_builds_the_first_is_kept_and_its_error_tells_what_to_do(machine) -> None:
    machine(
        ("PoCL 3.0", "error: unknown target CPU 'generic'", ["cpu"]),
        ("Other 1.0", "error: something else", ["cpu"]),
    )
    assert _chosen("cpu") == [0]
    assert "apt install pocl-opencl-icd" in build_hint("error: unknown target CPU 'generic'")
    assert build_hint("error: use of undeclared identifier") == ""


def test_gpus_are_not_left_out(machine) -> None:
    machine(
        ("PoCL 3.0", "error: unknown target CPU 'generic'", ["cpu"]),
        ("PoCL 3.1", "ok", ["cpu"]),
        ("CUDA 12", "ok", ["gpu"]),
    )
    assert _chosen("all") == [1, 2]
    assert _chosen("gpu") == [2]
