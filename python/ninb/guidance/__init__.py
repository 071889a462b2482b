"""Guidance and baselines for in-betweening: IMG (and its ablations), DPS, DNO,
NeMF latent optimisation and SLERP, all through :func:`run_method`."""

from .conditioning import KeyframeBatch, key_feature_dim, keyframe_loss
from .methods import METHODS, GuidanceConfig, run_method

__all__ = ["KeyframeBatch", "key_feature_dim", "keyframe_loss", "METHODS", "GuidanceConfig", "run_method"]
