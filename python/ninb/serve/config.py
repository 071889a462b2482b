"""Limits and settings of ``ninb serve``; all of them are reported by ``GET /v1/model``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Dict, Optional

from ..errors import NinbValueError

__all__ = ["ServeConfig", "LOOPBACK"]

LOOPBACK = ("127.0.0.1", "::1", "localhost")


@dataclass
class ServeConfig:
    """Settings of one server.

    Attributes:
        model: shipped model name or model folder, loaded at startup.
        host, port: where to listen; a host other than loopback needs ``api_key``.
        api_key: clients send it as ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``.
        max_frames: longest output (frames at the request's fps; also bounded by the model window).
        max_samples: most samples one request may ask for.
        max_steps: most sampler steps one request may ask for.
        default_steps: steps when a request names none (None: the model's default sampler,
            :attr:`ninb.InBetweener.default_steps`).
        max_body_bytes: largest request body (JSON or multipart upload).
        max_queue: most requests waiting to be sampled (sync and jobs together).
        max_jobs: most async jobs kept (finished ones are forgotten after ``job_ttl_s``).
        request_timeout_s: longest a synchronous request may wait for its answer.
        time_budget_s: longest one sampling call (a batch) may run; past it the call stops at its
            next step and its requests fail with a 422 naming ``time_budget_s``.
        read_timeout_s: a request's head, and then its body, must arrive within this long (else
            the connection is closed, or a 408 answers).
        shutdown_timeout_s: on SIGTERM, in-flight requests get this long to finish; then
            sampling stops at its next step and the process exits.
        batch_window_ms: how long the batcher waits for requests that can share a batch.
        max_wait_ms: while fewer requests have arrived than the largest of the last four
            batches held, the batcher waits up to this long (and at most a quarter of the last
            batch's time) for them.
        max_batch_rows: most sample rows in one batched sampling call.
        threads: torch intra-op threads of the sampling worker (0: leave torch's default).
        bit_exact: a seeded request gives the same bits whatever shares its batch (the
            pipeline's ``batch_invariant``, slower); otherwise the same noise streams, and
            results that may differ in the last float digits between batch compositions.
    """

    model: str = "bandai-small"
    host: str = "127.0.0.1"
    port: int = 8000
    api_key: Optional[str] = field(default=None, repr=False)
    max_frames: int = 128
    max_samples: int = 16
    max_steps: int = 1000
    default_steps: Optional[int] = None
    max_body_bytes: int = 8 * 1024 * 1024
    max_queue: int = 64
    max_jobs: int = 256
    job_ttl_s: float = 600.0
    request_timeout_s: float = 120.0
    time_budget_s: float = 60.0
    read_timeout_s: float = 10.0
    shutdown_timeout_s: float = 6.0
    batch_window_ms: float = 5.0
    max_wait_ms: float = 250.0
    max_batch_rows: int = 64
    threads: int = 0
    bit_exact: bool = False

    def __post_init__(self) -> None:
        for name in ("max_frames", "max_samples", "max_steps", "default_steps", "max_body_bytes", "max_queue",
                     "max_jobs", "max_batch_rows"):
            v = getattr(self, name)
            if v is None and name == "default_steps":
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise NinbValueError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("job_ttl_s", "request_timeout_s", "time_budget_s", "read_timeout_s", "shutdown_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1e6:
                raise NinbValueError(f"{name}: expected a positive number of seconds, got {getattr(self, name)!r}")
        for name in ("batch_window_ms", "max_wait_ms"):
            if not 0 <= getattr(self, name) <= 1000:
                raise NinbValueError(f"{name}: expected 0 to 1000 ms, got {getattr(self, name)!r}")
        if self.max_samples > self.max_batch_rows:
            raise NinbValueError("max_samples: may not exceed max_batch_rows (a request's rows share one batch)")
        if self.default_steps is not None and self.default_steps > self.max_steps:
            raise NinbValueError("default_steps: may not exceed max_steps")
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise NinbValueError(f"port: expected 0 to 65535, got {self.port!r}")
        if self.host not in LOOPBACK and not self.api_key:
            raise NinbValueError(
                f"host: binding {self.host!r} (not loopback) requires an API key (--api-key or NINB_API_KEY)"
            )

    def limits(self) -> Dict[str, Any]:
        """The limits clients may read (no secrets)."""
        d = asdict(self)
        for k in ("model", "host", "port", "api_key", "threads", "bit_exact"):
            d.pop(k)
        return d
