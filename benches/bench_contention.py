"""One default in-between (4 samples, 100 steps, ``img``) idle and beside one busy process,
with ninb's thread policy off (torch's defaults) and on, in one run.

    PYTHONPATH=python .venv/bin/python benches/bench_contention.py [--rounds 5] [--json out.json]
        [--policies torch,on]

Each policy runs in its own long-lived worker process (OpenMP reads its wait policy once,
when torch loads, so the policy cannot be switched inside one process): ``torch`` is the
previous default path, torch's own threads and waits (``NINB_THREADS=off``) on one 4-row run
(``batch_invariant=False``); ``off`` is ``NINB_THREADS=off`` on the 4-row blocks; ``one`` is ``NINB_THREADS=1`` (one
thread per block, passive waits: the same threads, waits and bits as the default); ``on`` is the
default (``auto``); ``before`` is the
code of an older ninb installed elsewhere (``--before PATH``: ``pip install --no-deps
--target PATH`` of its wheel) with its own shipped model and defaults (torch's threads and waits: it had no
thread policy). A policy may name the model it runs, ``POLICY:MODEL`` (``on:runs/v1model`` is the default
on the v1 weights, which ``before`` ships, so the two differ in the code only). Rounds interleave the cells
(off/idle, off/loaded, on/idle, on/loaded) so drifting background load hits all alike;
"loaded" starts ``python -c "while True: pass"`` just before the call and kills it after.
Reported: per cell the median wall time and the worker's CPU time per call, the 1-minute
load average seen before each call, and the ratios loaded/idle. The target is
loaded <= 1.6x idle with the policy on, and idle with the policy on not slower than off.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402

WORKER = r"""
import json, os, sys, time
import ninb
from ninb.demo import demo_keyframes
from ninb.pipeline import InBetweener
pipe = InBetweener.from_pretrained(sys.argv[1])
keys = demo_keyframes(pipe)
length = int(keys.frames.max()) + 1
n, steps = int(sys.argv[2]), int(sys.argv[3])
kw = {} if os.environ.get("BENCH_BATCH_INVARIANT") is None else {"batch_invariant": os.environ["BENCH_BATCH_INVARIANT"] == "1"}
pipe.inbetween(keys, length=length, n_samples=n, steps=steps, seed=0, **kw)  # warm-up: caches, bf16 copy
import torch
try:
    from ninb import threads
    policy = threads.describe()
except ImportError:  # an older ninb (``before``) had no thread policy
    policy = "none (torch's defaults)"
print(json.dumps({"ready": True, "ninb": ninb.__file__, "policy": policy, "torch_threads": torch.get_num_threads()}), flush=True)
for line in sys.stdin:
    c0, t0 = os.times(), time.perf_counter()
    pipe.inbetween(keys, length=length, n_samples=n, steps=steps, seed=0, **kw)
    wall, c1 = time.perf_counter() - t0, os.times()
    print(json.dumps({"wall": wall, "cpu": (c1.user + c1.system) - (c0.user + c0.system)}), flush=True)
"""


def start_worker(spec: str, model: str, n: int, steps: int, before: str = "") -> subprocess.Popen:
    policy, _, own_model = spec.partition(":")
    model = own_model or model
    env = dict(os.environ)
    env.pop("OMP_WAIT_POLICY", None)
    env.pop("GOMP_SPINCOUNT", None)
    env.pop("OMP_NUM_THREADS", None)
    env.pop("BENCH_BATCH_INVARIANT", None)
    if policy == "before":
        if not before:
            raise SystemExit("policy 'before' needs --before PATH (an older ninb installed with pip --target)")
        env["PYTHONPATH"] = os.path.abspath(before)
        env.pop("NINB_THREADS", None)
        model = own_model or "bandai-small"  # the model that version shipped
    elif policy in ("off", "torch"):
        env["NINB_THREADS"] = "off"
    elif policy == "one":
        env["NINB_THREADS"] = "1"
    else:
        env.pop("NINB_THREADS", None)
    if policy == "torch":
        env["BENCH_BATCH_INVARIANT"] = "0"
    p = subprocess.Popen([sys.executable, "-c", WORKER, model, str(n), str(steps)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=env)
    hello = json.loads(p.stdout.readline())
    print(f"{spec}: {hello}", flush=True)
    return p


def timed_call(worker: subprocess.Popen, loaded: bool) -> dict:
    hog = None
    if loaded:
        # its own session: with the kernel's autogroups (Linux default) a process of another
        # session competes as another program would, not inside this benchmark's CPU share
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
        time.sleep(0.5)  # let it reach the run queue
    load = os.getloadavg()[0]
    try:
        worker.stdin.write("go\n")
        worker.stdin.flush()
        out = json.loads(worker.stdout.readline())
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    out["load1"] = load
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--json", default=None)
    ap.add_argument("--policies", default="torch,on", help="comma list of torch, off, one, on, before, each "
                    "optionally POLICY:MODEL (the last is the subject)")
    ap.add_argument("--before", default="", help="policy 'before': the folder an older ninb is installed in (pip --target)")
    ap.add_argument("--idle-only", default="", help="comma list of policies timed idle only (torch's loaded cell "
                    "is the known spinning collapse, minutes per call)")
    a = ap.parse_args()
    ap_idle = [p for p in (a.idle_only or "").split(",") if p]
    policies = a.policies.split(",")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the finally blocks: no stray busy process
    workers = {p: start_worker(p, a.model, a.samples, a.steps, a.before) for p in policies}
    cells = {(p, c): [] for p in policies for c in ("idle", "loaded") if not (c == "loaded" and p in ap_idle)}
    try:
        for r in range(a.rounds):
            for p in policies:
                for c in ("idle", "loaded"):
                    if (p, c) not in cells:
                        continue
                    res = timed_call(workers[p], c == "loaded")
                    cells[(p, c)].append(res)
                    print(f"round {r} {p:>3} {c:>6}: {res['wall']:6.2f} s wall, {res['cpu']:6.2f} s cpu, "
                          f"load {res['load1']:.2f}", flush=True)
    finally:
        for w in workers.values():
            w.stdin.close()
            w.wait(timeout=600)
    summary = {"cores": os.cpu_count(), "rounds": a.rounds, "samples": a.samples, "steps": a.steps, "model": a.model,
               "before": a.before or None}
    for (p, c), rs in cells.items():
        summary[f"{p}_{c}"] = {"wall_median": statistics.median(x["wall"] for x in rs),
                               "cpu_median": statistics.median(x["cpu"] for x in rs),
                               "walls": [round(x["wall"], 3) for x in rs],
                               "load1": [round(x["load1"], 2) for x in rs]}
    for p in (p for p in policies if (p, "loaded") in cells):
        summary[f"{p}_loaded_over_idle"] = summary[f"{p}_loaded"]["wall_median"] / summary[f"{p}_idle"]["wall_median"]
    for p in policies[:-1]:
        summary[f"idle_{policies[-1]}_over_{p}"] = (summary[f"{policies[-1]}_idle"]["wall_median"]
                                                   / summary[f"{p}_idle"]["wall_median"])
        # the same ratio round by round (cells of a round run back to back, so drifting
        # background load cancels): its median and range
        per = sorted(x["wall"] / y["wall"] for x, y in zip(cells[(policies[-1], "idle")], cells[(p, "idle")]))
        summary[f"idle_{policies[-1]}_over_{p}_per_round"] = {"median": statistics.median(per),
                                                              "min": per[0], "max": per[-1]}
    emit(summary, a.json)


if __name__ == "__main__":
    main()
