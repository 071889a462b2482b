"""Distribution metrics over evaluator embeddings, classification accuracy and confidence intervals.

These follow the HumanML3D / CondMDI evaluation code (``data_loaders/humanml/utils/metrics.py``):

* :func:`fid` -- Fréchet distance between Gaussian fits ``N(mu_a, S_a)`` and ``N(mu_b, S_b)``
  (``np.cov(rowvar=False)``): ``|mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a S_b)^{1/2})``; the trace of
  the square root is computed as the sum of the square roots of the eigenvalues of the symmetric
  ``S_a^{1/2} S_b S_a^{1/2}`` (the reference's ``scipy.linalg.sqrtm`` gives the same trace to rounding
  but needs jitter when a set has fewer samples than dimensions, and is several times slower).
* :func:`kid` -- unbiased MMD² with the polynomial kernel ``(x.y / E + 1)^3``, mean and std over
  random subsets (Bińkowski et al.).
* :func:`diversity` -- mean L2 distance over ``n_pairs`` random pairs; both index sets are drawn
  without replacement as in the reference when the set holds at least ``n_pairs`` items, otherwise
  with replacement and ``a != b`` (a pair of an item with itself would bias it towards zero).
* :func:`multimodality` -- per condition, the mean L2 distance over ``n_pairs`` random pairs of
  its repeats (distinct repeats when fewer than ``n_pairs`` are available), averaged over conditions.
* :func:`accuracy_topk` -- the fraction of rows whose label is among the ``k`` largest logits.
* :func:`ci95` -- ``1.96 * std / sqrt(R)`` over R repeats (``np.std``, ddof 0, as the reference).
* :func:`ratio_of_means_draws` -- bootstrap draws of ``mean(num) / mean(den)`` over paired items (the
  spread ratio's conditions); the same ``(n, draws, seed)`` resample the same items, so two runs on the
  same conditions give a paired difference draw by draw.
* :func:`kid` -- kernel inception distance (Bińkowski et al. 2018): the unbiased MMD² with the
  polynomial kernel ``k(x, y) = (x·y / E + 1)^3``, averaged over ``n_subsets`` random subsets of
  ``subset_size`` rows of each set, with its standard deviation over the subsets. Unlike FID it is
  unbiased in the sample size, so sets of 64 and of 408 windows can be compared.

All take numpy arrays (or torch tensors, converted) and return Python floats.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from ..errors import NinbValueError, ShapeError

__all__ = ["gaussian_stats", "frechet_distance", "fid", "kid", "mmd2_unbiased", "diversity", "multimodality",
           "accuracy_topk", "ci95", "mean_ci", "ratio_of_means_draws", "percentile_interval"]


def _as_np(x, dtype=np.float64) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def gaussian_stats(feats) -> Tuple[np.ndarray, np.ndarray]:
    """(N, E) features -> (mean (E,), covariance (E, E)) in float64."""
    f = _as_np(feats)
    if f.ndim != 2 or f.shape[0] < 2:
        raise ShapeError(f"features: expected (N >= 2, E), got {f.shape}")
    return f.mean(0), np.cov(f, rowvar=False)


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray,
                     eps: float = 1e-6) -> float:
    """Fréchet distance between two Gaussians given by their means and covariances."""
    mu1, mu2 = np.atleast_1d(_as_np(mu1)), np.atleast_1d(_as_np(mu2))
    s1, s2 = np.atleast_2d(_as_np(sigma1)), np.atleast_2d(_as_np(sigma2))
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.shape[0],) * 2:
        raise ShapeError(f"frechet_distance: mismatched shapes {mu1.shape}, {s1.shape}, {mu2.shape}, {s2.shape}")
    diff = mu1 - mu2
    # tr sqrt(s1 s2) = sum of sqrt(eigenvalues of s1^1/2 s2 s1^1/2), a symmetric PSD matrix: exact for
    # covariances, a few times faster than a general matrix square root, and singular (N < E) sets
    # need no regularising offset (``eps`` is kept for the signature)
    w, v = np.linalg.eigh((s1 + s1.T) / 2.0)
    r1 = (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T
    inner = np.linalg.eigvalsh(r1 @ ((s2 + s2.T) / 2.0) @ r1)
    tr_covmean = float(np.sqrt(np.clip(inner, 0.0, None)).sum())
    d = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean)
    return max(d, 0.0)  # rounding can leave identical sets at -1e-12


def fid(feats_a, feats_b, eps: float = 1e-6) -> float:
    """Fréchet distance between Gaussian fits of two (N, E) feature sets.

    ``feats_b`` may also be a precomputed ``(mean, cov)`` tuple (the reference set's statistics).
    """
    mu1, s1 = gaussian_stats(feats_a)
    if isinstance(feats_b, tuple):
        mu2, s2 = _as_np(feats_b[0]), _as_np(feats_b[1])
    else:
        mu2, s2 = gaussian_stats(feats_b)
    return frechet_distance(mu1, s1, mu2, s2, eps)


def _poly_kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a @ b.T / a.shape[1] + 1.0) ** 3


def mmd2_unbiased(x, y) -> float:
    """Unbiased MMD² between (m, E) and (n, E) features with the KID polynomial kernel."""
    a, b = _as_np(x), _as_np(y)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or a.shape[0] < 2 or b.shape[0] < 2:
        raise ShapeError(f"mmd2_unbiased: expected (m >= 2, E) and (n >= 2, E) features, got {a.shape}, {b.shape}")
    return _mmd2_from_kernels(_poly_kernel(a, a), _poly_kernel(b, b), _poly_kernel(a, b))


def kid(feats_a, feats_b, n_subsets: int = 100, subset_size: int = 1000, seed: Optional[int] = 0) -> Tuple[float, float]:
    """(mean, std) of the unbiased MMD² over ``n_subsets`` subsets of ``min(subset_size, N_a, N_b)``
    rows drawn without replacement from each set."""
    a, b = _as_np(feats_a), _as_np(feats_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ShapeError(f"kid: expected (N, E) features of one width, got {a.shape}, {b.shape}")
    if n_subsets < 1:
        raise NinbValueError(f"kid: n_subsets must be >= 1, got {n_subsets}")
    m = min(subset_size, a.shape[0], b.shape[0])
    if m < 2:
        raise NinbValueError(f"kid: need at least 2 rows in each set, got {a.shape[0]} and {b.shape[0]}")
    rng = np.random.default_rng(seed)
    draws = [(rng.choice(a.shape[0], m, replace=False), rng.choice(b.shape[0], m, replace=False))
             for _ in range(n_subsets)]
    na, nb = a.shape[0], b.shape[0]
    if na * na + nb * nb + na * nb > KERNEL_CACHE_ENTRIES:
        v = [mmd2_unbiased(a[i], b[j]) for i, j in draws]
    else:
        v = _mmd2_subsets(a, b, draws, m, _fixed_kernel(feats_b, b))
    return float(np.mean(v)), float(np.std(v))


_FIXED_KERNEL: list = []


def _fixed_kernel(source, b: np.ndarray) -> Optional[np.ndarray]:
    """The kernel of a read-only second set (the shipped reference sample: the same in every call of
    a merge), computed once; None for any other set."""
    if not (isinstance(source, np.ndarray) and not source.flags.writeable):
        return None
    if not _FIXED_KERNEL or _FIXED_KERNEL[0] is not source:
        _FIXED_KERNEL[:] = [source, _poly_kernel(b, b)]
    return _FIXED_KERNEL[1]


def _mmd2_subsets(a: np.ndarray, b: np.ndarray, draws, m: int, kbb: Optional[np.ndarray] = None) -> np.ndarray:
    """The unbiased MMD² of every subset pair at once: each subset is a 0/1 indicator column, so its
    kernel sums are ``u^T K u`` of the full kernels, computed once (the same sums as
    :func:`mmd2_unbiased` on the subsets, a few times faster)."""
    ua = np.zeros((a.shape[0], len(draws)))
    ub = np.zeros((b.shape[0], len(draws)))
    for s, (i, j) in enumerate(draws):
        ua[i, s] = 1.0
        ub[j, s] = 1.0

    def within(k: np.ndarray, u: np.ndarray) -> np.ndarray:
        return ((u * (k @ u)).sum(0) - np.diag(k) @ u) / (m * (m - 1))

    kab = _poly_kernel(a, b)
    kbb = _poly_kernel(b, b) if kbb is None else kbb
    return within(_poly_kernel(a, a), ua) + within(kbb, ub) - 2.0 * (ua * (kab @ ub)).sum(0) / (m * m)


#: ``kid`` computes the three full kernel matrices once when they hold at most this many entries (~400 MB)
KERNEL_CACHE_ENTRIES = 50_000_000


def _mmd2_from_kernels(kxx: np.ndarray, kyy: np.ndarray, kxy: np.ndarray) -> float:
    m, n = kxx.shape[0], kyy.shape[0]
    return float((kxx.sum() - np.trace(kxx)) / (m * (m - 1)) + (kyy.sum() - np.trace(kyy)) / (n * (n - 1))
                 - 2.0 * kxy.mean())


def _pairs(n: int, n_pairs: int, rng: np.random.Generator) -> Tuple[np.ndarray, np.ndarray]:
    if n < 2:
        raise NinbValueError(f"need at least 2 items to draw pairs, got {n}")
    if n >= n_pairs:
        return rng.choice(n, n_pairs, replace=False), rng.choice(n, n_pairs, replace=False)
    a = rng.integers(0, n, n_pairs)
    b = (a + rng.integers(1, n, n_pairs)) % n  # uniform over the other items
    return a, b


def diversity(feats, n_pairs: int = 300, seed: Optional[int] = 0) -> float:
    """Mean L2 distance between ``n_pairs`` random pairs of the (N, E) features."""
    f = _as_np(feats)
    if f.ndim != 2:
        raise ShapeError(f"diversity: expected (N, E) features, got {f.shape}")
    a, b = _pairs(f.shape[0], n_pairs, np.random.default_rng(seed))
    return float(np.linalg.norm(f[a] - f[b], axis=1).mean())


def multimodality(feats_per_condition, n_pairs: int = 10, seed: Optional[int] = 0) -> float:
    """Mean L2 distance between pairs of repeats of the same condition: features (C, R, E)."""
    f = _as_np(feats_per_condition)
    if f.ndim != 3 or f.shape[1] < 2:
        raise ShapeError(f"multimodality: expected (C, R >= 2, E) features, got {f.shape}")
    rng = np.random.default_rng(seed)
    dists = []
    for c in range(f.shape[0]):
        a, b = _pairs(f.shape[1], n_pairs, rng)
        dists.append(np.linalg.norm(f[c, a] - f[c, b], axis=1).mean())
    return float(np.mean(dists))


def accuracy_topk(logits, labels, k: int = 1) -> float:
    """Fraction of rows of (N, C) logits whose label (N,) is among the k highest scores."""
    lg = _as_np(logits)
    lb = _as_np(labels, np.int64).reshape(-1)
    if lg.ndim != 2 or lg.shape[0] != lb.shape[0]:
        raise ShapeError(f"accuracy_topk: logits {lg.shape} do not match labels {lb.shape}")
    if k < 1:
        raise NinbValueError(f"accuracy_topk: k must be >= 1, got {k}")
    k = min(k, lg.shape[1])
    if lg.shape[0] == 0:
        return float("nan")
    top = np.argpartition(-lg, k - 1, axis=1)[:, :k] if k < lg.shape[1] else np.tile(np.arange(lg.shape[1]), (lg.shape[0], 1))
    return float((top == lb[:, None]).any(axis=1).mean())


def ci95(values: Sequence[float]) -> float:
    """Half-width of the 95 % interval of the mean over R repeats: 1.96 * std / sqrt(R)."""
    v = _as_np(values).reshape(-1)
    if v.size == 0:
        raise NinbValueError("ci95: no values")
    return float(1.96 * v.std() / np.sqrt(v.size))


def mean_ci(values: Sequence[float]) -> dict:
    """``{"mean": ..., "ci95": ...}`` of repeated measurements (the results.json cell)."""
    v = _as_np(values).reshape(-1)
    return {"mean": float(v.mean()), "ci95": ci95(v)}


def ratio_of_means_draws(num, den, draws: int = 2000, seed: int = 0) -> np.ndarray:
    """``draws`` bootstrap values of ``mean(num[i]) / mean(den[i])``, items ``i`` resampled with replacement.

    ``num`` and ``den`` are per-item values of one length (for the spread ratio: per condition, the mean
    pairwise distance of its samples and their mean distance to the ground truth). The resampled items
    depend only on ``(len(num), draws, seed)``.
    """
    a, b = _as_np(num).reshape(-1), _as_np(den).reshape(-1)
    if a.size == 0 or a.shape != b.shape:
        raise ShapeError(f"ratio_of_means_draws: num {a.shape} and den {b.shape} must be one non-empty length")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise NinbValueError(f"ratio_of_means_draws: draws must be a whole number >= 1, got {draws!r}")
    idx = np.random.default_rng(seed).integers(0, a.size, size=(draws, a.size))
    return a[idx].mean(axis=1) / np.maximum(b[idx].mean(axis=1), 1e-12)


def percentile_interval(values, level: float = 0.95) -> Tuple[float, float]:
    """The central ``level`` interval of bootstrap ``values`` (percentiles)."""
    v = _as_np(values).reshape(-1)
    if v.size == 0:
        raise NinbValueError("percentile_interval: no values")
    if not 0.0 < level < 1.0:
        raise NinbValueError(f"percentile_interval: level must be in (0, 1), got {level!r}")
    tail = 50.0 * (1.0 - level)
    return float(np.percentile(v, tail)), float(np.percentile(v, 100.0 - tail))
