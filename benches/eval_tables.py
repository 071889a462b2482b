"""EVAL.md's compact tables from a merged results file (``ninb eval merge``).

    python benches/eval_tables.py results.json [--settings random5 startend2] [--drop "img (default)" ...]

One table per setting and window set (the main set, then each seeded subset with every other row
scored on it: their ``paper`` rows), the columns of the paper's Tables 1-2 and the library's floors:
FID, KID (x1e-3, with its subset std where negative), top-1, diversity, multimodality, keyframe error
(cm), locomotion keyframe error (cm), calibrated foot skating (paper preset), peak jerk, AUJ,
jerk / real, spread with its interval (``ninb report`` gives every column). Marks are the report's (:func:`ninb.eval.ranking.marks`):
**bold** only where the paired interval excludes the runner-up.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Dict, List, Optional

COLUMNS = [("fid", "FID↓", "{:.1f}", 1), ("kid", "KID↓ (x1e-3)", "{:.1f}", 1), ("accuracy_top1", "top-1↑", "{:.3f}", 1),
           ("diversity", "diversity→", "{:.1f}", 1),
           ("multimodality", "MModality", "{:.2f}", 1), ("keyframe_error", "keys cm↓", "{:.2f}", 100),
           ("keyframe_error_locomotion", "loco keys cm↓", "{:.2f}", 100),
           ("skate_paper", "skating↓", "{:.4f}", 1),
           ("peak_jerk", "peak jerk→", "{:.4f}", 1), ("auj", "AUJ↓", "{:.3f}", 1),
           ("jerk_ratio_real", "jerk/real→1", "{:.2f}", 1), ("spread_ratio", "spread→1 [95 %]", "{:.2f}", 1)]


def _title(row: str) -> str:
    from ninb.eval.report import _title as report_title

    return report_title(row)


def _cell(rows: dict, m: str, col: str, fmt: str, scale: float) -> str:
    c = rows[m].get(col)
    if c is None:
        return "–"
    t = fmt.format(c["mean"] * scale)
    if col == "kid" and c["mean"] < 0 and "kid_std" in rows[m]:
        t += f" (sd {rows[m]['kid_std']['mean']:.1f})"
    if col == "spread_ratio" and "spread_ratio_lo" in rows[m]:
        t += f" [{rows[m]['spread_ratio_lo']['mean']:.2f}, {rows[m]['spread_ratio_hi']['mean']:.2f}]"
    return t


def table(rows: Dict[str, dict], paired: Optional[dict]) -> List[str]:
    from ninb.eval.ranking import RULES, marks

    order = ["real"] + [m for m in rows if m != "real"]
    order = [m for m in order if m in rows]
    cols = [c for c in COLUMNS if any(c[0] in rows[m] for m in order)]
    out = ["| row | " + " | ".join(c[1] for c in cols) + " |", "|---|" + "---:|" * len(cols)]
    mk = {}
    for col, *_ in cols:
        vals = {m: rows[m][col]["mean"] for m in order if m != "real" and col in rows[m]}
        real = rows.get("real", {}).get(col, {}).get("mean")
        mk[col] = marks(vals, RULES.get(col, "none"), real, None if paired is None else paired.get(col))
    for m in order:
        cells = []
        for col, _, fmt, scale in cols:
            t = _cell(rows, m, col, fmt, scale)
            k = mk[col].get(m)
            cells.append(f"**{t}**" if k == "bold" else f"_{t}_" if k == "italic" else t)
        out.append(f"| {'real (floor)' if m == 'real' else _title(m)} | " + " | ".join(cells) + " |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results")
    ap.add_argument("--settings", nargs="+", default=None)
    ap.add_argument("--drop", nargs="+", default=[], metavar="ROW",
                    help="rows to leave out (a results row name, e.g. 'img (default)'), measured in another run")
    a = ap.parse_args(argv)
    with open(a.results) as f:
        doc = json.load(f)
    for s in a.settings or list(doc["settings"]):
        rows = {m: r for m, r in doc["settings"][s].items() if m not in a.drop}
        win = (doc.get("windows") or {}).get(s)
        main_set = win["main"] if win else None
        sets = dict(win["rows"]) if win else {}
        paired = (doc.get("paired") or {}).get(s, {})
        print(f"\n### {s}: {win['sets'][main_set]['n'] if win else '?'} windows\n")
        print("\n".join(table({m: r for m, r in rows.items() if sets.get(m, main_set) == main_set},
                              paired.get(main_set))))
        for w, info in (win["sets"].items() if win else []):
            if w == main_set:
                continue
            sub = (doc.get("subsets") or {}).get(s, {}).get(w)
            own = [m for m, v in sets.items() if v == w]
            print(f"\n### {s}: the seeded subset of {info['n']} windows ({', '.join(own)} measured there only)\n")
            shown = sub if sub else {m: rows[m] for m in own}
            shown = {m: r for m, r in shown.items() if m in own or m == "real" or ("+" not in m and "(" not in m)}
            print("\n".join(table(shown, paired.get(w))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
