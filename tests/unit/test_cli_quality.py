"""``tessera render --quality METRIC=TARGET --budget TIME``: usage errors for bad values
(exit 2, what is wrong), and renders on the engine (the PoCL CPU device) that report and
record the passes; a budget that cannot fit one pass gives the classic image bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import tessera.cli as cli
from tessera.imageio import read_image, read_metadata


def main(capsys, *args: str) -> tuple[int, str, str]:
    try:
        status = cli.main(list(args))
    except SystemExit as e:  # argparse usage errors
        status = int(e.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize(
    "args,message",
    [
        (["--quality", "ssim=0.1"], "unknown quality metric 'ssim': expected flip, psnr or rmse"),
        (["--quality", "flip"], "expected METRIC=TARGET"),
        (["--quality", "flip=0"], "greater than 0"),
        (["--quality", "rmse=2"], "the rmse target must be in (0, 1]"),
        (["--quality", "psnr=150"], "at most 100 dB"),
        (["--budget", "2h"], "expected a time like 200ms or 1.5s"),
        (["--budget", "0ms"], "greater than 0"),
        (["--quality", "flip=0.1", "--reference"], "not with --reference"),
    ],
)
def test_bad_values_are_usage_errors(capsys, tmp_path, args, message) -> None:
    out = tmp_path / "x.png"
    status, stdout, err = main(capsys, "render", "--example", "spec", "-o", str(out), *args)
    assert status == 2 and message in err, err
    assert not out.exists()


def test_quality_render_reports_and_records_the_passes(capsys, tmp_path) -> None:
    out = tmp_path / "q.exr"
    status, stdout, err = main(
        capsys,
        "render",
        "--example",
        "spec",
        "--width",
        "48",
        "--height",
        "32",
        "--quality",
        "rmse=0.02",
        "-o",
        str(out),
    )
    assert status == 0, err
    assert "passes" in stdout and "stopped:" in stdout and "rmse estimate" in stdout
    meta = read_metadata(out)["tessera"]
    assert meta["passes"] >= 2 and meta["error_metric"] == "rmse" and meta["error_target"] == 0.02
    assert meta["stop_reason"] in ("target", "converged", "max_samples")
    if meta["stop_reason"] == "target":
        assert meta["error_estimate"] <= 0.02
    assert meta["samples_used"] >= 2


def test_budget_below_one_pass_gives_the_classic_image(capsys, tmp_path) -> None:
    plain, prog = tmp_path / "plain.exr", tmp_path / "budget.exr"
    size = ("--width", "40", "--height", "24", "--format", "exr32")
    assert main(capsys, "render", "--example", "showcase", *size, "-o", str(plain))[0] == 0
    status, stdout, err = main(
        capsys, "render", "--example", "showcase", *size, "--budget", "0.001ms", "-o", str(prog)
    )
    assert status == 0, err
    assert "no estimate (one pass)" in stdout and "the first pass alone took longer" in stdout
    assert "stopped: budget" in stdout
    assert np.array_equal(read_image(prog), read_image(plain))
    meta = read_metadata(prog)["tessera"]
    assert meta["passes"] == 1 and meta["stop_reason"] == "budget" and meta["budget_ms"] == 0.001
