"""What the image routes answer with, shared by ``POST /v1/render`` and ``/v1/jobs``: the
image responses' documentation, the render headers of the API contract
(docs/api-contract.md) and the result cache's ``Cache-Control`` policy."""

from __future__ import annotations

from ..imageio import FORMATS, MEDIA_TYPES

FORMAT_DOC = "output format: " + ", ".join(FORMATS) + " (default: Accept header, then png)"

IMAGE_RESPONSES: dict[int | str, dict] = {
    200: {
        "content": {mt: {} for mt in sorted(set(MEDIA_TYPES.values()))},
        "description": "the image",
    },
    400: {"description": "malformed JSON or unknown ?format="},
    406: {"description": "Accept names no image format this server writes"},
    413: {"description": "request body too large"},
    422: {"description": "scene_invalid (with JSON paths) or limit_exceeded"},
    504: {"description": "render_timeout"},
}


def cache_policy(header: str | None, enabled: bool) -> tuple[bool, bool]:
    """(read the cache, write the cache) from ``Cache-Control`` (no-cache, no-store)."""
    if not enabled:
        return False, False
    directives = {d.strip().lower() for d in (header or "").split(",")}
    return "no-cache" not in directives, "no-store" not in directives


def stats_headers(stats: dict | None, cache: str, digest: str) -> dict[str, str]:
    """The contract's render headers (X-Render-Seconds, X-Rays, ..., X-Cache, X-Scene-Hash)."""
    h = {"X-Cache": cache, "X-Scene-Hash": digest}
    if stats:
        h["X-Render-Seconds"] = f"{float(stats.get('render_seconds', 0.0)):.6f}"
        h["X-Total-Seconds"] = f"{float(stats.get('total_seconds', 0.0)):.6f}"
        h["X-Rays-Per-Second"] = f"{float(stats.get('rays_per_second', 0.0)):.0f}"
        h["X-Rays"] = str(int(stats.get("rays", 0)))
        h["X-Samples"] = str(int(stats.get("samples", 0)))
        h["X-Features"] = ",".join(stats.get("features") or [])
        h["X-Features-Skipped"] = ",".join(stats.get("skipped") or [])
        h["X-Compile-Cache"] = str(stats.get("compile_cache", "miss"))
        h["X-Devices"] = ",".join(stats.get("devices") or [])
        if stats.get("stop_reason") is not None:  # a progressive render (quality / budget)
            h["X-Passes"] = str(int(stats.get("passes", 0)))
            h["X-Samples-Used"] = f"{float(stats.get('samples_used', 0.0)):.4f}"
            h["X-Stop-Reason"] = str(stats["stop_reason"])
            h["X-Quality-Metric"] = str(stats.get("error_metric", ""))
            est = stats.get("error_estimate")
            h["X-Quality-Estimate"] = "none" if est is None else f"{float(est):.6g}"
            if stats.get("error_target") is not None:
                h["X-Quality-Target"] = f"{float(stats['error_target']):.6g}"
            if stats.get("budget_ms") is not None:
                h["X-Budget-Ms"] = f"{float(stats['budget_ms']):.6g}"
                h["X-First-Pass-Over-Budget"] = "1" if stats.get("first_pass_over_budget") else "0"
    return h
