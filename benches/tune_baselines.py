"""Tune the baselines' options on the validation split, through the standard protocol.

    PYTHONPATH=python .venv/bin/python benches/tune_baselines.py --data cache/bandai-v2 [--model bandai-small]
        [--methods dps latent-opt dno] [--settings random5 startend2] [--windows 96] [--dno-windows 12]
        [--out runs/tune] [--json results/baselines-v2/tune_val.json]

Each method's option (:data:`GRID`) is set on the model's guidance, one value at a time, and the
method is scored by ``run_protocol`` on a seeded subset of the **validation** windows (``paper``
rows: the protocol's 100 steps, no refinement, one repeat, the same keys and seeds for every value),
beside the real windows of that subset as the floor. Per value: keyframe error (cm, with a 95 %
bootstrap interval over the windows), FID and KID; per setting the paired FID and KID differences
(:func:`ninb.eval.paired.paired_difference`, random halves of the same windows) of every value
against the grid's lowest-FID value.

The rule, fixed before the runs: per method, the value with the lowest keyframe error, averaged over
the settings, among the values whose FID is not worse than the grid's lowest-FID value beyond the
paired interval in any setting (its interval includes 0 or lies below it). The chosen values are
what ``model.json``'s ``guidance`` should hold; the script prints them and writes nothing outside
``--out`` and ``--json``. Runs resume (``--out`` keeps each run's records).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Dict, List

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

#: method -> (guidance field, values); the published or shipped value is among them
GRID: Dict[str, tuple] = {
    "dps": ("dps_scale", (0.1, 0.25, 0.5, 1.0, 2.0)),
    "latent-opt": ("lo_lr", (0.03, 0.1, 0.3)),
    "dno": ("dno_lr", (0.02, 0.05, 0.1)),
    "condmdi": ("recon_scale", (0.0, 0.1, 0.25, 0.5, 1.0)),
}


def _keys_cm(records: Path, setting: str, method: str):
    """(mean, lo, hi) keyframe error in cm of a row's windows, 95 % bootstrap over windows (as keys_ci.py)."""
    from keys_ci import load
    from ninb.eval.scores import percentile_interval, ratio_of_means_draws

    err = load(str(records), setting, method, "paper")["keys"]
    lo, hi = percentile_interval(ratio_of_means_draws(err, np.ones_like(err), draws=2000, seed=0))
    return float(err.mean()), lo, hi


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--methods", nargs="+", default=list(GRID), choices=list(GRID))
    ap.add_argument("--settings", nargs="+", default=["random5", "startend2"])
    ap.add_argument("--windows", type=int, default=96)
    ap.add_argument("--dno-windows", type=int, default=12, help="DNO's windows (its budget is ~40x IMG's per sample)")
    ap.add_argument("--out", default="runs/tune")
    ap.add_argument("--json", default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)

    import torch

    from ninb import InBetweener
    from ninb.eval.merge import merge_shards
    from ninb.eval.paired import paired_difference, row_embeddings
    from ninb.eval.protocol import run_protocol
    from ninb.eval.reference import load_reference
    from ninb.models.evaluator import Evaluator
    from ninb.models.hub import resolve_model_dir

    torch.set_num_threads(a.threads)
    pipe = InBetweener.from_pretrained(a.model, threads=a.threads)
    ev_dir = resolve_model_dir(a.model, "evaluator")
    evaluator = Evaluator.from_pretrained(ev_dir)
    ref = load_reference(ev_dir)
    base = pipe.guidance
    out_dir = Path(a.out)
    report: Dict[str, dict] = {"split": "val", "model": a.model, "settings": a.settings, "methods": {}}
    for method in a.methods:
        field, values = GRID[method]
        n = a.dno_windows if method == "dno" else a.windows
        runs = {}
        for v in values:
            pipe.guidance = dataclasses.replace(base, **{field: v})
            path = out_dir / f"{method}-{field}-{v:g}.json"
            run_protocol(pipe, evaluator, ev_dir, a.data, path, protocol="standard", split="val", settings=a.settings,
                         methods=["real", method], variants=("paper",), model_name=str(a.model),
                         params={"n_windows": n, "repeats": 1, "mm_conditions": 0, "subset_windows": n},
                         log=lambda m: print(m, file=sys.stderr, flush=True))
            runs[v] = (path, merge_shards([path], path.with_suffix(".results.json")))
        pipe.guidance = base
        rows: List[dict] = []
        for v, (path, doc) in runs.items():
            row = {field: v}
            for s in a.settings:
                cell = doc["settings"][s][method]
                k = _keys_cm(Path(f"{path}.d"), s, method)
                row[s] = {"keys_cm": k, "fid": cell["fid"]["mean"], "kid": cell["kid"]["mean"],
                          "real_fid": doc["settings"][s]["real"]["fid"]["mean"],
                          "real_kid": doc["settings"][s]["real"]["kid"]["mean"]}
            rows.append(row)
        for s in a.settings:  # paired FID / KID against the grid's lowest-FID value
            best = min(rows, key=lambda r: r[s]["fid"])
            _, eb = row_embeddings(Path(f"{runs[best[field]][0]}.d"), s, method)
            for r in rows:
                _, ea = row_embeddings(Path(f"{runs[r[field]][0]}.d"), s, method)
                d = paired_difference(eb, ea, ref)  # differences: this value minus the best
                r[s]["paired_vs_best_fid"] = {k: d[k] for k in ("fid_diff", "fid_diff_lo", "fid_diff_hi", "kid_diff", "kid_diff_lo", "kid_diff_hi")}
        eligible = [r for r in rows if all(r[s]["paired_vs_best_fid"]["fid_diff_lo"] <= 0 for s in a.settings)]
        chosen = min(eligible, key=lambda r: np.mean([r[s]["keys_cm"][0] for s in a.settings]))
        report["methods"][method] = {"field": field, "windows": n, "rows": rows, "chosen": chosen[field],
                                     "shipped": getattr(base, field)}
        print(f"\n{method}: {field} (validation, {n} windows, paper rows, 100 steps)")
        for r in rows:
            cells = "; ".join(f"{s} keys {r[s]['keys_cm'][0]:.2f} [{r[s]['keys_cm'][1]:.2f}, {r[s]['keys_cm'][2]:.2f}] cm, "
                              f"FID {r[s]['fid']:.1f} (real {r[s]['real_fid']:.1f}), KID {r[s]['kid']:.1f}, "
                              f"paired FID vs best {r[s]['paired_vs_best_fid']['fid_diff']:+.1f} "
                              f"[{r[s]['paired_vs_best_fid']['fid_diff_lo']:+.1f}, {r[s]['paired_vs_best_fid']['fid_diff_hi']:+.1f}]"
                              for s in a.settings)
            print(f"  {field}={r[field]:g}{' (chosen)' if r is chosen else ''}: {cells}")
    if a.json:
        os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
