"""Run the app under uvicorn with one worker (the process that owns the devices).

``python -m tessera.api`` does the same as ``tessera serve`` with settings from
``TESSERA_*`` variables only.
"""

from __future__ import annotations

import logging

from ..settings import Settings
from .protocol import guarded_protocol

GRACEFUL_SHUTDOWN_S = 5
"""Seconds open requests (SSE streams, long renders) get after SIGTERM before they are cut."""
HEALTH_HEADROOM = 64  # connections past http.max_connections kept for health and readiness


def serve(settings: Settings | None = None) -> None:
    """Serve until SIGINT/SIGTERM: running jobs are stopped between tiles and re-queued."""
    import uvicorn

    from .app import create_app

    settings = settings or Settings()
    level = settings.log_level.lower()
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    http = settings.http
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        workers=1,
        log_level=level,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        access_log=level == "debug",
        # connection hygiene: headers within header_timeout_s and max_header_bytes (h11),
        # idle keep-alive closed, at most max_connections open (503 past it)
        http=guarded_protocol(http.header_timeout_s),
        h11_max_incomplete_event_size=http.max_header_bytes,
        timeout_keep_alive=http.keep_alive_s,
        # past it uvicorn answers plain-text 503 to everything; below it ConnectionLimits
        # answers JSON and lets health and readiness through
        limit_concurrency=http.max_connections + HEALTH_HEADROOM,
    )
