"""The wheel ships the kernels, the examples and the web page, an installed
(non-editable) package finds them through importlib.resources, and building it prints no
setuptools warning (a deprecated license table, kernel folders "absent from packages")."""

from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_contents_and_installed_kernels(tmp_path: Path) -> None:
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-v", "-w", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    log = build.stdout + build.stderr
    # setuptools' warnings (SetuptoolsDeprecationWarning, _Warning; pip 26 shows them as
    # BuildBackendWarning); not distutils' lowercase "warning: byte-compiling is disabled",
    # which PYTHONDONTWRITEBYTECODE causes
    found = re.search(r"\w*Warning: .*", log)
    assert found is None, log[max(0, found.start() - 300) : found.end() + 700]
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
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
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


def test_every_kernel_folder_is_a_package_with_its_sources() -> None:
    """setup.py lists each folder of kernels/ as a package; pyproject.toml must give each
    its .cl files (a new folder missing here would ship without its sources)."""
    text = (ROOT / "pyproject.toml").read_text()  # (tomllib is 3.11+; the package is 3.10+)
    listed = dict(re.findall(r'^"tessera\.kernels\.(\w+)" = (\[.*\])$', text, flags=re.M))
    folders = {p.name for p in (ROOT / "kernels").iterdir() if p.is_dir() and any(p.glob("*.cl"))}
    assert folders
    assert set(listed) == folders
    assert all(listed[f] == '["*.cl"]' for f in folders), listed
