"""The wheel ships the kernels, the examples and the web page, and an installed
(non-editable) package finds them through importlib.resources."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_contents_and_installed_kernels(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
    )
    (wheel,) = tmp_path.glob("tessera-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    sources = {p.relative_to(ROOT / "kernels").as_posix() for p in (ROOT / "kernels").rglob("*.cl")}
    assert sources, "no kernel sources found"
    for rel in sources:
        assert f"tessera/kernels/{rel}" in names, rel
    assert "tessera/web/index.html" in names
    assert "tessera/examples/showcase.json" in names
    assert "tessera_client/__init__.py" in names

    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
    )
    code = (
        "import tessera, tessera.device.program as p, tessera.examples as ex;"
        "print(tessera.__file__);"
        "src = p.kernel_source();"
        "assert '__kernel void render(' in src;"
        "ex.load_example('showcase')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out.strip().startswith(str(target)), out  # the installed copy, not the checkout
