"""The representation ablation's table: latents and methods on the same windows, keys and seeds.

    PYTHONPATH=python .venv/bin/python benches/eval_representations.py NAME=DIR:METHOD [NAME=DIR:METHOD ...] \\
        [--settings random5 startend8] [--baseline NAME] [--evaluator DIR] [--json OUT]

Each row is one method's ``paper`` records in a standard-protocol run folder (``DIR/<setting>.json.d``, as
``benches/eval_representations.sh`` writes them), every run made with the same ``--windows``, ``--repeats``,
``--steps`` and ``--seed``, so on the same windows and keyframes. Per setting and row, on the windows every
row finished (repeat 0):

- FID and KID against the evaluator's training-split reference, and beside them the real windows' own (the
  floor at this window count);
- keyframe error (cm) with its 95 % bootstrap interval over windows;
- mean jerk over the real windows';
- the sample spread on the multimodality conditions over the real pairs' (when the run measured them);

and for every row but ``--baseline`` (default: the first) its paired difference from the baseline: keys with
the window-paired bootstrap interval, FID and KID with their range over random halves
(:func:`ninb.eval.paired.paired_difference`). A range that excludes 0 says the rows differ beyond the draw
of windows.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from ninb.eval.paired import paired_difference
from ninb.eval.reference import load_reference
from ninb.eval.scores import percentile_interval, ratio_of_means_draws

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402
from eval_fast import _load, _mean_jerk, _mm, _subset  # noqa: E402


def _row(spec: str):
    name, sep, rest = spec.partition("=")
    folder, sep2, method = rest.rpartition(":")
    if not sep or not sep2 or not name or not folder or not method:
        raise SystemExit(f"row {spec!r}: expected NAME=DIR:METHOD")
    return name, Path(folder), method


def table(rows, setting: str, ref, baseline: str, draws: int = 2000, halves: int = 200, seed: int = 0) -> dict:
    recs = {}
    for name, folder, method in rows:
        r = _load(folder / f"{setting}.json.d", setting, method)
        if r is None:
            raise SystemExit(f"{folder}/{setting}.json.d: no {setting}__{method}__paper records")
        recs[name] = r
    real = _load(rows[0][1] / f"{setting}.json.d", setting, "real")
    common = real["windows"] if real is not None else None
    for r in recs.values():
        common = r["windows"] if common is None else np.intersect1d(common, r["windows"])
    recs = {k: _subset(v, common) for k, v in recs.items()}
    out: dict = {"windows": int(common.size), "rows": {}}
    base = recs[baseline]
    kb = base["keyframe_error"].astype(np.float64) * 100
    db = ratio_of_means_draws(kb, np.ones_like(kb), draws=draws, seed=seed)
    rj = None
    if real is not None:
        r = _subset(real, common)
        floor = paired_difference(r["embedding"].astype(np.float64), base["embedding"].astype(np.float64), ref, 10, seed)
        out["real_floor"] = {"fid": floor["fid_a"], "kid": floor["kid_a"]}
        rj = _mean_jerk(r)
    for (name, folder, method) in rows:
        a = recs[name]
        k = a["keyframe_error"].astype(np.float64) * 100
        dk = ratio_of_means_draws(k, np.ones_like(k), draws=draws, seed=seed)
        pd = paired_difference(base["embedding"].astype(np.float64), a["embedding"].astype(np.float64), ref, halves, seed)
        cell = {"method": method, "run": str(folder), "fid": pd["fid_b"], "kid": pd["kid_b"],
                "keys_cm": float(k.mean()), "keys_ci95": list(percentile_interval(dk))}
        if rj is not None:
            cell["jerk_over_real"] = _mean_jerk(a) / rj
        mm = _mm(folder / f"{setting}.json.d", setting, method)
        if mm is not None:
            s = ratio_of_means_draws(mm["pair_dist"], mm["gt_dist"], draws=draws, seed=seed)
            cell["spread"] = float(mm["pair_dist"].mean() / mm["gt_dist"].mean())
            cell["spread_ci95"] = list(percentile_interval(s))
        if name != baseline:
            cell["vs_baseline"] = {"keys_cm": float((k - kb).mean()), "keys_ci95": list(percentile_interval(dk - db)),
                                   "fid": pd["fid_diff"], "fid_half_range": [pd["fid_diff_lo"], pd["fid_diff_hi"]],
                                   "kid": pd["kid_diff"], "kid_half_range": [pd["kid_diff_lo"], pd["kid_diff_hi"]]}
        out["rows"][name] = cell
    return out


def markdown(result: dict) -> str:
    lines = []
    for setting, t in result["settings"].items():
        f = t.get("real_floor", {})
        lines += [f"{setting}, {t['windows']} windows (real-vs-real floor: FID {f.get('fid', float('nan')):.1f}, "
                  f"KID {f.get('kid', float('nan')):.1f})", "",
                  "| row | FID | KID | keys cm [95 %] | jerk/real | spread [95 %] | vs baseline: keys, FID |",
                  "|---|---|---|---|---|---|---|"]
        for name, c in t["rows"].items():
            sp = f"{c['spread']:.2f} [{c['spread_ci95'][0]:.2f}, {c['spread_ci95'][1]:.2f}]" if "spread" in c else "–"
            vs = c.get("vs_baseline")
            d = (f"{vs['keys_cm']:+.2f} [{vs['keys_ci95'][0]:+.2f}, {vs['keys_ci95'][1]:+.2f}], "
                 f"{vs['fid']:+.1f} [{vs['fid_half_range'][0]:+.1f}, {vs['fid_half_range'][1]:+.1f}]") if vs else "(baseline)"
            lines.append(f"| {name} | {c['fid']:.1f} | {c['kid']:.1f} | {c['keys_cm']:.2f} [{c['keys_ci95'][0]:.2f}, "
                         f"{c['keys_ci95'][1]:.2f}] | {c.get('jerk_over_real', float('nan')):.2f} | {sp} | {d} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rows", nargs="+", help="NAME=DIR:METHOD, the first the baseline unless --baseline")
    ap.add_argument("--settings", nargs="+", default=["random5", "startend8"])
    ap.add_argument("--baseline", default=None)
    ap.add_argument("--evaluator", default=str(Path(__file__).resolve().parents[1] / "python/ninb/weights/bandai-small/evaluator"))
    ap.add_argument("--halves", type=int, default=200, help="random halves of the FID/KID intervals")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", action="store_true", help="print the tables as markdown after the JSON")
    a = ap.parse_args()
    rows = [_row(s) for s in a.rows]
    baseline = a.baseline or rows[0][0]
    if baseline not in [r[0] for r in rows]:
        raise SystemExit(f"--baseline {baseline}: not a row name")
    ref = load_reference(a.evaluator)
    out = {"baseline": baseline, "settings": {s: table(rows, s, ref, baseline, halves=a.halves) for s in a.settings}}
    emit(out, a.json)
    if a.markdown:
        print(markdown(out))


if __name__ == "__main__":
    main()
