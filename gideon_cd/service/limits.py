"""ASGI guards around the app: API-key authentication (401), a request body size limit (413), a check that a
JSON body is JSON the endpoints can read (400), a last-resort 500.

The key guard checks ``Authorization: Bearer <key>`` as OpenAI-compatible
servers do, comparing in constant time (``hmac.compare_digest``), before any
body is read; ``/health`` stays open so load balancers and probes need no key.

The size guard reads the whole body itself (it is small by construction), so a
body sent in chunks without a ``Content-Length`` is bounded as well as one that
declares its size; the endpoint then receives it in one piece.

The JSON guard refuses, in the service's one error shape, what would otherwise reach
the endpoints as FastAPI's ``{"detail": ...}`` or a 500: a body that is not UTF-8,
not JSON, nested deeper than any request needs, or holding text that is not valid
Unicode (a lone surrogate such as ``"\\ud800"``, which no encoder can write back).

The error guard answers an unexpected exception with a JSON 500 and *does not
re-raise* it (Starlette's own handler re-raises, and uvicorn then drops the
keep-alive connection, so a client's next request on it fails too).
"""

from __future__ import annotations

import hmac
import json
import logging
import re
from typing import Any

from gideon_cd.errors import GideonError
from gideon_cd.service.schemas import error_body, json_path

log = logging.getLogger("gideon_cd.service")


OPEN_PATHS = frozenset({"/health", "/"})  # answered without a key: health, and the planning page
OPEN_PREFIXES = ("/static/",)  # the page's own files; the page sends the key (its Token field) on API calls
MAX_JSON_DEPTH = 32  # nesting a request body may have; every endpoint's body needs 3 levels at most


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
        await self.app(scope, _replaying(b"".join(chunks), receive), send)

    async def _refuse(self, send, size: int) -> None:
        message = f"request body of {size}+ bytes is over the limit of {self.max_bytes} bytes (--max-body-bytes)"
        await send_json(send, 413, error_body("RequestTooLarge", message), close=True)


class JsonBodyCheck:
    """400 for a request body that is not UTF-8 JSON nested at most ``max_depth`` deep, with valid Unicode text.

    Runs inside :class:`BodySizeLimit`, so the body it reads is bounded. Bodies with a
    content type other than JSON (or none) are left to the endpoint, which refuses them.
    """

    def __init__(self, app, max_depth: int = MAX_JSON_DEPTH) -> None:
        self.app = app
        self.max_depth = max_depth

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS") or not _json_content(scope):
            await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            more = message.get("more_body", False)
        body = b"".join(chunks)
        problem = json_body_problem(body, self.max_depth) if body else None
        if problem is not None:
            await send_json(send, 400, problem)
            return
        await self.app(scope, _replaying(body, receive), send)


def _replaying(body: bytes, receive):
    """An ASGI ``receive`` that hands the app ``body`` (already read) whole, then the client's own messages
    (a later call reports its disconnect)."""
    delivered = False

    async def replay():
        nonlocal delivered
        if not delivered:
            delivered = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def _json_content(scope) -> bool:
    """Whether FastAPI would read this request's body as JSON: no content type, or a JSON one."""
    content_type = dict(scope.get("headers") or []).get(b"content-type")
    if content_type is None:
        return True
    kind = content_type.split(b";", 1)[0].strip().lower()
    return kind == b"application/json" or kind.endswith(b"+json")


def json_body_problem(body: bytes, max_depth: int = MAX_JSON_DEPTH) -> dict[str, Any] | None:
    """The error body for ``body`` if it is not UTF-8 JSON at most ``max_depth`` deep with valid text, else None."""
    try:
        text = body.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        message = f"request body is not UTF-8 text: byte {exc.start} (0x{body[exc.start]:02x}) starts no character"
        return error_body("InvalidRequest", message)
    try:
        value = json.loads(text, parse_constant=_not_json_number)
    except json.JSONDecodeError as exc:
        return error_body("InvalidRequest", f"request body is not JSON: {exc.msg}", line=exc.lineno, column=exc.colno)
    except RecursionError:
        return error_body("InvalidRequest", f"request body nests JSON deeper than {max_depth} levels")
    except _NotJson as exc:
        return error_body("InvalidRequest", f"request body is not JSON: {exc}")
    return _value_problem(value, max_depth)


class _NotJson(ValueError):
    """What Python's json module reads but JSON has not (NaN, Infinity)."""


def _not_json_number(name: str) -> float:
    raise _NotJson(f"{name} is no JSON number")


def _value_problem(value: Any, max_depth: int) -> dict[str, Any] | None:
    """The error body for the first string (or key) in ``value`` that is not valid Unicode, or nesting too deep."""
    stack: list[tuple[Any, tuple[Any, ...]]] = [(value, ())]
    while stack:
        item, loc = stack.pop()
        if len(loc) > max_depth:
            where = json_path(loc)
            message = f"request body nests JSON deeper than {max_depth} levels (an endpoint's body needs at most 3)"
            return error_body("InvalidRequest", message, json_path=where)
        if isinstance(item, str):
            at = lone_surrogate(item)
            if at is not None:
                where = json_path(loc)
                message = (
                    f"{where}: text is not valid Unicode: a lone surrogate U+{ord(item[at]):04X} at character {at}"
                )
                return error_body("InvalidRequest", message, json_path=where)
        elif isinstance(item, dict):
            for key, inner in item.items():
                if lone_surrogate(key) is not None:
                    where = json_path(loc)
                    return error_body("InvalidRequest", f"{where}: a key is not valid Unicode", json_path=where)
                stack.append((inner, (*loc, key)))
        elif isinstance(item, list):
            stack.extend((inner, (*loc, i)) for i, inner in enumerate(item))
    return None


def lone_surrogate(text: str) -> int | None:
    """The index of the first character of ``text`` that UTF-8 cannot encode (a lone surrogate), or None."""
    if text.isascii():
        return None
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        return exc.start
    return None


_SERVER_PATH = re.compile(r"(?<![\w.~-])(?:/[^\s/'\"()<>:,]+)+/([^\s/'\"()<>:,]+)")


def without_server_paths(text: str) -> str:
    """``text`` with every absolute path cut to its last part (``/srv/x/model.json`` -> ``model.json``)."""
    return _SERVER_PATH.sub(r"\1", text)


def internal_message(exc: BaseException) -> str:
    """What a 500 tells the client of an unexpected ``exc``: its type and text, without server paths."""
    if isinstance(exc, GideonError):  # an InternalError: its message says what failed
        return without_server_paths(exc.message)
    return without_server_paths(f"{type(exc).__name__}: {exc}")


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
                await send_json(send, 500, error_body("InternalError", internal_message(exc)))
