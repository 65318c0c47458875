"""Multi-device rendering on several real PoCL devices.

This machine has one CPU and no GPU, so the devices are PoCL's: ``POCL_DEVICES="pthread
pthread"`` gives two CPU devices (sharing one thread pool), device fission (``cpu/2`` in
the device spec) gives sub-devices with half the compute units each. PoCL reads
``POCL_DEVICES`` when the platform initialises, so every scenario runs in a child process
with its own environment: this file doubles as the child (``python test_multidevice.py
SCENARIO OUTDIR``), which renders and writes images (``.npz``) and facts (``.json``) for
the test to check.

What is checked, against a reference rendered on one PoCL device in its own process:
the image is bit-identical on 1, 2 and 3 devices, on sub-devices, with tile sizes 16..256
and widths that are not multiples of them, centre-out or row order, and with an adaptive
second pass; both devices really render tiles (per-device counters); a device made to fail
mid-render (``fault_after``) or at build loses no tile and is shown out of service; the
last device failing fails the render with a clear error; cancellation mid-render stops
both devices within a tile; two concurrent renders both come out right.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve()
ROOT = HERE.parents[2]
SIZES = {"small": (333, 201), "mid": (640, 360)}
TILES = [16, 48, None, 256]  # None: the engine's per-device default
CHILD_TIMEOUT = 300


# --------------------------------------------------------------------------- the child


def _scene(size: str, adaptive: bool = False):
    from importlib import resources

    from tessera.scene import load_scene

    scene = load_scene(str(resources.files("tessera.examples").joinpath("showcase.json")))
    w, h = SIZES[size] if size in SIZES else (1280, 720)
    image = {"width": w, "height": h}
    if adaptive:
        image["adaptive"] = {"threshold": 0.05, "max_samples": 4}
    data = scene.model_dump(mode="json", exclude_none=True)
    data["image"].update(image)
    from tessera.scene.parse import parse_scene

    return parse_scene(data)


def _devices_facts(engine) -> list[dict]:
    return [
        {
            k: d[k]
            for k in (
                "label",
                "blocked",
                "blocked_until",
                "recent_failures",
                "healthy",
                "error",
                "tiles",
                "failures",
                "parent",
                "tile_size",
                "rays",
                "busy_seconds",
            )
        }
        for d in engine.devices()
    ]


def child_reference(out: Path) -> dict:
    """One PoCL device: the reference images."""
    from tessera.engine import Engine

    engine = Engine("cpu")
    images = {}
    for size in SIZES:
        images[size] = engine.render(_scene(size)).image
    images["adaptive"] = engine.render(_scene("small", adaptive=True)).image
    images["large"] = engine.render(_scene("large")).image
    np.savez(out / "images.npz", **images)
    return {"devices": _devices_facts(engine)}


def child_multi(out: Path, spec: str, sizes: str = "small,mid") -> dict:
    """Several devices: every tile size and order, adaptive, and two concurrent renders."""
    from tessera.engine import Engine

    engine = Engine(spec)
    images, stats = {}, {}
    for size in sizes.split(","):
        cs = engine.compile(_scene(size))
        for tile in TILES:
            for order in ("centre", "rows"):
                key = f"{size}-{tile}-{order}"
                r = engine.render_compiled(cs, tile_size=tile, order=order)
                images[key] = r.image
                stats[key] = r.stats.as_dict()
    r = engine.render(_scene("small", adaptive=True))
    images["adaptive"], stats["adaptive"] = r.image, r.stats.as_dict()

    results: dict[str, np.ndarray] = {}

    def job(size: str) -> None:
        results[size] = engine.render(_scene(size), tile_size=32).image

    threads = [threading.Thread(target=job, args=(s,)) for s in SIZES]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for size, img in results.items():
        images[f"concurrent-{size}"] = img
    np.savez(out / "images.npz", **images)
    return {"devices": _devices_facts(engine), "stats": stats}


def child_fault(out: Path) -> dict:
    """A device failing mid-render, one failing its build, then the last one failing."""
    from tessera.engine import Engine
    from tessera.errors import DeviceError, TesseraError

    facts: dict = {}
    engine = Engine("all")
    assert len(engine.scheduler.runners) >= 2, "needs two devices"
    engine.scheduler.runners[0].fault_after = 5  # its sixth tile raises, mid-render
    r = engine.render(_scene("mid"), tile_size=32)
    facts["mid"] = r.stats.as_dict()
    facts["after_fault"] = _devices_facts(engine)
    images = {"mid": r.image}
    r = engine.render(_scene("small"))  # the next render on what is left
    images["small"] = r.image
    facts["small"] = r.stats.as_dict()
    engine.scheduler.runners[1].fault_after = 0
    try:
        engine.render(_scene("small"), tile_size=16)
        facts["last"] = None
    except TesseraError as e:
        facts["last"] = f"{type(e).__name__}: {e}"
    facts["after_last"] = _devices_facts(engine)
    engine.close()

    # A device whose build fails is taken out before it renders anything.
    engine = Engine("all")
    real = engine.scheduler.runners[1].program

    def broken(features):
        raise DeviceError("kernel build failed on the test's device")

    engine.scheduler.runners[1].program = broken
    r = engine.render(_scene("small"))
    images["build"] = r.image
    facts["build"] = r.stats.as_dict()
    facts["after_build"] = _devices_facts(engine)
    engine.scheduler.runners[1].program = real
    engine.close()
    np.savez(out / "images.npz", **images)
    return facts


def child_cancel(out: Path) -> dict:
    """Cancel mid-render from the tile callback; then render again."""
    from tessera.engine import Engine
    from tessera.errors import RenderCanceled

    engine = Engine("all")
    cs = engine.compile(_scene("large"))
    engine.render_compiled(cs, tile_size=16, on_tile=None, timeout=None)  # warm: builds done
    before = sum(d["tiles"] for d in engine.devices())
    cancel = threading.Event()
    landed: list[int] = []
    marks: dict[str, float] = {}

    def on_tile(t) -> None:
        landed.append(t.tiles_done)
        if len(landed) == 20:
            marks["cancel"] = time.perf_counter()
            marks["rendered_at_cancel"] = sum(d["tiles"] for d in engine.devices()) - before
            cancel.set()

    facts: dict = {"total": None}
    try:
        engine.render_compiled(cs, tile_size=16, on_tile=on_tile, cancel=cancel)
        facts["outcome"] = "finished"
    except RenderCanceled as e:
        facts["outcome"] = f"canceled: {e}"
    facts["latency_s"] = time.perf_counter() - marks["cancel"]
    time.sleep(0.5)  # let tiles still running land (they are dropped)
    facts["rendered_at_cancel"] = marks["rendered_at_cancel"]
    facts["rendered_after"] = sum(d["tiles"] for d in engine.devices()) - before
    facts["landed"] = len(landed)
    facts["devices_count"] = len(engine.scheduler.runners)
    facts["total"] = -(-cs.width // 16) * -(-cs.height // 16)
    r = engine.render(_scene("small"))
    np.savez(out / "images.npz", small=r.image)
    facts["devices"] = _devices_facts(engine)
    return facts


def child_spec(out: Path) -> dict:
    """The spec grammar against real devices, and a render on two sub-devices."""
    from tessera.device.select import select_devices
    from tessera.engine import Engine
    from tessera.errors import TesseraError

    facts: dict = {}
    # The two pthread devices' global indices: 0 and 1 with one PoCL platform; where a
    # second platform shows the same CPU (device/select.duplicate_cpus), those of the one
    # kept, which need not be first.
    a, b = (i.index for i, _ in select_devices("cpu"))
    facts["indices"] = [a, b]
    specs = {
        "all": "all",
        "cpu": "cpu",
        "first": f"{a}",
        "second": f"{b}",
        "pthread": "pthread",
        "both": f"{a},{b}",
        "reversed": f"{b},{a}",
        "cpu/2": "cpu/2",
        "first/2": f"{a}/2",
        "gpu": "gpu",
        "99": "99",
    }
    for key, spec in specs.items():
        try:
            facts[key] = [
                [i.index, i.label, i.compute_units, i.parent] for i, _ in select_devices(spec)
            ]
        except TesseraError as e:
            facts[key] = f"{type(e).__name__}: {e}"
    engine = Engine(f"{a}/2")
    images = {}
    for tile in (32, None):
        r = engine.render(_scene("mid"), tile_size=tile)
        images[f"mid-{tile}"] = r.image
    facts["fission_devices"] = _devices_facts(engine)
    np.savez(out / "images.npz", **images)
    return facts


def _child_main(argv: list[str]) -> int:
    import faulthandler

    # A child that hangs prints every thread's stack (the test shows stderr) and exits.
    faulthandler.dump_traceback_later(CHILD_TIMEOUT - 20, exit=True)
    scenario, out = argv[0], Path(argv[1])
    sys.path.insert(0, str(ROOT / "service"))
    funcs = {
        "reference": child_reference,
        "multi": child_multi,
        "fault": child_fault,
        "cancel": child_cancel,
        "spec": child_spec,
    }
    facts = funcs[scenario](out, *argv[2:])
    (out / "facts.json").write_text(json.dumps(facts, indent=1, default=str))
    return 0


# --------------------------------------------------------------------------- the tests


def run_child(tmp: Path, scenario: str, pocl_devices: str | None, *args: str) -> tuple[dict, dict]:
    """Run a scenario in a fresh interpreter with ``POCL_DEVICES``; (facts, images)."""
    out = tmp / scenario
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.pop("POCL_DEVICES", None)
    env.pop("TESSERA_DEVICES", None)
    if pocl_devices is not None:
        env["POCL_DEVICES"] = pocl_devices
    p = subprocess.run(
        [sys.executable, str(HERE), scenario, str(out), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=CHILD_TIMEOUT + 30,
    )
    assert p.returncode == 0, f"child {scenario} failed:\n{p.stdout}\n{p.stderr}"
    facts = json.loads((out / "facts.json").read_text())
    with np.load(out / "images.npz") as z:
        images = {k: z[k] for k in z.files}
    return facts, images


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("multidevice")


@pytest.fixture(scope="module")
def reference(work) -> dict:
    facts, images = run_child(work, "reference", None)
    assert len(facts["devices"]) == 1
    return images


def _same(a: np.ndarray, b: np.ndarray, what: str, out: Path) -> None:
    if not np.array_equal(a, b):
        np.save(out / f"{what}.npy", a)
        diff = np.abs(a.astype(np.float64) - b).max(axis=2)
        pytest.fail(
            f"{what}: {np.count_nonzero(diff)} pixels differ (max {diff.max():.3g}); "
            f"image written to {out}"
        )


@pytest.mark.parametrize(
    "pocl_devices,sizes",
    [
        ("pthread pthread", "small,mid"),
        ("pthread pthread pthread", "small"),
        # Two PoCL drivers of the same CPU: one compiler and packet width, so the same
        # pixels (``basic`` is single-threaded: the small image only).
        ("basic pthread", "small"),
    ],
)
def test_same_image_on_several_devices_any_tiling(work, reference, pocl_devices, sizes) -> None:
    n = len(pocl_devices.split())
    facts, images = run_child(
        work / pocl_devices.replace(" ", "-"), "multi", pocl_devices, "all", sizes
    )
    devices = facts["devices"]
    assert len(devices) == n and all(d["healthy"] for d in devices)
    for key, img in images.items():
        if key.startswith("concurrent-"):
            ref = reference[key.removeprefix("concurrent-")]
        else:  # "adaptive", or "SIZE-TILE-ORDER"
            ref = reference[key.split("-")[0]]
        _same(img, ref, key, work)
    # Both (all) devices really rendered tiles, and the per-render counts add up.
    assert all(d["tiles"] > 0 and d["rays"] > 0 and d["busy_seconds"] > 0 for d in devices), devices
    size = sizes.split(",")[-1]
    st = facts["stats"][f"{size}-16-centre"]
    w, h = SIZES[size]
    assert len(st["tiles_per_device"]) == n, st["tiles_per_device"]
    assert sum(st["tiles_per_device"].values()) == st["tiles_rendered"] == st["tiles"]
    assert st["tiles"] == -(-w // 16) * -(-h // 16)
    assert st["requeued_tiles"] == 0
    assert facts["stats"]["adaptive"]["refined_pixels"] > 0


def test_devices_fail_mid_render_and_at_build(work, reference) -> None:
    facts, images = run_child(work, "fault", "pthread pthread")
    _same(images["mid"], reference["mid"], "fault-mid", work)
    _same(images["small"], reference["small"], "fault-small", work)
    _same(images["build"], reference["small"], "fault-build", work)
    mid = facts["mid"]
    # the faulty device fails every tile after its fifth: blocked at its third failure
    # (device_health.max_failures), each failed tile rendered on the other device
    assert mid["requeued_tiles"] == 3
    assert sum(mid["tiles_per_device"].values()) == mid["tiles"]  # no tile lost, none twice
    bad, good = facts["after_fault"]
    assert not bad["healthy"] and "injected fault" in bad["error"] and bad["failures"] == 3
    assert bad["blocked"] and bad["recent_failures"] == 3 and bad["blocked_until"]
    assert bad["tiles"] == 5 and good["healthy"] and good["tiles"] > 0
    assert facts["small"]["devices"] == [good["label"]]
    # the last device fails alone: its first tile fails on it three times (the device it
    # has left), which fails the render, and the device is blocked too
    assert facts["last"].startswith("DeviceError: tile at ")
    assert "failed 3 times on 1 device(s)" in facts["last"] and good["label"] in facts["last"]
    assert not any(d["healthy"] for d in facts["after_last"])
    b0, b1 = facts["after_build"]
    assert b0["healthy"] and not b1["healthy"] and "build failed" in b1["error"]
    assert b1["tiles"] == 0 and list(facts["build"]["tiles_per_device"]) == [b0["label"]]


def test_cancel_mid_render_stops_every_device(work, reference) -> None:
    facts, images = run_child(work, "cancel", "pthread pthread")
    assert facts["outcome"].startswith("canceled"), facts
    # (how soon the call returns, facts["latency_s"], is not asserted: the tile counts below
    # say the render stopped; a shared machine's load is no test)
    # After the cancel at most the tiles already running on each device finish.
    assert facts["rendered_after"] <= facts["rendered_at_cancel"] + facts["devices_count"], facts
    assert facts["rendered_after"] < facts["total"] / 10, facts
    assert facts["landed"] == 20, facts  # tiles landing after the cancel are dropped
    _same(images["small"], reference["small"], "after-cancel", work)
    assert all(d["healthy"] for d in facts["devices"])


def test_spec_grammar_and_sub_devices(work, reference) -> None:
    facts, images = run_child(work, "spec", "pthread pthread")
    a, b = facts["indices"]
    assert b == a + 1  # one platform's two devices, in order
    assert [d[0] for d in facts["all"]] == [a, b] == [d[0] for d in facts["cpu"]]
    assert [d[0] for d in facts["pthread"]] == [a, b] == [d[0] for d in facts["both"]]
    assert [d[0] for d in facts["reversed"]] == [b, a]
    assert [d[0] for d in facts["first"]] == [a] and [d[0] for d in facts["second"]] == [b]
    assert "pthread" in facts["first"][0][1]
    assert len({d[1] for d in facts["all"]}) == 2  # same name, distinct labels
    assert facts["gpu"].startswith("NoDeviceError: no OpenCL device matches 'gpu'")
    assert facts["99"].startswith("NoDeviceError: no OpenCL device matches '99'")
    subs = facts["first/2"]
    assert len(subs) == 2 and all(d[3] == a for d in subs) and len({d[1] for d in subs}) == 2
    assert len(facts["cpu/2"]) == 4
    for key, img in images.items():
        _same(img, reference["mid"], f"fission-{key}", work)
    assert all(d["tiles"] > 0 for d in facts["fission_devices"]), facts["fission_devices"]


if __name__ == "__main__":
    raise SystemExit(_child_main(sys.argv[1:]))
