"""Differentiable torch ops of ninb.

* :func:`fk` / :func:`fk_matrices` -- the pure-torch forward kinematics (quaternions or
  rotation matrices in), differentiable in every input; used by the models, the losses
  and the evaluator's features.

Rotation helpers in pure torch live in :mod:`ninb.ops.geometry`.
"""

from __future__ import annotations

from .fk import fk, fk_matrices, fk_torch

__all__ = ["fk", "fk_matrices", "fk_torch"]
