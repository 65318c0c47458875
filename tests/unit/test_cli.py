"""The ``tessera`` command line: parsing, errors and exit statuses, schema, examples, and
renders through the reference renderer (float64 NumPy, no OpenCL).

``test_render_with_engine`` is the one test here that needs an OpenCL device (the
engine's PoCL CPU device by default); everything else runs anywhere.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tessera.cli as cli
from tessera import __version__
from tessera.examples import load_example
from tessera.imageio import linear_to_u8, read_image, read_metadata
from tessera.reference import render_reference

BIN = Path(sys.executable).parent


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m tessera ARGS`` in a fresh process."""
    return subprocess.run(
        [sys.executable, "-m", "tessera", *args], capture_output=True, text=True, timeout=timeout
    )


def main(capsys, *args: str) -> tuple[int, str, str]:
    """``tessera ARGS`` in this process: (status, stdout, stderr)."""
    try:
        status = cli.main(list(args))
    except SystemExit as e:  # argparse usage errors
        status = int(e.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


# --------------------------------------------------------------------------- entry points


def test_console_script_and_module_entry_points() -> None:
    script = BIN / "tessera"
    assert script.exists(), "pip install -e . puts the tessera console script next to python"
    r = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == f"tessera {__version__}"
    for module in ("tessera", "tessera.cli"):
        r = subprocess.run(
            [sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=60
        )
        assert r.returncode == 0 and "render" in r.stdout and "schema" in r.stdout


def test_no_command_prints_help(capsys) -> None:
    status, _, err = main(capsys)
    assert status == 2 and "COMMAND" in err


def test_unavailable_command_does_not_break_the_others(capsys, monkeypatch) -> None:
    monkeypatch.setattr(cli, "COMMANDS", [*cli.COMMANDS, "no_such_command"])
    status, out, _ = main(capsys, "--help")
    assert status == 0 and "no_such_command" in out and "unavailable" in out
    status, _, err = main(capsys, "no_such_command", "--flag", "x")
    assert status == 1 and "unavailable" in err and "No module named" in err
    status, out, _ = main(capsys, "schema")
    assert status == 0 and json.loads(out)


# --------------------------------------------------------------------------- schema, examples


def test_schema_prints_the_json_schema() -> None:
    r = run("schema")
    assert r.returncode == 0, r.stderr
    schema = json.loads(r.stdout)
    assert schema["title"] == "Scene" and "camera" in schema["properties"]
    assert "$defs" in schema and r.stdout.startswith('{\n  "')  # indent 2


def test_examples_lists_every_example(capsys) -> None:
    status, out, _ = main(capsys, "examples")
    assert status == 0
    names = [line.split()[0] for line in out.splitlines()]
    assert {"spec", "showcase", "bench", "many", "glass_tir", "far", "tiny", "huge", "thin"} <= set(
        names
    )
    status, out, _ = main(capsys, "examples", "--json")
    assert status == 0 and set(json.loads(out)) == set(names)
    status, out, _ = main(capsys, "examples", "--show", "spec")
    assert status == 0 and json.loads(out)["version"] == 1
    status, _, err = main(capsys, "examples", "--show", "nope")
    assert status == 2 and "unknown example" in err


# --------------------------------------------------------------------------- render: errors


def test_render_bad_scene_exits_2_and_names_the_path(tmp_path) -> None:
    scene = {
        "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
        "objects": [{"type": "sphere", "radius": 1}, {"type": "sphere", "radius": -1, "colour": 1}],
    }
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(scene))
    out = tmp_path / "out.png"
    r = run("render", str(path), "-o", str(out))
    assert r.returncode == 2
    lines = r.stderr.splitlines()
    assert "objects[1].radius: Input should be greater than 0" in lines
    assert any(line.startswith("objects[1].colour: unknown key") for line in lines)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--samples", "3"], "--samples 3: must be a perfect square"),
        (["--max-depth", "17"], "--max-depth 17: Input should be less than or equal to 16"),
        (["--width", "20000"], "--width 20000: Input should be less than or equal to 16384"),
        (["--format", "bmp"], "unknown image format 'bmp'"),
    ],
)
def test_render_bad_overrides_exit_2(capsys, tmp_path, args: list[str], message: str) -> None:
    status, _, err = main(
        capsys, "render", "--example", "spec", "-o", str(tmp_path / "x.png"), *args
    )
    assert status == 2 and message in err
    assert "invalid scene" not in err  # the flag's value is wrong, not the scene file


def test_render_input_errors(capsys, tmp_path) -> None:
    out = str(tmp_path / "x.png")
    status, _, err = main(capsys, "render", "-o", out)
    assert status == 2 and "--example" in err
    status, _, err = main(capsys, "render", str(tmp_path / "missing.json"), "-o", out)
    assert status == 2 and "cannot read scene" in err
    (tmp_path / "broken.json").write_text("{")
    status, _, err = main(capsys, "render", str(tmp_path / "broken.json"), "-o", out)
    assert status == 2 and "malformed JSON" in err
    status, _, err = main(capsys, "render", "--example", "nope", "-o", out)
    assert status == 2 and "unknown example 'nope'" in err
    status, _, err = main(capsys, "render", "--example", "spec", "-o", str(tmp_path / "x.bmp"))
    assert status == 2 and "cannot tell the image format" in err
    status, _, err = main(capsys, "render", "--example", "spec", "-o", out, "--samples", "0")
    assert status == 2 and "must be >= 1" in err


# --------------------------------------------------------------------------- render: reference


def test_render_reference_writes_the_reference_image(tmp_path) -> None:
    out = tmp_path / "tiny.png"
    r = run(
        "render",
        "--example",
        "tiny",
        "--width",
        "48",
        "--height",
        "27",
        "--reference",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "reference" in r.stdout and str(out) in r.stdout
    img = read_image(out)
    assert img.shape == (27, 48, 3)
    expected = linear_to_u8(render_reference(load_example("tiny"), width=48, height=27))
    assert np.array_equal(np.rint(img * 255).astype(np.uint8), expected)
    meta = read_metadata(out)
    assert meta["Software"] == f"Tessera {__version__}"
    assert meta["tessera"]["renderer"] == "reference"
    assert meta["tessera"]["scene"] == "example 'tiny'"
    assert meta["tessera"]["width"] == 48 and meta["tessera"]["samples"] == 1
    assert meta["tessera"]["render_seconds"] > 0


def test_render_reference_scene_file_to_stdout_as_exr(tmp_path) -> None:
    scene = tmp_path / "spec.json"
    scene.write_text(load_example("spec").model_dump_json())
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tessera",
            "render",
            str(scene),
            "--reference",
            "-o",
            "-",
            "--format",
            "exr32",
            "--width",
            "32",
            "--height",
            "18",
            "--samples",
            "4",
            "--max-depth",
            "2",
        ],
        capture_output=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr.decode()
    assert b"reference" in r.stderr  # the report moves to stderr
    img = read_image(r.stdout)
    sc = load_example("spec")
    sc = sc.model_copy(update={"image": sc.image.model_copy(update={"max_depth": 2})})
    expected = render_reference(sc, width=32, height=18, samples=4)
    assert np.array_equal(img, expected.astype(np.float32))
    assert read_metadata(r.stdout)["tessera:samples"] == 4


# --------------------------------------------------------------------------- render: engine (OpenCL)


def test_render_with_engine(tmp_path) -> None:
    """Needs the OpenCL engine (tessera.render) and a device."""
    out = tmp_path / "spec.png"
    r = run(
        "render",
        "--example",
        "spec",
        "--width",
        "64",
        "--height",
        "36",
        "--tile",
        "16",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "Mrays/s" in r.stdout and "features" in r.stdout and "skipped" in r.stdout
    assert read_image(out).shape == (36, 64, 3)
    meta = read_metadata(out)["tessera"]
    assert meta["renderer"] == "opencl" and meta["tiles"] == 12 and meta["rays"] > 0
