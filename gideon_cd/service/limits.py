"""ASGI guards around the app: API-key authentication (401), a request body size limit (413), a last-resort 500.

The key guard checks ``Authorization: Bearer <key>`` as OpenAI-compatible
servers do, comparing in constant time (``hmac.compare_digest``), before any
body is read; ``/health`` stays open so load balancers and probes need no key.

The size guard reads the whole body itself (it is small by construction), so a
body sent in chunks without a ``Content-Length`` is bounded as well as one that
declares its size; the endpoint then receives it in one piece.

The error guard answers an unexpected exception with a JSON 500 and *does not
re-raise* it (Starlette's own handler re-raises, and uvicorn then drops the
keep-alive connection, so a client's next request on it fails too).
"""

from __future__ import annotations

import hmac
import json
import logging

from gideon_cd.service.schemas import error_body

log = logging.getLogger("gideon_cd.service")


OPEN_PATHS = frozenset({"/health", "/"})  # answered without a key: health, and the planning page
OPEN_PREFIXES = ("/static/",)  # the page's own files; the page sends the key (its Token field) on API calls


async def send_json(
    send, status: int, body: dict, close: bool = False, extra_headers: list[tuple[bytes, bytes]] = ()
) -> None:
    payload = json.dumps(body).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
    headers.extend(extra_headers)
    if close:
        headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": payload, "more_body": False})


def bearer_token(headers: list[tuple[bytes, bytes]]) -> bytes | None:
    """The token of the first ``Authorization: Bearer <token>`` header, or None."""
    for name, value in headers:
        if name.lower() == b"authorization":
            scheme, _, token = value.strip().partition(b" ")
            return token.strip() if scheme.lower() == b"bearer" and token.strip() else None
    return None


class ApiKeyAuth:
    """401 for every request without ``Authorization: Bearer <api_key>``, except on :data:`OPEN_PATHS`."""

    def __init__(self, app, api_key: str) -> None:
        if not api_key:
            raise ValueError("api_key must not be empty")
        self.app = app
        self._key = api_key.encode()

    async def __call__(self, scope, receive, send) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
            await self.app(scope, receive, send)
            return
        token = bearer_token(scope.get("headers") or [])
        if token is not None and hmac.compare_digest(token, self._key):
            await self.app(scope, receive, send)
            return
        if token is None:
            message = "missing API key: send the header 'Authorization: Bearer <key>'"
            challenge = b'Bearer realm="gideon-cd"'
        else:
            message = "incorrect API key"
            challenge = b'Bearer realm="gideon-cd", error="invalid_token"'
        body = error_body("Unauthorized", message, code="invalid_api_key")
        await send_json(send, 401, body, extra_headers=[(b"www-authenticate", challenge)])


class BodySizeLimit:
    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send, int(declared))
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send, size)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        delivered = False

        async def replay():
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # later calls report the client's disconnect

        await self.app(scope, replay, send)

    async def _refuse(self, send, size: int) -> None:
        message = f"request body of {size}+ bytes is over the limit of {self.max_bytes} bytes (--max-body-bytes)"
        await send_json(send, 413, error_body("RequestTooLarge", message), close=True)


class InternalErrorGuard:
    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def watch(message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, watch)
        except Exception as exc:
            log.error("internal error in %s %s", scope.get("method"), scope.get("path"), exc_info=exc)
            if not started:
                await send_json(send, 500, error_body("InternalError", f"{type(exc).__name__}: {exc}"))
