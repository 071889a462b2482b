"""Guidance and baselines for in-betweening: IMG (and its ablations), DPS, DNO, NeMF latent
optimisation and SLERP, all through :func:`run_method`; the method list is
:data:`METHODS` (:mod:`ninb.guidance.registry`).

Exports load on first use, so that reading the method list does not import torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["KeyframeBatch", "key_feature_dim", "keyframe_loss", "METHODS", "GuidanceConfig", "run_method"]

_LAZY = {
    "KeyframeBatch": "conditioning",
    "key_feature_dim": "conditioning",
    "keyframe_loss": "conditioning",
    "METHODS": "registry",
    "GuidanceConfig": "config",
    "run_method": "methods",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
