"""The standard protocol's mean keyframe error with a bootstrap interval over its windows, and the
window-paired difference between two runs on the same windows.

    PYTHONPATH=python .venv/bin/python benches/keys_ci.py RUN.json.d [OTHER.json.d] --setting S \\
        [--method img] [--method-b img] [--variant paper] [--variant-b refine]

A model's keyframe error moves with its sampling noise as much as with its weights: the same weights
on another CPU (other rounding, so other samples after 100 chaotic steps) moved the validation mean
by up to 0.14 cm (EVAL.md, "Known limits"). The interval resamples the windows (2,000 draws,
95 %); with a second run (the same windows, masks and seeds) the difference's interval resamples the
same windows in both, so it says whether a change moved the keys beyond that noise.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ninb.eval.scores import percentile_interval, ratio_of_means_draws

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit, parse_run_pair, run_pair_parser  # noqa: E402


def load(run: str, setting: str, method: str, variant: str) -> dict:
    """Per-window keyframe error (cm) of one row (repeat 0), ordered by window."""
    files = sorted(Path(run).glob(f"{setting}__{method}__{variant}__r0__w*.npz"))
    if not files:
        raise SystemExit(f"{run}: no {setting}__{method}__{variant}__r0__w*.npz records")
    w, k = [], []
    for f in files:
        with np.load(f) as d:
            w.append(d["windows"])
            k.append(d["keyframe_error"].astype(np.float64) * 100.0)
    windows, keys = np.concatenate(w), np.concatenate(k)
    order = np.argsort(windows, kind="stable")
    return {"windows": windows[order], "keys": keys[order]}


def main() -> None:
    ap = run_pair_parser(__doc__.splitlines()[0])
    ap.add_argument("--method-b", default=None, help="the second run's method (default: --method)")
    ap.add_argument("--variant", default="paper", choices=("paper", "refine", "default"))
    ap.add_argument("--variant-b", default=None, choices=("paper", "refine", "default"), help="the second run's (default: --variant)")
    a = parse_run_pair(ap)
    specs = [(a.method, a.variant), (a.method_b or a.method, a.variant_b or a.variant)]
    rows = [load(r, a.setting, *spec) for r, spec in zip(a.runs, specs)]
    if len(rows) == 2 and not np.array_equal(rows[0]["windows"], rows[1]["windows"]):
        raise SystemExit("the two runs did not score the same windows")
    out: dict = {"setting": a.setting, "windows": int(rows[0]["windows"].size), "draws": a.draws}
    boots = []
    for run, r, (method, variant) in zip(a.runs, rows, specs):
        # a mean is a ratio of means over a denominator of ones; same seed: the same windows in both runs
        b = ratio_of_means_draws(r["keys"], np.ones_like(r["keys"]), draws=a.draws, seed=a.seed)
        boots.append(b)
        out[f"{run} {method} {variant}"] = {"keys_cm": float(r["keys"].mean()), "ci95": list(percentile_interval(b))}
    if len(rows) == 2:
        d = rows[1]["keys"] - rows[0]["keys"]
        out["difference"] = {"value_cm": float(d.mean()), "ci95": list(percentile_interval(boots[1] - boots[0]))}
    emit(out, a.json)


if __name__ == "__main__":
    main()
