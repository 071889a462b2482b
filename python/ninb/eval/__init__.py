"""The evaluation layer: evaluator metrics, keyframe settings, the protocol and its report.

``ninb.eval.scores`` (FID, Diversity, Multimodality, top-k accuracy, ci95) and
``ninb.eval.settings`` are light; ``ninb.eval.protocol`` and ``ninb.eval.report`` import torch.
"""

from __future__ import annotations

from .scores import accuracy_topk, ci95, diversity, fid, multimodality
from .settings import SETTING_NAMES, SETTINGS, keyframe_mask

__all__ = ["fid", "diversity", "multimodality", "accuracy_topk", "ci95", "SETTINGS", "SETTING_NAMES", "keyframe_mask"]
