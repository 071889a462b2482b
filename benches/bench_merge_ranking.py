"""What ranking like with like costs ``ninb eval merge``: one setting of a standard-size table
(408 windows, 9 methods x paper/+refine on every window at R = 3, DNO and latent-opt on a seeded
64-window subset, 32 x 4 multimodality conditions, the shipped evaluator's reference), from
synthetic per-window records. Times, in one process:

* ``scores_uncached``: the table's scores with KID's reference kernel computed in every call (a
  writeable copy of the reference sample): the scoring of a merge without the subset table and
  paired intervals (the named alternative);
* ``scores``: the same scores against the loaded, read-only reference sample (its kernel computed once);
* ``subset_table``: the subset table (every row and Real scored again on the 64 windows);
* ``paired``: the paired intervals of the leaders of every ranked column of both tables.

    PYTHONPATH=python python benches/bench_merge_ranking.py [--repeats 3] [--json out.json]

``ratio_to_uncached`` = ``(scores + subset_table + paired) / scores_uncached``: what a merge's scoring
costs per setting against the scoring alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from ninb.eval.merge import _paired_table, _score_rows, _window_tables, aggregate_cell
from ninb.eval.reference import load_reference
from ninb.eval.tasks import ProtocolParams, method_windows
from ninb.models.hub import resolve_model_dir
from ninb.threads import blas_threads

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402

FULL = ["slerp", "condmdi", "tst", "dps", "none", "img", "img-geo", "img-slerp"]
SUBSET = ["latent-opt", "dno"]


def records(rng, idx, shift, frames=128, labels=20):
    n = len(idx)
    return {"windows": idx.astype(np.int64), "mask": np.zeros((n, frames), bool),
            "embedding": (rng.normal(size=(n, 256)) * 3.0 + shift).astype(np.float32),
            "content_logits": rng.normal(size=(n, labels)).astype(np.float32),
            "jerk": (0.02 + 0.01 * rng.random((n, frames - 3))).astype(np.float32), "valid": np.full(n, frames),
            "keyframe_error": rng.random(n) * 0.05, "mpjpe": rng.random(n) * 0.1,
            "skate_paper": rng.random(n) * 0.05, "skate_condmdi": rng.random(n) * 0.1}


def mm_records(rng, idx, samples):
    c = len(idx)
    return {"windows": idx.astype(np.int64), "embedding": rng.normal(size=(c * samples, 256)).astype(np.float32),
            "pair_dist": rng.random(c), "gt_dist": 1.0 + rng.random(c)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--windows", type=int, default=408)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    p = ProtocolParams(repeats=a.repeats)
    rng = np.random.default_rng(0)
    ref = load_reference(resolve_model_dir("bandai-small", "evaluator"))
    n, s = a.windows, "random5"
    labels = rng.integers(0, 20, n)
    loco = rng.random(n) < 0.3
    cats, mms = {}, {}
    cats[(s, "real", 0)], mms[(s, "real", 0)] = records(rng, np.arange(n), 0.0), None
    for m in FULL + SUBSET:
        idx = method_windows(m, n, p)
        reps = 1 if m == "dno" else a.repeats
        for cell in (m, f"{m}+refine"):
            for r in range(reps):
                cats[(s, cell, r)] = records(rng, idx, rng.normal() * 0.3)
                det = m in ("slerp", "dno")
                mms[(s, cell, r)] = None if det else mm_records(rng, idx[:p.mm_conditions], p.mm_samples)

    def scorer(reference):
        return lambda recs, mm, jerk, r: aggregate_cell([recs], mm, reference, labels, p, jerk, seed=p.seed + r,
                                                        locomotion=loco)

    score = scorer(ref)
    with blas_threads(1):
        t = time.perf_counter()
        uncached = _score_rows({k: (v, mms[k]) for k, v in cats.items()},
                               scorer(dataclasses.replace(ref, kid_sample=np.array(ref.kid_sample))))
        t0 = time.perf_counter()
        results = _score_rows({k: (v, mms[k]) for k, v in cats.items()}, score)
        t1 = time.perf_counter()
        tables = _window_tables(cats, mms, results, score)
        t2 = time.perf_counter()
        paired = {w: _paired_table(t, ref, labels, loco, p) for w, t in tables[s].items()}
        t3 = time.perf_counter()
    scores, pair = t1 - t0, t3 - t2
    same = all(uncached[s][c][k] == results[s][c][k] for c in results[s] for k in results[s][c])
    emit({"windows": n, "repeats": a.repeats, "rows": len(results[s]), "tables": len(tables[s]),
          "paired_columns": {w: sorted(v) for w, v in paired.items()}, "scores_uncached_s": round(t0 - t, 2),
          "same_scores": same, "scores_s": round(scores, 2),
          "subset_table_s": round(t2 - t1, 2), "paired_s": round(pair, 2),
          "ratio_to_uncached": round((scores + (t2 - t1) + pair) / (t0 - t), 2), "host": os.uname().nodename,
          "cpus": os.cpu_count(), "note": "contended hosts: compare the ratio, not the seconds"}, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
