"""FK, SLERP reference and keyframe weights vs independent float64 references."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from ninb.errors import NinbValueError, ShapeError
from ninb.kinematics import (
    forward_kinematics,
    keyframe_weights,
    slerp_reference,
    slerp_reference_batched,
)

lead_shapes = st.lists(st.integers(0, 3), min_size=0, max_size=2).map(tuple)


def random_skeleton(rng, j):
    parents = np.array([-1] + [int(rng.integers(-1, k)) if rng.random() < 0.05 else int(rng.integers(0, k)) for k in range(1, j)])
    offsets = rng.normal(size=(j, 3))
    return parents, offsets


def fk_reference(q, root, offsets, parents):
    """Plain loop FK with scipy rotations (float64)."""
    lead = q.shape[:-2]
    j = q.shape[-2]
    qf = q.reshape(-1, j, 4)
    rf = root.reshape(-1, 3)
    pos = np.zeros((qf.shape[0], j, 3))
    rot = np.zeros((qf.shape[0], j, 4))
    for b in range(qf.shape[0]):
        g = [None] * j
        for k in range(j):
            loc = Rotation.from_quat(qf[b, k])
            p = parents[k]
            if p < 0:
                g[k] = loc
                pos[b, k] = rf[b] + offsets[k]
            else:
                g[k] = g[p] * loc
                pos[b, k] = pos[b, p] + g[p].apply(offsets[k])
            rot[b, k] = g[k].as_quat()
    return pos.reshape(lead + (j, 3)), rot.reshape(lead + (j, 4))


def same_rot(a, b, tol=1e-9):
    return np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1) < tol)


@settings(max_examples=60, deadline=None)
@given(lead=lead_shapes, j=st.integers(1, 60), seed=st.integers(0, 2**31 - 1))
def test_fk_matches_loop_reference(lead, j, seed):
    rng = np.random.default_rng(seed)
    parents, offsets = random_skeleton(rng, j)
    q = rng.normal(size=lead + (j, 4)) * rng.uniform(0.5, 2.0)  # unnormalised on purpose
    root = rng.normal(size=lead + (3,))
    pos, rot = forward_kinematics(q, root, offsets, parents)
    assert pos.shape == lead + (j, 3) and rot.shape == lead + (j, 4)
    assert pos.dtype == np.float64
    if q.size:
        rpos, rrot = fk_reference(q / np.linalg.norm(q, axis=-1, keepdims=True), root, offsets, parents)
        np.testing.assert_allclose(pos, rpos, atol=1e-9)
        assert same_rot(rot, rrot)
        np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-12)


def test_fk_float32_follows_input_and_is_close():
    rng = np.random.default_rng(1)
    parents, offsets = random_skeleton(rng, 22)
    q = rng.normal(size=(4, 5, 22, 4))
    root = rng.normal(size=(4, 5, 3))
    p64, r64 = forward_kinematics(q, root, offsets, parents)
    p32, r32 = forward_kinematics(q.astype(np.float32), root.astype(np.float32), offsets, parents)
    assert p32.dtype == np.float32 and r32.dtype == np.float32
    np.testing.assert_allclose(p32, p64, atol=1e-4)
    np.testing.assert_allclose(r32, r64, atol=1e-5)


def test_fk_simple_chain_known_values():
    parents = [-1, 0, 1]
    offsets = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    s = np.sin(np.pi / 4)
    q = np.array([[0, 0, s, s], [0, 0, s, s], [0, 0, 0, 1.0]])  # 90 deg z at root and joint 1
    pos, _ = forward_kinematics(q, np.array([0.0, 0, 5]), offsets, parents)
    np.testing.assert_allclose(pos, [[0, 0, 5], [0, 1, 5], [-1, 1, 5]], atol=1e-12)


def test_fk_errors():
    q = np.tile([0, 0, 0, 1.0], (3, 4, 1))
    root = np.zeros((3, 3))
    off = np.zeros((4, 3))
    par = [-1, 0, 1, 2]
    with pytest.raises(ShapeError, match=r"local_rot: expected shape \(\.\.\., J, 4\)"):
        forward_kinematics(q[..., :3], root, off, par)
    with pytest.raises(ShapeError, match=r"root_pos: expected shape \(3, 3\)"):
        forward_kinematics(q, np.zeros((2, 3)), off, par)
    with pytest.raises(ShapeError, match=r"offsets: expected shape \(4, 3\)"):
        forward_kinematics(q, root, np.zeros((3, 3)), par)
    with pytest.raises(ShapeError, match=r"parents: expected shape \(4,\)"):
        forward_kinematics(q, root, off, [-1, 0, 1])
    with pytest.raises(NinbValueError, match=r"parents: parents\[2\] = 2"):
        forward_kinematics(q, root, off, [-1, 0, 2, 1])
    with pytest.raises(NinbValueError, match=r"parents"):
        forward_kinematics(q, root, off, [0, 0, 1, 2])
    with pytest.raises(ShapeError, match="local_rot: expected dtype"):
        forward_kinematics(q.astype(np.float16), root, off, par)
    bad = q.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(NinbValueError, match="local_rot: contains NaN"):
        forward_kinematics(bad, root, off, par)
    with pytest.raises(NinbValueError, match="root_pos: contains NaN"):
        forward_kinematics(q, np.full((3, 3), np.nan), off, par)


def test_fk_native_errors_direct():
    from ninb import _native

    q = np.tile([0, 0, 0, 1.0], (2, 3, 1))
    with pytest.raises(NinbValueError, match="parents"):
        _native.fk_forward(q, np.zeros((2, 3)), np.zeros((3, 3)), [-1, 5, 0])
    with pytest.raises(ShapeError, match="root_pos"):
        _native.fk_forward(q, np.zeros((2, 3), dtype=np.float32), np.zeros((3, 3)), [-1, 0, 0])
    with pytest.raises(ShapeError, match="local_rot"):
        _native.fk_forward(np.zeros((2, 3, 4), dtype=np.int64), np.zeros((2, 3)), np.zeros((3, 3)), [-1, 0, 0])


def slerp_scipy(kf, kr, kt, t_len):
    """Per-joint scipy Slerp with clamped times, np.interp for the root."""
    k, j, _ = kr.shape
    times = np.clip(np.arange(t_len), kf[0], kf[-1])
    rot = np.zeros((t_len, j, 4))
    for jj in range(j):
        if k == 1:
            rot[:, jj] = Rotation.from_quat(kr[0, jj]).as_quat()[None]
        else:
            rot[:, jj] = Slerp(kf, Rotation.from_quat(kr[:, jj]))(times).as_quat()
    root = np.stack([np.interp(np.arange(t_len), kf, kt[:, c]) for c in range(3)], axis=-1)
    return rot, root


@settings(max_examples=60, deadline=None)
@given(t_len=st.integers(1, 40), j=st.integers(1, 8), seed=st.integers(0, 2**31 - 1), data=st.data())
def test_slerp_matches_scipy(t_len, j, seed, data):
    rng = np.random.default_rng(seed)
    k = data.draw(st.integers(1, t_len))
    kf = np.sort(rng.choice(t_len, size=k, replace=False))
    kr = rng.normal(size=(k, j, 4))
    kt = rng.normal(size=(k, 3))
    rot, root = slerp_reference(kf, kr, kt, t_len)
    assert rot.shape == (t_len, j, 4) and root.shape == (t_len, 3)
    rrot, rroot = slerp_scipy(kf, kr, kt, t_len)
    assert same_rot(rot, rrot, tol=1e-9)
    np.testing.assert_allclose(root, rroot, atol=1e-12)
    # keyframes are hit exactly (up to normalisation) and holds are constant
    kn = kr / np.linalg.norm(kr, axis=-1, keepdims=True)
    np.testing.assert_allclose(rot[kf], kn, atol=1e-12)
    np.testing.assert_array_equal(root[: kf[0] + 1], np.broadcast_to(kt[0], (kf[0] + 1, 3)))


def test_slerp_batched_matches_single_and_float32():
    rng = np.random.default_rng(5)
    kf = np.array([[0, 4, 9], [2, 3, 7]])
    kr = rng.normal(size=(2, 3, 5, 4))
    kt = rng.normal(size=(2, 3, 3))
    rot, root = slerp_reference_batched(kf, kr, kt, 12)
    for b in range(2):
        r1, t1 = slerp_reference(kf[b], kr[b], kt[b], 12)
        np.testing.assert_array_equal(rot[b], r1)
        np.testing.assert_array_equal(root[b], t1)
    rot32, _ = slerp_reference_batched(kf[0], kr.astype(np.float32), kt.astype(np.float32), 12)
    assert rot32.dtype == np.float32
    np.testing.assert_allclose(rot32[0], rot[0], atol=1e-5)


def test_slerp_errors():
    kr = np.tile([0, 0, 0, 1.0], (2, 3, 1))
    kt = np.zeros((2, 3))
    with pytest.raises(NinbValueError, match="key_frames.*strictly increasing"):
        slerp_reference([5, 2], kr, kt, 10)
    with pytest.raises(NinbValueError, match="key_frames.*strictly increasing"):
        slerp_reference([2, 2], kr, kt, 10)
    with pytest.raises(NinbValueError, match=r"key_frames.*out of range \[0, 10\)"):
        slerp_reference([2, 10], kr, kt, 10)
    with pytest.raises(NinbValueError, match=r"key_frames.*out of range"):
        slerp_reference([-1, 3], kr, kt, 10)
    with pytest.raises(ShapeError, match=r"key_rot: expected shape \(3, J, 4\)"):
        slerp_reference([1, 2, 3], kr, kt, 10)
    with pytest.raises(ShapeError, match=r"key_root: expected shape \(2, 3\)"):
        slerp_reference([1, 2], kr, np.zeros((3, 3)), 10)
    with pytest.raises(NinbValueError, match="key_root: contains NaN"):
        slerp_reference([1, 2], kr, np.full((2, 3), np.nan), 10)
    with pytest.raises(NinbValueError, match="length"):
        slerp_reference([1, 2], kr, kt, 0)
    with pytest.raises(ShapeError, match="key_frames"):
        slerp_reference([1.0, 2.0], kr, kt, 10)


def weights_reference(mask, w):
    t = mask.shape[-1]
    out = np.zeros(mask.shape)
    flat = mask.reshape(-1, t)
    of = out.reshape(-1, t)
    for r in range(flat.shape[0]):
        for i in range(t):
            best = 0.0
            for k in np.flatnonzero(flat[r]):
                d = abs(i - k)
                if w == 0:
                    v = 1.0 if d == 0 else 0.0
                else:
                    v = np.exp(-(d**2) / (2 * (w / 3) ** 2)) if d <= w else 0.0
                best = max(best, v)
            of[r, i] = best
    return out


@settings(max_examples=60, deadline=None)
@given(lead=lead_shapes, t=st.integers(1, 30), w=st.integers(0, 13), seed=st.integers(0, 2**31 - 1))
def test_keyframe_weights_formula(lead, t, w, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random(lead + (t,)) < 0.15
    got = keyframe_weights(mask, w)
    assert got.shape == mask.shape and got.dtype == np.float64
    np.testing.assert_allclose(got, weights_reference(mask, w), atol=1e-12)
    assert np.all(got[mask] == 1.0)
    assert np.all((got >= 0) & (got <= 1))
    if w == 0:
        np.testing.assert_array_equal(got, mask.astype(float))


def test_keyframe_weights_dtypes_and_errors():
    m = np.array([0, 1, 0, 0], dtype=np.float32)
    w = keyframe_weights(m, 3)
    assert w.dtype == np.float32
    np.testing.assert_allclose(w, [np.exp(-0.5), 1, np.exp(-0.5), np.exp(-2)], rtol=1e-6)
    with pytest.raises(NinbValueError, match="mask: values must be 0 or 1"):
        keyframe_weights(np.array([0, 2, 0]), 3)
    with pytest.raises(NinbValueError, match="window"):
        keyframe_weights(np.array([0, 1, 0]), -1)
    with pytest.raises(NinbValueError, match="mask: contains NaN"):
        keyframe_weights(np.array([0, np.nan, 0]), 1)
    with pytest.raises(ShapeError, match="mask"):
        keyframe_weights(np.array(1), 1)


def test_fortran_ordered_input_is_read_in_logical_order():
    # regression: Fortran-contiguous arrays were once read in memory order
    from ninb.rotations import euler_to_quat, quat_to_matrix

    rng = np.random.default_rng(3)
    q = rng.normal(size=(5, 7, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    r, o = rng.normal(size=(5, 3)), rng.normal(size=(7, 3))
    parents = np.array([-1, 0, 1, 1, 2, 3, 0])
    a = forward_kinematics(q, r, o, parents)[0]
    b = forward_kinematics(np.asfortranarray(q), np.asfortranarray(r), np.asfortranarray(o), parents)[0]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(quat_to_matrix(q), quat_to_matrix(np.asfortranarray(q)))
    e = rng.normal(size=(6, 3)) * 50
    np.testing.assert_array_equal(euler_to_quat(e, "ZXY"), euler_to_quat(np.asfortranarray(e), "ZXY"))
