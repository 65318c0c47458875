"""The bench's error metrics: RMSE, PSNR, max and mean abs error, the fraction of pixels off
by more than 1/255 (all on the 8-bit output values, encoded as :mod:`tessera.imageio` encodes
them, unquantised), the mean FLIP; and the Pareto front of (time, error)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..imageio import srgb_curve


def encode_output(image: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Linear radiance as the 8-bit formats store it, as float64 in [0, 1] (unquantised)."""
    x = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    return srgb_curve(x) if encoding == "srgb" else x


def error_metrics(
    test: np.ndarray, reference: np.ndarray, encoding: str = "srgb", *, flip: bool = True
) -> dict[str, Any]:
    """RMSE, PSNR (dB, None when identical), max abs error, mean abs error, the fraction
    of pixels off by more than 1/255 in any channel (on the encoded output values) and
    the mean FLIP (sRGB, 8-bit quantised)."""
    a = encode_output(test, encoding)
    b = encode_output(reference, encoding)
    d = np.abs(a - b)
    mse = float(np.mean(d * d))
    out: dict[str, Any] = {
        "rmse": math.sqrt(mse),
        "psnr": None if mse == 0 else 10.0 * math.log10(1.0 / mse),
        "max_abs": float(d.max()) if d.size else 0.0,
        "mean_abs": float(d.mean()) if d.size else 0.0,
        "frac_off": float(np.mean(d.max(axis=2) > 1.0 / 255.0)) if d.size else 0.0,
        "flip": None,
    }
    if flip:
        out["flip"], _ = flip_error(test, reference)
    return out


def _srgb8(image: np.ndarray) -> np.ndarray:
    return (np.round(encode_output(image, "srgb") * 255.0) / 255.0).astype(np.float32)


def flip_error(test: np.ndarray, reference: np.ndarray) -> tuple[float, np.ndarray]:
    """(mean FLIP, per-pixel FLIP map) of sRGB-encoded 8-bit-equivalent images."""
    import flip_evaluator

    ref, tst = _srgb8(reference), _srgb8(test)
    fmap, mean, _ = flip_evaluator.evaluate(ref, tst, "LDR", applyMagma=False)
    fmap = np.asarray(fmap, dtype=np.float32)
    if fmap.ndim == 3:
        fmap = fmap[..., 0]
    return float(mean), fmap


def pareto_front(points: Sequence[tuple[float, float]], rtol: float = 0.005) -> list[int]:
    """Indices of the points not dominated in (time, error), both minimised, by time; a
    slower point joins the front only if it lowers the error by more than ``rtol``
    (relative), so timing noise between equal-error settings does not zigzag the front."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front: list[int] = []
    best = math.inf
    for i in order:
        t, e = points[i]
        if not (math.isfinite(t) and math.isfinite(e)):
            continue
        if e < best * (1.0 - rtol) or not front:
            front.append(i)
            best = e
    return front
