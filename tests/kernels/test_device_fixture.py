"""The device fixture itself: with no OpenCL device, a test that needs one is skipped
(with the reason) on a developer's machine and *fails* where CI is set.

Runs pytest in a child process on a one-test file, with ``list_devices`` patched to find
nothing, through the same devices.py the kernel and image tests use.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

DEVICES_PY = Path(__file__).with_name("devices.py")

CONFTEST = f"""
import importlib.util
import sys

spec = importlib.util.spec_from_file_location("tessera_test_devices", {str(DEVICES_PY)!r})
mod = importlib.util.module_from_spec(spec)
sys.modules["tessera_test_devices"] = mod
spec.loader.exec_module(mod)
pytest_generate_tests = mod.pytest_generate_tests
cl_device_index = mod.cl_device_index
cl_device = mod.cl_device
cl_engine = mod.cl_engine
"""


def run_without_devices(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    (tmp_path / "nodevices.py").write_text(
        "import tessera.device.select as r\nr.list_devices = lambda: []\n"
    )
    (tmp_path / "conftest.py").write_text(CONFTEST)
    (tmp_path / "test_one.py").write_text("def test_needs_a_device(cl_device):\n    pass\n")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rs",
            "-p",
            "nodevices",
            "-p",
            "no:cacheprovider",
            "test_one.py",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_missing_device_fails_in_ci(tmp_path):
    res = run_without_devices(tmp_path, "true")
    out = res.stdout + res.stderr
    assert res.returncode != 0, out
    assert "1 error" in out and "CI is set" in out and "no OpenCL device" in out, out


def test_missing_device_skips_with_reason_elsewhere(tmp_path):
    res = run_without_devices(tmp_path, None)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "1 skipped" in out and "no OpenCL device" in out and "failure when CI=true" in out, out


def test_the_host_cpu_renders_through_one_platform_that_builds() -> None:
    """On this machine: ``--devices cpu`` takes CPU devices of one platform only, and
    each of them builds the probe kernel (a PoCL that cannot build for this CPU, as the
    PyPI wheel's LLVM 14 cannot for a Zen 5, is left out where another can)."""
    from tessera.device import select as sel

    chosen = sel.select_devices("cpu")
    assert chosen, "no CPU device"
    platforms = {f"{i.platform}|{d.platform.version}" for i, d in chosen}
    assert len(platforms) == 1, platforms
    for info, dev in chosen:
        assert sel._probe(f"{info.platform}|{dev.platform.version}", info.name, dev) is None
