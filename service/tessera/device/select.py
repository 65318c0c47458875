"""Which OpenCL devices render: every platform's devices, the device spec (``--devices``,
``TESSERA_DEVICES``) and the host CPU seen through several platforms.

A machine can expose its one CPU through more than one OpenCL platform: PoCL from PyPI
beside the distribution's PoCL, or PoCL beside a vendor's CPU runtime. Rendering on both
would run two workers on the same cores, and a PoCL whose LLVM predates the CPU cannot
build at all (PoCL 3.0's LLVM 14 calls an AMD Zen 5 "generic", which its clang refuses).
So the type selectors ("cpu", "all") take the host CPU from one platform: the first, in
platform order, whose CPU device builds ``kernels/entry/probe.cl``; a name fragment
does the same where it names devices of both. A device chosen by index, or by a name
only it has, is used as asked.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .info import DeviceInfo
from .program import configure_environment

log = logging.getLogger("tessera.device")


def _device_type(dev) -> str:
    import pyopencl as cl

    t = dev.type
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def _info(index: int, d, platform: str, **extra) -> DeviceInfo:
    name = d.name.strip()
    return DeviceInfo(
        index=index,
        name=extra.pop("name", name),
        platform=platform,
        type=_device_type(d),
        compute_units=d.max_compute_units,
        fp64="cl_khr_fp64" in d.extensions,
        vendor=d.vendor.strip(),
        driver=d.driver_version.strip(),
        model=name,
        **extra,
    )


def list_devices() -> list[tuple[DeviceInfo, object]]:
    """Every OpenCL device of every platform, with a global index (platform order, then
    device order). A platform that fails to list its devices is skipped."""
    configure_environment()
    import pyopencl as cl

    out: list[tuple[DeviceInfo, object]] = []
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        return []
    for p in platforms:
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        for d in devs:
            out.append((_info(len(out), d, p.name.strip()), d))
    return out


DEVICE_TYPES = ("cpu", "gpu", "accelerator")


@dataclass(frozen=True)
class DeviceTerm:
    """One comma-separated term of a device spec: a selector and an optional split."""

    selector: str  # "all", a device type, a global index (digits) or a name fragment
    split: int = 1  # "/N": N sub-devices per chosen device (device fission)

    def matches(self, info: DeviceInfo) -> bool:
        """Whether ``info`` is chosen by this term's selector."""
        s = self.selector
        if s == "all":
            return True
        if s in DEVICE_TYPES:
            return info.type == s
        if s.isdigit():
            return info.index == int(s)
        return any(s in f.lower() for f in (info.name, info.platform, info.vendor))


def parse_device_spec(spec: str | None) -> list[DeviceTerm]:
    """Parse ``--devices`` / ``TESSERA_DEVICES``.

    Grammar (case-insensitive, spaces ignored around terms)::

        spec     := term ("," term)*            empty or unset: "cpu"
        term     := selector ["/" N]
        selector := "all" | "cpu" | "gpu" | "accelerator"
                  | INDEX                      a global index from ``tessera devices``
                  | FRAGMENT                   part of a device, platform or vendor name

    ``/N`` splits each chosen device into N sub-devices (device fission, where the
    driver supports it): ``cpu/2`` renders on two halves of the CPU.
    """
    from ..errors import DeviceError

    text = (spec or "").strip().lower()
    if not text:
        text = "cpu"
    terms: list[DeviceTerm] = []
    for raw in text.split(","):
        part = raw.strip()
        if not part:
            continue
        split = 1
        if "/" in part:
            part, _, n = part.rpartition("/")
            part = part.strip()
            if not n.strip().isdigit() or int(n) < 1:
                raise DeviceError(
                    f"device spec {spec!r}: '/{n}' must be a positive sub-device count"
                )
            split = int(n)
        if not part:
            raise DeviceError(f"device spec {spec!r}: a term has no device before '/'")
        terms.append(DeviceTerm(part, split))
    if not terms:
        raise DeviceError(f"device spec {spec!r} names no device")
    return terms


def match_devices(
    infos: list[DeviceInfo], spec: str | None, *, left_out: set[int] | None = None
) -> list[tuple[DeviceInfo, int]]:
    """The devices ``spec`` chooses from ``infos``, each with its sub-device count, in
    the order of the spec's terms (a device chosen twice keeps its first place).
    ``left_out`` (:func:`duplicate_cpus`): devices a type or a name fragment skips
    where it also names a kept device; an index, or a fragment that names only left-out
    devices, still chooses them.

    Every term must choose at least one device: a typo is an error naming what exists.
    """
    skip = left_out or set()
    from ..errors import NoDeviceError

    def available() -> str:
        return ", ".join(f"{i.index}: {i.name} ({i.type}, {i.platform})" for i in infos) or "none"

    chosen: list[tuple[DeviceInfo, int]] = []
    seen: set[int] = set()
    for term in parse_device_spec(spec):
        hits = [i for i in infos if term.matches(i)]
        if not term.selector.isdigit():  # a duplicate only where it is all the term names
            hits = [i for i in hits if i.index not in skip] or hits
        if not hits:
            raise NoDeviceError(
                f"no OpenCL device matches {term.selector!r} (devices: {available()})"
            )
        for i in hits:
            if i.index not in seen:
                seen.add(i.index)
                chosen.append((i, term.split))
    return chosen


def _unique_labels(infos: list[DeviceInfo]) -> None:
    """Make ``label`` unique: the name, with ``#index`` where two devices share a name."""
    counts: dict[str, int] = {}
    for i in infos:
        counts[i.name] = counts.get(i.name, 0) + 1
    for i in infos:
        i.label = i.name if counts[i.name] == 1 else f"{i.name} #{i.index}"


def split_device(
    info: DeviceInfo, device, n: int, first_index: int
) -> list[tuple[DeviceInfo, object]]:
    """``n`` sub-devices of ``device`` by fission (compute units shared out as evenly as
    possible: BY_COUNTS where supported, else EQUALLY)."""
    import pyopencl as cl

    from ..errors import DeviceError

    cu = device.max_compute_units
    if n > cu:
        raise DeviceError(
            f"cannot split {info.name} into {n} sub-devices: it has {cu} compute units"
        )
    props = device.partition_properties or []
    P = cl.device_partition_property
    try:
        if P.BY_COUNTS in props:
            counts = [cu // n + (1 if k < cu % n else 0) for k in range(n)]
            subs = device.create_sub_devices([P.BY_COUNTS, *counts, P.BY_COUNTS_LIST_END])
        elif P.EQUALLY in props and cu % n == 0:
            subs = device.create_sub_devices([P.EQUALLY, cu // n])
        else:
            raise DeviceError(f"{info.name} does not support splitting into {n} equal sub-devices")
    except cl.Error as e:
        raise DeviceError(f"device fission failed on {info.name}: {e}") from e
    out = []
    for k, d in enumerate(subs[:n]):
        sub = _info(
            first_index + k, d, info.platform, name=f"{info.name} [{k + 1}/{n}]", parent=info.index
        )
        out.append((sub, d))
    return out


def select_devices(spec: str | None) -> list[tuple[DeviceInfo, object]]:
    """Choose devices by spec (see :func:`parse_device_spec`): "all", "cpu", "gpu", or a
    comma list of global indices or name fragments, each optionally split "/N" into
    sub-devices. Default: the PoCL CPU device(s), the host CPU through one platform
    (:func:`duplicate_cpus`). Raises ``NoDeviceError`` naming the
    available devices when a term matches none."""
    devices = list_devices()
    by_index = {i.index: d for i, d in devices}
    chosen: list[tuple[DeviceInfo, object]] = []
    next_index = len(devices)
    left_out = duplicate_cpus(devices)
    for info, split in match_devices([i for i, _ in devices], spec, left_out=left_out):
        dev = by_index[info.index]
        if split == 1:
            chosen.append((info, dev))
        else:
            subs = split_device(info, dev, split, next_index)
            next_index += len(subs)
            chosen += subs
    _unique_labels([i for i, _ in chosen])
    return chosen


def _probe_marker(src: str, platform_version: str, device_name: str, device) -> Path | None:
    """The file that records that this device, driver and PoCL environment built this
    probe source (None where the driver version cannot be read)."""
    from .program import cache_dir

    try:
        driver = str(device.driver_version)
    except Exception:  # noqa: BLE001 - a driver quirk: probe every time, as before
        return None
    env = sorted((k, v) for k, v in os.environ.items() if k.startswith("POCL_"))
    h = hashlib.sha256(repr((src, platform_version, device_name, driver, env)).encode())
    return cache_dir() / "probe" / f"{h.hexdigest()[:24]}.ok"


@functools.cache
def _probe(platform_version: str, device_name: str, device) -> str | None:
    """None when ``device`` builds the probe kernel, else why not (once per device; a
    build that succeeded is recorded in the kernel cache folder, so a later process with
    the same driver, PoCL settings and probe source does not build it again)."""
    import pyopencl as cl

    src = resources.files("tessera.kernels").joinpath("entry/probe.cl").read_text(encoding="utf-8")
    marker = _probe_marker(src, platform_version, device_name, device)
    if marker is not None and marker.is_file():
        return None
    try:
        cl.Program(cl.Context([device]), src).build(devices=[device])
    except cl.Error as e:
        first = next((ln.strip() for ln in str(e).splitlines() if "error" in ln.lower()), str(e))
        return first[:300]
    if marker is not None:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
        except OSError:
            pass  # an optimisation only
    return None


def duplicate_cpus(devices: list[tuple[DeviceInfo, object]]) -> set[int]:
    """Global indices of the CPU devices left out: when several platforms expose CPU
    devices, all but those of the first platform whose CPU device builds the probe kernel
    (if none builds, the first platform is kept, and its build error names the cause
    when it renders). Logged, with why, when a platform was passed over."""
    by_platform: dict[str, list[tuple[DeviceInfo, object]]] = {}
    for info, dev in devices:
        if info.type == "cpu":
            key = f"{info.platform}|{dev.platform.version}"  # two PoCL installs share the name
            by_platform.setdefault(key, []).append((info, dev))
    if len(by_platform) < 2:
        return set()
    groups = list(by_platform.items())
    keep, failures = 0, []
    for k, (key, group) in enumerate(groups):
        info, dev = group[0]
        why = _probe(key, info.name, dev)
        if why is None:
            keep = k
            break
        failures.append(f"{info.name} ({info.driver}): {why}")
    kept = groups[keep][1][0][0]
    if failures and keep:
        log.warning(
            "OpenCL: the host CPU renders through %s (%s); left out: %s",
            kept.name,
            kept.driver,
            "; ".join(failures),
        )
    return {i.index for k, (_, group) in enumerate(groups) if k != keep for i, _ in group}
