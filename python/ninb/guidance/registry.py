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

__all__ = ["METHODS", "DIFFUSION_METHODS", "FRAME_METHODS", "get_method", "check_method"]

# name -> (module, function). Order: baselines first, then the diffusion methods.
_ENTRIES: Dict[str, Tuple[str, str]] = {
    "slerp": ("ninb.guidance.baselines", "run_slerp"),
    "latent-opt": ("ninb.guidance.baselines", "run_latent_opt"),
    "dno": ("ninb.guidance.baselines", "run_dno"),
    "condmdi": ("ninb.guidance.frames", "run_condmdi"),
    "tst": ("ninb.guidance.frames", "run_tst"),
    "dps": ("ninb.guidance.methods", "run_dps"),
    "none": ("ninb.guidance.methods", "run_cfg"),
    "img": ("ninb.guidance.methods", "run_img"),
    "img-geo": ("ninb.guidance.methods", "run_img"),
    "img-slerp": ("ninb.guidance.methods", "run_img"),
}

#: Every method name, in the order tables list them.
METHODS: Tuple[str, ...] = tuple(_ENTRIES)
#: The methods that sample the diffusion model (they read ``steps`` and ``cfg``).
DIFFUSION_METHODS: Tuple[str, ...] = ("dno", "dps", "none", "img", "img-geo", "img-slerp")
#: The motion-space baselines: their own models, in the model folder's ``condmdi/`` and ``tst/``.
FRAME_METHODS: Tuple[str, ...] = ("condmdi", "tst")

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
        mod, attr = _ENTRIES[method]
        _loaded[method] = getattr(importlib.import_module(mod), attr)
    return _loaded[method]
