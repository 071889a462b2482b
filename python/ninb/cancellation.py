"""Stopping a sampling call from outside: a time budget and a stop condition, checked between steps.

The samplers, the optimisation baselines and the refinement loop call :func:`check` once per
step (or iteration); it costs a context-variable lookup when no budget is set. A caller that
must bound a call (``ninb serve``: each batch has a time budget, and a batch whose requests
were all cancelled stops) runs it inside :func:`budget`::

    with budget(seconds=30.0, stop=lambda: all_cancelled()):
        pipe.inbetween(keys, ...)      # raises SamplingCancelled once over 30 s

The budget is a :mod:`contextvars` value, so it follows the call into the helper threads of
:func:`ninb.threads.run_parallel` (each helper runs in a copy of the caller's context).
"""

from __future__ import annotations

import contextvars
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator, Optional

from .errors import SamplingCancelled

__all__ = ["budget", "check", "SamplingCancelled"]


@dataclass(frozen=True)
class _Budget:
    deadline: Optional[float]  # time.monotonic() value, or None
    seconds: Optional[float]
    stop: Optional[Callable[[], bool]]


_current: contextvars.ContextVar[Optional[_Budget]] = contextvars.ContextVar("ninb_budget", default=None)


@contextmanager
def budget(seconds: Optional[float] = None, stop: Optional[Callable[[], bool]] = None) -> Iterator[None]:
    """Within the block, :func:`check` raises :class:`SamplingCancelled` once ``seconds`` have
    passed or ``stop()`` returns True. Nested budgets: the inner one applies."""
    b = _Budget(None if seconds is None else time.monotonic() + float(seconds), seconds, stop)
    token = _current.set(b)
    try:
        yield
    finally:
        _current.reset(token)


def check() -> None:
    """Raise :class:`SamplingCancelled` if the current budget is spent or its stop condition holds."""
    b = _current.get()
    if b is None:
        return
    if b.deadline is not None and time.monotonic() > b.deadline:
        raise SamplingCancelled(f"time_budget_s: sampling ran over its budget of {b.seconds:g} s "
                                "(ask for fewer steps or samples)", reason="time")
    if b.stop is not None and b.stop():
        raise SamplingCancelled("request: cancelled", reason="stopped")
