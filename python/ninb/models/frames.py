"""Motion-space models over the frames of a window: the paper's CondMDI and TST baselines.

Both read and write the same per-frame representation (:func:`frame_features`): the 6D local
rotation of every joint (the root's is its orientation in the window's placement) and the
root position, z-scored with statistics of the training windows stored in the checkpoint.

* :class:`CondMDI`: a transformer denoiser over frames (CondMDI, Cohan et al. 2024): input the
  noisy frames, the keyframe values (zero elsewhere) and the keyframe mask, output the clean
  frames (x0-prediction); trained with random keyframe masks.
* :class:`TST`: a two-stage transformer in-betweener (Qin et al. 2022): stage 1 sees the
  SLERP/linear interpolation of the keys with the keyframe mask and predicts a correction;
  stage 2 refines stage 1's output (keys re-imposed). Deterministic.

Neither knows about diffusion schedules or keyframe batches: sampling lives in
:mod:`ninb.guidance.frames`, training in :mod:`ninb.train.frames`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple, Union

import torch
from torch import nn

from .._config import StrictConfig, option
from ..checkpoint import load_checkpoint, load_state, save_checkpoint
from ..errors import CheckpointError
from ..ops.geometry import matrix_to_quat, quat_to_6d, sixd_to_matrix
from .dit_layers import TimestepEmbedder

__all__ = ["FrameModelConfig", "CondMDI", "TST", "FRAME_PRESETS", "FRAME_KINDS", "frame_features",
           "from_frame_features", "frame_dim", "frame_model_from_preset", "save_frame_model", "load_frame_model"]

#: checkpoint kind of each model name (the folder under a model directory has the same name)
FRAME_KINDS = {"condmdi": "ninb.condmdi", "tst": "ninb.tst"}


def frame_dim(n_joints: int) -> int:
    """Channels per frame: 6D rotation per joint + root position."""
    return 6 * n_joints + 3


def frame_features(local_rot: torch.Tensor, root_pos: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 4) xyzw local rotations + (B, T, 3) root -> (B, T, 6J + 3) raw frame features."""
    b, t = local_rot.shape[:2]
    return torch.cat([quat_to_6d(local_rot).reshape(b, t, -1), root_pos], dim=-1)


def from_frame_features(x: torch.Tensor, n_joints: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """Raw frame features -> (local quaternions (B, T, J, 4), root positions (B, T, 3))."""
    b, t = x.shape[:2]
    rot6 = x[..., : 6 * n_joints].reshape(b, t, n_joints, 6)
    return matrix_to_quat(sixd_to_matrix(rot6)), x[..., 6 * n_joints:]


@dataclass(frozen=True)
class FrameModelConfig(StrictConfig):
    """Sizes of a frame model (both kinds)."""

    n_joints: int = option(lo=1, hi=1024)
    window: int = option(128, lo=2, hi=4096)
    width: int = option(256, lo=8, hi=4096)
    layers: int = option(4, lo=1, hi=64)
    heads: int = option(4, lo=1, hi=64)
    mlp_ratio: float = option(2.0, lo=0.5, hi=16.0)


FRAME_PRESETS: Dict[str, Dict[str, Any]] = {
    "tiny": dict(width=32, layers=1, heads=2),
    "small": dict(width=192, layers=4, heads=4),
    "paper": dict(width=512, layers=8, heads=8),
}


class _Backbone(nn.Module):
    """Linear in -> + learned frame positions (+ a per-sample condition) -> pre-norm transformer -> linear out."""

    def __init__(self, cfg: FrameModelConfig, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.inp = nn.Linear(in_dim, cfg.width)
        self.pos = nn.Parameter(torch.randn(cfg.window, cfg.width) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, int(cfg.width * cfg.mlp_ratio), dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.width)
        self.out = nn.Linear(cfg.width, out_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        h = self.inp(x) + self.pos[: x.shape[1]]
        if cond is not None:
            h = h + cond[:, None, :]
        return self.out(self.norm(self.body(h)))


class _FrameModel(nn.Module):
    """Shared parts: the config and the feature statistics (buffers, saved with the weights)."""

    kind = ""

    def __init__(self, cfg: FrameModelConfig) -> None:
        super().__init__()
        self.config = cfg
        f = frame_dim(cfg.n_joints)
        self.register_buffer("feat_mean", torch.zeros(f))
        self.register_buffer("feat_std", torch.ones(f))

    @property
    def n_features(self) -> int:
        return frame_dim(self.config.n_joints)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.feat_mean) / self.feat_std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.feat_std + self.feat_mean


class CondMDI(_FrameModel):
    """x0-predicting denoiser: ``forward(x_t, t, keys, mask) -> x0`` on z-scored frames
    (B, T, F); ``keys`` holds the key frames' values (anything elsewhere: it is masked)."""

    kind = "condmdi"

    def __init__(self, cfg: FrameModelConfig) -> None:
        super().__init__(cfg)
        f = self.n_features
        self.t_embed = TimestepEmbedder(cfg.width)
        self.net = _Backbone(cfg, 2 * f + 1, f)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask.to(x_t.dtype)[..., None]
        inp = torch.cat([x_t, keys * m, m], dim=-1)
        return self.net(inp, self.t_embed(t))


class TST(_FrameModel):
    """Two stages over z-scored frames: ``forward(interp, keys, mask) -> (stage 1, stage 2)``;
    ``interp`` is the SLERP/linear interpolation through the keys, both stages predict
    corrections of their input, and stage 2's input holds the keys exactly."""

    kind = "tst"

    def __init__(self, cfg: FrameModelConfig) -> None:
        super().__init__(cfg)
        f = self.n_features
        self.stage1 = _Backbone(cfg, f + 1, f)
        self.stage2 = _Backbone(cfg, f + 1, f)

    def forward(self, interp: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        m = mask.to(interp.dtype)[..., None]
        s1 = interp + self.stage1(torch.cat([interp, m], dim=-1))
        s1_keyed = torch.where(m > 0, keys, s1)
        s2 = s1_keyed + self.stage2(torch.cat([s1_keyed, m], dim=-1))
        return s1, s2


_CLASSES = {"condmdi": CondMDI, "tst": TST}


def frame_model_from_preset(kind: str, preset: str, n_joints: int, window: int = 128, **overrides: Any):
    """A new (untrained) ``kind`` model ("condmdi" or "tst") of a preset size."""
    if kind not in _CLASSES:
        raise CheckpointError(f"unknown frame model {kind!r} (known: {', '.join(_CLASSES)})")
    if preset not in FRAME_PRESETS:
        raise CheckpointError(f"unknown preset {preset!r} (known: {', '.join(FRAME_PRESETS)})")
    cfg = FrameModelConfig.from_dict({**FRAME_PRESETS[preset], "n_joints": n_joints, "window": window, **overrides})
    return _CLASSES[kind](cfg)


def save_frame_model(model: _FrameModel, directory: Union[str, os.PathLike], meta: Optional[Dict[str, Any]] = None,
                     schedule: Optional[dict] = None):
    """Write a frame model checkpoint (config, feature statistics, weights; a CondMDI also its
    noise schedule's config)."""
    doc = {"model": model.config.to_dict()}
    if schedule is not None:
        doc["schedule"] = dict(schedule)
    return save_checkpoint(directory, FRAME_KINDS[model.kind], doc, {"model": model.state_dict()}, meta=meta)


def load_frame_model(directory: Union[str, os.PathLike], kind: str) -> Tuple[_FrameModel, Dict[str, Any]]:
    """Read a frame model checkpoint of ``kind`` -> (the model in eval mode, the document)."""
    if kind not in FRAME_KINDS:
        raise CheckpointError(f"unknown frame model {kind!r} (known: {', '.join(FRAME_KINDS)})")
    doc, files = load_checkpoint(directory, FRAME_KINDS[kind])
    try:
        cfg = FrameModelConfig.from_dict(doc["config"]["model"])
        state = files["model"]
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{directory}: {kind} config incomplete ({e!r})") from None
    model = _CLASSES[kind](cfg)
    load_state(model, state, str(directory))
    return model.eval(), doc
