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
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from ..errors import NinbError, NinbValueError
from .reference import load_reference
from .scores import _mmd2_from_kernels, _poly_kernel, fid

__all__ = ["row_embeddings", "paired_difference"]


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
