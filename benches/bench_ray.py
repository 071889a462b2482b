"""Wall-clock of a ``quick`` evaluation run: the local engine against the Ray engine.

    PYTHONPATH=python nice -n 10 .venv/bin/python benches/bench_ray.py --data cache/bandai
        [--model bandai-small] [--threads 1] [--repeats 2] [--configs local ray2 ray1]
        [--settings ...] [--methods ...] [--out DIR]

One process, one local Ray cluster (``ray.init(num_cpus=2)``, its start timed apart). Each repeat
runs, interleaved, the same ``quick`` protocol (:func:`ninb.eval.protocol.run_protocol`, fresh
results file) with

* ``local``: :class:`~ninb.eval.engines.LocalEngine`, models loaded once before the timings (the
  load time is printed);
* ``ray2``: a new :class:`~ninb.eval.engines.RayEngine` with 2 workers of ``--threads`` CPUs
  (the cluster's 2 CPUs): what ``--engine ray`` does on this machine; its time includes starting
  the workers and loading the models in them;
* ``ray1``: the same with 1 worker: the same compute as ``local`` plus Ray's costs (worker start,
  model load, shipping the spec and the records, scheduling), i.e. the engine's overhead.

Every run's metrics are checked to be identical to the first local run's. Prints one row per run
(with the 1-minute load average before it: the machine may be shared) and the median per config
with its ratio to the local median, for wall-clock and for the CPU seconds of the whole process
tree (this process, the Ray daemons and workers, from ``/proc``). The tree's CPU is split into
the tasks' own CPU (each task's ``process_time``, measured where it ran) and the rest: the
driver's share (reference statistics, aggregation, files) and, for Ray, the workers' start and
model loads, serialisation, scheduling and Ray's daemons. On a shared machine the same work
costs more or less CPU as the contention changes (a 20 % spread between repeats here), so the
*rest* of a Ray run minus the *rest* of a local run is the estimate of Ray's cost that the
contention disturbs least.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def tree_cpu() -> float:
    """User + system CPU seconds of this process and its live descendants, each with the
    descendants it has reaped (a Ray worker that ended is counted through its raylet)."""
    info = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        info[int(d.name)] = (int(f[1]), sum(int(x) for x in f[11:15]))  # ppid; utime stime cutime cstime
    tree, todo = set(), [os.getpid()]
    while todo:
        pid = todo.pop()
        tree.add(pid)
        todo += [c for c, (pp, _) in info.items() if pp == pid and c not in tree]
    return sum(info[p][1] for p in tree if p in info) / os.sysconf("SC_CLK_TCK")


class TaskClock:
    """An engine around ``inner`` that sums the CPU seconds its tasks report."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.task_cpu, self.tasks = inner, inner.name, 0.0, 0

    def run(self, spec, tasks, on_result, workdir=None) -> None:
        def counted(task, rec, info) -> None:
            self.task_cpu += info["cpu_seconds"]
            self.tasks += 1
            on_result(task, rec, info)

        self.inner.run(spec, tasks, counted, workdir)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT / "cache" / "bandai"), help="prepared dataset folder")
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per engine process (as ninb eval --threads)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--configs", nargs="+", default=["local", "ray2", "ray1"], choices=("local", "ray2", "ray1"))
    ap.add_argument("--settings", nargs="+", default=None, help="default: all (the full quick protocol)")
    ap.add_argument("--methods", nargs="+", default=None, help="default: all")
    ap.add_argument("--out", default=None, help="folder for the results files (default: a temporary one)")
    a = ap.parse_args(argv)

    import ninb  # noqa: F401  first: it sets OpenMP's waits before torch loads, as in `ninb eval` and the workers
    import ray
    import torch

    from ninb.eval.engines import LocalEngine, ModelSource, RayEngine
    from ninb.eval.merge import merge_shards
    from ninb.models.hub import resolve_model_dir
    from ninb.eval.protocol import run_protocol

    out = Path(a.out or tempfile.mkdtemp(prefix="bench_ray_"))
    out.mkdir(parents=True, exist_ok=True)
    src = ModelSource.of(a.model, a.model, threads=a.threads)
    ev_dir = resolve_model_dir(a.model, "evaluator")
    t0 = time.time()
    pipe, evaluator = src.load()  # as `ninb eval --threads T` loads them, and as every Ray worker does
    load_s = time.time() - t0
    t0 = time.time()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    init_s = time.time() - t0
    print(f"host {platform.node()}, {os.cpu_count()} CPUs, torch {torch.__version__}, ray {ray.__version__}, "
          f"torch threads {a.threads}; model load {load_s:.1f} s, ray.init(num_cpus=2) {init_s:.1f} s", flush=True)

    reference = None
    times = {c: [] for c in a.configs}
    cpu = {c: [] for c in a.configs}
    rest = {c: [] for c in a.configs}
    print("\n| repeat | config | wall s | CPU s (process tree) | of it: tasks | rest | tasks | load1 before | "
          "identical to local |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---|")
    for rep in range(a.repeats):
        for cfg in a.configs:
            path = out / f"{cfg}-{rep}.json"
            shutil.rmtree(Path(f"{path}.d"), ignore_errors=True)
            load1 = os.getloadavg()[0]
            c0, t0 = tree_cpu(), time.time()
            if cfg == "local":
                clock = TaskClock(LocalEngine(pipe, evaluator))
                run_protocol(pipe, evaluator, ev_dir, a.data, path, protocol="quick", settings=a.settings,
                             methods=a.methods, resume=False, model_name=a.model, engine=clock)
                wall, used = time.time() - t0, tree_cpu() - c0
            else:
                with RayEngine(src, workers=1 if cfg == "ray1" else 2) as engine:
                    clock = TaskClock(engine)
                    run_protocol(pipe, evaluator, ev_dir, a.data, path, protocol="quick", settings=a.settings,
                                 methods=a.methods, resume=False, model_name=a.model, engine=clock)
                    # read while the workers live: the raylet reaps them without adding their CPU to its own
                    wall, used = time.time() - t0, tree_cpu() - c0
                pids = [int(w.rsplit(":", 1)[1]) for w in engine.worker_ids]
                for _ in range(100):  # until the killed workers are gone (else the next run counts them)
                    if not any(Path(f"/proc/{pid}").exists() for pid in pids):
                        break
                    time.sleep(0.1)
            doc = merge_shards([path])
            times[cfg].append(wall)
            cpu[cfg].append(used)
            rest[cfg].append(used - clock.task_cpu)
            if reference is None and cfg == "local":
                reference = doc["settings"]
            same = "-" if reference is None else ("yes" if doc["settings"] == reference else "**NO**")
            print(f"| {rep} | {cfg} | {wall:.1f} | {used:.1f} | {clock.task_cpu:.1f} | {used - clock.task_cpu:.1f} | "
                  f"{clock.tasks} | {load1:.2f} | {same} |", flush=True)
            if same == "**NO**":
                print(f"metrics differ from the local run: {path}", file=sys.stderr)
                return 1
    ray.shutdown()
    print("\n| config | median wall s | wall / local | median CPU s | CPU / local | median rest s | "
          "rest - local's rest, % of local CPU |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    med = {k: {c: statistics.median(v[c]) for c in a.configs} for k, v in (("w", times), ("c", cpu), ("r", rest))}
    bw, bc, br = (med[k].get("local", float("nan")) for k in ("w", "c", "r"))
    for cfg in a.configs:
        w, c, r = med["w"][cfg], med["c"][cfg], med["r"][cfg]
        print(f"| {cfg} | {w:.1f} | {w / bw:.3f} | {c:.1f} | {c / bc:.3f} | {r:.1f} | {100 * (r - br) / bc:+.1f} % |")
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
