"""Differentiable torch ops of ninb.

* :func:`fk` -- forward kinematics as a ``torch.autograd.Function``: native
  (Rust, GIL released) for CPU float32/float64 tensors, pure torch otherwise.
* :func:`fk_torch` -- the pure-torch FK (the fallback, also used by the models).

Rotation helpers in pure torch live in :mod:`ninb.ops.geometry`.
"""

from __future__ import annotations

from .fk import fk, fk_torch

__all__ = ["fk", "fk_torch"]
