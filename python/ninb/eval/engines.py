"""Where an evaluation protocol's tasks run: in this process (``local``) or on a Ray cluster (``ray``).

The protocol splits its work into :class:`~ninb.eval.tasks.Task` s whose inputs are fixed by
its parameters and the task's key alone (:func:`ninb.eval.tasks.build_tasks`), so a task gives
the same records in any process and any order. A protocol hands an engine

* a *spec*: a picklable object whose ``build(pipe, evaluator)`` returns the *runner*, a callable
  ``runner(task) -> {name: ndarray}`` (the task's records);
* the tasks still to do (the finished ones are already in the protocol's files);
* ``on_result(task, records, info)``, called in this (the driver) process as each task finishes,
  where the protocol writes the task's file and updates its results document, so a run that is
  stopped resumes from the finished tasks. ``info`` has ``seconds``, ``cpu_seconds``, ``load1``
  (measured where the task ran) and ``worker`` (``host:pid``).

Engines:

``LocalEngine(pipe, evaluator)``
    the tasks in order, here, with the models already loaded.
``RayEngine(models, address=None, workers=None, retries=3)`` (``pip install 'ninb[ray]'``)
    one Ray actor per worker (``num_cpus`` = ``models.threads``; by default as many as the
    cluster's CPUs allow). Each actor loads the models once (:meth:`ModelSource.load`), builds a
    run's runner on its first task of the run, then takes task after task; the driver hands a task
    to whichever actor is idle and writes the records it returns, so workers need no shared
    filesystem for results (they do need ninb, the model and the evaluator: a shipped name, or a
    folder every node sees). An actor whose process dies (a pre-empted node, the OOM killer) is
    restarted by Ray (``max_restarts=retries``) and takes tasks again once its models are loaded;
    a task that raised or lost its worker is put back at the front of the queue, up to ``retries``
    times (the driver does this, not Ray's ``max_task_retries``: Ray's retries can be spent while
    the actor is still restarting). A task still failing is reported with its id after the other
    tasks finished; re-running the command resumes.

Fault injection, to see the retry path work on a real cluster: ``NINB_EVAL_FAIL_ONCE`` lists
``MODE:TASK_ID`` entries, comma-separated (``raise:random5/img/paper/r0/w0,exit:...``), read by
the driver when a Ray run starts. The first attempt of each listed task raises
:class:`InjectedFailure` (``raise``) or ends its worker process with ``os._exit(1)`` (``exit``,
what a pre-empted node looks like to Ray); a marker file under the run's work folder
(``<workdir>/.fail-once/``, so the workers must see the driver's filesystem for this) records the
attempt, and the retry runs normally.
"""

from __future__ import annotations

import os
import platform
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Protocol, Sequence, Tuple

import numpy as np

from ..errors import NinbError, NinbValueError
from .tasks import Task

__all__ = ["ENGINES", "FAIL_ONCE_ENV", "InjectedFailure", "LocalEngine", "ModelSource", "RayEngine", "TaskSpec",
           "import_ray", "parse_fail_once"]

ENGINES = ("local", "ray")
FAIL_ONCE_ENV = "NINB_EVAL_FAIL_ONCE"
_FAIL_MODES = ("raise", "exit")

Records = Dict[str, np.ndarray]
Info = Dict[str, Any]
OnResult = Callable[[Task, Records, Info], None]


class TaskSpec(Protocol):
    """What a worker needs, besides the models, to run a protocol's tasks (picklable)."""

    def build(self, pipe: Any, evaluator: Any) -> Callable[[Task], Records]: ...


class InjectedFailure(NinbError):
    """The failure ``NINB_EVAL_FAIL_ONCE`` asked for (a task's first attempt)."""


def import_ray():
    """The ``ray`` module, or a :class:`NinbError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise NinbError("--engine ray: Ray is not installed; install it with pip install 'ninb[ray]'") from None
    return ray


@dataclass(frozen=True)
class ModelSource:
    """How a worker loads its models: as ``ninb eval --model/--evaluator/--threads`` does.

    ``model`` and ``evaluator`` are shipped names or folders (absolute, so a worker started
    elsewhere finds them); ``threads`` is torch's intra-op thread count outside sampling and the
    CPUs a Ray actor reserves; ``pipe_threads`` is :class:`~ninb.pipeline.InBetweener`'s
    ``threads`` (None: ninb's policy, :mod:`ninb.threads`); ``device`` is where the sampling runs
    (``cpu``, or ``cuda``: a Ray actor then reserves one GPU, which it sees as ``cuda``). The local
    engine's process must load with the same values for the engines to give the same bits (float32
    results depend on the thread count).
    """

    model: str
    evaluator: str
    threads: int = 1
    pipe_threads: Optional[int] = None
    device: str = "cpu"

    @classmethod
    def of(cls, model: os.PathLike, evaluator: os.PathLike, threads: int = 1,
           pipe_threads: Optional[int] = None, device: str = "cpu") -> "ModelSource":
        """Folders made absolute (names of shipped models kept)."""
        def where(x: os.PathLike) -> str:
            return str(Path(x).resolve()) if Path(x).exists() else str(x)

        return cls(where(model), where(evaluator), max(1, int(threads)), pipe_threads, str(device))

    def load(self) -> Tuple[Any, Any]:
        import torch

        from ..models.evaluator import Evaluator
        from ..pipeline import InBetweener

        torch.set_num_threads(self.threads)
        kw = {} if self.device == "cpu" else {"device": self.device}
        return (InBetweener.from_pretrained(self.model, threads=self.pipe_threads, **kw),
                Evaluator.from_pretrained(self.evaluator))


def _timed(runner: Callable[[Task], Records], task: Task) -> Tuple[Records, Info]:
    t0, c0 = time.time(), time.process_time()
    rec = runner(task)
    return rec, {"seconds": round(time.time() - t0, 2), "cpu_seconds": round(time.process_time() - c0, 2),
                 "load1": round(os.getloadavg()[0], 2), "worker": f"{platform.node()}:{os.getpid()}"}


class LocalEngine:
    """The tasks in order, in this process, with models already loaded."""

    name = "local"

    def __init__(self, pipe: Any, evaluator: Any) -> None:
        self.pipe, self.evaluator = pipe, evaluator

    def run(self, spec: TaskSpec, tasks: Sequence[Task], on_result: OnResult, workdir: Optional[os.PathLike] = None) -> None:
        if not tasks:
            return
        runner = spec.build(self.pipe, self.evaluator)
        for task in tasks:
            rec, info = _timed(runner, task)
            on_result(task, rec, info)


def parse_fail_once(text: Optional[str]) -> Dict[str, str]:
    """``"raise:ID,exit:ID"`` -> {ID: mode}."""
    out: Dict[str, str] = {}
    for item in (text or "").split(","):
        item = item.strip()
        if not item:
            continue
        mode, sep, tid = item.partition(":")
        if not sep or mode not in _FAIL_MODES or not tid:
            raise NinbValueError(f"{FAIL_ONCE_ENV}: expected MODE:TASK_ID entries (MODE raise or exit), got {item!r}")
        out[tid] = mode
    return out


class _Worker:
    """One worker process's state: the models (loaded once) and the runners of the runs it served
    (built on a run's first task; a restarted worker rebuilds them from the run's spec)."""

    def __init__(self, models: ModelSource) -> None:
        self._pipe, self._evaluator = models.load()
        self._runners: Dict[str, Callable[[Task], Records]] = {}

    def ready(self) -> str:
        return f"{platform.node()}:{os.getpid()}"

    def _first_attempt(self, marker_dir: Optional[str], task_id: str) -> bool:
        if marker_dir is None:
            return False
        d = Path(marker_dir) / ".fail-once"
        d.mkdir(parents=True, exist_ok=True)
        try:
            os.close(os.open(d / task_id.replace("/", "__"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return False
        return True

    def run(self, run_id: str, spec_box: list, fail_once: Dict[str, str], marker_dir: Optional[str],
            task: Task) -> Tuple[Records, Info]:
        mode = fail_once.get(task.id)
        if mode is not None and self._first_attempt(marker_dir, task.id):
            if mode == "exit":
                os._exit(1)
            raise InjectedFailure(f"task {task.id}: failure injected by {FAIL_ONCE_ENV} (first attempt)")
        if run_id not in self._runners:
            import ray

            self._runners = {run_id: ray.get(spec_box[0]).build(self._pipe, self._evaluator)}  # one run at a time
        return _timed(self._runners[run_id], task)


def _cause(err: BaseException) -> str:
    """The task's own exception of a Ray error, in one line (else the error's last line: for a
    worker whose ``__init__`` raised, the line of the traceback Ray quotes that names the exception)."""
    inner = getattr(err, "cause", None)
    if isinstance(inner, BaseException):
        return (f"{type(inner).__name__}: {inner}".strip().splitlines() or [type(inner).__name__])[0]
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    return lines[-1] if lines else type(err).__name__


class RayEngine:
    """The tasks on a Ray cluster: one actor (one model load) per worker; see the module docstring.

    The actors live from the engine's first run until :meth:`close` (or until the Ray session this
    engine started ends with its run), so several runs on one engine load the models once.
    ``retries`` applies from the next run on (to actors created after it changes, for restarts).
    """

    name = "ray"

    def __init__(self, models: ModelSource, address: Optional[str] = None, workers: Optional[int] = None,
                 retries: int = 3, log: Optional[Callable[[str], None]] = None) -> None:
        if workers is not None and workers < 1:
            raise NinbValueError(f"--workers: expected a number >= 1, got {workers}")
        if retries < 0:
            raise NinbValueError(f"retries: expected a number >= 0, got {retries}")
        self.ray = import_ray()
        self.models, self.address, self.workers, self.retries = models, address, workers, int(retries)
        self.say = log or (lambda msg: None)
        self.worker_ids: List[str] = []  # host:pid of the actors of the last run, in the order they came up
        self._actors: List[Any] = []
        self._runs = 0

    def _init(self) -> bool:
        """Connect to (or start) the cluster; True when this call started it."""
        ray = self.ray
        if ray.is_initialized():
            return False
        kw: Dict[str, Any] = {"address": self.address, "log_to_driver": False}
        if self.address is None and not os.environ.get("RAY_ADDRESS"):
            kw["include_dashboard"] = False  # a fresh local cluster: no dashboard
        try:
            ray.init(**kw)
        except ConnectionError as e:
            raise NinbError(f"--address {self.address}: cannot reach a Ray cluster ({e})") from None
        return True

    def close(self) -> None:
        """End the workers (their models are unloaded)."""
        if self._actors and self.ray.is_initialized():
            for a in self._actors:
                self.ray.kill(a)
        self._actors = []

    def __enter__(self) -> "RayEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, spec: TaskSpec, tasks: Sequence[Task], on_result: OnResult, workdir: Optional[os.PathLike] = None) -> None:
        if not tasks:
            return
        ray = self.ray
        fail_once = parse_fail_once(os.environ.get(FAIL_ONCE_ENV))
        started = self._init()
        try:
            cpus = int(ray.cluster_resources().get("CPU", 0))
            per = min(self.models.threads, max(cpus, 1))
            if not self._actors:
                n = self.workers or max(1, cpus // per)
                gpus = 1 if self.models.device.startswith("cuda") else 0
                actor = ray.remote(num_cpus=per, num_gpus=gpus, max_restarts=self.retries)(_Worker)
                self._actors = [actor.remote(self.models) for _ in range(n)]
            self.say(f"ray: {len(tasks)} tasks on {len(self._actors)} workers ({per} CPU each; cluster: {cpus} CPUs)")
            self._runs += 1
            call = (f"{os.getpid()}-{id(self)}-{self._runs}", [ray.put(spec)], fail_once,
                    None if workdir is None else str(Path(workdir).resolve()))
            self._dispatch(list(tasks), call, on_result)
        finally:
            if started:
                self._actors = []
                ray.shutdown()

    def _dispatch(self, tasks: List[Task], call: tuple, on_result: OnResult) -> None:
        """Hand each task to an idle actor (an actor is idle once its models are loaded); a task that
        raised, or whose actor died, goes back to the front of the queue until it has failed
        ``retries + 1`` times. A dead actor is restarted by Ray (``max_restarts``) and takes tasks
        again once it is back; one that cannot come back is dropped."""
        ray = self.ray
        queue = deque(tasks)
        inflight: Dict[Any, Tuple[Optional[Task], Any]] = {a.ready.remote(): (None, a) for a in self._actors}
        idle: List[Any] = []
        failed: List[Tuple[str, str]] = []
        attempts: Dict[str, int] = {}
        start_errors: List[str] = []
        self.worker_ids = []

        def retry(task: Task, why: str) -> None:
            attempts[task.id] = attempts.get(task.id, 0) + 1
            if attempts[task.id] > self.retries:
                failed.append((task.id, why))
            else:
                self.say(f"ray: {task.id} failed ({why}); retry {attempts[task.id]} of {self.retries}")
                queue.appendleft(task)

        while inflight or (queue and idle):
            while queue and idle:
                a, t = idle.pop(), queue.popleft()
                inflight[a.run.options(max_task_retries=0).remote(*call, t)] = (t, a)
            done, _ = ray.wait(list(inflight), num_returns=1)
            task, a = inflight.pop(done[0])
            try:
                out = ray.get(done[0])
            except ray.exceptions.ActorUnavailableError as e:  # its process died; Ray is restarting it
                if task is not None:
                    retry(task, _cause(e))
                else:
                    time.sleep(0.2)  # asked while it was restarting: ask again
                inflight[a.ready.remote()] = (None, a)
                continue
            except (ray.exceptions.RayActorError, ray.exceptions.RayTaskError) as e:
                dead = isinstance(e, ray.exceptions.RayActorError) or task is None
                if dead:  # restarts used up, or its models did not load
                    self._actors = [x for x in self._actors if x is not a]
                if task is None:
                    start_errors.append(_cause(e))
                else:
                    retry(task, _cause(e))
                    if not dead:  # the task raised; its actor lives on
                        idle.append(a)
                continue
            idle.append(a)
            if task is None:
                self.worker_ids.append(str(out))
            else:
                on_result(task, *out)
        if start_errors:
            self.say(f"ray: {len(start_errors)} workers were lost: {start_errors[0]}")
        if queue:
            why = "no worker left to run it" + (f" (a worker was lost: {start_errors[0]})" if start_errors else "")
            failed += [(t.id, why) for t in queue]
        if failed:
            first = "; ".join(f"{tid}: {why}" for tid, why in failed[:3])
            raise NinbError(f"--engine ray: {len(failed)} of {len(tasks)} tasks failed after {self.retries} retries "
                            f"({first}); the finished tasks are saved: re-run the same command to resume")
