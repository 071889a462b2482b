"""Paired comparison of two rows scored on the same windows: is a KID or FID difference real?

The standard protocol states KID with its standard deviation over reference subsets, which says
how much the *reference* draw moves the number, not how much the *windows* do. Two models (or two
methods) run on the same windows, masks and seeds can be compared window-paired: this module
draws ``draws`` random halves of the windows (the same half for both rows), scores both rows on
each half against the full reference, and reports the difference on all windows beside the
2.5-97.5 % range of the half-sample differences. A half has half the windows, so that range is
about 1.4x wider than the full set's uncertainty: a difference whose range excludes 0 is real.

    python -m ninb.eval.paired A.json.d B.json.d --evaluator DIR [--method img] [--method-b img] \\
        [--setting startend2] [--draws 200]

``A.json.d`` / ``B.json.d``: the per-window record folders of two ``ninb eval --protocol standard``
runs (the ``paper`` rows of repeat 0).

:class:`RowRecords` and :func:`paired_interval` apply the same paired halves to every ranked
column of a merged table (:mod:`ninb.eval.merge`): the windows (or, for the spread ratio, the
multimodality conditions) of each half are the same for both rows and for the ``real`` row a
"closest to real" column is ranked against, every repeat of a row is scored on the same half and
the repeats are averaged, as the table averages them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import NinbError, NinbValueError
from .reference import check_evaluator_files, load_reference
from .ranking import rank_key
from .scores import _mmd2_from_kernels, _poly_kernel, diversity, fid

__all__ = ["row_embeddings", "paired_difference", "fid_to_reference", "RowRecords", "paired_interval", "PAIRED_DRAWS", "PAIRED_COLUMNS"]

#: paired halves drawn per ranked column of a merged table
PAIRED_DRAWS = 200
#: the columns :func:`paired_interval` can redraw (the others of a table are never bold)
PAIRED_COLUMNS = ("fid", "kid", "diversity", "accuracy_top1", "accuracy_top3", "keyframe_error",
                  "keyframe_error_locomotion", "mpjpe", "skate_paper", "skate_condmdi", "mean_jerk", "peak_jerk",
                  "auj", "jerk_ratio_real", "spread_ratio")


def row_embeddings(records: Path, setting: str, method: str) -> Tuple[np.ndarray, np.ndarray]:
    """(window indices, embeddings) of one row's ``paper`` repeat-0 window tasks, sorted by window."""
    files = sorted(Path(records).glob(f"{setting}__{method}__paper__r0__w*.npz"))
    if not files:
        raise NinbError(f"{records}: no records of {setting}/{method}/paper/r0 (is it a standard run's .json.d?)")
    win = np.concatenate([np.load(f)["windows"] for f in files])
    emb = np.concatenate([np.load(f)["embedding"] for f in files]).astype(np.float64)
    order = np.argsort(win)
    return win[order], emb[order]


def paired_difference(emb_a: np.ndarray, emb_b: np.ndarray, ref, draws: int = 200, seed: int = 0) -> Dict[str, float]:
    """KID (unbiased MMD² against the whole reference sample) and FID of rows A and B on the same
    windows (row i of both is window i), their differences B - A on all windows, and the 2.5 /
    97.5 % quantiles of the differences over ``draws`` paired random halves."""
    if emb_a.shape != emb_b.shape or emb_a.ndim != 2 or emb_a.shape[0] < 8:
        raise NinbValueError(f"paired_difference: expected two (N >= 8, E) arrays of one shape, got "
                             f"{emb_a.shape}, {emb_b.shape}")
    if draws < 10:
        raise NinbValueError(f"draws: expected >= 10, got {draws}")
    n = emb_a.shape[0]
    rng = np.random.default_rng(seed)
    r = np.asarray(ref.kid_sample, dtype=np.float64)
    krr = _poly_kernel(r, r)
    # each row's kernels once; a half is an index into them
    kern = {name: (_poly_kernel(e, e), _poly_kernel(e, r)) for name, e in (("a", emb_a), ("b", emb_b))}

    def kid_of(name: str, idx: np.ndarray) -> float:
        kxx, kxr = kern[name]
        return _mmd2_from_kernels(kxx[np.ix_(idx, idx)], krr, kxr[idx])

    everything = np.arange(n)
    kid_a, kid_b = kid_of("a", everything), kid_of("b", everything)
    fid_a, fid_b = fid(emb_a, (ref.mean, ref.cov)), fid(emb_b, (ref.mean, ref.cov))
    dk, df = [], []
    for _ in range(draws):
        half = rng.choice(n, n // 2, replace=False)
        dk.append(kid_of("b", half) - kid_of("a", half))
        df.append(fid(emb_b[half], (ref.mean, ref.cov)) - fid(emb_a[half], (ref.mean, ref.cov)))
    q = lambda v: np.quantile(np.asarray(v), [0.025, 0.975])  # noqa: E731
    (klo, khi), (flo, fhi) = q(dk), q(df)
    return {"windows": n, "kid_a": kid_a, "kid_b": kid_b, "kid_diff": kid_b - kid_a, "kid_diff_lo": float(klo),
            "kid_diff_hi": float(khi), "fid_a": fid_a, "fid_b": fid_b, "fid_diff": fid_b - fid_a,
            "fid_diff_lo": float(flo), "fid_diff_hi": float(fhi), "draws": draws}


_REFERENCE_TERMS: Dict[int, Tuple[np.ndarray, float]] = {}


def _reference_term(sample: np.ndarray) -> float:
    """The reference sample's own term of the unbiased MMD² (one 2,048² kernel, computed once per sample)."""
    hit = _REFERENCE_TERMS.get(id(sample))
    if hit is None or hit[0] is not sample:
        r = np.asarray(sample, dtype=np.float64)
        krr = _poly_kernel(r, r)
        hit = (sample, float((krr.sum() - np.trace(krr)) / (len(r) * (len(r) - 1))))
        _REFERENCE_TERMS.clear()
        _REFERENCE_TERMS[id(sample)] = hit
    return hit[1]


_REFERENCE_ROOTS: Dict[int, Tuple[np.ndarray, np.ndarray]] = {}


def _reference_root(cov: np.ndarray) -> np.ndarray:
    """The symmetric square root of the reference covariance (computed once per reference)."""
    hit = _REFERENCE_ROOTS.get(id(cov))
    if hit is None or hit[0] is not cov:
        c = np.asarray(cov, dtype=np.float64)
        w, v = np.linalg.eigh((c + c.T) / 2.0)
        hit = (cov, (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T)
        _REFERENCE_ROOTS.clear()
        _REFERENCE_ROOTS[id(cov)] = hit
    return hit[1]


def fid_to_reference(emb: np.ndarray, ref) -> float:
    """:func:`ninb.eval.scores.fid` of (N, E) embeddings against the reference Gaussian, with one
    symmetric eigenproblem of the smaller of N x N and E x E: ``tr sqrt(S R)`` is the sum of the
    square roots of the eigenvalues of ``R^1/2 S R^1/2 = A^T A`` with ``A = Xc R^1/2 / sqrt(N - 1)``,
    which shares its nonzero eigenvalues with ``A A^T``."""
    x = np.asarray(emb, dtype=np.float64)
    mu = x.mean(0)
    a = (x - mu) @ _reference_root(ref.cov) / np.sqrt(x.shape[0] - 1)
    g = a @ a.T if a.shape[0] < a.shape[1] else a.T @ a
    tr_covmean = float(np.sqrt(np.clip(np.linalg.eigvalsh(g), 0.0, None)).sum())
    d = mu - np.asarray(ref.mean, dtype=np.float64)
    tr_s = float(((x - mu) ** 2).sum() / (x.shape[0] - 1))
    return max(float(d @ d + tr_s + np.trace(np.asarray(ref.cov, dtype=np.float64)) - 2.0 * tr_covmean), 0.0)


class RowRecords:
    """One row of a table: its per-window records of every repeat (each sorted by window, on the
    table's windows) and its multimodality records (or None), with what a half needs precomputed."""

    def __init__(self, reps: Sequence[Dict[str, np.ndarray]], mms: Sequence[Optional[Dict[str, np.ndarray]]], ref,
                 labels: np.ndarray, locomotion: Optional[np.ndarray], diversity_pairs: int, seed: int) -> None:
        self.windows = np.asarray(reps[0]["windows"])
        if any(not np.array_equal(r["windows"], self.windows) for r in reps):
            raise NinbValueError("RowRecords: the repeats of a row hold different windows")
        self.reps, self.ref, self.pairs, self.seed = list(reps), ref, diversity_pairs, seed
        self.mm_windows = None if any(m is None for m in mms) or not mms else np.asarray(mms[0]["windows"])
        self.mms = list(mms) if self.mm_windows is not None else []
        self.labels = np.asarray(labels)[self.windows]
        self.loco = None if locomotion is None else np.asarray(locomotion)[self.windows]
        self._kid: Optional[List[Tuple[np.ndarray, np.ndarray]]] = None
        self._kid_ref: Optional[float] = None
        self._jerk = []
        for r in self.reps:
            jm = np.arange(r["jerk"].shape[1])[None, :] + 3 < r["valid"][:, None]
            self._jerk.append((np.where(jm, r["jerk"], 0.0).astype(np.float64), jm))

    def _kid_of(self, k: int, idx: np.ndarray) -> float:
        if self._kid is None:
            r = np.asarray(self.ref.kid_sample, dtype=np.float64)
            self._kid_ref = _reference_term(self.ref.kid_sample)
            self._kid = [(_poly_kernel(e, e), _poly_kernel(e, r)) for e in
                         (np.asarray(x["embedding"], dtype=np.float64) for x in self.reps)]
        kxx, kxr = self._kid[k]
        sub = kxx[np.ix_(idx, idx)]
        m = len(idx)
        return float((sub.sum() - np.trace(sub)) / (m * (m - 1)) + self._kid_ref - 2.0 * kxr[idx].mean())

    def _one(self, metric: str, k: int, w: np.ndarray, c: Optional[np.ndarray]) -> Optional[float]:
        r = self.reps[k]
        if metric == "fid":
            return fid_to_reference(r["embedding"][w], self.ref)
        if metric == "kid":
            return self._kid_of(k, w)
        if metric == "diversity":
            return diversity(r["embedding"][w], self.pairs, seed=self.seed + k)
        if metric in ("accuracy_top1", "accuracy_top3"):
            lab = self.labels[w]
            if not (lab >= 0).any():
                return None
            logits = r["content_logits"][w][lab >= 0]
            top = np.argsort(-logits, axis=1)[:, :int(metric[-1])]
            return float((top == lab[lab >= 0][:, None]).any(1).mean())
        if metric == "keyframe_error_locomotion":
            if self.loco is None or not self.loco[w].any():
                return None
            return float(np.mean(r["keyframe_error"][w][self.loco[w]]))
        if metric in ("keyframe_error", "mpjpe", "skate_paper", "skate_condmdi"):
            return float(np.mean(r[metric][w])) if metric in r else None
        jerk, jm = self._jerk[k]
        if metric == "mean_jerk":
            return float(jerk[w].sum() / max(jm[w].sum(), 1))
        if metric in ("peak_jerk", "auj"):
            cnt = jm[w].sum(0)
            curve = jerk[w].sum(0)[cnt > 0] / cnt[cnt > 0]
            return float(curve.max()) if metric == "peak_jerk" else float(np.abs(curve - self.ref.reference_jerk).sum())
        if metric == "spread_ratio" and c is not None and self.mms:
            m = self.mms[k]
            return float(m["pair_dist"][c].mean() / max(m["gt_dist"][c].mean(), 1e-12))
        return None

    def value(self, metric: str, w: np.ndarray, c: Optional[np.ndarray] = None) -> Optional[float]:
        """The row's ``metric`` on the windows at positions ``w`` (conditions at positions ``c``),
        averaged over its repeats; None where the row has no such value."""
        v = [self._one(metric, k, w, c) for k in range(len(self.reps))]
        return None if any(x is None for x in v) else float(np.mean(v))


def paired_interval(metric: str, rule: str, best: RowRecords, runner_up: RowRecords, real: Optional[RowRecords],
                    draws: int = PAIRED_DRAWS, seed: int = 0) -> Optional[Dict[str, float]]:
    """The difference of the runner-up's ranking key minus the best's (:func:`ninb.eval.ranking.rank_key`)
    on all windows, with its 2.5 / 97.5 % quantiles over ``draws`` paired random halves; None where
    the column cannot be redrawn for these rows (other windows or conditions, a missing value).
    ``jerk_ratio_real`` is the row's mean jerk over the ``real`` row's on the same half."""
    if metric not in PAIRED_COLUMNS or len(best.windows) < 4:
        return None
    rows = [best, runner_up] + ([real] if real is not None else [])
    if any(not np.array_equal(r.windows, best.windows) for r in rows):
        return None
    needs_real = rule == "real" or metric == "jerk_ratio_real"
    if needs_real and real is None:
        return None
    conds = None
    if metric == "spread_ratio":
        if best.mm_windows is None or runner_up.mm_windows is None or \
                not np.array_equal(best.mm_windows, runner_up.mm_windows) or len(best.mm_windows) < 4:
            return None
        conds = len(best.mm_windows)

    def diff(w: np.ndarray, c: Optional[np.ndarray]) -> Optional[float]:
        name = "mean_jerk" if metric == "jerk_ratio_real" else metric
        vb, vu = best.value(name, w, c), runner_up.value(name, w, c)
        vr = real.value(name, w, c) if needs_real else None
        if vb is None or vu is None or (needs_real and not vr):
            return None
        if metric == "jerk_ratio_real":
            vb, vu, vr = vb / vr, vu / vr, None
        kb, ku = rank_key(rule, vb, vr), rank_key(rule, vu, vr)
        return None if kb is None or ku is None else ku - kb

    n = len(best.windows)
    whole = diff(np.arange(n), None if conds is None else np.arange(conds))
    if whole is None:
        return None
    rng = np.random.default_rng(seed)
    d = []
    for _ in range(draws):
        w = np.sort(rng.choice(n, n // 2, replace=False))
        c = None if conds is None else np.sort(rng.choice(conds, conds // 2, replace=False))
        x = diff(w, c)
        if x is None:
            return None
        d.append(x)
    lo, hi = np.quantile(np.asarray(d), [0.025, 0.975])
    return {"diff": float(whole), "lo": float(lo), "hi": float(hi), "draws": draws, "windows": n,
            "conditions": conds}


def _check_run_evaluator(records: Path, evaluator: str) -> None:
    """The evaluator must be the one the run of ``records`` (``OUT.json.d``) recorded in ``OUT.json``, where it did."""
    run = records.with_name(records.name[:-2]) if records.name.endswith(".d") else None
    if run is None or not run.is_file():
        return
    try:
        recorded = json.loads(run.read_text()).get("config", {}).get("evaluator_files")
    except (ValueError, AttributeError):
        return
    if recorded:
        check_evaluator_files(recorded, evaluator, str(run))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="row A's records (OUT.json.d of a standard run)")
    p.add_argument("b", help="row B's records")
    p.add_argument("--evaluator", required=True, help="the evaluator folder both runs were scored with")
    p.add_argument("--setting", default="startend2")
    p.add_argument("--method", default="img", help="row A's method")
    p.add_argument("--method-b", default=None, help="row B's method (default: --method)")
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    try:
        for records in (a.a, a.b):
            _check_run_evaluator(Path(records), a.evaluator)
        wa, ea = row_embeddings(Path(a.a), a.setting, a.method)
        wb, eb = row_embeddings(Path(a.b), a.setting, a.method_b or a.method)
        if not np.array_equal(wa, wb):
            raise NinbError(f"{a.a} and {a.b} hold different windows ({len(wa)} and {len(wb)}): not a paired comparison")
        r = paired_difference(ea, eb, load_reference(a.evaluator), a.draws, a.seed)
    except NinbError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
