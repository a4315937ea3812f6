"""The service's uvicorn runner in a background thread: a free loopback port, a clean stop, a clear failure.

Every other service test runs the real app in it (``tests/service/test_serve.py``).
"""

from __future__ import annotations

import socket

import httpx
import pytest

from gideon_cd.service.server import BackgroundServer


async def hello(scope, receive, send):
    """The smallest ASGI app: the runner is what is under test, not the planning app."""
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-type", b"text/plain")]})
    await send({"type": "http.response.body", "body": b"hello"})


def test_it_serves_on_a_free_loopback_port_and_stops():
    with BackgroundServer(hello) as server:
        assert server.url.startswith("http://127.0.0.1:") and not server.url.endswith(":0")
        assert httpx.get(server.url + "/anything").text == "hello"
    with pytest.raises(httpx.TransportError):
        httpx.get(server.url, timeout=2)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # uvicorn exits its thread
def test_a_port_in_use_is_a_clear_failure_not_a_hang():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        with pytest.raises(RuntimeError, match="the service did not start"):
            with BackgroundServer(hello, port=busy.getsockname()[1], log_level="critical"):
                pass
