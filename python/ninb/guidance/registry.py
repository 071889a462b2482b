"""The method registry: every in-betweening method by name -> its implementation.

The single source of the method list (:data:`METHODS`): the pipeline, the evaluation
protocol and the CLI read it from here. It is light on purpose (no torch import), so that
``ninb --help`` can list the methods without loading torch: an implementation is imported
only when it is first looked up.

An implementation is ``fn(run: MethodRun) -> zn`` (z-scored latents (B, D), decoded by
:func:`~ninb.guidance.methods.run_method`) or ``-> (local_rot, root_pos)`` for a method that
makes poses directly (the SLERP baseline).
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Dict, Tuple

from ..errors import NinbValueError

__all__ = ["METHODS", "DIFFUSION_METHODS", "FRAME_METHODS", "COMMON_OPTIONS", "get_method", "check_method",
           "method_options"]

# name -> (module, function, the GuidanceConfig fields it reads besides COMMON_OPTIONS). Order:
# baselines first, then the diffusion methods.
_IMG = ("geo_scale", "max_step_rms", "guide_frac", "inner_steps", "final_inner_steps", "window")
_ENTRIES: Dict[str, Tuple[str, str, Tuple[str, ...]]] = {
    "slerp": ("ninb.guidance.baselines", "run_slerp", ("window",)),
    "latent-opt": ("ninb.guidance.baselines", "run_latent_opt", ("lo_steps", "lo_lr")),
    "dno": ("ninb.guidance.baselines", "run_dno", ("dno_steps", "dno_lr", "dno_ode_steps")),
    "condmdi": ("ninb.guidance.frames", "run_condmdi", ("recon_scale", "max_step_rms")),
    "tst": ("ninb.guidance.frames", "run_tst", ()),
    "mmm": ("ninb.guidance.mmm", "run_mmm", ()),
    "dps": ("ninb.guidance.methods", "run_dps", ("dps_scale", "max_step_rms")),
    "none": ("ninb.guidance.methods", "run_cfg", ()),
    "img": ("ninb.guidance.methods", "run_img", _IMG + ("manifold_scale",)),
    "img-geo": ("ninb.guidance.methods", "run_img", _IMG),
    "img-slerp": ("ninb.guidance.methods", "run_img", _IMG + ("slerp_scale",)),
}
#: the GuidanceConfig fields every method reads: the sampler's ``eta``, the keyframe loss's
#: ``loss_weights``, the denoiser's precision and the refinement after any method
COMMON_OPTIONS: Tuple[str, ...] = ("eta", "loss_weights", "denoiser_precision", "refine_steps")

#: Every method name, in the order tables list them.
METHODS: Tuple[str, ...] = tuple(_ENTRIES)
#: The methods that sample the diffusion model (they read ``steps`` and ``cfg``).
DIFFUSION_METHODS: Tuple[str, ...] = ("dno", "dps", "none", "img", "img-geo", "img-slerp")
#: The baselines with models of their own, in the model folder's ``condmdi/``, ``tst/`` and ``mmm/``.
FRAME_METHODS: Tuple[str, ...] = ("condmdi", "tst", "mmm")

_loaded: Dict[str, Callable[..., Any]] = {}


def check_method(method: Any) -> str:
    """``method`` if it names a registered method, else :class:`NinbValueError`."""
    if not isinstance(method, str) or method not in _ENTRIES:
        raise NinbValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    return method


def get_method(method: str) -> Callable[..., Any]:
    """The implementation registered under ``method``."""
    check_method(method)
    if method not in _loaded:
        mod, attr, _ = _ENTRIES[method]
        _loaded[method] = getattr(importlib.import_module(mod), attr)
    return _loaded[method]


def method_options(method: str) -> Tuple[str, ...]:
    """The :class:`~ninb.guidance.GuidanceConfig` fields ``method`` reads (its own, then
    :data:`COMMON_OPTIONS`)."""
    return _ENTRIES[check_method(method)][2] + COMMON_OPTIONS

