"""Metrics vs plain numpy/scipy re-implementations of the reference formulas."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import uniform_filter1d

from ninb import metrics as M
from ninb.errors import NinbValueError, ShapeError


def jerk_ref(pos):
    d3 = pos[:, 3:] - 3 * pos[:, 2:-1] + 3 * pos[:, 1:-2] - pos[:, :-3]
    return np.abs(d3).sum(-1).max(-1)


def skating_ref(pos, feet, fps, h_thr, v_thr, mode, avg, up=1):
    """CondMDI calculate_skating_ratio, generalised (numpy + scipy)."""
    horiz = [a for a in range(3) if a != up]
    fp = pos[:, :, feet]  # B T F 3
    v = np.linalg.norm(fp[:, 1:][..., horiz] - fp[:, :-1][..., horiz], axis=-1) * fps  # B T-1 F
    h = fp[..., up]
    contact = (h[:, :-1] < h_thr) & (h[:, 1:] < h_thr)
    sk = contact & (v > v_thr)
    if avg is not None:
        vbar = uniform_filter1d(v, avg, axis=1, mode="constant")
        sk &= vbar > v_thr
    frame = sk.all(-1) if mode == "both" else sk.any(-1)
    return frame.sum(1) / (pos.shape[1] - 1)


def rand_motion(rng, b, t, j, scale=0.05):
    # random walk near the ground so that contacts and sliding both occur
    steps = rng.normal(scale=scale, size=(b, t, j, 3))
    pos = np.cumsum(steps, axis=1)
    pos[..., 1] = np.abs(pos[..., 1]) * rng.uniform(0.2, 1.5)
    return pos


@settings(max_examples=50, deadline=None)
@given(b=st.integers(0, 4), t=st.integers(4, 40), j=st.integers(1, 24), seed=st.integers(0, 2**31 - 1))
def test_jerk_family(b, t, j, seed):
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(b, t, j, 3))
    got = M.jerk(pos)
    assert got.shape == (b, t - 3)
    np.testing.assert_allclose(got, jerk_ref(pos), rtol=1e-12, atol=1e-12)
    if b:
        curve = jerk_ref(pos).mean(0)
        assert M.peak_jerk(pos) == pytest.approx(curve.max(), rel=1e-12)
        assert M.auj(pos, 0.033) == pytest.approx(np.abs(curve - 0.033).sum(), rel=1e-12)
        ref = rng.random(t - 3)
        assert M.auj(pos, ref) == pytest.approx(np.abs(curve - ref).sum(), rel=1e-12)


def test_jerk_known_value_and_float32():
    t = np.arange(10, dtype=np.float64)
    pos = np.zeros((1, 10, 2, 3))
    pos[0, :, 0, 0] = t**3  # jerk 6
    pos[0, :, 1, 2] = -2 * t**3  # jerk 12 -> max
    np.testing.assert_allclose(M.jerk(pos), 12.0)
    j32 = M.jerk(pos.astype(np.float32))
    assert j32.dtype == np.float32


@settings(max_examples=60, deadline=None)
@given(
    b=st.integers(1, 4),
    t=st.integers(2, 50),
    seed=st.integers(0, 2**31 - 1),
    preset=st.sampled_from(["paper", "condmdi"]),
    avg=st.sampled_from([None, 1, 2, 4, 5]),
    mode=st.sampled_from(["both", "either"]),
    up=st.sampled_from([0, 1, 2]),
)
def test_foot_skating_vs_reference(b, t, seed, preset, avg, mode, up):
    rng = np.random.default_rng(seed)
    pos = rand_motion(rng, b, t, 22)
    if up == 2:
        pos = pos[..., [0, 2, 1]]
    got = M.foot_skating_ratio(pos, [10, 11], 20.0, preset=preset, up_axis=up, avg_window=avg, mode=mode)
    cfg = M.SKATING_PRESETS[preset]
    ref = skating_ref(pos, [10, 11], 20.0, cfg["height_threshold"], cfg["velocity_threshold"], mode, avg, up)
    assert got.shape == (b,)
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_foot_skating_presets_known_values():
    # foot 0 slides on the ground at 0.3 m/s, foot 1 stands still: paper (both) -> 0,
    # "either" at 0.2 m/s -> 1, condmdi (0.5 m/s) -> 0
    t = 21
    pos = np.zeros((1, t, 2, 3))
    pos[0, :, 0, 0] = np.arange(t) * 0.3 / 20
    assert M.foot_skating_ratio(pos, [0, 1], 20)[0] == 0.0
    assert M.foot_skating_ratio(pos, [0, 1], 20, mode="either")[0] == 1.0
    assert M.foot_skating_ratio(pos, [0, 1], 20, preset="condmdi")[0] == 0.0
    pos[0, :, 1, 2] = np.arange(t) * 0.3 / 20  # now both slide
    assert M.foot_skating_ratio(pos, [0, 1], 20)[0] == 1.0
    pos[0, 10:, :, 1] = 0.2  # lifted from frame 10: contact needs h[t] and h[t+1]
    assert M.foot_skating_ratio(pos, [0, 1], 20)[0] == pytest.approx(9 / 20)


@settings(max_examples=50, deadline=None)
@given(b=st.integers(1, 4), t=st.integers(1, 30), j=st.integers(1, 24), seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["shared", "per", "mask"]))
def test_keyframe_error_and_mpjpe(b, t, j, seed, kind):
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(b, t, j, 3))
    gt = rng.normal(size=(b, t, j, 3))
    k = int(rng.integers(1, t + 1))
    if kind == "shared":
        kf = np.sort(rng.choice(t, size=k, replace=False))
        idx = np.broadcast_to(kf, (b, k))
    elif kind == "per":
        idx = np.stack([np.sort(rng.choice(t, size=k, replace=False)) for _ in range(b)])
        kf = idx
    else:
        mask = rng.random((b, t)) < 0.3
        mask[:, 0] = True
        kf = mask
        idx = None
    err = np.linalg.norm(pos - gt, axis=-1).mean(-1)  # B T
    if idx is not None:
        ref = np.take_along_axis(err, idx, axis=1).mean(1)
    else:
        ref = np.array([err[i, mask[i]].mean() for i in range(b)])
    np.testing.assert_allclose(M.keyframe_error(pos, gt, kf), ref, rtol=1e-12)
    np.testing.assert_allclose(M.mpjpe(pos, gt), err.mean(1), rtol=1e-12)


def fast_npss_ref(gt_seq, pred_seq):
    """LAFAN1 benchmarks.fast_npss, transcribed."""
    gt_f = np.real(np.fft.fft(gt_seq, axis=1))
    pr_f = np.real(np.fft.fft(pred_seq, axis=1))
    gt_p, pr_p = gt_f**2, pr_f**2
    gt_tot, pr_tot = gt_p.sum(1), pr_p.sum(1)
    gt_n, pr_n = gt_p / gt_tot[:, None, :], pr_p / pr_tot[:, None, :]
    emd = np.linalg.norm(np.cumsum(pr_n, 1) - np.cumsum(gt_n, 1), ord=1, axis=1)
    return np.average(emd, weights=gt_tot)


def test_lafan1_metrics():
    rng = np.random.default_rng(7)
    b, t, j = 3, 12, 5
    q = rng.normal(size=(b, t, j, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    g = q + rng.normal(scale=0.05, size=q.shape)
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    assert M.npss(q, g) == pytest.approx(fast_npss_ref(g.reshape(b, t, -1), q.reshape(b, t, -1)), rel=1e-12)
    assert M.npss(g, g) == pytest.approx(0.0, abs=1e-12)
    # l2q is sign invariant and zero for the same rotations
    signs = rng.choice([-1.0, 1.0], size=(b, t, j, 1))
    assert M.l2q(q * signs, q) == pytest.approx(0.0, abs=1e-12)
    ref = np.mean(np.sqrt(np.sum((q - g) ** 2, axis=(2, 3))))
    assert M.l2q(q, g) == pytest.approx(ref, rel=1e-9)
    # l2p with LAFAN1 normalisation
    p, gp = rng.normal(size=(b, t, j, 3)), rng.normal(size=(b, t, j, 3))
    mu, sd = rng.normal(size=j * 3), rng.uniform(0.5, 2, size=j * 3)
    pn = (p.reshape(b, t, -1) - mu) / sd
    gn = (gp.reshape(b, t, -1) - mu) / sd
    assert M.l2p(p, gp, mu, sd) == pytest.approx(np.mean(np.linalg.norm(pn - gn, axis=-1)), rel=1e-12)
    assert M.l2p(p, gp, mu.reshape(1, -1, 1), sd.reshape(1, -1, 1)) == pytest.approx(M.l2p(p, gp, mu, sd))
    assert M.l2p(p, gp) == pytest.approx(np.mean(np.linalg.norm((p - gp).reshape(b, t, -1), axis=-1)), rel=1e-12)


def test_errors():
    pos = np.zeros((2, 6, 3, 3))
    with pytest.raises(ShapeError, match=r"pos: expected shape \(B, T, J, 3\)"):
        M.jerk(pos[..., :2])
    with pytest.raises(ShapeError, match="T >= 4"):
        M.jerk(pos[:, :3])
    with pytest.raises(ShapeError, match="gt_pos: expected shape"):
        M.mpjpe(pos, pos[:1])
    with pytest.raises(ShapeError, match="pos: expected dtype"):
        M.mpjpe(pos.astype(np.int32), pos)
    bad = pos.copy()
    bad[1, 2, 0, 1] = np.nan
    with pytest.raises(NinbValueError, match="pos: contains NaN"):
        M.jerk(bad)
    with pytest.raises(NinbValueError, match="gt_pos: contains NaN"):
        M.keyframe_error(pos, bad, [2])
    with pytest.raises(NinbValueError, match="gt_pos: contains NaN"):
        M.keyframe_error(pos, bad, np.isin(np.arange(6), [1, 2])[None].repeat(2, 0) | np.eye(2, 6, dtype=bool))
    with pytest.raises(NinbValueError, match="pos: contains NaN"):
        M.foot_skating_ratio(bad, [0], 20)
    # documented: only the data a metric reads is checked
    assert np.isfinite(M.keyframe_error(pos, bad, [0])).all()
    assert np.isfinite(M.foot_skating_ratio(bad, [1], 20)).all()
    with pytest.raises(NinbValueError, match=r"key_frames: indices must be in \[0, 6\)"):
        M.keyframe_error(pos, pos, [0, 6])
    with pytest.raises(ShapeError, match=r"key_frames: expected a bool mask of shape \(2, 6\)"):
        M.keyframe_error(pos, pos, np.ones((2, 5), dtype=bool))
    with pytest.raises(NinbValueError, match="key_frames: sample 1 has no keyframes"):
        m = np.zeros((2, 6), dtype=bool)
        m[0, 0] = True
        M.keyframe_error(pos, pos, m)
    with pytest.raises(NinbValueError, match="feet"):
        M.foot_skating_ratio(pos, [3], 20)
    with pytest.raises(NinbValueError, match="preset"):
        M.foot_skating_ratio(pos, [0], 20, preset="nope")
    with pytest.raises(NinbValueError, match="preset"):  # unhashable: a typed error, not TypeError
        M.foot_skating_ratio(pos, [0], 20, preset=["paper"])
    with pytest.raises(NinbValueError, match="overrides"):
        M.foot_skating_ratio(pos, [0], 20, threshold=1)
    with pytest.raises(NinbValueError, match="mode"):
        M.foot_skating_ratio(pos, [0], 20, mode="all")
    with pytest.raises(ShapeError, match="reference_jerk"):
        M.auj(pos, np.zeros(5))
    with pytest.raises(ShapeError, match="gt_global_quat"):
        M.l2q(np.zeros((1, 2, 3, 4)), np.zeros((1, 2, 2, 4)))
    with pytest.raises(NinbValueError, match="std"):
        M.l2p(pos, pos, np.zeros(9), np.zeros(9))


def test_float32_agrees_with_float64_and_layouts():
    """float32 input (widened to float64 as it is read) vs float64; strided /
    Fortran-order input (copied, not read in place) gives the same numbers as
    C-ordered input."""
    rng = np.random.default_rng(11)
    pos = rand_motion(rng, 40, 20, 22)
    gt = pos + rng.normal(scale=0.01, size=pos.shape)
    p32, g32 = pos.astype(np.float32), gt.astype(np.float32)
    r64 = p32.astype(np.float64), g32.astype(np.float64)
    kf = [0, 5, 19]
    np.testing.assert_allclose(M.jerk(p32), M.jerk(r64[0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(M.mpjpe(p32, g32), M.mpjpe(*r64), rtol=1e-5)
    np.testing.assert_allclose(M.keyframe_error(p32, g32, kf), M.keyframe_error(*r64, kf), rtol=1e-5)
    assert M.mpjpe(p32, g32).dtype == np.float32
    for x, y in [(p32, g32), (pos, gt)]:
        wide = np.zeros(x.shape[:3] + (6,), x.dtype)
        wide[..., ::2] = x
        strided = wide[..., ::2]  # non-contiguous view
        fort = np.asfortranarray(x)
        for v in (strided, fort, x[::-1][::-1]):
            np.testing.assert_array_equal(M.jerk(v), M.jerk(x))
            np.testing.assert_array_equal(M.mpjpe(v, y), M.mpjpe(x, y))
            np.testing.assert_array_equal(M.keyframe_error(v, y, kf), M.keyframe_error(x, y, kf))
            np.testing.assert_array_equal(
                M.foot_skating_ratio(v, [10, 11], 20, preset="condmdi"), M.foot_skating_ratio(x, [10, 11], 20, preset="condmdi")
            )


@settings(max_examples=60, deadline=None)
@given(b=st.integers(1, 3), t=st.integers(4, 60), j=st.integers(1, 30), seed=st.integers(0, 2**31 - 1))
def test_float32_kernels_vs_float64_reference(b, t, j, seed):
    """float32 input against the float64 numpy references on the same
    (float32-rounded) values, for joint counts below, at and past the kernels'
    blocks of 8 joints (and their remainders)."""
    rng = np.random.default_rng(seed)
    p32 = rand_motion(rng, b, t, j).astype(np.float32)
    g32 = (p32 + rng.normal(scale=0.02, size=p32.shape)).astype(np.float32)
    p64, g64 = p32.astype(np.float64), g32.astype(np.float64)
    np.testing.assert_allclose(M.jerk(p32), jerk_ref(p64), rtol=1e-5, atol=1e-6)
    err = np.linalg.norm(p64 - g64, axis=-1).mean(-1)  # B T
    np.testing.assert_allclose(M.mpjpe(p32, g32), err.mean(1), rtol=1e-5)
    kf = np.sort(rng.choice(t, size=int(rng.integers(1, t + 1)), replace=False))
    np.testing.assert_allclose(M.keyframe_error(p32, g32, kf), err[:, kf].mean(1), rtol=1e-5)


def test_nan_reported_on_big_and_small_inputs():
    # large calls release the GIL and split the batch over rayon's pool, small ones do
    # not: both report NaN (the big shape is above the kernels' parallel
    # threshold of 2**20 values read, also for skating's one foot)
    rng = np.random.default_rng(5)
    for b, t in ((2, 16), (1200, 64)):
        pos = rng.normal(size=(b, t, 22, 3)).astype(np.float32)
        bad = pos.copy()
        bad[-1, -1, -1, -1] = np.inf
        with pytest.raises(NinbValueError, match="pos: contains NaN"):
            M.jerk(bad)
        with pytest.raises(NinbValueError, match="pos: contains NaN"):
            M.mpjpe(bad, pos)
        with pytest.raises(NinbValueError, match="gt_pos: contains NaN"):
            M.mpjpe(pos, bad)
        with pytest.raises(NinbValueError, match="gt_pos: contains NaN"):
            M.keyframe_error(pos, bad, [t - 1])
        assert np.isfinite(M.keyframe_error(pos, bad, [t - 2])).all()
        with pytest.raises(NinbValueError, match="pos: contains NaN"):
            M.foot_skating_ratio(bad, [21], 20)
        assert np.isfinite(M.foot_skating_ratio(bad, [10, 11], 20)).all()


@settings(max_examples=80, deadline=None)
@given(
    b=st.integers(1, 3),
    t=st.integers(2, 12),
    avg=st.integers(1, 15),
    seed=st.integers(0, 2**31 - 1),
    mode=st.sampled_from(["both", "either"]),
    on_edge=st.booleans(),
)
def test_foot_skating_window_matches_scipy_bit_for_bit(b, t, avg, seed, mode, on_edge):
    """The O(T) running-sum window vs scipy uniform_filter1d (mode='constant'),
    also for T - 1 < window; with the velocity threshold set to one of scipy's
    own window means, a one-ulp difference would flip that frame."""
    rng = np.random.default_rng(seed)
    pos = rand_motion(rng, b, t, 3, scale=0.03)
    pos[..., 1] *= 0.02  # mostly in contact
    feet = [0, 2]
    v_thr = 0.3
    if on_edge:
        fp = pos[:, :, feet]
        v = np.linalg.norm(fp[:, 1:][..., [0, 2]] - fp[:, :-1][..., [0, 2]], axis=-1) * 20.0
        vbar = uniform_filter1d(v, avg, axis=1, mode="constant")
        v_thr = float(vbar.flat[rng.integers(vbar.size)])
    got = M.foot_skating_ratio(pos, feet, 20.0, preset="condmdi", avg_window=avg, mode=mode, velocity_threshold=v_thr)
    ref = skating_ref(pos, feet, 20.0, 0.05, v_thr, mode, avg)
    np.testing.assert_array_equal(got, ref)


def test_foot_skating_large_batch_and_layouts():
    # big enough for the parallel path; same numbers as per-sample calls
    rng = np.random.default_rng(9)
    pos = rand_motion(rng, 70, 64, 22)
    for preset in ("paper", "condmdi"):
        got = M.foot_skating_ratio(pos, [10, 11, 7], 20.0, preset=preset)
        cfg = M.SKATING_PRESETS[preset]
        ref = skating_ref(pos, [10, 11, 7], 20.0, cfg["height_threshold"], cfg["velocity_threshold"], cfg["mode"], cfg["avg_window"])
        np.testing.assert_array_equal(got, ref)
        one = np.concatenate([M.foot_skating_ratio(pos[i : i + 1], [10, 11, 7], 20.0, preset=preset) for i in range(70)])
        np.testing.assert_array_equal(got, one)


@settings(max_examples=40, deadline=None)
@given(b=st.integers(0, 4), t=st.integers(1, 20), seed=st.integers(0, 2**31 - 1), dt=st.sampled_from([np.int64, np.int32, np.uint8]))
def test_keyframe_error_index_and_mask_paths_agree(b, t, seed, dt):
    """Indices (K,) / (B, K) (native index path, with duplicates) and the bool
    mask path give the same numbers, in float32 and float64."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(b, t, 9, 3))
    gt = pos + rng.normal(scale=0.1, size=pos.shape)
    per = rng.integers(0, t, size=(b, 5)).astype(dt)
    shared = rng.integers(0, t, size=4).astype(dt)
    for kf in (shared, per, list(shared)):
        idx = np.broadcast_to(np.asarray(kf), (b, np.asarray(kf).shape[-1]))
        mask = np.zeros((b, t), dtype=bool)
        np.put_along_axis(mask, idx.astype(np.int64), True, axis=1)
        for x, y in ((pos, gt), (pos.astype(np.float32), gt.astype(np.float32))):
            np.testing.assert_array_equal(M.keyframe_error(x, y, kf), M.keyframe_error(x, y, mask))
            np.testing.assert_array_equal(M.keyframe_error(x, y, kf), M.keyframe_error(x, y, np.asfortranarray(mask)))


def test_keyframe_error_index_errors():
    pos = np.zeros((2, 6, 3, 3))
    with pytest.raises(NinbValueError, match=r"key_frames: indices must be in \[0, 6\), got range \[-1, 2\]"):
        M.keyframe_error(pos, pos, [-1, 2])
    with pytest.raises(NinbValueError, match=r"key_frames: indices must be in \[0, 6\), got range \[0, 9\]"):
        M.keyframe_error(pos, pos, np.array([[0, 1], [9, 2]]))
    with pytest.raises(ShapeError, match=r"key_frames: expected shape \(K,\), \(2, K\) or a bool mask \(2, 6\), got \(3, 1\)"):
        M.keyframe_error(pos, pos, np.zeros((3, 1), dtype=np.int64))
    with pytest.raises(ShapeError, match="key_frames: expected integer indices"):
        M.keyframe_error(pos, pos, [0.5])
    with pytest.raises(NinbValueError, match="key_frames: sample 0 has no keyframes"):
        M.keyframe_error(pos, pos, [])
    with pytest.raises(NinbValueError, match="key_frames: sample 0 has no keyframes"):
        M.keyframe_error(pos, pos, np.zeros((2, 0), dtype=np.int64))
    assert M.keyframe_error(pos[:0], pos[:0], [0, 99]).shape == (0,)
    import torch

    assert M.keyframe_error(pos, pos, torch.tensor([1, 3])).shape == (2,)
