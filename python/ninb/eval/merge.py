"""``ninb eval merge A.json B.json ... --out results.json``: the protocol's table from its shards.

Shards of several runs merge into one table when the runs differ in their methods and repeats only (the same
other parameters, split, windows, settings, variants, model and evaluator reference): a baseline trained
later is added as a second run on the same conditions and seeds.

Per (setting, row, repeat) the per-window records of every window chunk are joined, then scored
as one set; each metric is reported as mean and ``1.96 std / sqrt(R)`` over the repeats:

===================== ==================================================================================
``fid``               Fréchet distance of the embeddings to the training split's Gaussian (reference file)
``kid``, ``kid_std``  unbiased KID against the shipped training sample; ``kid_std`` its std over subsets
``diversity``         mean distance of ``diversity_pairs`` random pairs of embeddings
``accuracy_top1/3``   evaluator content accuracy against the window's label
``keyframe_error``    metres, world space, mean over keys of the mean joint error
``mpjpe``             metres, over valid (non-padded) frames
``skate_paper/condmdi`` calibrated foot skating (:func:`ninb.contacts.skating_ratio`, valid frames)
``mean_jerk``         m/frame^3, mean per-frame jerk over valid frames
``jerk_ratio_real``   ``mean_jerk`` / the real test windows' (the ``real`` row of the same merge)
``auj``, ``peak_jerk`` FlowMDM's, on the valid-frame mean jerk curve, AUJ against the training reference jerk
``multimodality``     ``mm_conditions`` x ``mm_samples``, 10 pairs per condition
``spread_ratio``      mean pairwise distance between the samples of a condition / their mean distance to
                      the ground truth (global positions, valid non-keyframe frames); ~1 calibrated,
                      below 0.5 over-confident
``spread_ratio_lo/hi`` its 95 % bootstrap interval over the conditions (2,000 draws): with 16-32
                      conditions it is about ±0.1 wide, so a spread target closer than that is not decided
===================== ==================================================================================

Besides the ``settings`` table the document holds ``windows`` (per setting: its window sets, by
:func:`window_set_id`, and each row's), ``subsets`` (per setting and window set other than the main
one: every row whose windows cover the set, scored on those windows alone, with ``real`` on them as the
floor) and ``paired`` (per setting and window set: for each ranked column, the paired interval of the
runner-up against the best row, :func:`ninb.eval.paired.paired_interval`); :mod:`ninb.eval.report`
ranks and marks the rows with them (:mod:`ninb.eval.ranking`). The evaluator at the run's recorded
path must hash to the checksums the run recorded (``evaluator_files``), else the merge is refused.

AUJ's and the jerk ratio's reading: AUJ sums ``|mean jerk curve - reference|`` over frames, so
it measures a difference from real smoothness in either direction; whether a method is jerkier
or smoother than real is what ``jerk_ratio_real`` says (> 1: jerkier).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from .._files import write_json_atomic
from ..errors import CheckpointError, NinbError
from ..threads import blas_threads
from .paired import PAIRED_COLUMNS, RowRecords, paired_interval
from .ranking import RULES, leaders
from .scores import accuracy_topk, diversity, fid, kid, mean_ci, multimodality, percentile_interval, ratio_of_means_draws
from .settings import LOCOMOTION
from .tasks import ProtocolParams, build_tasks, run_fingerprint

#: the shard files' format (written by :func:`ninb.eval.protocol.run_protocol`)
FORMAT = "ninb.eval.standard/1"

__all__ = ["merge_shards", "aggregate_cell", "window_set_id"]


def _load(paths: Sequence[os.PathLike]) -> List[dict]:
    docs = []
    for p in paths:
        try:
            d = json.loads(Path(p).read_text())
        except FileNotFoundError:
            raise NinbError(f"{p}: no such shard file") from None
        except json.JSONDecodeError as e:
            raise NinbError(f"{p}: not valid JSON ({e})") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise NinbError(f"{p}: not a shard of the evaluation protocol (`ninb eval`)")
        d["_path"] = str(p)
        docs.append(d)
    if not docs:
        raise NinbError("merge: no shard files given")
    bases = {json.dumps(_comparable(d["config"]), sort_keys=True) for d in docs}
    if len(bases) != 1:
        fps = sorted({d["config"]["fingerprint"] for d in docs})
        raise NinbError(f"merge: the shards come from runs that differ in more than their methods and repeats "
                        f"(fingerprints {fps}): parameters other than the repeats, split, windows, settings, variants, model and "
                        "evaluator reference must match")
    scales: Dict[str, float] = {}
    for d in docs:  # a method in two runs must have sampled at one scale (the model card may have changed)
        for m, v in (d["config"].get("cfg_by_method") or {}).items():
            if scales.setdefault(m, v) != v:
                raise NinbError(f"merge: method {m} sampled at cfg {scales[m]:g} in one run and {v:g} in another "
                                f"({d['_path']}); the runs differ in more than their methods")
    return docs


def _check_evaluator(docs: List[dict]) -> None:
    """Refuse to score shards with an evaluator whose files differ from those the run was scored
    with: the recorded ``evaluator_files`` checksums, or, for a shard that records only its
    fingerprint, the reference statistics' checksum inside it."""
    from .reference import REFERENCE_FILE, check_evaluator_files, evaluator_files

    ev = docs[0]["config"]["evaluator"]
    now = evaluator_files(ev)
    for d in docs:
        cfg = d["config"]
        recorded = cfg.get("evaluator_files")
        if recorded is not None:
            check_evaluator_files(recorded, ev, f"merge: {d['_path']}", now)
            continue
        p = ProtocolParams.from_dict(cfg["params"])
        ref_sha = now.get(REFERENCE_FILE, "")
        if run_fingerprint(p, cfg["split"], cfg["windows"], ref_sha, cfg.get("model", ""), cfg["settings"],
                           cfg["methods"], cfg["variants"], cfg.get("cfg_by_method") or {}) != cfg["fingerprint"]:
            raise CheckpointError(
                f"merge: {d['_path']} (fingerprint {cfg['fingerprint']}) was not scored against "
                f"{Path(ev) / REFERENCE_FILE} (sha256 {ref_sha or '(none)'}): the evaluator's reference changed "
                "since the run (or the shard was edited); rerun the shards with this evaluator")


def _cfg_by_method(docs: List[dict]) -> Dict[str, float]:
    """Each method's classifier-free guidance scale over the runs (:func:`_load` checked they agree)."""
    return {m: v for d in docs for m, v in (d["config"].get("cfg_by_method") or {}).items()}


#: what runs must share to be merged into one table; they may differ in their ``methods`` and
#: ``repeats`` only (a later run can add rows, e.g. a newly trained baseline, on the same
#: conditions and seeds: repeat r has the same keyframe masks and sampling seeds in every run)
COMPARABLE = ("params", "split", "windows", "window_indices", "settings", "variants", "model", "reference")


def _comparable(cfg: dict) -> dict:
    out = {k: cfg.get(k) for k in COMPARABLE}
    out["params"] = {k: v for k, v in (cfg.get("params") or {}).items() if k != "repeats"}
    return out


def _runs_tasks(docs: List[dict]) -> List:
    """The tasks of every run among ``docs`` (each run's fingerprint once), in run order, each task once."""
    seen, out, runs = set(), [], {}
    for d in docs:
        runs.setdefault(d["config"]["fingerprint"], d["config"])
    for cfg in runs.values():
        p = ProtocolParams.from_dict(cfg["params"])
        for t in build_tasks(cfg["settings"], cfg["methods"], cfg["windows"], p, cfg["variants"]):
            if t.id not in seen:
                seen.add(t.id)
                out.append(t)
    return out


def _jerk_curve(jerk: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Mean jerk per frame over the windows whose 4-frame stencil is real at that frame."""
    m = np.arange(jerk.shape[1])[None, :] + 3 < valid[:, None]
    cnt = m.sum(0)
    return np.where(cnt > 0, (jerk * m).sum(0) / np.maximum(cnt, 1), np.nan)


def aggregate_cell(recs: List[Dict[str, np.ndarray]], mm: Optional[Dict[str, np.ndarray]], ref, labels: np.ndarray,
                   p: ProtocolParams, real_jerk: Optional[float], seed: int,
                   locomotion: Optional[np.ndarray] = None) -> Dict[str, float]:
    """Scores of one (setting, row, repeat) from its window records (and its ``mm`` record);
    ``locomotion`` (bool per evaluated window) adds the keyframe error of that subset."""
    cat = {k: np.concatenate([r[k] for r in recs]) for k in recs[0]}
    emb, win = cat["embedding"], cat["windows"]
    out: Dict[str, float] = {"fid": fid(emb, (ref.mean, ref.cov))}
    out["kid"], out["kid_std"] = kid(emb, ref.kid_sample, p.kid_subsets, p.kid_subset_size, seed=seed)
    out["diversity"] = diversity(emb, p.diversity_pairs, seed=seed)
    lab = labels[win]
    if (lab >= 0).any():
        out["accuracy_top1"] = accuracy_topk(cat["content_logits"][lab >= 0], lab[lab >= 0], 1)
        out["accuracy_top3"] = accuracy_topk(cat["content_logits"][lab >= 0], lab[lab >= 0], 3)
    for k in ("keyframe_error", "mpjpe", "skate_paper", "skate_condmdi"):
        out[k] = float(np.mean(cat[k]))
    if locomotion is not None and locomotion[win].any():
        out["keyframe_error_locomotion"] = float(np.mean(cat["keyframe_error"][locomotion[win]]))
    jm = np.arange(cat["jerk"].shape[1])[None, :] + 3 < cat["valid"][:, None]
    out["mean_jerk"] = float(cat["jerk"][jm].mean())
    if real_jerk:
        out["jerk_ratio_real"] = out["mean_jerk"] / real_jerk
    curve = _jerk_curve(cat["jerk"], cat["valid"])
    curve = curve[np.isfinite(curve)]
    out["peak_jerk"] = float(curve.max())
    out["auj"] = float(np.abs(curve - ref.reference_jerk).sum())
    if mm is not None:
        c = len(mm["windows"])
        e = mm["embedding"].reshape(c, p.mm_samples, -1)
        out["multimodality"] = multimodality(e, 10, seed=seed)
        out["spread_ratio"] = float(mm["pair_dist"].mean() / max(mm["gt_dist"].mean(), 1e-12))
        out["spread_ratio_lo"], out["spread_ratio_hi"] = percentile_interval(
            ratio_of_means_draws(mm["pair_dist"], mm["gt_dist"], draws=2000, seed=seed))
    return out


def merge_shards(paths: Sequence[os.PathLike], out_path: Optional[os.PathLike] = None, allow_partial: bool = False) -> dict:
    """The results document (``{"settings": {S: {ROW: {METRIC: {mean, ci95}}}}, "config": ...}``)."""
    with blas_threads(1):  # small matrices: a second BLAS thread only spins when the machine is shared
        return _merge(paths, out_path, allow_partial)


def _merge(paths: Sequence[os.PathLike], out_path: Optional[os.PathLike], allow_partial: bool) -> dict:
    from ..data.windows import WindowDataset
    from ..models.evaluator import Evaluator
    from .reference import load_reference
    from .windows import label_map

    docs = _load(paths)
    cfg = docs[0]["config"]
    p = ProtocolParams.from_dict(cfg["params"])
    tasks = _runs_tasks(docs)
    files, seconds = {}, {}
    for d in docs:
        base = Path(f"{d['_path']}.d")
        for tid, info in d["tasks"].items():
            if tid not in files:  # a task in two runs (e.g. ``real``) is scored once, from the first
                files[tid] = base / info["file"]
                seconds[tid] = info["seconds"]
    missing = [t.id for t in tasks if t.id not in files or not files[t.id].is_file()]
    if missing and not allow_partial:
        raise NinbError(f"merge: {len(missing)} of {len(tasks)} tasks have no result (first: {missing[:3]}); "
                        "run the missing shards, or pass --partial for a table of the finished cells")
    _check_evaluator(docs)
    ref = load_reference(cfg["evaluator"])
    ev = Evaluator.from_pretrained(cfg["evaluator"])
    ds = WindowDataset(cfg["data"], cfg["split"])
    sel = np.asarray(cfg.get("window_indices", list(range(cfg["windows"]))), dtype=np.int64)
    labels = label_map(ds.manifest.get("content_labels", []), ev.content_labels, ds.content.numpy()[sel])
    names = list(ds.manifest.get("content_labels", []))
    content = ds.content.numpy()[sel]
    locomotion = np.array([0 <= c < len(names) and any(w in names[c] for w in LOCOMOTION) for c in content])
    groups: Dict[tuple, Dict[str, list]] = {}
    for t in tasks:
        g = groups.setdefault((t.setting, t.cell, t.repeat), {"w": [], "mm": [], "ids": []})
        g["ids"].append(t.id)
        if t.id in files and files[t.id].is_file():
            with np.load(files[t.id]) as z:
                g["mm" if t.part == "mm" else "w"].append({k: z[k] for k in z.files})
        else:
            g["incomplete"] = True
    cats: Dict[tuple, Dict[str, np.ndarray]] = {}
    mms: Dict[tuple, Optional[Dict[str, np.ndarray]]] = {}
    for key, g in groups.items():
        if g.get("incomplete") or not g["w"]:
            continue
        cat = {k: np.concatenate([r[k] for r in g["w"]]) for k in g["w"][0]}
        order = np.argsort(cat["windows"], kind="stable")
        cats[key] = {k: v[order] for k, v in cat.items()}
        mms[key] = g["mm"][0] if g["mm"] else None
    score = lambda recs, mm, jerk, r: aggregate_cell([recs], mm, ref, labels, p, jerk, seed=p.seed + r,  # noqa: E731
                                                     locomotion=locomotion)
    results = _score_rows({k: (v, mms[k]) for k, v in cats.items()}, score)
    tables = _window_tables(cats, mms, results, score)
    paired = {s: {wid: _paired_table(t, ref, labels, locomotion, p) for wid, t in by.items()}
              for s, by in tables.items()}
    doc = {"settings": {s: {c: {k: mean_ci(v) for k, v in ms.items()} for c, ms in rows.items()}
                        for s, rows in results.items()},
           "repeats": {s: {c: len(ms["fid"]) for c, ms in rows.items()} for s, rows in results.items()},
           "windows": {s: {"main": _main_set(by), "sets": {wid: {"n": len(t["windows"]), "indices": t["windows"].tolist()}
                                                     for wid, t in by.items()},
                           "rows": {c: wid for wid, t in by.items() for c in t["own"]}} for s, by in tables.items()},
           "subsets": {s: {wid: {c: {k: mean_ci(v) for k, v in ms.items()} for c, ms in t["scores"].items()}
                           for wid, t in by.items() if wid != _main_set(by)} for s, by in tables.items()},
           "paired": paired,
           "config": {**{k: v for k, v in cfg.items() if k not in ("shard", "tasks_in_shard", "host")},
                      "methods": list(dict.fromkeys(m for d in docs for m in d["config"]["methods"])),
                      "cfg_by_method": _cfg_by_method(docs),
                      "fingerprints": sorted({d["config"]["fingerprint"] for d in docs}),
                      "shards": [d["_path"] for d in docs], "hosts": sorted({d["config"].get("host", "") for d in docs}),
                      "missing_tasks": missing, "task_seconds": seconds,
                      "subset_windows_note": f"dno and latent-opt on a seeded subset of {p.subset_windows} windows",
                      "windows_evaluated": cfg["windows"],
                      "repeats": max(ProtocolParams.from_dict(d["config"]["params"]).repeats for d in docs)}}
    if out_path is not None:
        write_json_atomic(out_path, doc)
    return doc


def window_set_id(windows: np.ndarray) -> str:
    """A short name of a set of window indices (the same windows, the same name)."""
    return hashlib.sha256(np.asarray(windows, dtype=np.int64).tobytes()).hexdigest()[:12]


def _score_rows(recs: Dict[tuple, tuple], score) -> Dict[str, Dict[str, Dict[str, list]]]:
    """setting -> row -> metric -> one value per repeat, ``recs`` mapping (setting, row, repeat) to
    (window records, multimodality records); the ``real`` row first: its mean jerk is the others' reference."""
    real_jerk: Dict[str, float] = {}
    out: Dict[str, Dict[str, Dict[str, list]]] = {}
    for key in sorted(recs, key=lambda k: (k[1] != "real",)):
        s, cell, r = key
        sc = score(recs[key][0], recs[key][1], real_jerk.get(s), r)
        if cell == "real":
            real_jerk[s] = sc["mean_jerk"]
            for k in ("keyframe_error", "mpjpe", "keyframe_error_locomotion"):  # the ground truth has no error
                sc.pop(k, None)
        for k, v in sc.items():
            out.setdefault(s, {}).setdefault(cell, {}).setdefault(k, []).append(v)
    return out


def _main_set(tables: Dict[str, dict]) -> str:
    """The window set of a setting's main table: the ``real`` row's, else the one most rows are on."""
    for wid, t in tables.items():
        if "real" in t["own"]:
            return wid
    return max(tables, key=lambda w: (len(tables[w]["own"]), len(tables[w]["windows"])))


def _window_tables(cats: Dict[tuple, Dict[str, np.ndarray]], mms: Dict[tuple, Optional[dict]],
                   results: Dict[str, Dict[str, Dict[str, list]]], score) -> Dict[str, Dict[str, dict]]:
    """setting -> window set -> one table of the rows on those windows: ``own`` (the rows measured on
    exactly these windows), ``records`` (row -> [(window records, multimodality records)] per repeat) and
    ``scores`` (row -> metric -> values per repeat). A table on a subset of the main table's windows
    also holds every row measured on more windows, scored on the subset alone (their multimodality
    conditions are other windows: those columns are left out), and the ``real`` row on the subset."""
    out: Dict[str, Dict[str, dict]] = {}
    for s in sorted({k[0] for k in cats}):
        rows = list(results.get(s, {}))
        reps = {c: sorted(k[2] for k in cats if k[0] == s and k[1] == c) for c in rows}
        wins = {c: cats[(s, c, reps[c][0])]["windows"] for c in rows}
        by: Dict[str, dict] = {}
        for c in rows:
            wid = window_set_id(wins[c])
            t = by.setdefault(wid, {"windows": wins[c], "own": [], "records": {}, "scores": {}})
            t["own"].append(c)
            t["records"][c] = {r: (cats[(s, c, r)], mms[(s, c, r)]) for r in reps[c]}
            t["scores"][c] = results[s][c]
        main = _main_set(by)
        for wid, t in by.items():
            if wid == main:
                continue
            for c in rows:
                if c in t["own"] or not np.isin(t["windows"], wins[c]).all():
                    continue
                keep = np.isin(wins[c], t["windows"])
                t["records"][c] = {r: ({k: v[keep] for k, v in cats[(s, c, r)].items()}, None) for r in reps[c]}
            sub = _score_rows({(s, c, r): rm for c, recs in t["records"].items() for r, rm in recs.items()}, score)
            t["scores"] = {c: sub[s][c] for c in rows if c in sub.get(s, {})}
        out[s] = by
    return out


def _paired_table(table: dict, ref, labels: np.ndarray, locomotion: np.ndarray, p: ProtocolParams) -> Dict[str, dict]:
    """column -> the paired interval of the runner-up against the best row of one table (columns
    whose leaders are tied or cannot be redrawn are left out)."""
    means = {c: {k: float(np.mean(v)) for k, v in ms.items()} for c, ms in table["scores"].items()}
    recs: Dict[str, RowRecords] = {}

    def rows(c: str) -> RowRecords:
        if c not in recs:
            by_r = table["records"][c]
            recs[c] = RowRecords([by_r[r][0] for r in sorted(by_r)], [by_r[r][1] for r in sorted(by_r)], ref, labels,
                                 locomotion, p.diversity_pairs, p.seed)
        return recs[c]

    out: Dict[str, dict] = {}
    for col, rule in RULES.items():
        vals = {c: m[col] for c, m in means.items() if c != "real" and col in m}
        best, second = leaders(vals, rule, means.get("real", {}).get(col))
        if len(best) != 1 or not second or col not in PAIRED_COLUMNS:
            continue
        iv = paired_interval(col, rule, rows(best[0]), rows(second[0]), rows("real") if "real" in means else None,
                             seed=p.seed)
        if iv is not None:
            out[col] = {"best": best[0], "runner_up": second[0], **iv}
    return out

