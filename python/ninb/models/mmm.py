"""The MMM baseline (Pinyoanuntapong et al. 2024, "MMM: Generative Masked Motion Model"): a
bidirectional masked transformer over the codes of a VQ-VAE (:mod:`ninb.models.vq_vae`).

Training masks a cosine-scheduled fraction of a window's codes (MaskGIT) and predicts them.
In-betweening gives the codes that cover a keyframe unmasked and fills in the others by iterative
decoding with confidence-based re-masking (:func:`fill_codes`); the VQ-VAE decodes the result.
The sampling (which codes cover the keys, and their values) is :mod:`ninb.guidance.mmm`.

A checkpoint is a folder (``mmm/`` in a model folder) with the transformer (kind ``ninb.mmm``) and its
tokenizer in ``mmm/vq/`` (a :class:`~ninb.models.vae.MotionVAE` of architecture ``vq``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Union

import torch
import torch.nn as nn

from .._config import StrictConfig, option
from ..checkpoint import load_checkpoint, load_state, save_checkpoint
from ..errors import CheckpointError
from .vae import MotionVAE, architecture_of

__all__ = ["MMMConfig", "MMM", "MMM_PRESETS", "MMM_KIND", "MMM_ITERATIONS", "fill_codes", "save_mmm", "load_mmm"]

MMM_KIND = "ninb.mmm"
#: decoding iterations of :func:`fill_codes` (MMM's and MaskGIT's order of magnitude)
MMM_ITERATIONS = 10
#: the Gumbel temperature of the re-masking confidence at the first iteration (MaskGIT's 4.5), annealed to 0
_CHOICE_TEMPERATURE = 4.5


@dataclass
class MMMConfig(StrictConfig):
    """Sizes of the masked transformer, and the tokenizer's vocabulary and window it reads."""

    n_joints: int = option(21, lo=2, hi=10_000)
    window: int = option(128, lo=16, hi=100_000)
    codes: int = option(512, lo=2, hi=1_000_000)
    positions: int = option(32, lo=1, hi=100_000)
    width: int = option(256, lo=8, hi=100_000)
    layers: int = option(4, lo=1, hi=64)
    heads: int = option(4, lo=1, hi=64)
    mlp_ratio: float = option(4.0, lo=0.5, hi=16.0)


#: the small preset is the DiT's size (width 256, 4 layers, 4 heads)
MMM_PRESETS: Dict[str, dict] = {
    "small": dict(width=256, layers=4, heads=4),
    "tiny": dict(width=32, layers=1, heads=2),
}


class MaskedCodeTransformer(nn.Module):
    """Code indices (B, P), ``codes`` for a masked position -> logits over the codes (B, P, codes)."""

    def __init__(self, cfg: MMMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Embedding(cfg.codes + 1, cfg.width)
        self.pos = nn.Parameter(torch.randn(cfg.positions, cfg.width) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, int(cfg.width * cfg.mlp_ratio), dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.width)
        self.head = nn.Linear(cfg.width, cfg.codes)

    @property
    def mask_id(self) -> int:
        return self.cfg.codes

    def forward(self, idx: torch.Tensor) -> torch.Tensor:
        return self.head(self.norm(self.body(self.embed(idx) + self.pos)))


class MMM(nn.Module):
    """The masked transformer with its tokenizer (a VQ :class:`~ninb.models.vae.MotionVAE`)."""

    kind = "mmm"

    def __init__(self, cfg: MMMConfig, vq: MotionVAE) -> None:
        super().__init__()
        if architecture_of(vq.config) != "vq":
            raise CheckpointError(f"mmm: the tokenizer must be a VQ-VAE, got a {architecture_of(vq.config)} VAE")
        if (vq.config.codes, vq.config.positions, vq.config.window) != (cfg.codes, cfg.positions, cfg.window):
            raise CheckpointError(f"mmm: the transformer reads {cfg.codes} codes at {cfg.positions} positions of "
                                  f"{cfg.window} frames; its tokenizer has {vq.config.codes} at {vq.config.positions} "
                                  f"of {vq.config.window}")
        self.config = cfg
        self.vq = vq
        self.transformer = MaskedCodeTransformer(cfg)

    @classmethod
    def from_preset(cls, preset: str, vq: MotionVAE) -> "MMM":
        if preset not in MMM_PRESETS:
            raise CheckpointError(f"unknown preset {preset!r} (known: {', '.join(MMM_PRESETS)})")
        c = vq.config
        cfg = MMMConfig(n_joints=c.n_joints, window=c.window, codes=c.codes, positions=c.positions,
                        **MMM_PRESETS[preset])
        return cls(cfg, vq)

    @property
    def frames_per_code(self) -> int:
        return self.config.window // self.config.positions


def fill_codes(transformer: MaskedCodeTransformer, idx: torch.Tensor, known: torch.Tensor,
               generator: Optional[torch.Generator] = None, iterations: int = MMM_ITERATIONS) -> torch.Tensor:
    """MaskGIT decoding: codes ``idx`` (B, P) where ``known`` (B, P) is True are kept; the others start
    masked and are filled in ``iterations`` rounds. Each round samples every masked position from the
    transformer's distribution and keeps the most confident; the number still masked after round i is
    ``floor(M cos(pi/2 (i+1)/iterations))`` of a row's M unknown codes (none after the last round), the
    confidence carrying Gumbel noise that anneals from :data:`_CHOICE_TEMPERATURE` to 0."""
    mask_id = transformer.mask_id
    tokens = torch.where(known, idx, torch.full_like(idx, mask_id))
    n_unknown = (~known).sum(1)
    for i in range(iterations):
        masked = tokens == mask_id
        if not bool(masked.any()):
            break
        probs = transformer(tokens).float().softmax(-1)
        b, p, k = probs.shape
        draw = torch.multinomial(probs.reshape(b * p, k), 1, generator=generator).reshape(b, p)
        conf = probs.gather(-1, draw[..., None])[..., 0].clamp_min(1e-12).log()
        temp = _CHOICE_TEMPERATURE * (1.0 - (i + 1) / iterations)
        if temp > 0:
            u = torch.rand(conf.shape, generator=generator, device=conf.device).clamp(1e-9, 1 - 1e-9)
            conf = conf + temp * -torch.log(-torch.log(u))
        conf = torch.where(masked, conf, torch.full_like(conf, math.inf))
        filled = torch.where(masked, draw, tokens)
        still = torch.floor(n_unknown.float() * math.cos(math.pi / 2 * (i + 1) / iterations)).long()
        order = conf.argsort(1)  # least confident first
        rank = torch.empty_like(order)
        rank.scatter_(1, order, torch.arange(p, device=order.device).expand(b, -1))
        tokens = torch.where(rank < still[:, None], torch.full_like(filled, mask_id), filled)
    return tokens


def save_mmm(model: MMM, directory: Union[str, os.PathLike], meta: Optional[dict] = None) -> Path:
    """Write ``directory`` (the transformer) and ``directory/vq`` (its tokenizer)."""
    d = Path(directory)
    model.vq.save(d / "vq")
    return save_checkpoint(d, MMM_KIND, {"model": model.config.to_dict()}, {"mmm": model.transformer.state_dict()},
                           meta=meta)


def load_mmm(directory: Union[str, os.PathLike]) -> MMM:
    """Read a :func:`save_mmm` folder -> the model in eval mode (a :class:`CheckpointError` naming it)."""
    d = Path(directory)
    doc, files = load_checkpoint(d, MMM_KIND)
    try:
        cfg = MMMConfig.from_dict(doc["config"]["model"])
        state = files["mmm"]
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{d}: mmm config incomplete ({e!r})") from None
    if not (d / "vq" / "config.json").is_file():
        raise CheckpointError(f"{d}: no vq/ tokenizer beside the transformer")
    model = MMM(cfg, MotionVAE.from_pretrained(d / "vq"))
    load_state(model.transformer, state, str(d))
    return model.eval()
