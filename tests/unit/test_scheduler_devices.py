"""The device spec of ``tessera serve --devices SPEC`` / ``TESSERA_DEVICES`` (no OpenCL):
``all``, ``cpu``, ``gpu``, a comma list of global indices or name fragments, each term
optionally split ``/N`` into sub-devices; every term must match something.
"""

from __future__ import annotations

import pytest
from tessera.device.info import DeviceInfo
from tessera.device.select import (
    DeviceTerm,
    _unique_labels,
    match_devices,
    parse_device_spec,
)
from tessera.errors import DeviceError, NoDeviceError

POCL = "Portable Computing Language"
NV = "NVIDIA CUDA"
INFOS = [
    DeviceInfo(
        0, "pthread-Intel(R) Xeon(R) Processor", POCL, "cpu", 2, True, vendor="GenuineIntel"
    ),
    DeviceInfo(
        1, "pthread-Intel(R) Xeon(R) Processor", POCL, "cpu", 2, True, vendor="GenuineIntel"
    ),
    DeviceInfo(2, "NVIDIA H100 80GB HBM3", NV, "gpu", 132, True, vendor="NVIDIA Corporation"),
]


def chosen(spec: str | None) -> list[tuple[int, int]]:
    return [(i.index, n) for i, n in match_devices(INFOS, spec)]


def test_parse() -> None:
    assert parse_device_spec(None) == [DeviceTerm("cpu")]
    assert parse_device_spec("  ") == [DeviceTerm("cpu")]
    assert parse_device_spec("ALL") == [DeviceTerm("all")]
    assert parse_device_spec("0, 2 ,nvidia") == [
        DeviceTerm("0"),
        DeviceTerm("2"),
        DeviceTerm("nvidia"),
    ]
    assert parse_device_spec("cpu/2,gpu") == [DeviceTerm("cpu", 2), DeviceTerm("gpu")]
    assert parse_device_spec("0,,1") == [DeviceTerm("0"), DeviceTerm("1")]


@pytest.mark.parametrize("bad", ["cpu/0", "cpu/x", "/2", ",", "gpu/-1"])
def test_parse_errors_name_the_spec(bad: str) -> None:
    with pytest.raises(DeviceError, match="device spec"):
        parse_device_spec(bad)


def test_keywords() -> None:
    assert chosen(None) == [(0, 1), (1, 1)]  # default: the CPU devices
    assert chosen("cpu") == [(0, 1), (1, 1)]
    assert chosen("gpu") == [(2, 1)]
    assert chosen("all") == [(0, 1), (1, 1), (2, 1)]


def test_indices_and_fragments_in_spec_order() -> None:
    assert chosen("2,0") == [(2, 1), (0, 1)]
    assert chosen("nvidia") == [(2, 1)]
    assert chosen("H100") == [(2, 1)]  # case-insensitive
    assert chosen("portable") == [(0, 1), (1, 1)]  # the platform's name
    assert chosen("genuineintel") == [(0, 1), (1, 1)]  # the vendor
    assert chosen("gpu,cpu") == [(2, 1), (0, 1), (1, 1)]


def test_duplicates_keep_their_first_place() -> None:
    assert chosen("0,cpu,0") == [(0, 1), (1, 1)]
    assert chosen("all,gpu") == [(0, 1), (1, 1), (2, 1)]


def test_split_terms() -> None:
    assert chosen("cpu/2") == [(0, 2), (1, 2)]
    assert chosen("1/2,gpu") == [(1, 2), (2, 1)]


@pytest.mark.parametrize("spec", ["7", "amd", "cpu,amd", "accelerator"])
def test_a_term_matching_nothing_is_an_error_listing_devices(spec: str) -> None:
    with pytest.raises(NoDeviceError) as e:
        match_devices(INFOS, spec)
    assert "no OpenCL device matches" in str(e.value)
    assert "0: pthread-Intel(R) Xeon(R) Processor (cpu, Portable Computing Language)" in str(
        e.value
    )


def test_no_devices_at_all() -> None:
    with pytest.raises(NoDeviceError, match="devices: none"):
        match_devices([], None)


def test_labels_are_unique() -> None:
    infos = [DeviceInfo(i.index, i.name, i.platform, i.type, 1, True) for i in INFOS]
    _unique_labels(infos)
    assert [i.label for i in infos] == [
        "pthread-Intel(R) Xeon(R) Processor #0",
        "pthread-Intel(R) Xeon(R) Processor #1",
        "NVIDIA H100 80GB HBM3",
    ]
    assert infos[0].kind == infos[1].kind != infos[2].kind
