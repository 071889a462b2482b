"""Markdown tables of a results.json, laid out like the paper's Tables 1-2.

One table per setting: rows are methods (``real`` first, as the reference row), columns are the
metrics, cells are ``mean ± ci95``. Among the non-``real`` rows the best value of a column is
**bold** and the second best _italic_. "Best" is:

* lowest for FID, keyframe error, both foot-skating ratios, AUJ and MPJPE;
* highest for content accuracy (top-1, top-3) and multimodality;
* closest to the ``real`` row for Diversity and Peak Jerk (the paper's "→": an over-smooth
  interpolation has a low jerk and is not better for it); without a ``real`` row, highest
  diversity and lowest peak jerk.
"""

from __future__ import annotations

import json
import math
import os
from typing import Dict, List, Optional

from ..errors import NinbError
from .settings import METHODS, SETTINGS

__all__ = ["render_report", "load_results", "METRIC_TITLES", "RULES"]

METRIC_TITLES: Dict[str, str] = {
    "fid": "FID↓", "accuracy_top1": "Top-1↑", "accuracy_top3": "Top-3↑", "diversity": "Diversity→",
    "multimodality": "MModality↑", "keyframe_error": "Keyframe err (m)↓", "foot_skating_paper": "Skate (paper)↓",
    "foot_skating_condmdi": "Skate (CondMDI)↓", "peak_jerk": "Peak jerk→", "auj": "AUJ↓", "mpjpe": "MPJPE (m)↓",
    "kid": "KID↓", "kid_std": "KID std", "skate_paper": "Skate cal. (paper)↓", "skate_condmdi": "Skate cal. (CondMDI)↓",
    "mean_jerk": "Mean jerk→", "jerk_ratio_real": "Jerk/real→1", "spread_ratio": "Spread→1",
    "keyframe_error_locomotion": "Key err loco (m)↓",
}
COLUMNS: List[str] = ["fid", "kid", "kid_std", "accuracy_top1", "accuracy_top3", "diversity", "multimodality", "keyframe_error",
                      "keyframe_error_locomotion", "foot_skating_paper", "foot_skating_condmdi", "skate_paper", "skate_condmdi", "peak_jerk", "auj",
                      "mean_jerk", "jerk_ratio_real", "spread_ratio", "mpjpe"]
RULES: Dict[str, str] = {
    "fid": "min", "keyframe_error": "min", "foot_skating_paper": "min", "foot_skating_condmdi": "min",
    "auj": "min", "mpjpe": "min", "accuracy_top1": "max", "accuracy_top3": "max", "multimodality": "max",
    "diversity": "real", "peak_jerk": "real", "kid": "min", "skate_paper": "min", "skate_condmdi": "min",
    "mean_jerk": "real", "jerk_ratio_real": "one", "spread_ratio": "one", "kid_std": "none",
    "keyframe_error_locomotion": "min",
}
_FALLBACK = {"diversity": "max", "peak_jerk": "min"}
METHOD_TITLES = {"real": "Real", "slerp": "SLERP", "latent-opt": "Latent-opt (NeMF)", "dno": "DNO", "dps": "DPS",
                 "none": "Ours w/o IMG", "img": "Ours (IMG)", "img-geo": "Ours (IMG-geo)", "img-slerp": "Ours (IMG-slerp)",
                 "condmdi": "CondMDI", "tst": "TST"}
RULE_TEXT = ("Best **bold**, second best _italic_, among the non-Real rows: lowest for FID, keyframe error, "
             "foot skating, AUJ and MPJPE; highest for Top-1/Top-3 content accuracy and multimodality; closest "
             "to Real for Diversity and Peak jerk (→). Cells: mean ± 1.96·std/√R over R repeats.")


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


def _rank(values: Dict[str, float], rule: str, real: Optional[float]) -> Dict[str, int]:
    """method -> 1 (best) or 2 (second) for a column."""
    if rule == "none":
        return {}
    if rule == "one":
        key = {m: abs(v - 1.0) for m, v in values.items()}
    elif rule == "real":
        if real is None or not math.isfinite(real):
            return {}
        key = {m: abs(v - real) for m, v in values.items()}
    elif rule == "min":
        key = dict(values)
    else:
        key = {m: -v for m, v in values.items()}
    key = {m: k for m, k in key.items() if math.isfinite(k)}
    order = sorted(key, key=lambda m: key[m])
    out: Dict[str, int] = {}
    if order:
        best = key[order[0]]
        for m in order:
            if key[m] == best:
                out[m] = 1
        rest = [m for m in order if out.get(m) != 1]
        if rest:
            second = key[rest[0]]
            for m in rest:
                if key[m] == second:
                    out[m] = 2
    return out


def _fmt(cell: dict, digits: int = 3) -> str:
    m, c = cell["mean"], cell.get("ci95", 0.0)
    return f"{m:.{digits}f} ± {c:.{digits}f}"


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
        lines.append(f"Protocol `{cfg.get('protocol')}` on split `{cfg.get('split')}` of `{cfg.get('data')}`: {cfg.get('windows')} "
                     f"windows, {p.get('repeats')} repeats, {p.get('steps')} DDIM steps, cfg {_cfg_text(p, cfg)}, "
                     f"{p.get('precision')}; keyframes posed as a user poses them (world space through "
                     f"`inbetween_batch`); FID/KID against the training split; multimodality and spread on "
                     f"{p.get('mm_conditions')} conditions x {p.get('mm_samples')} samples; rows `+refine` are the "
                     f"same samples after {p.get('refine_steps')} keyframe-refinement steps (`InBetweener.refine_batch`, "
                     f"a post-process: VAE encode, refine the latent, decode). {cfg.get('subset_windows_note', '')}; "
                     f"DNO on {p.get('dno_repeats', p.get('repeats'))} repeat(s), multimodality on "
                     f"{p.get('dno_mm_conditions', p.get('mm_conditions'))} conditions.")
        if cfg.get("missing_tasks"):
            lines.append(f"\n**Partial**: {len(cfg['missing_tasks'])} tasks missing; their cells are absent.")
        lines.append("")
    order = [s for s in SETTINGS if s in doc["settings"]] + [s for s in doc["settings"] if s not in SETTINGS]
    for s in order:
        rows = doc["settings"][s]
        methods = [m for m in METHODS if m in rows] + [m for m in rows if m not in METHODS]
        cols = [c for c in COLUMNS if any(c in rows[m] for m in methods)]
        cols += [c for m in methods for c in rows[m] if c not in cols]
        title = SETTINGS[s].title if s in SETTINGS else s
        lines += [f"## {title} (`{s}`)", ""]
        reps = doc.get("repeats", {}).get(s)  # the standard protocol's repeats per row (R of the ± column)
        lines.append("| Method | " + ("R | " if reps else "") + " | ".join(METRIC_TITLES.get(c, c) for c in cols) + " |")
        lines.append("|---|" + ("---:|" if reps else "") + "---:|" * len(cols))
        ranks: Dict[str, Dict[str, int]] = {}
        for c in cols:
            vals = {m: rows[m][c]["mean"] for m in methods if m != "real" and c in rows[m]}
            real = rows.get("real", {}).get(c, {}).get("mean")
            rule = RULES.get(c, "min")
            if rule == "real" and real is None:
                rule = _FALLBACK.get(c, "min")
            ranks[c] = _rank(vals, rule, real)
        for m in methods:
            cells = []
            for c in cols:
                if c not in rows[m]:
                    cells.append("-")
                    continue
                t = _fmt(rows[m][c], digits)
                r = ranks[c].get(m)
                cells.append(f"**{t}**" if r == 1 else f"_{t}_" if r == 2 else t)
            base, plus, _ = m.partition("+")
            title = METHOD_TITLES.get(m) or (f"{METHOD_TITLES.get(base, base)} +{_}" if plus else m)
            lines.append(f"| {title} | " + (f"{reps.get(m, '-')} | " if reps else "") + " | ".join(cells) + " |")
        lines += ["", RULE_TEXT, ""]
    t = cfg.get("last_run_seconds")
    if t is not None:
        lines.append(f"Last run: {t / 60:.1f} min.")
    return "\n".join(lines).rstrip() + "\n"
