"""``/docs`` and ``/redoc`` work with no internet: in a real Chromium whose every request
to another host is refused, the API's operations are listed (docs/api-contract.md).
Before the assets were bundled the pages loaded Swagger UI from a CDN and stayed blank."""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from web_helpers import screenshot


def _offline(page: Any, server: Any) -> list[str]:
    """Refuse every request that leaves the server; the refused URLs are returned."""
    own = urlsplit(server.url).netloc
    refused: list[str] = []

    def handle(route: Any) -> None:
        url = route.request.url
        if urlsplit(url).netloc == own:
            route.continue_()
        else:
            refused.append(url)
            route.abort("internetdisconnected")

    page.route("**/*", handle)
    return refused


def test_docs_render_the_operations_offline(page: Any, live_server: Any) -> None:
    refused = _offline(page, live_server)
    page.goto(f"{live_server.url}/docs")
    page.wait_for_selector(".opblock-summary-path", timeout=30_000)
    paths = page.eval_on_selector_all(
        ".opblock-summary-path", "els => els.map(e => e.getAttribute('data-path'))"
    )
    for path in ("/v1/render", "/v1/jobs", "/v1/jobs/{job_id}", "/v1/limits", "/healthz"):
        assert path in paths, paths
    screenshot(page, "docs-offline")
    assert refused == [], refused  # nothing asked of another host
    assert page.page_errors == []


def test_redoc_renders_offline(page: Any, live_server: Any) -> None:
    refused = _offline(page, live_server)
    page.goto(f"{live_server.url}/redoc")
    page.wait_for_selector("h2:has-text('Render a scene and return the image')", timeout=30_000)
    # ReDoc's "powered by" footer shows its logo from its own site, built into its script
    # with no option to turn it off: the only outside request, and a cosmetic one
    assert all(u.endswith("/logo-mini.svg") for u in refused), refused
    assert page.page_errors == []
