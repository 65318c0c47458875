"""The image formats of the client commands (``tessera get``, ``wait -o``, ``submit``)
come from the service's one table (tessera.imageio.FORMATS, served at GET /v1/formats):
every format a job takes is a ``--format`` choice, a file's suffix names its format as
``tessera render -o`` reads it, and ``submit -o DIR`` names the files as it always did.
No server is reached: every case here ends before a connection."""

from __future__ import annotations

from pathlib import Path

import pytest
import tessera.cli as cli
from tessera.cli.get import format_for_suffix
from tessera.cli.submit import _output_names
from tessera.formats.table import IMAGES

TABLE_NAMES = ["png", "jpeg", "tiff", "exr", "exr32", "hdr"]


def _choices(command: str) -> list[str]:
    parser = cli.build_parser([command])
    (sub,) = [a for a in parser._actions if a.dest == "command"]
    (fmt,) = [a for a in sub.choices[command]._actions if a.dest == "format"]
    return list(fmt.choices)


def test_the_table_is_what_this_file_expects() -> None:
    assert [f.name for f in IMAGES] == TABLE_NAMES


@pytest.mark.parametrize("command", ["get", "submit"])
def test_format_choices_are_the_tables(command) -> None:
    assert _choices(command) == TABLE_NAMES


@pytest.mark.parametrize(
    ("name", "fmt"),
    [
        ("a.png", "png"),
        ("a.PNG", "png"),
        ("a.jpg", "jpeg"),
        ("a.jpeg", "jpeg"),
        ("a.tif", "tiff"),
        ("a.tiff", "tiff"),
        ("a.exr", "exr"),  # a half-float EXR, as tessera render -o a.exr writes
        ("a.hdr", "hdr"),
        ("a.gif", None),
        ("a.json", None),
        ("a", None),
    ],
)
def test_a_suffix_names_its_format(name, fmt) -> None:
    assert format_for_suffix(Path(name)) == fmt


def test_get_refuses_a_suffix_no_format_has_listing_the_suffixes_and_formats(
    capsys, tmp_path
) -> None:
    out = tmp_path / "x.gif"
    status = cli.main(["get", "j_x", "-o", str(out), "--server", "http://127.0.0.1:9"])
    assert status == 2
    assert capsys.readouterr().err == (
        "tessera get: the server writes no .gif images; name a file ending "
        ".exr .hdr .jpeg .jpg .png .tif .tiff, or pass --format "
        "(png, jpeg, tiff, exr, exr32, hdr)\n"
    )


def test_submit_names_each_result_by_its_format() -> None:
    got = _output_names(
        ["s/a.json", "t/a.json", "b.json", "c.json", "d.json", "e.json"],
        ["png", "jpeg", "tiff", "exr", "exr32", "hdr"],
    )
    assert got == ["a.png", "a-1.jpg", "b.tif", "c.exr", "d.exr", "e.hdr"]
