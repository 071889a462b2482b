"""Running the service under uvicorn, and the ``ninb serve`` subcommand."""

from __future__ import annotations

import argparse
import os
import signal
from typing import Any, Optional

from ..errors import NinbError
from .config import ServeConfig

__all__ = ["run_server", "add_parser"]


def _require_extra() -> None:
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as e:
        raise NinbError(f"ninb serve needs the serve extra: pip install 'ninb[serve]' ({e.name} is missing)") from None


def _timed_protocol(seconds: float) -> type:
    """uvicorn's h11 protocol, closing a connection whose request head (request line and headers)
    has not arrived ``seconds`` after the connection opened or its last answer was sent (the
    body's own deadline is the app's, :class:`ninb.serve.limits.Limits`), and answering a request
    it cannot parse with the service's JSON error body."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class HeadTimeoutProtocol(H11Protocol):
        _head_timer = None

        def _arm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
            self._head_timer = self.loop.call_later(seconds, self._head_expired, self.cycle)

        def _head_expired(self, cycle_then: Any) -> None:
            # no new request began since the timer was armed: its head is still incomplete
            if self.cycle is cycle_then and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport: Any) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._arm()

        def send_400_response(self, msg: str) -> None:
            # a request h11 cannot parse (malformed, or an unfinished head over 64 KiB): the
            # service's JSON error body, not uvicorn's plain text
            import json

            import h11

            body = json.dumps({"status": 400, "field": "request", "detail": f"request: {msg}"}).encode()
            headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                       (b"connection", b"close")]
            for event in (h11.Response(status_code=400, headers=headers, reason=b"Bad Request"), h11.Data(data=body),
                          h11.EndOfMessage()):
                self.transport.write(self.conn.send(event))
            self.transport.close()

        def connection_lost(self, exc: Any) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
            super().connection_lost(exc)

    return HeadTimeoutProtocol


def run_server(config: ServeConfig, pipe: Any = None, log_level: str = "info") -> int:
    """Load the model (``pipe``: an InBetweener already loaded), then serve until SIGTERM or
    SIGINT; on either, stop accepting, give in-flight requests ``shutdown_timeout_s`` to finish,
    stop sampling, return 0. ``/health`` answers 503 until the model has sampled once."""
    _require_extra()
    import uvicorn

    from .app import create_app

    if pipe is None:  # a bad model folder is a typed error (ninb: error: ...) before the port opens
        from ..pipeline import InBetweener

        pipe = InBetweener.from_pretrained(config.model)
    app = create_app(config, pipe)

    class _Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            app.state.stopping.set()  # bodies still arriving are given up, not waited for
            super().handle_exit(sig, frame)

    server = _Server(uvicorn.Config(app, host=config.host, port=config.port, log_level=log_level,
                                    http=_timed_protocol(config.read_timeout_s),
                                    timeout_graceful_shutdown=config.shutdown_timeout_s,  # type: ignore[arg-type]
                                    h11_max_incomplete_event_size=64 * 1024))
    # uvicorn re-raises the signal it shut down for once it has restored the previous handler;
    # a handler that does nothing makes a graceful SIGTERM end with exit status 0
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        server.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


def _cmd_serve(a: argparse.Namespace) -> int:
    key = a.api_key if a.api_key is not None else os.environ.get("NINB_API_KEY") or None
    cfg = ServeConfig(model=a.model, host=a.host, port=a.port, api_key=key, max_frames=a.max_frames,
                      max_samples=a.max_samples, max_steps=a.max_steps, default_steps=a.default_steps,
                      max_body_bytes=a.max_body_bytes, max_queue=a.max_queue, request_timeout_s=a.request_timeout,
                      time_budget_s=a.time_budget, read_timeout_s=a.read_timeout, shutdown_timeout_s=a.shutdown_timeout,
                      batch_window_ms=a.batch_window_ms, max_wait_ms=a.max_wait_ms, max_batch_rows=a.max_batch_rows, threads=a.threads,
                      bit_exact=a.bit_exact)
    return run_server(cfg, log_level=a.log_level)


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``serve`` to the ``ninb`` subcommands (``sub`` is argparse's subparsers object)."""
    d = ServeConfig()
    p = sub.add_parser("serve", help="HTTP JSON service with a warm model (needs ninb[serve])")
    p.add_argument("--model", default=d.model, help="shipped model name or model folder")
    p.add_argument("--host", default=d.host, help="bind address (non-loopback needs an API key)")
    p.add_argument("--port", type=int, default=d.port, help="TCP port (0: any free port)")
    p.add_argument("--api-key", default=None, help="required from clients (default: $NINB_API_KEY)")
    p.add_argument("--max-frames", type=int, default=d.max_frames, help="longest output a request may ask for")
    p.add_argument("--max-samples", type=int, default=d.max_samples, help="most samples per request")
    p.add_argument("--max-steps", type=int, default=d.max_steps, help="most sampler steps per request")
    p.add_argument("--default-steps", type=int, default=d.default_steps,
                   help="sampler steps when a request names none (default: the model's default sampler, model.json 'sampler')")
    p.add_argument("--max-body-bytes", type=int, default=d.max_body_bytes, help="largest request body (413 above)")
    p.add_argument("--max-queue", type=int, default=d.max_queue, help="most requests waiting (429 above)")
    p.add_argument("--request-timeout", type=float, default=d.request_timeout_s, help="seconds a synchronous request may wait (then 429)")
    p.add_argument("--time-budget", type=float, default=d.time_budget_s,
                   help="seconds one sampling call may run (its requests then fail with a 422)")
    p.add_argument("--read-timeout", type=float, default=d.read_timeout_s,
                   help="seconds a request's head, then its body, may take to arrive")
    p.add_argument("--shutdown-timeout", type=float, default=d.shutdown_timeout_s,
                   help="on SIGTERM, seconds in-flight requests get to finish")
    p.add_argument("--batch-window-ms", type=float, default=d.batch_window_ms, help="how long the batcher waits for requests to merge")
    p.add_argument("--max-wait-ms", type=float, default=d.max_wait_ms,
                   help="longer wait while fewer requests than the last batch held have arrived")
    p.add_argument("--max-batch-rows", type=int, default=d.max_batch_rows, help="most sample rows in one batched call")
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads (0: torch's default)")
    p.add_argument("--bit-exact", action="store_true",
                   help="seeded answers identical to the bit whatever shares their batch (slower batches)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"], help="uvicorn log level")
    p.set_defaults(fn=_cmd_serve)
    return p
