"""Keyframe error of a standard-protocol run split by the source dataset of each window.

    PYTHONPATH=python .venv/bin/python benches/eval_by_dataset.py RUN.json.d --data cache/bandai-v2 \\
        --split test --setting random5 --method img [--method none] [--variant refine]

``RUN.json.d``: the per-window record folder of ``ninb eval --protocol standard ... --out RUN.json``
(the ``paper`` rows of repeat 0, or with ``--variant refine`` their refined siblings). Each window's clip comes from the prepared data's manifest, so
the dataset-1 takes inside the union's test split (seen contents, new takes) are scored from the same samples as the whole table, per content too.
"""

from __future__ import annotations

import argparse
import glob
import json

import numpy as np


def main(argv=None) -> int:
    from ninb.data.windows import WindowDataset

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("records")
    p.add_argument("--data", default="cache/bandai-v2")
    p.add_argument("--split", default="test")
    p.add_argument("--setting", default="random5")
    p.add_argument("--method", action="append", default=None)
    p.add_argument("--variant", default="paper", choices=("paper", "refine"))
    a = p.parse_args(argv)
    ds = WindowDataset(a.data, a.split)
    clips = ds.manifest["clips"]
    cid = np.asarray(ds.clip)
    dataset = np.array([clips[i]["name"].split("_", 1)[0] for i in cid])
    content = np.array([clips[i]["content"] for i in cid])
    out = {}
    for method in a.method or ["img"]:
        files = sorted(glob.glob(f"{a.records}/{a.setting}__{method}__{a.variant}__r0__w*.npz"))
        if not files:
            raise SystemExit(f"{a.records}: no {a.setting}/{method}/{a.variant} records")
        w = np.concatenate([np.load(f)["windows"] for f in files])
        k = np.concatenate([np.load(f)["keyframe_error"] for f in files]) * 100
        row = {"all": {"windows": int(len(w)), "key_cm": float(k.mean())}}
        for d in sorted(set(dataset[w])):
            m = dataset[w] == d
            row[d] = {"windows": int(m.sum()), "key_cm": float(k[m].mean()), "median_cm": float(np.median(k[m])),
                      "max_cm": float(k[m].max()),
                      "by_content": {c: round(float(k[m & (content[w] == c)].mean()), 2)
                                     for c in sorted(set(content[w][m]))}}
        out[method] = row
        print(f"{a.setting} {method} {a.variant}: " + "; ".join(f"{d} {r['windows']} windows {r['key_cm']:.2f} cm"
                                                    for d, r in row.items()))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
