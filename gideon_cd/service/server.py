"""Run the service with uvicorn: in the foreground (``gideon-cd serve``) or in a background thread (tests, bench)."""

from __future__ import annotations

import threading
import time
from typing import Any

LOOPBACK = "127.0.0.1"


def uvicorn_server(app: Any, host: str = LOOPBACK, port: int = 8000, log_level: str = "info"):
    """A configured ``uvicorn.Server`` for ``app`` (not yet started)."""
    import uvicorn

    config = uvicorn.Config(
        app, host=host, port=port, log_level=log_level, timeout_graceful_shutdown=5, access_log=log_level == "debug"
    )
    return uvicorn.Server(config)


class BackgroundServer:
    """``with BackgroundServer(app) as srv: httpx.get(srv.url + "/health")`` on a free loopback port."""

    def __init__(self, app: Any, host: str = LOOPBACK, port: int = 0, log_level: str = "warning") -> None:
        self.server = uvicorn_server(app, host, port, log_level)
        self._thread = threading.Thread(target=self.server.run, name="gideon-serve", daemon=True)
        self.url = ""

    def __enter__(self) -> BackgroundServer:
        self._thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the service did not start")
            time.sleep(0.01)
        host, port = self.server.servers[0].sockets[0].getsockname()[:2]
        self.url = f"http://{host}:{port}"
        return self

    def __exit__(self, *exc: Any) -> None:
        self.server.should_exit = True
        self._thread.join(15)
