"""ninb: generative motion in-betweening by latent diffusion over a motion implicit neural representation.

Only the errors and the thread policy load eagerly; everything else (``Motion`` and
``Skeleton`` with numpy, BVH I/O, the torch models ``MotionVAE``, ``InBetweener``,
``Keyframes``) loads on first use. So the ``ninb`` command's entry point (``ninb.cli``) is
running, with its Ctrl-C handling, before numpy starts to load: a Ctrl-C during the first
half second exits with ``ninb: interrupted`` instead of a traceback from the import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .errors import BvhError, CheckpointError, KeyframeError, NinbError, NinbValueError, ShapeError

from . import threads as _threads  # noqa: E402

_threads.apply_wait_policy()  # OpenMP reads its wait policy once, when torch loads it: before any torch import

if TYPE_CHECKING:  # type checkers see the classes; at run time they load on first use
    from .motion import Motion
    from .rig import JointMap, retarget
    from .skeleton import Skeleton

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
    "JointMap",
    "retarget",
]

_LAZY = {
    "Motion": ("ninb.motion", "Motion"),
    "Skeleton": ("ninb.skeleton", "Skeleton"),
    "load_bvh": ("ninb.io.bvh", "load_bvh"),
    "load_bvh_many": ("ninb.io.bvh", "load_bvh_many"),
    "save_bvh": ("ninb.io.bvh", "save_bvh"),
    "MotionVAE": ("ninb.models.vae", "MotionVAE"),
    "InBetweener": ("ninb.pipeline", "InBetweener"),
    "Keyframes": ("ninb.keyframes", "Keyframes"),
    "JointMap": ("ninb.rig.joint_map", "JointMap"),
    "retarget": ("ninb.rig.retarget", "retarget"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(mod), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ninb' has no attribute {name!r}")
