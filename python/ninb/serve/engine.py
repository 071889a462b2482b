"""The sampling worker of ``ninb serve``: one thread, a bounded queue, dynamic batching.

Requests that arrive within ``batch_window_ms`` of each other and agree on everything the
sampler shares across a batch (method, steps, cfg, length, post-processes) are sampled in one
``InBetweener.inbetween_batch`` call, one row per requested sample. A request with a seed
must give the same motions whatever else is in the batch: it is merged with others only when
the pipeline takes one seed per keyframe set (an ``inbetween_batch(..., seeds=[...])``
parameter, set ``i`` sampled as if alone with ``seeds[i]``); otherwise it runs alone, and
seedless requests are merged (one set per sample row, so any ``n_samples`` mix). A cancelled request's rows are dropped before its batch
starts; a batch whose requests are all cancelled stops at its next sampler step, and any batch
stops once it has run for ``time_budget_s`` (:mod:`ninb.cancellation`), failing its requests.
"""

from __future__ import annotations

import collections
import threading
import time
import uuid
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Deque, Dict, List, Optional, Tuple

import numpy as np

from .. import cancellation
from ..errors import SamplingCancelled
from ..keyframes import Keyframes
from .config import ServeConfig

__all__ = ["Engine", "RequestError", "Work"]


class RequestError(Exception):
    """A request the service refuses: HTTP ``status`` and the ``field`` at fault."""

    def __init__(self, status: int, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.status, self.field, self.message = status, field, message


@dataclass(eq=False)  # identity: the queue removes this request, not an equal one
class Work:
    """One request: its keyframes and sampling options, and where its answer goes."""

    keys: Keyframes
    length: int
    n_samples: int
    method: str
    steps: int
    cfg: float
    seed: Optional[int]
    exact: bool = False
    cleanup: Optional[str] = None
    id: str = field(default_factory=lambda: uuid.uuid4().hex)
    future: Future = field(default_factory=Future)
    state: str = "queued"  # queued -> running -> done | failed | cancelled
    created: float = field(default_factory=time.monotonic)
    started: Optional[float] = None
    finished: Optional[float] = None
    expected_s: Optional[float] = None
    batched_with: int = 0

    def batch_key(self) -> Tuple:
        # partial keys sample through another key layout (a constraint tensor for every set of the
        # call), so a full-body request shares no call with them and keeps the bits it has alone
        return (self.method, self.steps, float(self.cfg), self.length, self.exact, self.cleanup, self.keys.is_partial)

    def cancel(self) -> bool:
        """Drop this request (its rows leave the batch if it has not started). True if it was pending."""
        if self.state in ("queued", "running"):
            self.state = "cancelled"
            self.finished = time.monotonic()
            if not self.future.running():
                self.future.cancel()
            return True
        return False

    def progress(self) -> float:
        """0 while queued, an estimate from past batch times while running, 1 when finished."""
        if self.state in ("done", "failed", "cancelled"):
            return 1.0
        if self.state == "queued" or self.started is None:
            return 0.0
        if not self.expected_s:
            return 0.5
        return float(min(0.99, (time.monotonic() - self.started) / self.expected_s))


class Engine:
    """Owns the model and the worker thread that samples queued :class:`Work` in batches."""

    def __init__(self, pipe: Any, config: ServeConfig) -> None:
        self.pipe = pipe
        self.config = config
        self._queue: Deque[Work] = collections.deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._abort = False  # set when shutdown may wait no longer: the running batch stops at its next step
        self._thread: Optional[threading.Thread] = None
        self.ready = threading.Event()
        self.warm_error: Optional[str] = None
        self.stats = {"batches": 0, "merged_batches": 0, "requests": 0, "rows": 0, "dropped_rows": 0, "failed": 0,
                      "longest_batch_s": 0.0, "longest_batch": None}
        self._step_s: Optional[float] = None  # EMA of one sampler step of one batch
        self._last_batch = (1, 0.0)  # (requests, seconds) of the last sampling call
        self._recent: Deque[int] = collections.deque(maxlen=4)  # requests in the last few batches

    # --- lifecycle -------------------------------------------------------------------
    def start(self, warm: bool = True) -> None:
        self._thread = threading.Thread(target=self._run, args=(warm,), name="ninb-serve-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: Optional[float] = None) -> None:
        """Finish the running batch and whatever is queued, then end the worker; after ``timeout``
        seconds the queued requests are cancelled and the running batch stops at its next step."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is None:
            return
        self._thread.join(timeout)
        if self._thread.is_alive():
            with self._cond:
                self._abort = True
                while self._queue:
                    self._queue.popleft().cancel()
                self._cond.notify_all()
            self._thread.join(10.0)

    def _warm(self) -> None:
        import torch

        if self.config.threads:
            torch.set_num_threads(self.config.threads)
        m = self.pipe.skeleton
        rot = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (2, m.n_joints, 1))
        keys = Keyframes(m, [0, 7], rot, np.zeros((2, 3)), self.pipe.fps, 1.0)
        self.pipe.inbetween_batch([keys], length=8, n_samples=1, method="img", steps=1, seed=0)
        # a process's first backward pass costs seconds (autograd's set-up): paid here, not inside
        # the time budget of the first latent-opt or dno request (both differentiate the model)
        try:
            self.pipe.inbetween_batch([keys], length=8, n_samples=1, method="latent-opt", steps=1, seed=0)
        except NinbError:
            pass  # a model without latent-opt: its requests are refused anyway

    # --- queue -----------------------------------------------------------------------
    def queued(self) -> int:
        with self._cond:
            return len(self._queue)

    def submit(self, work: Work) -> Work:
        """Queue ``work`` or raise RequestError(429) when the queue is full or the server stops."""
        with self._cond:
            if self._stopping:
                raise RequestError(503, "server", "shutting down; not accepting new requests")
            if len(self._queue) >= self.config.max_queue:
                raise RequestError(429, "queue", f"{len(self._queue)} requests waiting (max_queue={self.config.max_queue}); retry later")
            self._queue.append(work)
            self._cond.notify_all()
        return work

    def _can_merge(self, a: Work, b: Work, rows: int) -> bool:
        if a.batch_key() != b.batch_key() or rows + b.n_samples > self.config.max_batch_rows:
            return False
        if a.seed is None:  # a seedless batch: one set per sample row, any n_samples mix
            return b.seed is None
        return a.n_samples == b.n_samples  # one seed per set

    def _next_batch(self) -> Optional[List[Work]]:
        with self._cond:
            while True:
                while self._queue and self._queue[0].state == "cancelled":
                    self.stats["dropped_rows"] += self._queue.popleft().n_samples
                if self._abort:
                    return None
                if self._queue:
                    break
                if self._stopping:
                    return None
                self._cond.wait(0.5)
            first = self._queue.popleft()
            batch, rows = [first], first.n_samples
            cap = self.config.max_batch_rows
            t0 = time.monotonic()
            short = t0 + self.config.batch_window_ms / 1000.0
            # the clients of recent batches tend to come back together: while fewer have arrived
            # than the largest of the last few batches held, wait a little longer (a quarter of the
            # last batch's time, capped). The largest, not the last: clients split over two
            # alternating batches would otherwise never merge again.
            long = t0 + min(self.config.max_wait_ms / 1000.0, 0.25 * self._last_batch[1])
            expect = max(self._recent) if self._recent else 1
            while rows < cap:
                for w in list(self._queue):
                    if rows >= cap:
                        break
                    if w.state == "queued" and self._can_merge(first, w, rows):
                        self._queue.remove(w)
                        batch.append(w)
                        rows += w.n_samples
                until = short if len(batch) >= expect else max(short, long)
                now = time.monotonic()
                if now >= until or self._stopping:
                    break
                self._cond.wait(until - now)
        return batch

    # --- worker ----------------------------------------------------------------------
    def _run(self, warm: bool) -> None:
        try:
            if warm:
                self._warm()
        except Exception as e:  # a model that cannot sample: /health reports it, requests fail typed
            self.warm_error = f"{type(e).__name__}: {e}"
        self.ready.set()
        while True:
            batch = self._next_batch()
            if batch is None:
                return
            live = [w for w in batch if w.state == "queued"]
            self.stats["dropped_rows"] += sum(w.n_samples for w in batch if w.state != "queued")
            if not live:
                continue
            try:
                self._sample(live)
            except BaseException as e:  # noqa: BLE001  (a bug here must not leave requests waiting forever)
                for w in live:
                    if not w.future.done():
                        w.state = "failed"
                        w.future.set_exception(e)

    def _call(self, batch: List[Work]) -> List[List[Any]]:
        """One sampling call for ``batch``; per request, its list of Motions."""
        first = batch[0]
        kw: Dict[str, Any] = {name: getattr(first, name) for name in ("exact", "cleanup") if getattr(first, name)}
        # batched requests share large chunks unless bit-exact is asked for
        common = dict(length=first.length, method=first.method, steps=first.steps, cfg=first.cfg,
                      batch_invariant=bool(self.config.bit_exact), **kw)
        if len(batch) == 1:
            return self.pipe.inbetween_batch([first.keys], n_samples=first.n_samples, seed=first.seed, **common)
        if first.seed is not None:  # set i as if sampled alone with its own seed (same n_samples in a batch)
            seeds = [w.seed if w.seed is not None else int(np.random.SeedSequence().generate_state(1)[0]) for w in batch]
            return self.pipe.inbetween_batch([w.keys for w in batch], n_samples=first.n_samples, seeds=seeds, **common)
        # seedless requests only: one set per row, so requests with any n_samples share the call
        keysets = [w.keys for w in batch for _ in range(w.n_samples)]
        out = self.pipe.inbetween_batch(keysets, n_samples=1, seed=None, **common)
        per_work, k = [], 0
        for w in batch:
            per_work.append([ms[0] for ms in out[k:k + w.n_samples]])
            k += w.n_samples
        return per_work

    def _bounded_call(self, batch: List[Work]) -> List[List[Any]]:
        """:meth:`_call` within the time budget, stopped early once every request of it is cancelled.
        ``longest_batch_s`` is the longest such call (a failed batch retried one request at a time
        gives each retry a budget of its own)."""
        t = time.monotonic()
        try:
            with cancellation.budget(self.config.time_budget_s,
                                     stop=lambda: self._abort or all(w.state == "cancelled" for w in batch)):
                return self._call(batch)
        finally:
            took = time.monotonic() - t
            if took > self.stats["longest_batch_s"]:
                first = batch[0]
                self.stats["longest_batch_s"] = round(took, 3)
                self.stats["longest_batch"] = {"method": first.method, "steps": first.steps, "length": first.length,
                                               "rows": sum(w.n_samples for w in batch), "exact": first.exact,
                                               "cleanup": first.cleanup}

    def _sample(self, batch: List[Work]) -> None:
        now = time.monotonic()
        for w in batch:
            if w.state == "queued" and w.future.set_running_or_notify_cancel():
                w.state, w.started, w.batched_with = "running", now, len(batch)
                w.expected_s = self._step_s * w.steps if self._step_s else None
        errors: List[Optional[BaseException]] = [None] * len(batch)
        try:
            results = self._bounded_call(batch)
        except Exception as e:  # noqa: BLE001  (the worker must survive; requests get a typed answer)
            results = [None] * len(batch)
            if len(batch) == 1 or isinstance(e, SamplingCancelled):  # over the budget: alone it would be too
                errors = [e] * len(batch)
            else:  # one request's bad keys must not fail the others: run them one by one
                for i, w in enumerate(batch):
                    try:
                        results[i] = self._bounded_call([w])[0]
                    except Exception as e2:  # noqa: BLE001
                        errors[i] = e2
        elapsed = time.monotonic() - now
        step_s = elapsed / max(1, batch[0].steps)
        self._step_s = step_s if self._step_s is None else 0.7 * self._step_s + 0.3 * step_s
        self._last_batch = (len(batch), elapsed)
        self._recent.append(len(batch))
        self.stats["batches"] += 1
        self.stats["merged_batches"] += len(batch) > 1
        self.stats["requests"] += len(batch)
        self.stats["rows"] += sum(w.n_samples for w in batch)
        self._finish(batch, results, errors)

    def _finish(self, batch: List[Work], results: List[Any], errors: List[Optional[BaseException]]) -> None:
        t = time.monotonic()
        for w, res, err in zip(batch, results, errors):
            if w.state == "cancelled":
                self.stats["dropped_rows"] += w.n_samples
                if not w.future.done():
                    w.future.cancel() or w.future.set_exception(RequestError(499, "request", "cancelled"))
                continue
            w.finished = t
            if err is not None:
                w.state = "failed"
                self.stats["failed"] += 1
                w.future.set_exception(err)
            else:
                w.state = "done"
                w.future.set_result(res)
