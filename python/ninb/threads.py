"""How many intra-op threads torch may use while ninb samples, and how idle ones wait.

This is the one place that sets the thread policy (docs/reproducibility.md, "Threads").

Why: an in-between runs thousands of small operators (a few rows of latents through a
small DiT and decoder). With torch's defaults, every operator is split over all cores and
idle OpenMP workers spin (libgomp busy-waits ~300,000 iterations before sleeping). On a
shared machine one competing busy process is enough to deschedule one worker; the others
then spin at every operator's barrier until it runs again, and a 3 s call took 10 s.
The policy:

- **threads**: one intra-op thread per :data:`ROWS_PER_THREAD` batch rows (at least one,
  at most the usable cores) while ninb samples; torch's own setting is restored after. Under
  ``adaptive``, where that count is two, it follows the load as a block alone does.
- **one thread per block, whatever the load** (the default, ``auto``): a batch-invariant call
  (the default of ``inbetween``) is a list of small fixed-size blocks of rows, each sampled on
  one intra-op thread. The count depends only on the batch size and the cores, never on the
  load, so the same call gives the same bits on a busy and an idle machine (float32 GEMMs round
  differently on one and two threads for some shapes: an ``addmm`` of 6 rows does).
- **``adaptive``** (opt-in: ``NINB_THREADS=adaptive`` before ``import ninb``, or ``threads=``):
  a block that runs by itself takes a second intra-op thread while the other processes leave the
  cores free and drops to one as soon as one of them wants a core: :class:`LoadProbe` reads,
  every :data:`PROBE_SECONDS` of sampling, how busy the process's cores were with other work,
  and :func:`retune` (called by the denoiser each step) moves the count. Idle latency of two
  spinning threads, fairness of one under load; the price is that the bits may follow the load.
- **blocks side by side**: several blocks run on one Python thread per usable core
  (:func:`run_parallel`), one intra-op thread each: no OpenMP barrier spans two cores, so a
  competing process slows only the worker it displaces (its fair share).
- **waits**: passive (``OMP_WAIT_POLICY=PASSIVE``: idle workers sleep at once); under
  ``NINB_THREADS=adaptive`` where the probe works (Linux), short spins (``GOMP_SPINCOUNT`` =
  :data:`SPIN_COUNT`, libgomp's default is 300,000): a worker spins briefly for the next
  operator and then sleeps, so two threads pay off on an idle machine.
  OpenMP reads these once, when torch loads it, so :func:`apply_wait_policy` runs from
  ``import ninb`` before anything imports torch. If torch was imported first, or either
  variable is set already, the process keeps what it has (:func:`describe` says which).

- **numpy's BLAS** (OpenBLAS in numpy/scipy wheels) keeps its own pool of spinning threads; the
  evaluation's matrix work (FID's eigendecompositions, KID's kernels on at most a few thousand rows)
  runs under :func:`blas_threads` (``threadpoolctl``) with one thread: under one competing process a
  256 x 256 eigendecomposition took 2.4 s with OpenBLAS's two threads and 0.05 s with one.

Overrides: ``threads=`` on :class:`~ninb.pipeline.InBetweener` or per call (an integer or
"adaptive"), else the ``NINB_THREADS`` environment variable: ``auto`` (the policy above,
default), ``adaptive`` (above), a positive integer (that many threads for every call; waits
stay passive), or ``off`` (ninb touches neither torch's thread count nor the wait policy:
torch's defaults).
"""

from __future__ import annotations

import contextvars
import os
import sys
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator, List, Optional, Sequence, TypeVar, Union

from .errors import NinbValueError

__all__ = ["ROWS_PER_THREAD", "ENV", "blas_threads", "apply_wait_policy", "usable_cores", "resolve", "choose_threads",
           "sampling_threads", "retune", "LoadProbe", "runnable_others", "parallel_workers", "run_parallel",
           "describe"]

T = TypeVar("T")

#: batch rows per intra-op thread: below this, one thread is as fast as two here and is
#: the only count a competing process cannot stall (see BENCHMARKS.md, "Contention").
ROWS_PER_THREAD = 64
#: the environment variable that overrides the policy.
ENV = "NINB_THREADS"
#: intra-op threads one block of rows may use while the other processes leave the cores free
BLOCK_THREADS = 2
#: OpenMP's spin count before an idle worker sleeps, where the load probe works (libgomp's
#: default is 300,000; passive waits make a second thread slower than one for a block)
SPIN_COUNT = 10000
#: how often a sampling call re-reads the load, in seconds (``/proc/stat`` counts 10 ms ticks)
PROBE_SECONDS = 0.2
#: other processes' load, in cores, below which a core still counts as free
OTHER_TOLERANCE = 0.3

ThreadsArg = Union[None, int, str]

_state = {"wait_policy": "not applied"}


def _parse(value: ThreadsArg, name: str) -> Union[int, str]:
    """``None``/"auto" -> "auto", "adaptive", "off", a positive integer -> itself."""
    if value is None:
        return "auto"
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("", "auto"):
            return "auto"
        if v in ("off", "adaptive"):
            return v
        if v.isdigit() and 1 <= int(v) <= 4096:
            return int(v)
        raise NinbValueError(f"{name}: expected 'auto', 'adaptive', 'off' or a whole number of threads >= 1, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 4096:
        raise NinbValueError(f"{name}: expected a whole number of threads in [1, 4096], 'auto', 'adaptive' or 'off', got {value!r}")
    return int(value)


def env_setting() -> Union[int, str]:
    """``NINB_THREADS`` parsed ("auto" when unset)."""
    return _parse(os.environ.get(ENV), ENV)


def apply_wait_policy() -> str:
    """Set how idle OpenMP workers wait, unless the user chose; returns what happened.

    Passive waits (``OMP_WAIT_POLICY=PASSIVE``: idle workers sleep at once), except under
    ``NINB_THREADS=adaptive`` where the load probe works (Linux): short spins
    (``GOMP_SPINCOUNT`` = :data:`SPIN_COUNT`), so that a second thread pays off on an idle
    machine while the probe keeps a call on one thread whenever another process wants a core.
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
    elif setting == "adaptive" and LoadProbe.available():
        os.environ["GOMP_SPINCOUNT"] = str(SPIN_COUNT)
        _state["wait_policy"] = f"short spins (GOMP_SPINCOUNT={SPIN_COUNT}), load probe on"
    else:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        _state["wait_policy"] = "passive"
    return _state["wait_policy"]


class LoadProbe:
    """How many of this process's cores other processes kept busy since the last reading.

    Reads the per-CPU busy time of the CPUs this process may run on (``/proc/stat``) and this
    process's own CPU time (``/proc/self/stat``); the difference, per second of wall time, is
    the other processes' load on those cores (kernel threads and steal included). Linux only;
    elsewhere :meth:`available` is False and the policy never uses a second thread for a block.
    """

    def __init__(self) -> None:
        self.cpus = _affinity()
        self.tick = float(os.sysconf("SC_CLK_TCK"))
        self.last = self._read()

    @staticmethod
    def available() -> bool:
        return sys.platform.startswith("linux") and os.access("/proc/stat", os.R_OK) and os.access("/proc/self/stat", os.R_OK)

    def _read(self):
        busy = 0
        with open("/proc/stat", "rb") as f:
            for line in f:
                if not (line.startswith(b"cpu") and line[3:4].isdigit()):
                    continue
                parts = line.split()
                if int(parts[0][3:]) in self.cpus:
                    v = [int(x) for x in parts[1:9]]  # user nice system idle iowait irq softirq steal
                    busy += v[0] + v[1] + v[2] + v[5] + v[6] + v[7]
        with open("/proc/self/stat", "rb") as f:
            rest = f.read().rsplit(b")", 1)[1].split()  # after the command name, which may hold spaces
        own = int(rest[11]) + int(rest[12])  # utime, stime
        return time.monotonic(), busy, own

    def seconds_since(self) -> float:
        return time.monotonic() - self.last[0]

    def other_cores(self) -> float:
        """Other processes' busy cores (on this process's CPUs) since the previous call."""
        now = self._read()
        (t0, b0, o0), (t1, b1, o1) = self.last, now
        self.last = now
        dt = max(t1 - t0, 1e-6)
        return max(0.0, ((b1 - b0) - (o1 - o0)) / self.tick / dt)


def runnable_others() -> Optional[int]:
    """Runnable tasks on the machine now besides the caller (``/proc/loadavg``), or None."""
    try:
        with open("/proc/loadavg", "rb") as f:
            return max(0, int(f.read().split()[3].split(b"/")[0]) - 1)
    except (OSError, ValueError, IndexError):
        return None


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


class _Adaptive:
    """A sampling call's load-following thread count (one per calling thread)."""

    def __init__(self, probe: LoadProbe, ceiling: int, current: int) -> None:
        self.probe, self.ceiling, self.current = probe, ceiling, current

    def decide(self, other: float) -> int:
        if _active[0] > 1:  # another sampling call of this process runs: one core each
            return 1
        return max(1, min(self.ceiling, int(len(self.probe.cpus) - other + OTHER_TOLERANCE)))


_local = threading.local()
_active = [0]
_active_lock = threading.Lock()


def _waits_spin() -> bool:
    return os.environ.get("OMP_WAIT_POLICY", "").strip().upper() != "PASSIVE"


def retune() -> Optional[int]:
    """Follow the load inside a sampling call (the denoiser calls this once a step).

    In an adaptive call (see :func:`sampling_threads`) it re-reads the load at most every
    :data:`PROBE_SECONDS` and moves this thread's intra-op count between one and the call's
    ceiling: the ceiling while the other processes leave the cores free, one thread as soon as
    one of them wants a core. Elsewhere it does nothing. Returns the count in force (None: not
    adaptive)."""
    st = getattr(_local, "adaptive", None)
    if st is None:
        return None
    if st.probe.seconds_since() >= PROBE_SECONDS:
        n = st.decide(st.probe.other_cores())
        if n != st.current:
            import torch

            torch.set_num_threads(n)
            st.current = n
    return st.current


@contextmanager
def sampling_threads(rows: int, threads: ThreadsArg = None, default: ThreadsArg = None,
                     alone: bool = False) -> Iterator[Optional[int]]:
    """Run the block with the policy's thread count for ``rows``; restore torch's after.

    The count is :func:`choose_threads`' for ``rows``. Under "adaptive" a block that runs by
    itself (``alone``: one batch-invariant block at a time) may take :data:`BLOCK_THREADS`, and
    where the count is two it follows the load (:func:`retune`): two threads while no other
    process wants a core, one whenever one does or while another sampling call of this process
    runs. Without the load probe (not Linux) or with passive waits such a block keeps one
    thread; counts above two stay fixed; an explicit count is used as it is. Yields the
    starting count (None: torch left alone).

    With torch's OpenMP backend the count belongs to the calling thread (each Python thread
    that has run torch code keeps its own), so concurrent calls from several threads each
    set and restore their own, without a lock.
    """
    setting = resolve(threads, default)
    n = choose_threads(rows, setting)
    if n is None:
        yield None
        return
    import torch

    ceiling = n
    if setting == "adaptive" and alone and _waits_spin():
        ceiling = max(n, min(usable_cores(), BLOCK_THREADS))
    with _active_lock:
        _active[0] += 1
    outer = getattr(_local, "adaptive", None)
    state = None
    try:
        # only between one and two threads: a second thread is what a small block can use
        if setting == "adaptive" and ceiling == 2 and LoadProbe.available():
            probe = LoadProbe()
            others = runnable_others()
            state = _Adaptive(probe, ceiling, 1)
            n = state.current = 1 if others is None else state.decide(float(others))
        saved = torch.get_num_threads()
        if saved != n:
            torch.set_num_threads(n)
        _local.adaptive = state
        try:
            yield n
        finally:
            _local.adaptive = outer
            if torch.get_num_threads() != saved:
                torch.set_num_threads(saved)
    finally:
        with _active_lock:
            _active[0] -= 1


def parallel_workers(runs: int, setting: Union[int, str] = "auto", cores: Optional[int] = None) -> int:
    """Python worker threads for ``runs`` independent small sampler runs (blocks of rows).

    Under "auto" (and "adaptive") the blocks run side by side, one intra-op thread each, one worker per usable
    core: no OpenMP barrier spans two cores, so a competing process slows only the worker it
    displaces (its fair share), and a block's bits do not depend on the load or the core count.
    An explicit count or "off" runs the blocks one after another with that intra-op setting.
    """
    if setting not in ("auto", "adaptive"):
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
    return {"setting": setting, "rows_per_thread": ROWS_PER_THREAD, "block_threads": BLOCK_THREADS,
            "cores": usable_cores(), "load_probe": LoadProbe.available(),
            "wait_policy": _state["wait_policy"], "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"),
            "GOMP_SPINCOUNT": os.environ.get("GOMP_SPINCOUNT")}
