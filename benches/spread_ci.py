"""The standard protocol's sample-spread ratio with a bootstrap interval over its conditions, and the
paired difference between two runs on the same conditions.

    PYTHONPATH=python .venv/bin/python benches/spread_ci.py RUN.json.d [OTHER.json.d] --setting S [--method img]

The ratio is ``mean(pair_dist) / mean(gt_dist)`` over the multimodality conditions, as ``ninb.eval.merge``
reports it (which now also gives the interval, ``spread_ratio_lo/hi``, for new runs); the interval resamples
those conditions (2,000 draws, 95 %). With a
second run (the same windows, masks and seeds), the interval of ``OTHER - RUN`` resamples the same
conditions in both, so it measures what the change did rather than which conditions were drawn.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ninb.eval.scores import percentile_interval, ratio_of_means_draws

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit, parse_run_pair, run_pair_parser  # noqa: E402


def load(run: str, setting: str, method: str) -> dict:
    files = sorted(Path(run).glob(f"{setting}__{method}__paper__r0__mm.npz"))
    if not files:
        raise SystemExit(f"{run}: no {setting}__{method}__paper__r0__mm.npz (run the standard protocol with --mm-conditions)")
    with np.load(files[0]) as d:
        return {"windows": d["windows"], "pair": d["pair_dist"].astype(np.float64), "gt": d["gt_dist"].astype(np.float64)}


def main() -> None:
    a = parse_run_pair(run_pair_parser(__doc__.splitlines()[0]))
    rows = [load(r, a.setting, a.method) for r in a.runs]
    c = len(rows[0]["pair"])
    if len(rows) == 2 and not np.array_equal(rows[0]["windows"], rows[1]["windows"]):
        raise SystemExit("the two runs did not use the same multimodality windows")
    out: dict = {"setting": a.setting, "method": a.method, "conditions": c, "draws": a.draws}
    boots = []
    for run, r in zip(a.runs, rows):
        full = float(r["pair"].mean() / max(r["gt"].mean(), 1e-12))
        b = ratio_of_means_draws(r["pair"], r["gt"], draws=a.draws, seed=a.seed)  # same seed: the same conditions
        boots.append(b)
        out[run] = {"spread_ratio": full, "ci95": list(percentile_interval(b))}
    if len(rows) == 2:
        d = boots[1] - boots[0]
        out["difference"] = {"value": out[a.runs[1]]["spread_ratio"] - out[a.runs[0]]["spread_ratio"],
                             "ci95": list(percentile_interval(d))}
    emit(out, a.json)


if __name__ == "__main__":
    main()
