"""The default (few-step) sampler against ``steps=100`` IMG, on the same keys and seeds, in one run.

    PYTHONPATH=python .venv/bin/python benches/bench_fast.py [--model bandai-small] [--data cache/bandai-v2]
        [--rounds 3] [--json out.json]

Keys are posed as a user poses them: world-space :class:`ninb.Keyframes` of held-out validation
windows (Random K=5) with ``--data``, else the model card's demo keys on a 128-frame window. Every
call goes through the public API with its defaults (``pipe.inbetween(keys)``: the model's default
sampler, ``model.json`` ``sampler``); the alternative is the same call with ``steps=100``. Cells,
each the median over ``--rounds`` rounds that interleave the cells (so drifting background load
hits all alike):

- ``one``: one 128-frame in-between, default and ``steps=100`` (the ratio: the speed-up);
- ``four``: 4 samples of one keyframe set, default and ``steps=100``;
- ``batch32``: 32 keyframe sets, one sample each, through ``inbetween_batch``, default (bit-exact
  blocks of 4 rows, sets with as many keys sharing a block, docs/reproducibility.md), and ``batch32_chunked`` with
  ``batch_invariant=False`` (one run of 32 rows);
- ``chain1024``: one 1,024-frame chained request (keys every ~128 frames), default, and its ratio to ``one``;
- ``loaded``: ``one`` (default) beside one CPU-bound process (``python -c "while True: pass"``,
  started before the call and killed after), and its ratio to ``one`` idle.

Each cell reports wall seconds and the process's CPU seconds (``time.process_time``: on a machine
shared with other work the CPU ratio is the steadier one). With ``--data`` the keyframe error (cm,
mean over the keys of the ``one`` rounds) of the default call and of ``steps=100`` is reported too.

Targets: ``one`` >= 10x faster than ``steps=100``; ``four`` < 1 s; ``batch32`` < 5 s;
``chain1024`` <= 9x ``one``; ``loaded`` <= 1.6x idle.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402


def _keysets(pipe, data, n: int):
    """``n`` world-space Random K=5 keyframe sets of validation windows, or the demo keys ``n`` times."""
    if data is None:
        from ninb.demo import demo_keyframes

        return [demo_keyframes(pipe)] * n
    from ninb.data.windows import WindowDataset
    from ninb.eval.settings import keyframe_mask
    from ninb.eval.protocol import build_conditions

    ds = WindowDataset(data, "val")
    idx = np.linspace(0, len(ds) - 1, n).astype(int)
    mask = keyframe_mask("random5", n, pipe.window, seed=0)
    return build_conditions(ds.local_rot[idx].numpy(), ds.root_pos[idx].numpy(), mask, ds.skeleton, pipe.fps)


def _long_keys(pipe, keys, length: int):
    """A ``length``-frame request: ``keys``' first and last poses repeated every ~128 frames, moving on."""
    from ninb import Keyframes

    frames = np.linspace(0, length - 1, max(2, length // 120 + 1)).round().astype(int)
    k = len(keys.frames)
    rot = np.stack([keys.local_rot[0 if i % 2 == 0 else k - 1] for i in range(len(frames))])
    root = np.stack([keys.root_pos[0 if i % 2 == 0 else k - 1] for i in range(len(frames))]).copy()
    step = keys.root_pos[k - 1] - keys.root_pos[0]
    step[1] = 0.0
    for i in range(len(frames)):
        root[i] = keys.root_pos[0] + i * step
        root[i, 1] = keys.root_pos[0 if i % 2 == 0 else k - 1, 1]
    return Keyframes(keys.skeleton, frames, rot, root, keys.fps)


def _timed(fn):
    """(wall seconds, process CPU seconds, result) of ``fn()``."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t, time.process_time() - c, out


def _keys_cm(motion, keys) -> float:
    """Mean world-space joint-position error (cm) at the key frames."""
    from ninb import Motion

    pos = motion.global_positions()
    want = Motion(keys.skeleton, keys.local_rot, keys.root_pos, fps=keys.fps).global_positions()
    return float(np.linalg.norm(pos[keys.frames] - want, axis=-1).mean() * 100.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--data", default=None, help="prepared dataset folder (validation windows as keys)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import torch
    import ninb

    pipe = ninb.InBetweener.from_pretrained(a.model)
    sets = _keysets(pipe, a.data, 32)
    one = [k for k in sets[:a.rounds]]
    long_keys = _long_keys(pipe, one[0], 1024)
    cells = {
        "one": lambda r: pipe.inbetween(one[r], length=128, seed=r),
        "one_100": lambda r: pipe.inbetween(one[r], length=128, seed=r, steps=100),
        "four": lambda r: pipe.inbetween(one[r], length=128, n_samples=4, seed=r),
        "four_100": lambda r: pipe.inbetween(one[r], length=128, n_samples=4, seed=r, steps=100),
        "batch32": lambda r: pipe.inbetween_batch(sets, length=128, seed=r),
        "batch32_chunked": lambda r: pipe.inbetween_batch(sets, length=128, seed=r, batch_invariant=False),
        "chain1024": lambda r: pipe.inbetween(long_keys, length=1024, seed=r),
    }
    pipe.inbetween(one[0], length=128, seed=0)  # warm-up: caches, the bfloat16 copy, the thread pool
    times = {k: [] for k in list(cells) + ["loaded"]}
    cpu = {k: [] for k in times}
    keys_err = {"one": [], "one_100": []}
    loads = []
    for r in range(a.rounds):
        for name, fn in cells.items():
            loads.append(os.getloadavg()[0])
            w, c, out = _timed(lambda: fn(r))
            times[name].append(w)
            cpu[name].append(c)
            if name in keys_err:
                keys_err[name].append(_keys_cm(out[0], one[r]))
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.5)
            w, c, _ = _timed(lambda: cells["one"](r))
            times["loaded"].append(w)
            cpu["loaded"].append(c)
        finally:
            busy.kill()
            busy.wait()
    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    summary = {
        "model": a.model, "default_steps": pipe.default_steps, "sampler": pipe.sampler.to_dict(),
        "keys": "validation windows, Random K=5" if a.data else "model card demo keys",
        "rounds": a.rounds, "torch": torch.__version__, "cpu_count": os.cpu_count(),
        "load1_mean": round(float(np.mean(loads)), 2),
        "seconds": {k: round(v, 3) for k, v in med.items()},
        "cpu_seconds": {k: round(v, 3) for k, v in med_cpu.items()},
        "keys_cm": {k: round(float(np.mean(v)), 3) for k, v in keys_err.items()} if a.data else None,
        "ratios": {
            "one: steps=100 / default": round(med["one_100"] / med["one"], 2),
            "one: steps=100 / default (CPU)": round(med_cpu["one_100"] / med_cpu["one"], 2),
            "four: steps=100 / default": round(med["four_100"] / med["four"], 2),
            "chain1024 / one": round(med["chain1024"] / med["one"], 2),
            "loaded / idle (one)": round(med["loaded"] / med["one"], 2),
        },
        "targets": {
            "one >= 10x faster": med["one_100"] / med["one"] >= 10.0,
            "four < 1 s": med["four"] < 1.0,
            "batch32 < 5 s": med["batch32"] < 5.0,
            "batch32_chunked < 5 s": med["batch32_chunked"] < 5.0,
            "chain1024 <= 9x one": med["chain1024"] <= 9.0 * med["one"],
            "loaded <= 1.6x idle": med["loaded"] <= 1.6 * med["one"],
        },
    }
    emit(summary, a.json)


if __name__ == "__main__":
    main()
