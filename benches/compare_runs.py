"""One row of two standard-protocol runs on the same windows, masks and seeds (two models, or two
settings of one), compared column by column with window-paired intervals.

    PYTHONPATH=python .venv/bin/python benches/compare_runs.py A.json.d B.json.d --evaluator DIR \\
        --setting random5 [--method img] [--variant default] [--json OUT]

For each of FID, KID, keyframe error, MPJPE, foot skating, diversity, mean jerk over real's, peak jerk
and AUJ: row A's and row B's value on all windows, and B's ranking key minus A's (lower is better: the
value itself for FID, keys, ...; the distance to 1 for the jerk ratio; the distance to the ``real`` row
for diversity and peak jerk) with its 2.5-97.5 % range over paired random halves of the windows
(:func:`ninb.eval.paired.paired_interval`, the test behind the tables' bold). A range that excludes 0
says the change moved that column beyond the draw of windows. ``real`` comes from run A.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Dict

import numpy as np

COLUMNS = ("fid", "kid", "keyframe_error", "mpjpe", "skate_paper", "diversity", "jerk_ratio_real", "peak_jerk", "auj")


def records(run: str, setting: str, method: str, variant: str) -> Dict[str, np.ndarray]:
    """Repeat 0 of one row: every per-window field, sorted by window."""
    files = sorted(Path(run).glob(f"{setting}__{method}__{variant}__r0__w*.npz"))
    if not files:
        raise SystemExit(f"{run}: no {setting}__{method}__{variant}__r0__w*.npz records")
    parts = [dict(np.load(f)) for f in files]
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.argsort(cat["windows"], kind="stable")
    return {k: v[order] for k, v in cat.items()}


def compare(a: str, b: str, evaluator: str, setting: str, method: str, variant: str, draws: int = 200) -> dict:
    from ninb.eval.paired import RowRecords, paired_interval
    from ninb.eval.ranking import RULES
    from ninb.eval.reference import load_reference

    ref = load_reference(evaluator)
    ra, rb, real = (records(a, setting, method, variant), records(b, setting, method, variant),
                    records(a, setting, "real", "paper"))
    if not (np.array_equal(ra["windows"], rb["windows"]) and np.array_equal(ra["windows"], real["windows"])):
        raise SystemExit("the two runs (and run A's real row) did not score the same windows")
    no_labels = np.full(int(ra["windows"].max()) + 1, -1)
    rows = {k: RowRecords([r], [None], ref, no_labels, None, 300, 0) for k, r in (("a", ra), ("b", rb), ("real", real))}
    every = np.arange(len(ra["windows"]))
    out: dict = {"setting": setting, "method": method, "variant": variant, "windows": int(every.size), "draws": draws}
    for col in COLUMNS:
        name = "mean_jerk" if col == "jerk_ratio_real" else col
        va, vb, vr = (rows[k].value(name, every) for k in ("a", "b", "real"))
        if col == "jerk_ratio_real":
            va, vb, vr = va / vr, vb / vr, 1.0
        cell = {"a": va, "b": vb, "real": vr}
        pi = paired_interval(col, RULES[col], rows["a"], rows["b"], rows["real"], draws=draws)
        if pi is not None:
            cell.update({"b_minus_a_key": pi["diff"], "lo": pi["lo"], "hi": pi["hi"]})
        out[col] = cell
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="run A's records (OUT.json.d)")
    p.add_argument("b", help="run B's records")
    p.add_argument("--evaluator", required=True, help="the evaluator folder both runs were scored with")
    p.add_argument("--setting", default="random5")
    p.add_argument("--method", default="img")
    p.add_argument("--variant", default="default", choices=("paper", "refine", "default"))
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--json", default=None, help="also write the comparison to this file")
    a = p.parse_args(argv)
    doc = compare(a.a, a.b, a.evaluator, a.setting, a.method, a.variant, a.draws)
    text = json.dumps(doc, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
