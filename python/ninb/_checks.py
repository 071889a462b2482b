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

__all__ = ["FloatArray", "_fmt", "as_float_array", "check_finite", "check_trailing", "check_shape",
           "check_int", "check_float", "check_bool", "check_choice", "check_optional_int", "check_seed", "SEED_MAX",
           "CFG_RANGE", "MAX_ROWS", "check_cfg", "check_steps", "check_n_samples", "UNITS_TOLERANCE", "log_bone_ratio", "exp_text"]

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


# --- scalar option validators --------------------------------------------------

# Scalars arrive from user code, JSON and the CLI; Python and numpy coerce them too
# eagerly (True is 1, 1.5 truncates to 1, "1.2" * x raises deep in torch, 2**70 wraps),
# so every public option goes through one of these, which name the argument.

_INT_TYPES = (int, np.integer)
_REAL_TYPES = (int, float, np.integer, np.floating)


def _range_text(lo: Any, hi: Any) -> str:
    if lo is not None and hi is not None:
        return f" in [{lo}, {hi}]"
    if lo is not None:
        return f" >= {lo}"
    if hi is not None:
        return f" <= {hi}"
    return ""


def check_int(value: Any, name: str, lo: Optional[int] = None, hi: Optional[int] = None,
              error: type = NinbValueError) -> int:
    """``value`` as a Python int: an int or numpy integer (never a bool, float or string)
    in ``[lo, hi]``; else ``error`` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _INT_TYPES):
        raise error(f"{name}: expected an integer{_range_text(lo, hi)}, got {type(value).__name__} {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise error(f"{name}: expected an integer{_range_text(lo, hi)}, got {v}")
    return v


def check_float(value: Any, name: str, lo: Optional[float] = None, hi: Optional[float] = None,
                lo_open: bool = False, error: type = NinbValueError) -> float:
    """``value`` as a finite Python float (an int, float or numpy number; never a bool or
    string) in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); else ``error`` naming ``name``."""
    rng = _range_text(lo, hi)
    if lo_open and lo is not None:
        rng = f" > {lo}" if hi is None else f" in ({lo}, {hi}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REAL_TYPES):
        raise error(f"{name}: expected a finite number{rng}, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise error(f"{name}: expected a finite number{rng}, got {value!r} (too large)") from None
    if not np.isfinite(v):
        raise error(f"{name}: expected a finite number{rng}, got {v}")
    if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
        raise error(f"{name}: expected a finite number{rng}, got {v:g}")
    return v


def check_bool(value: Any, name: str, error: type = NinbValueError) -> bool:
    """``value`` as a bool (True/False or a numpy bool only)."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name}: expected True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def check_choice(value: Any, name: str, choices: Sequence[str], error: type = NinbValueError) -> str:
    """``value`` as one of the strings ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise error(f"{name}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}")
    return value


def check_optional_int(value: Any, name: str, lo: Optional[int] = None, hi: Optional[int] = None,
                       error: type = NinbValueError) -> Optional[int]:
    """``None`` or :func:`check_int`."""
    return None if value is None else check_int(value, name, lo, hi, error)


#: Seeds are integers in [0, SEED_MAX]: what a torch.Generator and numpy's SeedSequence take.
#: The API, the CLI and ``ninb serve`` all check a seed with :func:`check_seed`.
SEED_MAX = 2**64 - 1


def check_seed(value: Any, name: str = "seed", error: type = NinbValueError) -> Optional[int]:
    """``None`` (a fresh random seed) or an integer in [0, :data:`SEED_MAX`]; never a bool,
    float or string."""
    return check_optional_int(value, name, 0, SEED_MAX, error)


# --- the sampling options of every surface ---------------------------------------
# ``InBetweener.inbetween``, ``ninb inbetween`` and ``ninb serve`` check these options with the
# functions below (the service's own limits, ``max_samples`` and ``max_steps``, come on top),
# so a value is refused, with the same words, wherever it is given.

#: classifier-free guidance scales a call may ask for (0: unconditional, 1: conditional)
CFG_RANGE = (0.0, 100.0)
#: most batch rows (keyframe sets x n_samples) one call returns: the outputs alone are
#: about 90 kB per 128-frame sample, so 4096 rows are ~0.4 GB of Motions.
MAX_ROWS = 4096


def check_cfg(value: Any, name: str = "cfg", error: type = NinbValueError) -> float:
    """A classifier-free guidance scale: a finite number in :data:`CFG_RANGE` (never a bool or string)."""
    return check_float(value, name, CFG_RANGE[0], CFG_RANGE[1], error=error)


def check_steps(value: Any, top: int, name: str = "steps", error: type = NinbValueError) -> int:
    """Sampler steps: an integer in [1, ``top``] (``top``: the model's schedule length)."""
    return check_int(value, name, 1, top, error)


def check_n_samples(value: Any, name: str = "n_samples", error: type = NinbValueError) -> int:
    """Samples per keyframe set: an integer in [1, :data:`MAX_ROWS`]."""
    return check_int(value, name, 1, MAX_ROWS, error)


#: bone lengths may differ from a model's by this factor (people differ) before the keys are
#: taken to be in other units
UNITS_TOLERANCE = 1.5


def _log_lengths(offsets: np.ndarray) -> np.ndarray:
    """log |offset| per row, exact for any finite values (no overflow of the squares)."""
    a = np.abs(np.asarray(offsets, dtype=np.float64))
    m = a.max(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.linalg.norm(np.where(m[:, None] > 0, a / np.where(m > 0, m, 1.0)[:, None], 0.0), axis=-1)
        return np.log(m) + np.log(np.where(m > 0, unit, 1.0))


def log_bone_ratio(offsets: np.ndarray, reference: np.ndarray) -> Optional[float]:
    """The median over bones (joints 1.., those with a reference length) of
    ``log(|offset| / |reference offset|)``: 0 for the same units, ``log(100)`` for centimetres
    read as metres; ``-inf`` when the bones have no length. ``None`` when no reference bone
    has a length. Computed in logs, so any finite offsets work."""
    mine = _log_lengths(np.asarray(reference)[1:])
    use = mine > np.log(1e-6)
    if not use.any():
        return None
    return float(np.median(_log_lengths(np.asarray(offsets)[1:])[use] - mine[use]))


def exp_text(log_value: float) -> str:
    """``exp(log_value)`` as ``%.3g`` text, also beyond float range (``1e+400``)."""
    if -700 < log_value < 700:
        return f"{np.exp(log_value):.3g}"
    return f"1e{log_value / np.log(10):+.0f}"
