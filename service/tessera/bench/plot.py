"""The bench's figures (matplotlib, a main dependency, so a plain install plots): wall time
against error with the Pareto front, and a heat map per scene."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .config import GROUPS
from .metrics import encode_output, flip_error, pareto_front


def plot_time_vs_error(report: dict[str, Any], path: Path) -> None:
    """Wall time against truth error (FLIP and RMSE), one panel per scene, Pareto marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    scenes = list(report["scenes"].items())
    if not scenes:
        return
    n = len(scenes)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows * 2, cols, figsize=(4.2 * cols, 3.4 * rows * 2), squeeze=False)
    groups = list(GROUPS)
    cmap = plt.get_cmap("tab10")
    for k, (name, s) in enumerate(scenes):
        for metric_row, metric in enumerate(("flip", "rmse")):
            ax = axes[(k // cols) * 2 + metric_row][k % cols]
            pts = [
                (
                    r["wall"]["median"] * 1e3,
                    r["truth"][metric] if r["truth"][metric] is not None else math.nan,
                )
                for r in s["points"]
            ]
            for g in groups:
                idx = [i for i, r in enumerate(s["points"]) if r["group"] == g]
                if not idx:
                    continue
                ax.scatter(
                    [pts[i][0] for i in idx],
                    [max(pts[i][1], 1e-6) for i in idx],
                    color=cmap(groups.index(g) % 10),
                    label=g,
                    s=22,
                    zorder=3,
                )
            front = pareto_front(pts)
            if front:
                ax.plot(
                    [pts[i][0] for i in front],
                    [max(pts[i][1], 1e-6) for i in front],
                    "k--",
                    lw=1,
                    zorder=2,
                    label="Pareto front",
                )
                ax.scatter(
                    [pts[i][0] for i in front],
                    [max(pts[i][1], 1e-6) for i in front],
                    facecolors="none",
                    edgecolors="k",
                    s=70,
                    zorder=4,
                )
                for i in front:
                    ax.annotate(
                        s["points"][i]["label"],
                        pts[i],
                        fontsize=6,
                        xytext=(3, 3),
                        textcoords="offset points",
                    )
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(matplotlib.ticker.FuncFormatter(_tick))
                axis.set_minor_formatter(matplotlib.ticker.FuncFormatter(_tick))
            ax.set_title(f"{name} ({s['width']}x{s['height']})", fontsize=9)
            ax.set_xlabel("wall time per render (ms, median; log scale)", fontsize=8)
            ax.set_ylabel(
                f"{'mean FLIP' if metric == 'flip' else 'RMSE of 8-bit values'} vs the "
                "converged reference\n(lower is better; log scale)",
                fontsize=8,
            )
            ax.tick_params(labelsize=7)
            ax.grid(True, which="both", alpha=0.3)
            if k == 0 and metric_row == 0:
                ax.legend(fontsize=6, loc="best")
    for k in range(n, rows * cols):
        for metric_row in range(2):
            axes[(k // cols) * 2 + metric_row][k % cols].axis("off")
    fig.suptitle(f"Tessera: time vs error ({report['command']})", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _tick(v: float, _pos: int) -> str:
    """Log-axis tick labels at 1, 2 and 5 times a power of ten only."""
    if v <= 0:
        return ""
    m = v / 10.0 ** math.floor(math.log10(v))
    return f"{v:g}" if any(abs(m - k) < 1e-6 for k in (1, 2, 5)) else ""


HEAT_MAP_TITLES = (
    "Tessera render (base settings)",
    "truth: float64 reference, converged",
    "FLIP error per pixel",
    "|error| of the 8-bit values",
)


def heat_map_figure(name: str, image: np.ndarray, truth: np.ndarray, encoding: str) -> Any:
    """The heat-map figure of a scene: four labelled panels side by side (the base render,
    the truth reference, the FLIP map with its 0..1 scale, the abs-error map of the encoded
    output values on a log scale from 1e-4 to 1 with 1/255 marked), and the mean FLIP and
    fraction off in the title. Returns (figure, mean FLIP, |error| map)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors
    import matplotlib.pyplot as plt

    mean_flip, fmap = flip_error(image, truth)
    d = np.abs(encode_output(image, encoding) - encode_output(truth, encoding)).max(axis=2)
    h, w = d.shape
    width = 4 * max(2.4, min(4.0, w / 80))
    fig, axes = plt.subplots(1, 4, figsize=(width, width / 4 * h / w + 1.1), squeeze=False)
    axes = axes[0]
    for ax, title in zip(axes, HEAT_MAP_TITLES, strict=True):
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].imshow(np.clip(encode_output(image, "srgb"), 0, 1), interpolation="nearest")
    axes[1].imshow(np.clip(encode_output(truth, "srgb"), 0, 1), interpolation="nearest")
    flip_im = axes[2].imshow(fmap, cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest")
    bar = fig.colorbar(flip_im, ax=axes[2], fraction=0.046, pad=0.02)
    bar.set_label("FLIP (0 = no visible difference)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    err_im = axes[3].imshow(
        np.maximum(d, 1e-4),
        cmap="inferno",
        interpolation="nearest",
        norm=matplotlib.colors.LogNorm(vmin=1e-4, vmax=1.0),
    )
    bar = fig.colorbar(err_im, ax=axes[3], fraction=0.046, pad=0.02)
    bar.set_label("max over channels (log); line: 1/255", fontsize=7)
    bar.ax.axhline(1 / 255, color="w", lw=1)
    bar.ax.tick_params(labelsize=6)
    fig.suptitle(
        f"{name} ({w}x{h}): mean FLIP {mean_flip:.4f}, "
        f"{float(np.mean(d > 1 / 255)):.2%} of pixels off by > 1/255",
        fontsize=9,
    )
    fig.tight_layout()
    return fig, mean_flip, d


def heat_map(name: str, image: np.ndarray, truth: np.ndarray, encoding: str, path: Path) -> dict:
    """One PNG per scene: :func:`heat_map_figure`. Returns a summary of the maps."""
    import matplotlib.pyplot as plt

    fig, mean_flip, d = heat_map_figure(name, image, truth, encoding)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {
        "flip": mean_flip,
        "frac_off": float(np.mean(d > 1 / 255)),
        "file": str(path),
        "panels": " | ".join(HEAT_MAP_TITLES),
    }
