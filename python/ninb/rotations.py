"""Rotation conversions on numpy arrays (native kernels, batched over leading dims).

Conventions (fixed across ninb):

* Quaternions are ``(x, y, z, w)`` (scalar last) and unit length. Use
  :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw` to talk to scalar-first code
  (PyTorch3D, LAFAN1).
* Rotation matrices act on column vectors, ``v' = R v``; shape ``(..., 3, 3)``.
* The 6D representation is the FIRST TWO ROWS of the matrix flattened
  row-major, ``[R00, R01, R02, R10, R11, R12]`` (PyTorch3D / NeMF). 6D ->
  matrix runs Gram-Schmidt on the two rows; the third row is their cross
  product.
* Axis-angle is a rotation vector in radians (angle in ``[0, pi]``).
* Euler angles are in degrees, BVH sense: ``order="ZXY"`` means
  ``R = Rz(a0) @ Rx(a1) @ Ry(a2)`` (intrinsic, like scipy
  ``Rotation.from_euler("ZXY", a, degrees=True)``). Orders: XYZ XZY YXZ YZX ZXY
  ZYX. :func:`quat_to_euler` returns the middle angle in ``[-90, 90]`` and sets
  the third angle to 0 at gimbal lock.

Input rules: numpy arrays must be float32 or float64 (the output dtype follows
the input); Python sequences are converted to float64. Non-contiguous arrays
are accepted (a contiguous copy is made). A wrong trailing shape raises
:class:`ninb.errors.ShapeError`, a wrong dtype too; NaN/inf raises
:class:`ninb.errors.NinbValueError`. Quaternions need not be normalised: every
function uses ``q / |q|`` (the zero quaternion maps to the identity).
"""

from __future__ import annotations

from typing import Any, Optional, Tuple

import numpy as np

from . import _native
from ._checks import FloatArray, _fmt, as_float_array, check_finite
from ._checks import check_trailing as _trailing
from .errors import NinbValueError, ShapeError

__all__ = [
    "quat_mul",
    "quat_normalize",
    "quat_length",
    "quat_inverse",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_to_6d",
    "sixd_to_quat",
    "matrix_to_6d",
    "sixd_to_matrix",
    "axis_angle_to_quat",
    "quat_to_axis_angle",
    "euler_to_quat",
    "quat_to_euler",
    "quat_fix_continuity",
    "xyzw_to_wxyz",
    "wxyz_to_xyzw",
]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _op(op: str, x: Any, name: str, tail: Tuple[int, ...], out_tail: Tuple[int, ...], order: Optional[str] = None) -> FloatArray:
    a = as_float_array(x, name)
    _trailing(a, name, tail)
    lead = a.shape[: a.ndim - len(tail)]
    width = int(np.prod(tail))
    flat = a.reshape(lead + (width,))
    try:
        out = _native.rot_op(op, flat, order=order)
    except ShapeError as e:
        raise ShapeError(str(e).replace("x:", f"{name}:", 1)) from None
    except NinbValueError as e:
        msg = str(e)
        raise NinbValueError(msg.replace("x:", f"{name}:", 1) if msg.startswith("x:") else msg) from None
    return out.reshape(lead + out_tail)


def quat_mul(a: Any, b: Any) -> FloatArray:
    """Hamilton product ``a * b`` of (..., 4) quaternions (broadcasting).

    ``quat_to_matrix(quat_mul(a, b)) == quat_to_matrix(a) @ quat_to_matrix(b)``.
    """
    a = as_float_array(a, "a")
    b = as_float_array(b, "b")
    _trailing(a, "a", (4,))
    _trailing(b, "b", (4,))
    check_finite(a, "a")
    check_finite(b, "b")
    dt = np.result_type(a.dtype, b.dtype)
    ax, ay, az, aw = np.moveaxis(a.astype(dt, copy=False), -1, 0)
    bx, by, bz, bw = np.moveaxis(b.astype(dt, copy=False), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_normalize(q: Any) -> FloatArray:
    """``q / |q|`` for (..., 4) quaternions (zero -> identity)."""
    return _op("quat_normalize", q, "q", (4,), (4,))


def quat_length(q: Any) -> FloatArray:
    """``|q|`` over the last axis without overflow: a plain norm squares the components and is inf from
    about 1e154, so rows past 1e100 are scaled by their largest component first (other rows: the plain
    norm, bit for bit)."""
    x = np.asarray(q, dtype=np.float64)
    big = np.abs(x).max(axis=-1, keepdims=True) if x.size else np.zeros(x.shape[:-1] + (1,))
    huge = big > 1e100
    return np.linalg.norm(np.where(huge, x / np.where(huge, big, 1.0), x), axis=-1) * np.where(huge, big, 1.0)[..., 0]


def quat_inverse(q: Any) -> FloatArray:
    """``conj(q) / |q|^2`` for (..., 4) quaternions."""
    return _op("quat_inverse", q, "q", (4,), (4,))


def quat_to_matrix(q: Any) -> FloatArray:
    """(..., 4) quaternions -> (..., 3, 3) matrices of ``q / |q|``."""
    return _op("quat_to_matrix", q, "q", (4,), (3, 3))


def matrix_to_quat(m: Any) -> FloatArray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with ``w >= 0``."""
    return _op("matrix_to_quat", m, "m", (3, 3), (4,))


def quat_to_6d(q: Any) -> FloatArray:
    """(..., 4) quaternions -> (..., 6): the first two matrix rows."""
    return _op("quat_to_6d", q, "q", (4,), (6,))


def sixd_to_quat(d6: Any) -> FloatArray:
    """(..., 6) -> (..., 4) unit quaternions (Gram-Schmidt on the two rows)."""
    return _op("sixd_to_quat", d6, "d6", (6,), (4,))


def matrix_to_6d(m: Any) -> FloatArray:
    """(..., 3, 3) -> (..., 6): the first two rows, row-major."""
    return _op("matrix_to_6d", m, "m", (3, 3), (6,))


def sixd_to_matrix(d6: Any) -> FloatArray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the rows; row 3 = row1 x row2."""
    return _op("sixd_to_matrix", d6, "d6", (6,), (3, 3))


def axis_angle_to_quat(v: Any) -> FloatArray:
    """(..., 3) rotation vectors (radians) -> (..., 4) unit quaternions."""
    return _op("axis_angle_to_quat", v, "v", (3,), (4,))


def quat_to_axis_angle(q: Any) -> FloatArray:
    """(..., 4) quaternions -> (..., 3) rotation vectors, angle in ``[0, pi]``."""
    return _op("quat_to_axis_angle", q, "q", (4,), (3,))


def _order(order: str) -> str:
    if not isinstance(order, str) or order.upper() not in EULER_ORDERS:
        raise NinbValueError(f"order: expected one of {' '.join(EULER_ORDERS)}, got {order!r}")
    return order.upper()


def euler_to_quat(angles_deg: Any, order: str) -> FloatArray:
    """(..., 3) Euler angles in degrees -> (..., 4); ``"ZXY"``: ``Rz(a0) Rx(a1) Ry(a2)``."""
    return _op("euler_to_quat", angles_deg, "angles_deg", (3,), (4,), _order(order))


def quat_to_euler(q: Any, order: str) -> FloatArray:
    """(..., 4) quaternions -> (..., 3) Euler angles in degrees (see module doc)."""
    return _op("quat_to_euler", q, "q", (4,), (3,), _order(order))


def quat_fix_continuity(q: Any, axis: int = 0) -> FloatArray:
    """Flips quaternion signs along ``axis`` (time) so consecutive dot products are >= 0.

    The first element along ``axis`` keeps its sign; each later one is
    negated when its dot product with the (already fixed) previous one is
    negative. Same rotations, no sign jumps (LAFAN1
    ``remove_quat_discontinuities``). ``q`` is (..., 4); ``axis`` must not be
    the last (quaternion) axis.
    """
    a = as_float_array(q, "q")
    _trailing(a, "q", (4,))
    check_finite(a, "q")
    nd = a.ndim
    if not -nd <= axis < nd:
        raise NinbValueError(f"axis: {axis} is out of range for q of shape {_fmt(a.shape)} (the last axis holds xyzw)")
    ax = axis % nd
    if ax == nd - 1:
        raise NinbValueError("axis: cannot be the quaternion axis (-1)")
    n = a.shape[ax]
    if n < 2:
        return a.copy()
    a_t = np.moveaxis(a, ax, 0)
    dots = np.sum(a_t[1:] * a_t[:-1], axis=-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    sign = np.concatenate([np.ones((1,) + flips.shape[1:], dtype=a.dtype), (1 - 2 * flips).astype(a.dtype)], axis=0)
    return np.moveaxis(a_t * sign[..., None], 0, ax).copy()


def xyzw_to_wxyz(q: Any) -> FloatArray:
    """(..., 4) scalar-last -> scalar-first."""
    a = as_float_array(q, "q")
    _trailing(a, "q", (4,))
    return np.concatenate([a[..., 3:4], a[..., :3]], axis=-1)


def wxyz_to_xyzw(q: Any) -> FloatArray:
    """(..., 4) scalar-first -> scalar-last."""
    a = as_float_array(q, "q")
    _trailing(a, "q", (4,))
    return np.concatenate([a[..., 1:4], a[..., 0:1]], axis=-1)
