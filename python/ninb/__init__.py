"""ninb: generative motion in-betweening by latent diffusion over a motion implicit neural representation.

Light imports (errors, Motion, BVH I/O, kernels) load eagerly; the torch models
(``MotionVAE``, ``InBetweener``, ``Keyframes``) load on first use.
"""

from __future__ import annotations

from typing import Any

from .errors import BvhError, CheckpointError, KeyframeError, NinbError, NinbValueError, ShapeError

from . import threads as _threads  # noqa: E402

_threads.apply_wait_policy()  # OpenMP reads its wait policy once, when torch loads it: before any torch import

from .motion import Motion, Skeleton  # noqa: E402  (after the wait policy)

__version__ = "0.1.0"

__all__ = [
    "NinbError",
    "NinbValueError",
    "ShapeError",
    "BvhError",
    "KeyframeError",
    "CheckpointError",
    "Motion",
    "Skeleton",
    "load_bvh",
    "save_bvh",
    "MotionVAE",
    "InBetweener",
    "Keyframes",
]

_LAZY = {
    "load_bvh": ("ninb.io.bvh", "load_bvh"),
    "load_bvh_many": ("ninb.io.bvh", "load_bvh_many"),
    "save_bvh": ("ninb.io.bvh", "save_bvh"),
    "MotionVAE": ("ninb.models.vae", "MotionVAE"),
    "InBetweener": ("ninb.pipeline", "InBetweener"),
    "Keyframes": ("ninb.keyframes", "Keyframes"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ninb' has no attribute {name!r}")
