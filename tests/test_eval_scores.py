"""Known cases of the distribution metrics (FID, Diversity, Multimodality), top-k accuracy and ci95."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from ninb.errors import NinbValueError, ShapeError
from ninb.eval.scores import (accuracy_topk, ci95, diversity, fid, frechet_distance, gaussian_stats, mean_ci,
                               multimodality, percentile_interval, ratio_of_means_draws)


def test_fid_identical_sets_is_zero():
    x = np.random.default_rng(0).normal(size=(200, 16))
    assert fid(x, x) == pytest.approx(0.0, abs=1e-6)
    # a translated copy: exactly the squared mean shift
    shift = np.arange(16) * 0.1
    assert fid(x, x + shift) == pytest.approx(float(shift @ shift), rel=1e-6, abs=1e-6)


def test_frechet_distance_analytic_gaussians():
    # diagonal covariances: d = |mu1-mu2|^2 + sum (sqrt(a) - sqrt(b))^2
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 2.0])
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 1.0])
    want = 1 + 4 + 0 + (1 - 2) ** 2 + (2 - 1) ** 2 + (3 - 1) ** 2
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(want, rel=1e-9)
    # a full covariance against the identity: tr(S) + d - 2 tr(S^1/2)
    rng = np.random.default_rng(1)
    q = linalg.qr(rng.normal(size=(4, 4)))[0]
    s = q @ np.diag([0.5, 1.0, 2.0, 3.0]) @ q.T
    want = (0.5 + 1 + 2 + 3) + 4 - 2 * (np.sqrt([0.5, 1.0, 2.0, 3.0]).sum())
    assert frechet_distance(np.zeros(4), s, np.zeros(4), np.eye(4)) == pytest.approx(want, rel=1e-8)


def test_fid_samples_converge_to_analytic_value():
    rng = np.random.default_rng(2)
    a = rng.normal(0.0, 1.0, size=(20000, 3))
    b = rng.normal(0.5, 2.0, size=(20000, 3))
    want = 3 * 0.25 + 3 * (1 - 2) ** 2
    assert fid(a, b) == pytest.approx(want, rel=0.03)
    # precomputed reference statistics give the same value
    assert fid(a, gaussian_stats(b)) == pytest.approx(fid(a, b), rel=1e-12)


def test_fid_singular_covariances_are_finite_and_real():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(10, 32))  # rank 9 < 32
    b = rng.normal(size=(12, 32))
    d = fid(a, b)
    assert np.isfinite(d) and isinstance(d, float) and d > 0
    # degenerate: all rows equal (zero covariance) -> mean shift only
    z = np.ones((5, 4))
    assert fid(z, z + 1.0) == pytest.approx(4.0, abs=1e-4)


def test_fid_rejects_bad_shapes():
    with pytest.raises(ShapeError):
        fid(np.zeros((1, 3)), np.zeros((5, 3)))
    with pytest.raises(ShapeError):
        fid(np.zeros((5, 3)), np.zeros((5, 4)))


def test_diversity_of_known_sets():
    # two points at distance 5: every pair of distinct items is 5 apart
    two = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert diversity(two, n_pairs=300, seed=0) == pytest.approx(5.0)
    # a constant set has no diversity
    assert diversity(np.ones((400, 3)), n_pairs=300) == 0.0
    # unit simplex corners: all pairwise distances sqrt(2) except self pairs (drawn without replacement
    # independently, so a few coincide) -> close to sqrt(2) from below
    eye = np.eye(500)
    d = diversity(eye, n_pairs=300, seed=1)
    assert np.sqrt(2) * 0.97 < d <= np.sqrt(2) + 1e-12
    # deterministic for a seed, different for another
    x = np.random.default_rng(0).normal(size=(600, 8))
    assert diversity(x, seed=3) == diversity(x, seed=3)
    assert diversity(x, seed=3) != diversity(x, seed=4)
    # Gaussian N(0, I_E): E|a-b| ~ sqrt(2E)
    assert diversity(x, n_pairs=300, seed=0) == pytest.approx(np.sqrt(16), rel=0.1)


def test_multimodality_known_set():
    # condition c has repeats at 0 and at distance c+1: every distinct pair is (c+1) apart
    feats = np.zeros((3, 2, 4))
    for c in range(3):
        feats[c, 1, 0] = c + 1
    assert multimodality(feats, n_pairs=10, seed=0) == pytest.approx((1 + 2 + 3) / 3)
    # identical repeats -> 0
    assert multimodality(np.ones((4, 10, 3)), n_pairs=10) == 0.0
    with pytest.raises(ShapeError):
        multimodality(np.zeros((3, 1, 4)))


def test_accuracy_topk():
    logits = np.array([[0.1, 0.7, 0.2], [0.5, 0.3, 0.2], [0.2, 0.3, 0.5], [0.6, 0.3, 0.1]])
    labels = np.array([1, 1, 0, 2])
    assert accuracy_topk(logits, labels, 1) == pytest.approx(0.25)
    assert accuracy_topk(logits, labels, 2) == pytest.approx(0.5)
    assert accuracy_topk(logits, labels, 3) == 1.0
    assert accuracy_topk(logits, labels, 10) == 1.0
    with pytest.raises(ShapeError):
        accuracy_topk(logits, labels[:3], 1)
    with pytest.raises(NinbValueError):
        accuracy_topk(logits, labels, 0)


def test_ci95():
    v = [1.0, 2.0, 3.0, 4.0]
    assert ci95(v) == pytest.approx(1.96 * np.std(v) / 2.0)
    assert ci95([3.0]) == 0.0
    assert ci95([2.0, 2.0, 2.0]) == 0.0
    assert mean_ci(v) == {"mean": 2.5, "ci95": pytest.approx(1.96 * np.sqrt(1.25) / 2)}
    with pytest.raises(NinbValueError):
        ci95([])


def test_ratio_of_means_draws_against_a_direct_bootstrap():
    """Each draw is the ratio of means of one resample of the items; equal per-item ratios give a
    degenerate interval; the same (n, draws, seed) resample the same items, so paired differences
    of two runs on the same conditions vanish when the runs agree."""
    rng = np.random.default_rng(3)
    num, den = rng.uniform(1, 2, 16), rng.uniform(2, 3, 16)
    got = ratio_of_means_draws(num, den, draws=50, seed=7)
    idx = np.random.default_rng(7).integers(0, 16, size=(50, 16))
    want = np.array([num[i].mean() / den[i].mean() for i in idx])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    lo, hi = percentile_interval(got)
    assert lo < num.mean() / den.mean() < hi
    flat = ratio_of_means_draws(np.full(16, 0.7), np.ones(16), draws=100)
    assert percentile_interval(flat) == pytest.approx((0.7, 0.7))
    same = ratio_of_means_draws(num, den, draws=50, seed=7) - got
    assert np.all(same == 0.0)
    # fewer conditions, a wider interval (the spread ratio on 16 vs 256 conditions)
    few = np.subtract(*reversed(percentile_interval(ratio_of_means_draws(num[:8], den[:8], seed=1))))
    many_n, many_d = rng.uniform(1, 2, 256), rng.uniform(2, 3, 256)
    many = np.subtract(*reversed(percentile_interval(ratio_of_means_draws(many_n, many_d, seed=1))))
    assert many < few


def test_bootstrap_helpers_refuse_bad_input():
    with pytest.raises(ShapeError, match="one non-empty length"):
        ratio_of_means_draws(np.ones(3), np.ones(4))
    with pytest.raises(ShapeError):
        ratio_of_means_draws(np.ones(0), np.ones(0))
    for bad in (0, -1, 2.5, True):
        with pytest.raises(NinbValueError, match="draws"):
            ratio_of_means_draws(np.ones(3), np.ones(3), draws=bad)
    with pytest.raises(NinbValueError, match="no values"):
        percentile_interval([])
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(NinbValueError, match="level"):
            percentile_interval([1.0, 2.0], level=bad)


def test_kid_against_a_read_only_reference_computes_its_kernel_once_with_the_same_bits(monkeypatch):
    from ninb.eval import scores

    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(30, 8)), rng.normal(size=(60, 8)) + 0.2
    fixed = b.copy()
    fixed.setflags(write=False)
    want = scores.kid(a, b, n_subsets=9, subset_size=20, seed=3)  # a writeable set: never cached
    calls = []
    real_kernel = scores._poly_kernel
    monkeypatch.setattr(scores, "_poly_kernel", lambda x, y: calls.append(y.shape) or real_kernel(x, y))
    got = [scores.kid(a2, fixed, n_subsets=9, subset_size=20, seed=3) for a2 in (a, a, a[:25])]
    assert sum(1 for s in calls if s == (60, 8)) == 3 + 1  # K(a, b) per call, K(b, b) once
    assert got[0] == want and got[1] == want  # bit for bit
    assert got[2] == scores.kid(a[:25], b, n_subsets=9, subset_size=20, seed=3)
