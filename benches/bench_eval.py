"""Throughput of scoring generated motions: evaluator embedding + every protocol metric.

    PYTHONPATH=python .venv/bin/python benches/bench_eval.py [--data cache/bandai] [--n 10000]
        [--evaluator bandai-small] [--threads 2] [--repeat 1]

Builds N (default 10,000) 128-frame windows from the test split of a prepared cache (tiled, with
small rotation noise so no two are identical; without a cache, the synthetic test motions), then
times the same work :func:`ninb.eval.protocol.run_protocol` does per generated set:

* evaluator features + network (embedding, content/style logits), batches of 512;
* global joint positions by native FK;
* FID against a reference set (the split's embeddings), Diversity (300 pairs), Multimodality
  (100 conditions x 10), top-1/top-3 accuracy;
* keyframe error (Random K=5 masks), foot skating (both presets), peak jerk, AUJ and MPJPE.

Prints a Markdown table (seconds per stage and total, motions per second; also the CPU seconds of
the process, all threads, which a busy machine disturbs less than wall time) and the split of the
metric stage over its calls (the four native kernels and the numpy means of peak jerk / AUJ).
Run it with ``PYTHONPATH`` pointing at another checkout's ``python/`` to time that build with the
same script (before/after comparisons in one session).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def _window_dataset():
    try:
        from ninb.data.windows import WindowDataset
    except ImportError:  # checkouts before the data/ layout
        from ninb.train.common import WindowDataset
    return WindowDataset


def _load_windows(data: Path, n: int, seed: int = 0):
    WindowDataset = _window_dataset()

    if (data / "manifest.json").is_file():
        ds = WindowDataset(data, "test")
        source = f"{data} test split ({len(ds)} windows, tiled)"
    else:
        sys.path.insert(0, str(ROOT / "tests"))
        import tempfile

        from eval_fixtures import make_dataset

        d = make_dataset(Path(tempfile.mkdtemp()) / "synthetic", n_train=6, n_val=3, n_test=60)
        ds = WindowDataset(d, "test")
        source = "synthetic motions (tests/eval_fixtures.py), tiled"
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(ds), n)
    rot = ds.local_rot[torch.from_numpy(idx)].numpy()
    rot = rot + rng.normal(0, 0.01, rot.shape).astype(np.float32)
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    root = ds.root_pos[torch.from_numpy(idx)].numpy()
    return ds, torch.from_numpy(rot), torch.from_numpy(root), ds.content[torch.from_numpy(idx)].numpy(), source


def _evaluator(name: str, ds):
    from ninb.errors import CheckpointError
    from ninb.models.evaluator import Evaluator, EvaluatorConfig

    try:
        ev = Evaluator.from_pretrained(name)
        if ev.skeleton.n_joints == ds.skeleton.n_joints:
            return ev, f"{name} (trained)"
    except CheckpointError:
        pass
    man = ds.manifest
    cfg = EvaluatorConfig(n_joints=ds.skeleton.n_joints, n_content=len(man["content_labels"]),
                          n_style=len(man["style_labels"]))
    ev = Evaluator(cfg, ds.skeleton, feet=man.get("feet"))
    ev.fit_normalisation(ds.local_rot[:256], ds.root_pos[:256])
    return ev.eval(), "untrained (same architecture and cost)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT / "cache" / "bandai"))
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--evaluator", default="bandai-small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.environ.setdefault("RAYON_NUM_THREADS", str(a.threads))

    from ninb import metrics as M
    try:
        from ninb.eval.scores import (
            accuracy_topk,
            diversity,
            fid,
            gaussian_stats,
            multimodality,
        )
    except ImportError:  # checkouts before eval/metrics.py became eval/scores.py
        from ninb.eval.metrics import (
            accuracy_topk,
            diversity,
            fid,
            gaussian_stats,
            multimodality,
        )
    from ninb.eval.windows import window_positions
    from ninb.eval.settings import keyframe_mask

    ds, rot, root, labels, source = _load_windows(Path(a.data), a.n)
    ev, ev_name = _evaluator(a.evaluator, ds)
    offsets = torch.tensor(ds.skeleton.offsets, dtype=torch.float32)
    feet = list(ds.manifest.get("feet") or ds.skeleton.foot_joints())
    ref_stats = gaussian_stats(ev.score(ds.local_rot, ds.root_pos)["embedding"])
    gt_pos = window_positions(rot, root, offsets, ds.skeleton.parents)
    gt_pos = gt_pos + np.float32(0.01)
    mask = keyframe_mask("random5", a.n, 128, seed=0)

    def timed(f):
        """(wall seconds, CPU seconds of this process: all its threads)."""
        w0, c0 = time.perf_counter(), time.process_time()
        f()
        return time.perf_counter() - w0, time.process_time() - c0

    def one_pass():
        """Seconds (wall, CPU) per stage, and per call of the metric stage."""
        t, out = {}, {}
        t["evaluator (features + network)"] = timed(lambda: out.update(sc=ev.score(rot, root, batch=512)))
        t["FK positions (native)"] = timed(lambda: out.update(pos=window_positions(rot, root, offsets, ds.skeleton.parents)))
        sc, pos = out["sc"], out["pos"]

        def scores():
            emb = sc["embedding"]
            fid(emb, ref_stats)
            diversity(emb, 300, seed=0)
            c = min(100, a.n // 10)
            multimodality(emb[: c * 10].reshape(c, 10, -1), 10, seed=0)
            accuracy_topk(sc["content_logits"], labels, 1)
            accuracy_topk(sc["content_logits"], labels, 3)

        t["FID + Diversity + MM + accuracy"] = timed(scores)
        calls = {
            "keyframe error (native)": lambda: M.keyframe_error(pos, gt_pos, mask),
            "foot skating, paper (native)": lambda: M.foot_skating_ratio(pos, feet, 30.0, preset="paper"),
            "foot skating, condmdi (native)": lambda: M.foot_skating_ratio(pos, feet, 30.0, preset="condmdi"),
            "peak jerk (native jerk + numpy mean)": lambda: M.peak_jerk(pos),
            "AUJ (native jerk + numpy mean)": lambda: M.auj(pos, 0.01),
            "MPJPE (native)": lambda: M.mpjpe(pos, gt_pos),
        }
        split = {name: timed(call) for name, call in calls.items()}
        t["keyframe err + skating x2 + jerk + AUJ + MPJPE"] = tuple(sum(v[i] for v in split.values()) for i in (0, 1))
        return sum(v[0] for v in t.values()), t, split

    best = min((one_pass() for _ in range(a.repeat)), key=lambda r: r[0])
    total, t, split = best
    cpu = sum(v[1] for v in t.values())
    print(f"{a.n} motions of 128 frames x {ds.skeleton.n_joints} joints from {source}; evaluator {ev_name}, "
          f"{ev.embed_dim}-D embedding; torch threads {a.threads}; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.1f} at the end; ninb from {Path(M.__file__).parent}")
    print()
    print("| stage | seconds | CPU seconds |")
    print("|---|---:|---:|")
    for k, (w, c) in t.items():
        print(f"| {k} | {w:.2f} | {c:.2f} |")
    print(f"| **total** | **{total:.2f}** ({a.n / total:,.0f} motions/s) | {cpu:.2f} |")
    print()
    print("| metric call | seconds | CPU seconds |")
    print("|---|---:|---:|")
    for k, (w, c) in split.items():
        print(f"| {k} | {w:.3f} | {c:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
