"""What identifies one device and what it has done: plain data shared by the local runner,
the schedulers and the cluster backend (no OpenCL here)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field


@dataclass
class DeviceInfo:
    """One OpenCL device as Tessera lists it (``GET /v1/devices`` shows these fields).

    ``index`` is unique in a process: the global index of a root device in
    :func:`list_devices`, or a number after all of them for a sub-device made by
    fission (``parent`` then names the root's index). ``label`` is unique among the
    devices an engine uses (the name, with ``#index`` added where names repeat) and keys
    per-device statistics. Devices of one ``kind`` (platform, model, driver) compute
    bit-identical pixels.
    """

    index: int
    name: str
    platform: str
    type: str
    compute_units: int
    fp64: bool
    vendor: str = ""
    driver: str = ""
    model: str = ""  # the device's own name (``name`` adds the sub-device suffix)
    parent: int | None = None  # sub-device: the root device's index
    label: str = ""

    def __post_init__(self) -> None:
        self.model = self.model or self.name
        self.label = self.label or self.name

    @property
    def kind(self) -> str:
        """Platform, model and driver: devices of one kind give bit-identical images."""
        return f"{self.platform}|{self.model}|{self.driver}"


@dataclass
class DeviceCounters:
    """What one device has done since the engine opened (``GET /v1/devices``)."""

    tiles: int = 0  # work items finished: image tiles and pixel-list chunks
    pixels: int = 0
    rays: int = 0
    busy_seconds: float = 0.0  # host wall time inside tile launches (upload, kernel, read-back)
    kernel_seconds: float = 0.0  # device time of kernel launches (OpenCL profiling events)
    launches: int = 0  # kernel launches recorded by ``DeviceRunner.launch``
    failures: int = 0
    last_error: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record_tile(self, pixels: int, rays: int, seconds: float) -> None:
        """One finished work item."""
        with self.lock:
            self.tiles += 1
            self.pixels += pixels
            self.rays += rays
            self.busy_seconds += seconds

    def record_launches(self, count: int, seconds: float) -> None:
        """Kernel launches and their device time."""
        with self.lock:
            self.launches += count
            self.kernel_seconds += seconds

    def record_failure(self, error: str) -> None:
        """A build or launch that failed."""
        with self.lock:
            self.failures += 1
            self.last_error = error

    def snapshot(self) -> dict:
        """The counters as a plain dict (a consistent copy)."""
        with self.lock:
            return {
                "tiles": self.tiles,
                "pixels": self.pixels,
                "rays": self.rays,
                "busy_seconds": round(self.busy_seconds, 6),
                "kernel_seconds": round(self.kernel_seconds, 6),
                "launches": self.launches,
                "failures": self.failures,
                "last_error": self.last_error,
            }
