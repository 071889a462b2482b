"""Markdown tables of a results.json, laid out like the paper's Tables 1-2.

One section per setting: rows are methods (``real`` first, as the reference row), columns are the
metrics, cells are ``mean ± ci95`` over the repeats. Rows are ranked only against rows measured on
the same windows: the main table holds the rows on the setting's full window set; rows measured on
a seeded subset (DNO and latent-opt in the standard protocol) get a table of their own, beside every
other row scored on the same subset and the real windows of that subset as its floor
(:mod:`ninb.eval.merge` computes it). The ranking rules and marks are :mod:`ninb.eval.ranking`'s:
**bold** only where the paired interval of the difference to the runner-up excludes 0.
"""

from __future__ import annotations

import json
import os
from typing import Dict, List, Optional, Tuple

from ..errors import NinbError
from .ranking import RULES, decided, marks
from .settings import METHODS, SETTINGS
from .tasks import DEFAULT_SUFFIX, SUBSET_METHODS

__all__ = ["render_report", "load_results", "METRIC_TITLES", "RULES"]

METRIC_TITLES: Dict[str, str] = {
    "fid": "FID↓", "accuracy_top1": "Top-1↑", "accuracy_top3": "Top-3↑", "diversity": "Diversity→",
    "multimodality": "MModality→", "keyframe_error": "Keyframe err (m)↓", "foot_skating_paper": "Skate (paper)↓",
    "foot_skating_condmdi": "Skate (CondMDI)↓", "peak_jerk": "Peak jerk→", "auj": "AUJ↓", "mpjpe": "MPJPE (m)↓",
    "kid": "KID↓", "kid_std": "KID std", "skate_paper": "Skate cal. (paper)↓", "skate_condmdi": "Skate cal. (CondMDI)↓",
    "mean_jerk": "Mean jerk→", "jerk_ratio_real": "Jerk/real→1", "spread_ratio": "Spread→1 [95 % CI]",
    "keyframe_error_locomotion": "Key err loco (m)↓",
}
COLUMNS: List[str] = ["fid", "kid", "kid_std", "accuracy_top1", "accuracy_top3", "diversity", "multimodality", "keyframe_error",
                      "keyframe_error_locomotion", "foot_skating_paper", "foot_skating_condmdi", "skate_paper", "skate_condmdi", "peak_jerk", "auj",
                      "mean_jerk", "jerk_ratio_real", "spread_ratio", "mpjpe"]
#: values shown inside another column's cell, never as columns of their own
PART_OF = {"spread_ratio_lo": "spread_ratio", "spread_ratio_hi": "spread_ratio"}
METHOD_TITLES = {"real": "Real", "slerp": "SLERP", "latent-opt": "Latent-opt (NeMF)", "dno": "DNO", "dps": "DPS",
                 "none": "Ours w/o IMG", "img": "Ours (IMG)", "img-geo": "Ours (IMG-geo)", "img-slerp": "Ours (IMG-slerp)",
                 "condmdi": "CondMDI-style", "tst": "TST-style"}
RULE_TEXT = ("Ranked among the non-Real rows of one table (the same windows): lowest for FID, KID (a negative KID "
             "counts as 0, the unbiased estimate's noise around 0, and its cell shows the std over reference subsets), "
             "keyframe error, foot skating, AUJ and MPJPE; highest for Top-1/Top-3 content accuracy; closest to Real for "
             "Diversity, MModality, Peak jerk and Mean jerk (→: an extreme value is not better), closest to 1 for "
             "Jerk/real and Spread (→1); a → column without a Real value (MModality: a real window has one motion per "
             "condition) is not ranked. **Bold**: the best row, where the paired 95 % interval of the runner-up's "
             "difference to it (random halves of the windows, or of the conditions for Spread, the same for both rows) "
             "excludes 0; _italic_: the runner-up of a bold row, and the two leaders where that interval includes 0 "
             "or none was computed. Cells: mean ± 1.96·std/√R over R repeats.")
NO_PAIRED_TEXT = ("This results file holds no paired intervals (`ninb eval merge` writes them): no row is bold; "
                  "_italic_ marks the two leaders of each ranked column.")


def load_results(path: os.PathLike) -> dict:
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise NinbError(f"{path}: no such results file") from None
    except json.JSONDecodeError as e:
        raise NinbError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("settings"), dict):
        raise NinbError(f"{path}: not a ninb results file (no 'settings')")
    return doc


def resume_results(out_path: os.PathLike, expect: Dict[str, object], mismatch: str) -> Optional[dict]:
    """The results file a protocol run resumes, or None when there is none yet. ``expect`` maps
    ``config`` keys to the values this run has; a file written by another run raises
    :class:`NinbError` saying ``mismatch``, so partial results are never mixed."""
    path = os.fspath(out_path)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            doc = json.load(f)
    except json.JSONDecodeError as e:
        raise NinbError(f"--out: {path} is not valid JSON ({e}); delete it or pass --no-resume") from None
    config = doc.get("config", {}) if isinstance(doc, dict) else {}
    if any(config.get(k) != v for k, v in expect.items()):
        raise NinbError(f"--out: {path} holds {mismatch}; choose another --out or pass --no-resume to overwrite it")
    return doc


def _fmt(cell: dict, digits: int = 3) -> str:
    m, c = cell["mean"], cell.get("ci95", 0.0)
    return f"{m:.{digits}f} ± {c:.{digits}f}"


def _cell_text(row: dict, col: str, digits: int) -> str:
    """A cell with what belongs to it: a negative KID's subset std, the spread ratio's interval."""
    t = _fmt(row[col], digits)
    if col == "kid" and row[col]["mean"] < 0 and "kid_std" in row:
        t += f" (sd {row['kid_std']['mean']:.{digits}f})"
    if col == "spread_ratio" and "spread_ratio_lo" in row and "spread_ratio_hi" in row:
        t += f" [{row['spread_ratio_lo']['mean']:.2f}, {row['spread_ratio_hi']['mean']:.2f}]"
    return t


def _title(m: str) -> str:
    if m.endswith(DEFAULT_SUFFIX):
        base = m[: -len(DEFAULT_SUFFIX)]
        return f"{METHOD_TITLES.get(base, base)}, the model's defaults"
    base, plus, rest = m.partition("+")
    return METHOD_TITLES.get(m) or (f"{METHOD_TITLES.get(base, base)} +{rest}" if plus else m)


def _row_sets(doc: dict, s: str, rows: Dict[str, dict]) -> Tuple[str, Dict[str, str], Dict[str, int]]:
    """(the main window set, row -> window set, window set -> window count) of a setting: as the
    results record them, else as the run's parameters give them (a seeded subset for DNO and latent-opt)."""
    rec = (doc.get("windows") or {}).get(s)
    if rec:
        return rec["main"], dict(rec["rows"]), {w: v["n"] for w, v in rec["sets"].items()}
    cfg = doc.get("config", {})
    n = cfg.get("windows")
    sub = (cfg.get("params") or {}).get("subset_windows")
    small = n is not None and sub is not None and sub < n
    sets = {m: ("subset" if small and m.partition("+")[0] in SUBSET_METHODS else "all") for m in rows}
    return "all", sets, {"all": n, "subset": sub}


def _table(rows: Dict[str, dict], reps: Optional[dict], paired: Optional[Dict[str, dict]], digits: int) -> List[str]:
    """One Markdown table of rows on the same windows, its marks and the paired intervals under it."""
    methods = [m for m in METHODS if m in rows] + [m for m in rows if m not in METHODS]
    methods = [m for m in methods if m == "real"] + [m for m in methods if m != "real"]
    cols = [c for c in COLUMNS if any(c in rows[m] for m in methods)]
    for m in methods:
        cols += [c for c in rows[m] if c not in cols and c not in PART_OF]
    lines = ["| Method | " + ("R | " if reps else "") + " | ".join(METRIC_TITLES.get(c, c) for c in cols) + " |",
             "|---|" + ("---:|" if reps else "") + "---:|" * len(cols)]
    mark: Dict[str, Dict[str, str]] = {}
    for c in cols:
        vals = {m: rows[m][c]["mean"] for m in methods if m != "real" and c in rows[m]}
        real = rows.get("real", {}).get(c, {}).get("mean")
        mark[c] = marks(vals, RULES.get(c, "none"), real, None if paired is None else paired.get(c))
    for m in methods:
        cells = []
        for c in cols:
            if c not in rows[m]:
                cells.append("-")
                continue
            t, k = _cell_text(rows[m], c, digits), mark[c].get(m)
            cells.append(f"**{t}**" if k == "bold" else f"_{t}_" if k == "italic" else t)
        lines.append(f"| {_title(m)} | " + (f"{reps.get(m, '-')} | " if reps else "") + " | ".join(cells) + " |")
    if paired:
        shown = [(c, paired[c]) for c in cols if c in paired]
        if shown:
            n = shown[0][1].get("windows")
            lines += ["", f"Paired 95 % intervals of the runner-up's ranking key minus the best's ({shown[0][1].get('draws')} "
                          f"random halves of the {n} windows): " + "; ".join(
                              f"{METRIC_TITLES.get(c, c)} {_title(v['best'])} over {_title(v['runner_up'])} "
                              f"{v['diff']:.{digits}g} [{v['lo']:.{digits}g}, {v['hi']:.{digits}g}]"
                              f"{'' if decided(v) else ' (not separated)'}" for c, v in shown) + "."]
    return lines


def _cfg_text(params: dict, config: dict) -> str:
    """The protocol's one scale, or each method's (``cfg_by_method``) when it left them to the model."""
    if params.get("cfg") is not None:
        return f"{params['cfg']:g}"
    by = config.get("cfg_by_method") or {}
    return "the model's per method (" + ", ".join(f"{m} {v:g}" for m, v in by.items()) + ")" if by else "the model's"


def render_report(doc: dict, digits: int = 3) -> str:
    """The Markdown report of a results document."""
    cfg = doc.get("config", {})
    lines: List[str] = ["# Evaluation results", ""]
    p = cfg.get("params", {})
    if cfg.get("protocol") == "quick":
        lines += ["**Smoke test only: the `quick` protocol's FID and multimodality are not comparable "
                  f"({cfg.get('windows')} windows against a 256-D Gaussian; {p.get('mm_conditions')} conditions x "
                  f"{p.get('mm_samples')} samples). Use `--protocol standard`.**", ""]
    if cfg:
        lines.append(f"Model `{cfg.get('model') or '?'}`, evaluator `{cfg.get('evaluator') or '?'}`. "
                     f"Protocol `{cfg.get('protocol')}` on split `{cfg.get('split')}` of `{cfg.get('data')}`: {cfg.get('windows')} "
                     f"windows, {p.get('repeats')} repeats, {p.get('steps')} DDIM steps, cfg {_cfg_text(p, cfg)}, "
                     f"{p.get('precision')}; keyframes posed as a user poses them (world space through "
                     f"`inbetween_batch`); FID/KID against the training split; multimodality and spread on "
                     f"{p.get('mm_conditions')} conditions x {p.get('mm_samples')} samples; rows `+refine` are the "
                     f"same samples after {p.get('refine_steps')} keyframe-refinement steps (`InBetweener.refine_batch`, "
                     f"a post-process: VAE encode, refine the latent, decode); rows \"the model's defaults\" are the "
                     f"method as a user calls it (the model card's sampler, scale and guidance, the same keys and "
                     f"seeds). {cfg.get('subset_windows_note', '')}; "
                     f"DNO on {p.get('dno_repeats', p.get('repeats'))} repeat(s), multimodality on "
                     f"{p.get('dno_mm_conditions', p.get('mm_conditions'))} conditions.")
        if cfg.get("missing_tasks"):
            lines.append(f"\n**Partial**: {len(cfg['missing_tasks'])} tasks missing; their cells are absent.")
        lines.append("")
    order = [s for s in SETTINGS if s in doc["settings"]] + [s for s in doc["settings"] if s not in SETTINGS]
    has_paired = "paired" in doc
    for s in order:
        rows = doc["settings"][s]
        title = SETTINGS[s].title if s in SETTINGS else s
        reps = doc.get("repeats", {}).get(s)  # the standard protocol's repeats per row (R of the ± column)
        paired = (doc.get("paired") or {}).get(s, {})
        main, sets, sizes = _row_sets(doc, s, rows)
        lines += [f"## {title} (`{s}`)", ""]
        others = [w for w in dict.fromkeys(sets.values()) if w != main]
        if others:
            lines += [f"Every row below on the same {sizes.get(main)} windows.", ""]
        lines += _table({m: r for m, r in rows.items() if sets.get(m, main) == main}, reps,
                        paired.get(main) if has_paired else None, digits)
        for w in others:
            own = [m for m, v in sets.items() if v == w]
            sub = (doc.get("subsets") or {}).get(s, {}).get(w)
            lines += ["", f"### {title} on a seeded subset of {sizes.get(w)} windows", ""]
            if sub:
                lines += [f"{', '.join(_title(m) for m in own)}: measured on these {sizes.get(w)} windows only, so "
                          "ranked here and not in the table above. Every other row is scored here on the same windows "
                          "(its multimodality and spread conditions are other windows: left out), with Real on these "
                          "windows as the floor.", ""]
                lines += _table(sub, reps, paired.get(w) if has_paired else None, digits)
            else:
                lines += [f"{', '.join(_title(m) for m in own)}: measured on these {sizes.get(w)} windows only, so not "
                          "ranked against the table above; this results file holds no other row, and no Real floor, "
                          "on these windows. They are ranked among themselves only.", ""]
                lines += _table({m: rows[m] for m in own}, reps, paired.get(w) if has_paired else None, digits)
        lines += ["", RULE_TEXT + ("" if has_paired else " " + NO_PAIRED_TEXT), ""]
    t = cfg.get("last_run_seconds")
    if t is not None:
        lines.append(f"Last run: {t / 60:.1f} min.")
    return "\n".join(lines).rstrip() + "\n"
