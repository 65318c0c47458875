"""Imported only as the forkserver's preload (see workers.py): the forkserver and the
worker processes it forks exit when the API process is gone, whatever killed it
(SIGKILL included), instead of living on as orphans.

A watchdog thread polls the parent pid: when it changes (the parent died and the
process was re-parented) the process exits at once."""

from __future__ import annotations

import os
import threading
import time

POLL_S = 0.5


def watch_parent() -> None:
    """Exit this process once its parent is gone (a daemon thread polls)."""
    parent = os.getppid()

    def loop() -> None:
        while True:
            time.sleep(POLL_S)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=loop, name="tessera-orphan-guard", daemon=True).start()


watch_parent()
