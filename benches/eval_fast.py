"""The default (few-step) sampler against ``steps=100`` IMG through the standard protocol, paired.

    PYTHONPATH=python .venv/bin/python benches/eval_fast.py REF_DIR FAST_DIR [--settings random5 startend2 late5]
        [--evaluator python/ninb/weights/bandai-small/evaluator] [--json out.json]

``REF_DIR`` and ``FAST_DIR`` hold one standard-protocol run per setting, ``<setting>.json.d`` (the
per-window records of ``ninb eval --protocol standard --out DIR/<setting>.json``), made with the same
``--windows``, ``--repeats`` and ``--seed`` and so on the same windows, keys and sampling seeds: REF at
``--steps 100``, FAST at the model's default sampler's steps (``benches/eval_fast.sh`` runs both).
Per setting, on the windows both runs finished (repeat 0, ``paper`` rows):

- keyframe error (cm) of each and the window-paired difference FAST - REF with its 95 % bootstrap
  interval (2,000 draws);
- FID and KID of each and the paired difference's interval over 200 random halves
  (:func:`ninb.eval.paired.paired_difference`; a half's range is about 1.4x the full set's), beside the
  real windows' own FID and KID (the ``real`` row of REF: the floor at this window count);
- mean jerk of each as a ratio to the real windows';
- the sample-spread ratio of each on the multimodality conditions (when both ran them) and the
  paired ratio FAST / REF with its bootstrap interval over the conditions.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from ninb.eval.paired import paired_difference
from ninb.eval.reference import load_reference
from ninb.eval.scores import percentile_interval, ratio_of_means_draws

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402

_W_FIELDS = ("windows", "keyframe_error", "jerk", "valid", "embedding")


def _load(records: Path, setting: str, method: str) -> Optional[Dict[str, np.ndarray]]:
    """The repeat-0 window records of one row, sorted by window (None when there are none)."""
    files = sorted(records.glob(f"{setting}__{method}__paper__r0__w*.npz"))
    if not files:
        return None
    parts: Dict[str, List[np.ndarray]] = {k: [] for k in _W_FIELDS}
    for f in files:
        with np.load(f) as d:
            for k in _W_FIELDS:
                parts[k].append(d[k])
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    order = np.argsort(cat["windows"], kind="stable")
    return {k: v[order] for k, v in cat.items()}


def _mm(records: Path, setting: str, method: str) -> Optional[Dict[str, np.ndarray]]:
    f = records / f"{setting}__{method}__paper__r0__mm.npz"
    if not f.exists():
        return None
    with np.load(f) as d:
        return {k: d[k] for k in ("windows", "pair_dist", "gt_dist")}


def _subset(rec: Dict[str, np.ndarray], windows: np.ndarray) -> Dict[str, np.ndarray]:
    keep = np.isin(rec["windows"], windows)
    return {k: v[keep] for k, v in rec.items()}


def _mean_jerk(rec: Dict[str, np.ndarray]) -> float:
    m = np.arange(rec["jerk"].shape[1])[None, :] + 3 < rec["valid"][:, None]
    return float(rec["jerk"][m].mean())


def compare_setting(ref_dir: Path, fast_dir: Path, setting: str, ref, method: str = "img",
                    draws: int = 2000, halves: int = 200, seed: int = 0) -> Optional[dict]:
    """The paired comparison of one setting (see the module docstring); None if either run lacks it."""
    a, b = _load(ref_dir, setting, method), _load(fast_dir, setting, method)
    if a is None or b is None:
        return None
    common = np.intersect1d(a["windows"], b["windows"])
    if common.size < 8:
        return None
    a, b = _subset(a, common), _subset(b, common)
    out: dict = {"windows": int(common.size)}
    ka, kb = a["keyframe_error"].astype(np.float64) * 100, b["keyframe_error"].astype(np.float64) * 100
    da = ratio_of_means_draws(ka, np.ones_like(ka), draws=draws, seed=seed)
    db = ratio_of_means_draws(kb, np.ones_like(kb), draws=draws, seed=seed)
    out["keys_cm"] = {"ref": float(ka.mean()), "fast": float(kb.mean()), "diff": float((kb - ka).mean()),
                      "diff_ci95": list(percentile_interval(db - da))}
    pd = paired_difference(a["embedding"].astype(np.float64), b["embedding"].astype(np.float64), ref, halves, seed)
    out["fid"] = {"ref": pd["fid_a"], "fast": pd["fid_b"], "diff": pd["fid_diff"],
                  "diff_half_range": [pd["fid_diff_lo"], pd["fid_diff_hi"]]}
    out["kid"] = {"ref": pd["kid_a"], "fast": pd["kid_b"], "diff": pd["kid_diff"],
                  "diff_half_range": [pd["kid_diff_lo"], pd["kid_diff_hi"]]}
    real = _load(ref_dir, setting, "real")
    jerk = {"ref": _mean_jerk(a), "fast": _mean_jerk(b)}
    if real is not None and np.isin(common, real["windows"]).all():
        r = _subset(real, common)
        floor = paired_difference(r["embedding"].astype(np.float64), a["embedding"].astype(np.float64), ref, 10, seed)
        out["real_floor"] = {"fid": floor["fid_a"], "kid": floor["kid_a"]}
        rj = _mean_jerk(r)
        jerk.update(real=rj, ref_ratio=jerk["ref"] / rj, fast_ratio=jerk["fast"] / rj)
    out["jerk"] = jerk
    ma, mb = _mm(ref_dir, setting, method), _mm(fast_dir, setting, method)
    if ma is not None and mb is not None and np.array_equal(ma["windows"], mb["windows"]):
        sa = ratio_of_means_draws(ma["pair_dist"], ma["gt_dist"], draws=draws, seed=seed)
        sb = ratio_of_means_draws(mb["pair_dist"], mb["gt_dist"], draws=draws, seed=seed)
        ra = float(ma["pair_dist"].mean() / ma["gt_dist"].mean())
        rb = float(mb["pair_dist"].mean() / mb["gt_dist"].mean())
        out["spread"] = {"conditions": int(ma["windows"].size), "ref": ra, "fast": rb, "fast_over_ref": rb / ra,
                         "fast_over_ref_ci95": list(percentile_interval(sb / sa))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ref", help="folder of the steps=100 runs (<setting>.json.d)")
    ap.add_argument("fast", help="folder of the default sampler's runs")
    ap.add_argument("--settings", nargs="+", default=["random5", "startend2", "late5"])
    ap.add_argument("--method", default="img")
    ap.add_argument("--evaluator", default=str(Path(__file__).resolve().parents[1] / "python/ninb/weights/bandai-small/evaluator"))
    ap.add_argument("--halves", type=int, default=200, help="random halves of the FID/KID intervals")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    ref = load_reference(a.evaluator)
    out = {"ref": a.ref, "fast": a.fast, "method": a.method, "settings": {}}
    for s in a.settings:
        r = compare_setting(Path(a.ref) / f"{s}.json.d", Path(a.fast) / f"{s}.json.d", s, ref, a.method, halves=a.halves)
        if r is not None:
            out["settings"][s] = r
    emit(out, a.json)


if __name__ == "__main__":
    main()
