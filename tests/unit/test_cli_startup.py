"""What a local ``tessera render`` loads before it renders (issue 26, docs/bench/cli-startup.md):
the parser of its own command only, none of the server, cluster or model-file libraries,
the engine's settings without pydantic-settings where the environment sets none, and the
device probe built once per driver, not once per process."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import pytest
import tessera.cli as cli
from tessera.device import select
from tessera.engine_settings import DEFAULTS, EngineSettings, engine_settings
from tessera.examples import example_path

# Never needed to render a JSON scene to PNG on the local devices.
NOT_FOR_A_LOCAL_RENDER = (
    "fastapi",
    "starlette",
    "uvicorn",
    "ray",
    "httpx",
    "psycopg",
    "trimesh",
    "pygltflib",
    "OpenImageIO",
    "pydantic_settings",
    "asyncio",
    "tessera.api",
    "tessera.jobs.runner",
    "tessera.jobs.store",
    "tessera.schedule.cluster",
    "tessera.cli.serve",
    "tessera.cli.bench",
    "tessera.cli.submit",
    "tessera.formats.cs1230.importer",  # a Tessera scene file, not a course scenefile
    "tessera.formats.cs1230.model",
)


def _clean_env() -> dict[str, str]:
    """This environment without any variable tessera.settings.Settings reads."""
    return {
        k: v
        for k, v in os.environ.items()
        if not k.upper().startswith("TESSERA_") and k.upper() != "KERNEL_CACHE_DIR"
    }


def test_a_render_of_a_json_scene_loads_no_server_or_model_file_library(tmp_path: Path) -> None:
    """Needs the OpenCL engine (the PoCL CPU device); renders a small example scene file."""
    out = tmp_path / "tiny.png"
    code = (
        "import json, sys\n"
        "from tessera.cli import main\n"
        f"status = main(['render', {str(example_path('tiny'))!r}, '-o', {str(out)!r}, "
        "'--width', '32', '--height', '24', '-q'])\n"
        f"print(json.dumps([status, [m for m in {NOT_FOR_A_LOCAL_RENDER!r} if m in sys.modules]]))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=_clean_env()
    )
    assert r.returncode == 0, r.stderr
    status, loaded = json.loads(r.stdout.strip().splitlines()[-1])
    assert status == 0 and out.stat().st_size > 0
    assert loaded == []


def test_an_exr_render_still_loads_openimageio(tmp_path: Path) -> None:
    """The lazy import is a real one: a format only OpenImageIO writes gets it."""
    from tessera.imageio import encode_image, read_image

    code = (
        "import sys, numpy as np\n"
        "from tessera.imageio import encode_image\n"
        "print('OpenImageIO' in sys.modules, end=' ')\n"
        "data = encode_image(np.ones((2, 3, 3), np.float32), 'exr')\n"
        "print('OpenImageIO' in sys.modules, len(data) > 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True", "True"]
    import numpy as np

    assert read_image(encode_image(np.full((2, 3, 3), 0.5, np.float32), "exr")).shape == (2, 3, 3)


@pytest.mark.parametrize("command", ["render", "bench-http", "cs1230"])
def test_one_command_parser_gives_the_full_parsers_help(command: str, capsys) -> None:
    """``tessera CMD --help`` built from CMD's module alone prints what the full parser does."""
    full = io.StringIO()
    with redirect_stdout(full), pytest.raises(SystemExit):
        cli.build_parser().parse_args([command, "--help"])
    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    assert capsys.readouterr().out == full.getvalue() != ""


def test_the_one_command_parser_loads_only_that_command() -> None:
    code = (
        "import sys\n"
        "from tessera.cli import main\n"
        "try:\n    main(['render', '--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('tessera.cli.')), file=sys.stderr)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    # render's own module and the two helpers it shares (arguments, error report), no other command
    assert r.stderr.strip().splitlines()[-1] == (
        "['tessera.cli._args', 'tessera.cli._report', 'tessera.cli.render']"
    )


def test_a_command_first_still_reports_usage_errors_and_unknown_commands(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["render", "--samples", "x", "-o", "a.png", "s.json"])
    assert (
        e.value.code == 2 and "tessera render: error: argument --samples" in capsys.readouterr().err
    )
    with pytest.raises(SystemExit) as e:
        cli.main(["rendr", "s.json"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "invalid choice: 'rendr'" in err and "'serve'" in err


def test_engine_defaults_are_the_settings_defaults(monkeypatch) -> None:
    for k in list(os.environ):
        if k.upper().startswith("TESSERA_") or k.upper() == "KERNEL_CACHE_DIR":
            monkeypatch.delenv(k)
    from tessera.settings import Settings

    declared = Settings()
    for f in dataclasses.fields(EngineSettings):
        assert getattr(DEFAULTS, f.name) == getattr(declared, f.name), f.name
    assert engine_settings() is DEFAULTS


@pytest.mark.parametrize(
    ("name", "value", "field", "expected"),
    [
        ("TESSERA_PACKET", "16", "packet", 16),
        ("tessera_tile_size", "32", "tile_size", 32),
        ("TESSERA_CACHE_DIR", "/tmp/x-cache", "kernel_cache_dir", Path("/tmp/x-cache")),
        ("KERNEL_CACHE_DIR", "/tmp/y-cache", "kernel_cache_dir", Path("/tmp/y-cache")),
    ],
)
def test_any_variable_settings_reads_goes_through_settings(
    monkeypatch, name: str, value: str, field: str, expected
) -> None:
    monkeypatch.setenv(name, value)
    assert getattr(engine_settings(), field) == expected


def test_an_invalid_variable_is_still_refused(monkeypatch) -> None:
    monkeypatch.setenv("TESSERA_PACKET", "12")
    with pytest.raises(ValueError, match="packet must be 8 or 16"):
        engine_settings()


class _FakeDevice:
    def __init__(self, driver: str) -> None:
        self.driver_version = driver


def test_a_probe_that_built_is_not_built_again(tmp_path: Path, monkeypatch) -> None:
    import pyopencl as cl

    monkeypatch.setenv("TESSERA_CACHE_DIR", str(tmp_path))
    builds: list[object] = []

    class FakeProgram:
        def __init__(self, ctx, src) -> None:
            assert "kernel" in src

        def build(self, devices) -> None:
            builds.append(devices[0])

    monkeypatch.setattr(cl, "Context", lambda devices: object())
    monkeypatch.setattr(cl, "Program", FakeProgram)
    probe = select._probe.__wrapped__  # the process-wide functools.cache aside
    dev = _FakeDevice("3.1")
    assert probe("OpenCL 3.0 PoCL 3.1", "cpu", dev) is None
    assert probe("OpenCL 3.0 PoCL 3.1", "cpu", dev) is None
    assert builds == [dev]  # the second process found the record
    assert probe("OpenCL 3.0 PoCL 3.1", "cpu", _FakeDevice("3.2")) is None  # a new driver
    monkeypatch.setenv("POCL_CPU_TARGET", "generic")
    assert probe("OpenCL 3.0 PoCL 3.1", "cpu", dev) is None  # other PoCL settings
    assert len(builds) == 3


def test_a_probe_that_failed_is_tried_again(tmp_path: Path, monkeypatch) -> None:
    import pyopencl as cl

    monkeypatch.setenv("TESSERA_CACHE_DIR", str(tmp_path))
    calls: list[int] = []

    class FailingProgram:
        def __init__(self, ctx, src) -> None:
            pass

        def build(self, devices) -> None:
            calls.append(1)
            raise cl.RuntimeError("error: unknown target CPU 'generic'")

    monkeypatch.setattr(cl, "Context", lambda devices: object())
    monkeypatch.setattr(cl, "Program", FailingProgram)
    probe = select._probe.__wrapped__
    for _ in range(2):
        assert "unknown target CPU" in probe("OpenCL 3.0 PoCL 3.0", "cpu", _FakeDevice("3.0"))
    assert len(calls) == 2
    assert not (tmp_path / "probe").exists() or not any((tmp_path / "probe").iterdir())


@pytest.mark.skipif(
    not Path("/proc/self/task").is_dir() or (os.cpu_count() or 1) < 2,
    reason="counts OpenBLAS's threads in /proc (one core: it starts none)",
)
@pytest.mark.parametrize(("user_setting", "threads"), [(None, 1), ("2", 2)])
def test_render_imports_numpy_with_one_blas_thread_unless_the_user_chose(
    user_setting: str | None, threads: int
) -> None:
    code = (
        "import os, tessera.cli as cli\n"
        "cli._one_blas_thread()\n"
        "import numpy\n"
        "print(len(os.listdir('/proc/self/task')), os.environ.get('OPENBLAS_NUM_THREADS'))\n"
    )
    env = {k: v for k, v in _clean_env().items() if k not in cli._BLAS_THREAD_VARS}
    if user_setting is not None:
        env["OPENBLAS_NUM_THREADS"] = user_setting
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(threads), str(user_setting)]  # and not left set
