"""Argument types shared by the command modules."""

from __future__ import annotations

import argparse


def _int_at_least(minimum: int, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
    return value


def positive(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(1, text)


def non_negative(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(0, text)


def quality(text: str) -> dict:
    """argparse type: ``METRIC=TARGET`` (flip=0.01, psnr=40, rmse=0.01) -> image.quality."""
    from tessera_client._quality import parse_quality

    try:
        return parse_quality(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def budget(text: str) -> float:
    """argparse type: a time (200ms, 1.5s; a bare number is milliseconds) -> image.budget_ms."""
    from tessera_client._quality import parse_budget

    try:
        return parse_budget(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_quality_args(p: argparse.ArgumentParser) -> None:
    """``--quality METRIC=TARGET`` and ``--budget TIME`` (image.quality, image.budget_ms)."""
    p.add_argument(
        "--quality",
        type=quality,
        metavar="METRIC=TARGET",
        help="refine progressively until the estimated error meets this: flip=0.01, psnr=40 "
        "(dB, at least), rmse=0.01 (on the 8-bit output against the converged image)",
    )
    p.add_argument(
        "--budget",
        type=budget,
        metavar="TIME",
        help="the best image within this wall time: 200ms, 1.5s (a bare number is ms); "
        "with --quality, whichever comes first",
    )
