"""Shared input checks (private): one home for the rules every public function applies.

Array arguments: numpy float32/float64 arrays, torch tensors (detached, moved to
the CPU) or Python sequences (converted to float64). A wrong dtype or shape raises
:class:`ninb.errors.ShapeError` naming the argument and the expected shape; NaN or
infinite values raise :class:`ninb.errors.NinbValueError`. Keeping the wording in one
place is what makes the messages of every layer read alike.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import NDArray

from .errors import NinbValueError, ShapeError

__all__ = ["FloatArray", "_fmt", "as_float_array", "check_finite", "check_trailing", "check_shape"]

FloatArray = NDArray[np.floating[Any]]


def _fmt(shape: Sequence[int]) -> str:
    """A shape as Python writes a tuple: ``(3,)``, ``(2, 4)``."""
    shape = tuple(int(s) for s in shape)
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def as_float_array(x: Any, name: str, dtype: Optional[np.dtype] = None) -> FloatArray:
    """Converts ``x`` to a float32/float64 numpy array (shared input rule).

    Torch tensors are detached and moved to the CPU; Python sequences become
    float64; numpy arrays must already be float32/float64 unless ``dtype`` is
    given (then they are cast to it).
    """
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    if not isinstance(x, np.ndarray):
        try:
            x = np.asarray(x, dtype=np.float64 if dtype is None else dtype)
        except (TypeError, ValueError) as e:
            raise ShapeError(f"{name}: expected a float array, got {type(x).__name__} ({e})") from None
    if x.dtype not in (np.float32, np.float64):
        if dtype is not None and np.issubdtype(x.dtype, np.number) and not np.issubdtype(x.dtype, np.complexfloating):
            x = x.astype(dtype)
        else:
            raise ShapeError(f"{name}: expected dtype float32 or float64, got {x.dtype}")
    elif dtype is not None and x.dtype != dtype:
        x = x.astype(dtype)
    return x


def check_finite(x: Any, name: str) -> None:
    """Raises :class:`NinbValueError` if the array or tensor ``x`` holds NaN or inf."""
    if hasattr(x, "detach") and hasattr(x, "isfinite"):
        if x.numel() and not bool(x.detach().isfinite().all()):
            raise NinbValueError(f"{name}: contains NaN or infinite values")
        return
    if x.size and not np.isfinite(x).all():
        raise NinbValueError(f"{name}: contains NaN or infinite values")


def check_trailing(x: Any, name: str, tail: Tuple[int, ...]) -> None:
    """Raises :class:`ShapeError` unless ``x.shape`` ends with ``tail``."""
    shape = tuple(x.shape)
    if len(shape) < len(tail) or shape[len(shape) - len(tail):] != tuple(tail):
        want = "(..., " + ", ".join(str(t) for t in tail) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {_fmt(shape)}")


def check_shape(x: Any, name: str, want: Tuple[Optional[int], ...]) -> None:
    """Raises :class:`ShapeError` unless ``x.shape`` matches ``want`` (None: any size)."""
    shape = tuple(x.shape)
    if len(shape) != len(want) or any(w is not None and s != w for s, w in zip(shape, want)):
        spec = "(" + ", ".join("?" if w is None else str(w) for w in want) + ("," if len(want) == 1 else "") + ")"
        raise ShapeError(f"{name}: expected shape {spec}, got {_fmt(shape)}")


# --- scalar option validators (helper H4b appends below this line) ---------------
