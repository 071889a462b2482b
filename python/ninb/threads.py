"""How many intra-op threads torch may use while ninb samples, and how idle ones wait.

This is the one place that sets the thread policy (docs/reproducibility.md, "Threads").

Why: an in-between runs thousands of small operators (a few rows of latents through a
small DiT and decoder). With torch's defaults, every operator is split over all cores and
idle OpenMP workers spin (libgomp busy-waits ~300,000 iterations before sleeping). On a
shared machine one competing busy process is enough to deschedule one worker; the others
then spin at every operator's barrier until it runs again, and a 3 s call took 10 s.
The policy:

- **threads**: one intra-op thread per :data:`ROWS_PER_THREAD` batch rows (at least one,
  at most the usable cores) while ninb samples; torch's own setting is restored after.
- **one thread per block, whatever the load** (the default, ``auto``): a batch-invariant call
  (the default of ``inbetween``) is a list of small fixed-size blocks of rows, each sampled on
  one intra-op thread. The count depends only on the batch size and the cores, never on the
  load, so the same call gives the same bits on a busy and an idle machine (float32 GEMMs round
  differently on one and two threads for some shapes: an ``addmm`` of 6 rows does).
- **blocks side by side**: several blocks run on one Python thread per usable core
  (:func:`run_parallel`), one intra-op thread each: no OpenMP barrier spans two cores, so a
  competing process slows only the worker it displaces (its fair share).
- **waits**: passive (``OMP_WAIT_POLICY=PASSIVE``: idle workers sleep at once).
  OpenMP reads this once, when torch loads it, so :func:`apply_wait_policy` runs from
  ``import ninb`` before anything imports torch. If torch was imported first, or
  ``OMP_WAIT_POLICY``/``GOMP_SPINCOUNT`` is set already, the process keeps what it has
  (:func:`describe` says which).

- **numpy's BLAS** (OpenBLAS in numpy/scipy wheels) keeps its own pool of spinning threads; the
  evaluation's matrix work (FID's eigendecompositions, KID's kernels on at most a few thousand rows)
  runs under :func:`blas_threads` (``threadpoolctl``) with one thread: under one competing process a
  256 x 256 eigendecomposition took 2.4 s with OpenBLAS's two threads and 0.05 s with one.

Overrides: ``threads=`` on :class:`~ninb.pipeline.InBetweener` or per call (an integer),
else the ``NINB_THREADS`` environment variable: ``auto`` (the policy above, default), a
positive integer (that many threads for every call; waits stay passive), or ``off`` (ninb
touches neither torch's thread count nor the wait policy: torch's defaults).
"""

from __future__ import annotations

import contextvars
import os
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Iterator, List, Optional, Sequence, TypeVar, Union

from .errors import NinbValueError

__all__ = ["ROWS_PER_THREAD", "ENV", "blas_threads", "apply_wait_policy", "usable_cores", "resolve", "choose_threads",
           "sampling_threads", "parallel_workers", "run_parallel", "describe"]

T = TypeVar("T")

#: batch rows per intra-op thread: below this, one thread is as fast as two here and is
#: the only count a competing process cannot stall (see BENCHMARKS.md, "Contention").
ROWS_PER_THREAD = 64
#: the environment variable that overrides the policy.
ENV = "NINB_THREADS"
ThreadsArg = Union[None, int, str]

_state = {"wait_policy": "not applied"}


def _parse(value: ThreadsArg, name: str) -> Union[int, str]:
    """``None``/"auto" -> "auto", "off", a positive integer -> itself."""
    if value is None:
        return "auto"
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("", "auto"):
            return "auto"
        if v == "off":
            return v
        if v.isdigit() and 1 <= int(v) <= 4096:
            return int(v)
        raise NinbValueError(f"{name}: expected 'auto', 'off' or a whole number of threads >= 1, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 4096:
        raise NinbValueError(f"{name}: expected a whole number of threads in [1, 4096], 'auto' or 'off', got {value!r}")
    return int(value)


def env_setting() -> Union[int, str]:
    """``NINB_THREADS`` parsed ("auto" when unset)."""
    return _parse(os.environ.get(ENV), ENV)


def apply_wait_policy() -> str:
    """Set how idle OpenMP workers wait, unless the user chose; returns what happened.

    Passive waits (``OMP_WAIT_POLICY=PASSIVE``: idle workers sleep at once).
    Must run before torch (and its libgomp) load: ``import ninb`` calls it first thing.
    """
    try:
        setting = env_setting()
    except NinbValueError:
        setting = "auto"  # reported when sampling starts, where an error can name the call
    if setting == "off":
        _state["wait_policy"] = "off (NINB_THREADS=off)"
    elif "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        _state["wait_policy"] = "kept the user's OMP_WAIT_POLICY/GOMP_SPINCOUNT"
    elif "torch" in sys.modules:
        _state["wait_policy"] = "too late: torch was imported before ninb (OpenMP keeps its defaults)"
    else:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        _state["wait_policy"] = "passive"
    return _state["wait_policy"]


def _affinity() -> frozenset:
    """The CPUs this process may run on (its affinity, else all of the machine's)."""
    try:
        return frozenset(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return frozenset(range(os.cpu_count() or 1))


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, else the machine's count)."""
    return max(1, len(_affinity()))


def resolve(threads: ThreadsArg = None, default: ThreadsArg = None) -> Union[int, str]:
    """The effective setting: ``threads`` (a call's argument), else ``default`` (the
    InBetweener's), else ``NINB_THREADS``, else "auto"."""
    for value, name in ((threads, "threads"), (default, "InBetweener.threads")):
        if value is not None:
            return _parse(value, name)
    return env_setting()


def choose_threads(rows: int, setting: Union[int, str] = "auto", cores: Optional[int] = None) -> Optional[int]:
    """Intra-op threads for a batch of ``rows`` (``None``: leave torch alone)."""
    if setting == "off":
        return None
    if isinstance(setting, int):
        return setting
    cores = usable_cores() if cores is None else cores
    return max(1, min(cores, int(rows) // ROWS_PER_THREAD))


@contextmanager
def sampling_threads(rows: int, threads: ThreadsArg = None, default: ThreadsArg = None) -> Iterator[Optional[int]]:
    """Run the block with the policy's thread count for ``rows`` (:func:`choose_threads`);
    restore torch's after. Yields the count (None: torch left alone).

    With torch's OpenMP backend the count belongs to the calling thread (each Python thread
    that has run torch code keeps its own), so concurrent calls from several threads each
    set and restore their own, without a lock.
    """
    n = choose_threads(rows, resolve(threads, default))
    if n is None:
        yield None
        return
    import torch

    saved = torch.get_num_threads()
    if saved != n:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        if torch.get_num_threads() != saved:
            torch.set_num_threads(saved)


def parallel_workers(runs: int, setting: Union[int, str] = "auto", cores: Optional[int] = None) -> int:
    """Python worker threads for ``runs`` independent small sampler runs (blocks of rows).

    Under "auto" the blocks run side by side, one intra-op thread each, one worker per usable
    core: no OpenMP barrier spans two cores, so a competing process slows only the worker it
    displaces (its fair share), and a block's bits do not depend on the load or the core count.
    An explicit count or "off" runs the blocks one after another with that intra-op setting.
    """
    if setting != "auto":
        return 1
    cores = usable_cores() if cores is None else cores
    return max(1, min(cores, int(runs)))


def run_parallel(tasks: Sequence[Callable[[], T]], workers: int) -> List[T]:
    """Results of ``tasks`` in order, computed by ``workers`` threads (the caller is one of them).

    Tasks are taken in order as workers free up. The first exception (a task's, or Ctrl-C in the
    calling thread) stops the others from starting new tasks and is raised here; the helpers are
    daemon threads, so an interrupted call returns at once and never keeps the process alive.
    """
    n = len(tasks)
    if workers <= 1 or n <= 1:
        return [t() for t in tasks]
    results: List[Optional[T]] = [None] * n
    errors: List[BaseException] = []
    stop = threading.Event()
    lock = threading.Lock()
    cursor = [0]

    def work() -> None:
        while not stop.is_set():
            with lock:
                i = cursor[0]
                cursor[0] += 1
            if i >= n:
                return
            try:
                results[i] = tasks[i]()
            except BaseException as e:  # noqa: BLE001  (re-raised in the calling thread)
                errors.append(e)
                stop.set()
                return

    # each helper runs in its own copy of the caller's context (a time budget follows the call)
    helpers = [threading.Thread(target=contextvars.copy_context().run, args=(work,), name=f"ninb-sampler-{k}", daemon=True)
               for k in range(min(workers, n) - 1)]
    for h in helpers:
        h.start()
    try:
        work()
        for h in helpers:
            h.join()
    except BaseException:
        stop.set()
        raise
    if errors:
        raise errors[0]
    return results  # type: ignore[return-value]


@contextmanager
def blas_threads(n: int = 1) -> Iterator[None]:
    """Limit numpy/scipy's BLAS pools to ``n`` threads inside the block (unless ``NINB_THREADS=off``)."""
    from threadpoolctl import threadpool_limits

    try:
        off = env_setting() == "off"
    except NinbValueError:
        off = False
    if off:
        yield
        return
    with threadpool_limits(limits=n, user_api="blas"):
        yield


def describe() -> dict:
    """The policy in force (for logs and run records)."""
    try:
        setting: Union[int, str] = env_setting()
    except NinbValueError as e:
        setting = f"invalid ({e})"
    return {"setting": setting, "rows_per_thread": ROWS_PER_THREAD, "cores": usable_cores(),
            "wait_policy": _state["wait_policy"], "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"),
            "GOMP_SPINCOUNT": os.environ.get("GOMP_SPINCOUNT")}
