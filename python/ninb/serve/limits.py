"""The limits ``ninb serve`` applies before any route reads a request: the API key (401), the body
size and read time (413, 408) and, once shutting down, a body still arriving (503), as pure ASGI
middleware."""

from __future__ import annotations

import asyncio
import hmac
import threading
import time
from typing import Dict, Optional

from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from .config import ServeConfig

__all__ = ["Limits", "error_response"]

_EXEMPT = ("/health", "/")  # probes work without the key, and the page (its API calls send the key)


def error_response(status: int, field: str, detail: str, headers: Optional[Dict[str, str]] = None) -> JSONResponse:
    """The service's JSON error body ``{"status", "field", "detail"}``."""
    return JSONResponse({"status": status, "field": field, "detail": detail}, status_code=status, headers=headers)


class Limits:
    """Pure ASGI middleware: body size cap (413), API key (401) and the body's read timeout (408),
    before any route reads the body; once ``stopping`` is set (SIGTERM), a body still arriving
    is given up (503) instead of holding the shutdown."""

    def __init__(self, app, config: ServeConfig, stopping: Optional[threading.Event] = None) -> None:
        self.app, self.config = app, config
        self.key = config.api_key.encode() if config.api_key else None
        self.stopping = stopping if stopping is not None else threading.Event()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v for k, v in scope.get("headers", [])}
        if self.key is not None and scope.get("path") not in _EXEMPT:
            given = headers.get("x-api-key")
            auth = headers.get("authorization", b"")
            if given is None and auth[:7].lower() == b"bearer ":
                given = auth[7:].strip()
            if given is None or not hmac.compare_digest(given, self.key):
                return await error_response(401, "api_key", "missing or wrong API key (send `Authorization: Bearer KEY` or `X-API-Key: KEY`)",
                                    {"WWW-Authenticate": "Bearer"})(scope, receive, send)
        cap = self.config.max_body_bytes
        cl = headers.get("content-length")
        if cl is not None:
            try:
                n = int(cl)
            except ValueError:
                return await error_response(400, "content-length", "not an integer")(scope, receive, send)
            if n > cap:
                return await error_response(413, "body", f"{n} bytes; at most max_body_bytes={cap}")(scope, receive, send)
        seen = 0
        body_done = False
        deadline = time.monotonic() + self.config.read_timeout_s

        async def limited():
            nonlocal seen, body_done
            if body_done:  # the app polls for a disconnect: no deadline on that
                return await receive()
            pending = asyncio.ensure_future(receive())
            try:
                while not pending.done():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise StarletteHTTPException(408, f"body: not received within read_timeout_s="
                                                          f"{self.config.read_timeout_s:g} s")
                    if self.stopping.is_set():
                        raise StarletteHTTPException(503, "server: shutting down before the request body arrived")
                    await asyncio.wait({pending}, timeout=min(left, 0.1))
            finally:
                if not pending.done():
                    pending.cancel()
            msg = pending.result()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > cap:
                    raise StarletteHTTPException(413, f"body: more than max_body_bytes={cap} bytes")
                body_done = not msg.get("more_body", False)
            return msg

        return await self.app(scope, limited, send)
