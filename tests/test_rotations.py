"""Rotation conversions vs scipy.spatial.transform.Rotation (float64 reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ninb import rotations as R
from ninb.errors import NinbValueError, ShapeError

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
shapes = st.lists(st.integers(0, 4), min_size=0, max_size=2).map(tuple)


def rand_quat(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def same_rot(a, b, tol=1e-9):
    return np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1) < tol)


@settings(max_examples=60, deadline=None)
@given(shape=shapes, seed=st.integers(0, 2**31 - 1))
def test_matrix_and_6d_vs_scipy(shape, seed):
    rng = np.random.default_rng(seed)
    q = rand_quat(rng, shape)
    m = R.quat_to_matrix(q)
    assert m.shape == shape + (3, 3)
    ref = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(shape + (3, 3)) if q.size else m
    np.testing.assert_allclose(m, ref, atol=1e-12)
    assert same_rot(R.matrix_to_quat(m), q)
    d6 = R.quat_to_6d(q)
    np.testing.assert_allclose(d6, m[..., :2, :].reshape(shape + (6,)), atol=1e-12)
    np.testing.assert_allclose(R.sixd_to_matrix(d6), m, atol=1e-12)
    np.testing.assert_allclose(R.matrix_to_6d(m), d6, atol=1e-15)
    assert same_rot(R.sixd_to_quat(d6), q)


def test_quat_to_matrix_unnormalised_and_column_vectors():
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]) * 3.0  # 90 deg about z, |q| = 3
    m = R.quat_to_matrix(q)
    np.testing.assert_allclose(m @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-12)


def test_sixd_gram_schmidt_rows():
    d6 = np.array([2.0, 0, 0, 1.0, 3.0, 0])  # not orthonormal
    m = R.sixd_to_matrix(d6)
    np.testing.assert_allclose(m, np.eye(3), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(shape=shapes, seed=st.integers(0, 2**31 - 1))
def test_mul_inverse_normalize(shape, seed):
    rng = np.random.default_rng(seed)
    a, b = rand_quat(rng, shape), rand_quat(rng, shape)
    ab = R.quat_mul(a, b)
    if a.size:
        ref = (Rotation.from_quat(a.reshape(-1, 4)) * Rotation.from_quat(b.reshape(-1, 4))).as_quat()
        assert same_rot(ab.reshape(-1, 4), ref)
    ident = R.quat_mul(a, R.quat_inverse(a))
    np.testing.assert_allclose(np.abs(ident[..., 3]), 1.0, atol=1e-12)
    np.testing.assert_allclose(R.quat_normalize(a * 2.5), a, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(shape=shapes, seed=st.integers(0, 2**31 - 1))
def test_axis_angle_vs_scipy(shape, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=shape + (3,)) * rng.uniform(0, 1.2)
    q = R.axis_angle_to_quat(v)
    if v.size:
        assert same_rot(q.reshape(-1, 4), Rotation.from_rotvec(v.reshape(-1, 3)).as_quat())
    v2 = R.quat_to_axis_angle(q)
    if v.size:
        np.testing.assert_allclose(Rotation.from_rotvec(v2.reshape(-1, 3)).as_matrix(), Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix(), atol=1e-10)
    assert np.all(np.linalg.norm(v2, axis=-1) <= np.pi + 1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_vs_scipy(order):
    rng = np.random.default_rng(abs(hash(order)) % 2**32)
    ang = rng.uniform(-180, 180, size=(50, 3))
    ang[:, 1] = rng.uniform(-89, 89, size=50)
    q = R.euler_to_quat(ang, order)
    ref = Rotation.from_euler(order, ang, degrees=True).as_quat()
    assert same_rot(q, ref)
    # recovered angles are the same (middle angle in [-90, 90]) and scipy agrees
    back = R.quat_to_euler(q, order)
    np.testing.assert_allclose(back, ang, atol=1e-8)
    np.testing.assert_allclose(back, Rotation.from_quat(q).as_euler(order, degrees=True), atol=1e-8)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_gimbal_lock_roundtrip(order):
    ang = np.array([[30.0, 90.0, 10.0], [-45.0, -90.0, 20.0]])
    q = R.euler_to_quat(ang, order)
    assert same_rot(R.euler_to_quat(R.quat_to_euler(q, order), order), q, tol=1e-8)


def test_euler_lowercase_order_ok_bad_order_raises():
    q = R.euler_to_quat([10.0, 20.0, 30.0], "zxy")
    assert same_rot(q, Rotation.from_euler("ZXY", [10, 20, 30], degrees=True).as_quat())
    with pytest.raises(NinbValueError, match="order"):
        R.euler_to_quat([1.0, 2.0, 3.0], "XXZ")


@settings(max_examples=50, deadline=None)
@given(t=st.integers(1, 20), seed=st.integers(0, 2**31 - 1), axis=st.sampled_from([0, 1]))
def test_fix_continuity(t, seed, axis):
    rng = np.random.default_rng(seed)
    q = rand_quat(rng, (t, 3))
    q = np.cumsum(q * 0.1, axis=0) + rand_quat(rng, (1, 3))  # smooth-ish
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    flipped = q * rng.choice([-1.0, 1.0], size=(t, 3, 1))
    x = np.moveaxis(flipped, 0, axis)
    fixed = np.moveaxis(R.quat_fix_continuity(x, axis=axis), axis, 0)
    assert same_rot(fixed, q)
    np.testing.assert_array_equal(fixed[0], flipped[0])
    if t > 1:
        assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=-1) >= 0)


def test_wxyz_converters_and_float32():
    q = np.array([[0.1, 0.2, 0.3, 0.9]], dtype=np.float32)
    w = R.xyzw_to_wxyz(q)
    np.testing.assert_array_equal(w, q[:, [3, 0, 1, 2]])
    np.testing.assert_array_equal(R.wxyz_to_xyzw(w), q)
    m = R.quat_to_matrix(q)
    assert m.dtype == np.float32
    np.testing.assert_allclose(m, R.quat_to_matrix(q.astype(np.float64)), atol=1e-6)


def test_non_contiguous_input():
    rng = np.random.default_rng(0)
    q = rand_quat(rng, (6, 5))[::2, ::-1]
    assert not q.flags.c_contiguous
    np.testing.assert_allclose(R.quat_to_matrix(q), R.quat_to_matrix(np.ascontiguousarray(q)), atol=0)


def test_errors():
    with pytest.raises(ShapeError, match=r"q: expected shape \(\.\.\., 4\)"):
        R.quat_to_matrix(np.zeros((3, 3)))
    with pytest.raises(ShapeError, match=r"m: expected shape \(\.\.\., 3, 3\)"):
        R.matrix_to_quat(np.zeros((3, 4)))
    with pytest.raises(ShapeError, match="dtype"):
        R.quat_normalize(np.zeros((2, 4), dtype=np.int32))
    with pytest.raises(NinbValueError, match="q: contains NaN"):
        R.quat_to_6d(np.array([np.nan, 0, 0, 1.0]))
    with pytest.raises(NinbValueError, match="angles_deg"):
        R.euler_to_quat(np.array([np.inf, 0, 0]), "XYZ")
    with pytest.raises(ShapeError, match="b: expected"):
        R.quat_mul(np.zeros(4), np.zeros(3))


def test_quat_length_is_the_plain_norm_and_does_not_overflow():
    """Ordinary rows give ``np.linalg.norm`` bit for bit; rows past 1e154 (whose squares overflow) give
    the length ``math.hypot`` gives (which scales internally)."""
    import math

    from ninb.rotations import quat_length

    q = np.random.default_rng(4).normal(size=(6, 3, 4))
    assert np.array_equal(quat_length(q), np.linalg.norm(q, axis=-1))
    huge = np.array([[1.34e154, 0.03, 0.67, 0.73], [1e300, -1e300, 3e299, 0.0], [0.0, 0.0, 0.0, 0.0]])
    want = [math.hypot(*row) for row in huge]
    np.testing.assert_allclose(quat_length(huge), want, rtol=1e-15)
    assert np.isfinite(quat_length(huge)).all() and quat_length(np.zeros((0, 4))).shape == (0,)
