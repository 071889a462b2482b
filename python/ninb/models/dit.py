"""DiT denoiser predicting z0 from (z_t, t, keyframe tokens).

Structure (after DiT, Peebles & Xie 2023, with the NINB change of attending to
keyframes):

* the latent z_t (B, D) is split into ``n_tokens`` tokens of ``ceil(D / n_tokens)``
  values (zero-padded), linearly embedded to ``hidden`` and given a learned
  positional embedding;
* the timestep is embedded with a 256-D sinusoid followed by an MLP (SiLU);
* each block applies adaLN-Zero modulation (LayerNorm without affine, eps 1e-6;
  SiLU -> Linear(H -> 9H), zero-initialised, giving shift/scale/gate) around
  (a) self-attention over the latent tokens, (b) cross-attention from latent
  tokens to keyframe tokens, (c) an MLP (ratio 4, GELU-tanh);
* a final adaLN layer + Linear (zero-initialised) maps tokens back to z0.

Keyframe tokens: ``Linear(F -> H)(feats * mask) + PE(frame index)`` where PE is
a fixed sinusoidal table of ``max_frames`` rows. Non-keyframes are zeroed *and*
removed from attention via a key-padding mask. One learned *null* token is
always appended to the keys, so a sample with no keyframes (CFG-unconditional,
or dropped condition) attends only to it.

The blocks live in :mod:`ninb.models.dit_layers`. A checkpoint (:func:`save_dit` /
:func:`load_dit`) stores the DiT's config and, beside it, the noise schedule's config it
was trained with, as a plain dict: the schedule itself belongs to :mod:`ninb.diffusion`,
which this layer does not import.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import torch
import torch.nn.functional as F
from torch import nn

from .._config import StrictConfig, option
from ..checkpoint import load_checkpoint, load_state, save_checkpoint
from ..errors import CheckpointError, NinbValueError, ShapeError
from .dit_layers import DiTBlock, FinalLayer, TimestepEmbedder, attend, sinusoidal_table, timestep_embedding

__all__ = ["DiTConfig", "DiT", "PreparedCondition", "attend", "DIT_PRESETS", "dit_from_preset", "timestep_embedding",
           "sinusoidal_table", "save_dit", "load_dit", "DIT_KIND"]

DIT_KIND = "ninb.dit"


@dataclass
class DiTConfig(StrictConfig):
    """Hyper-parameters of :class:`DiT` (JSON-serialisable via ``to_dict``/``from_dict``).

    Args:
        latent_dim: D, the size of the VAE latent (1280 in the paper).
        key_feat_dim: F, the per-frame pose feature size of the keyframe input.
        hidden: transformer width H.
        n_tokens: number of tokens the latent is split into.
        heads: attention heads (must divide ``hidden``).
        depth: number of blocks.
        mlp_ratio: MLP hidden width / H.
        max_frames: rows of the keyframe positional table (max sequence length).
        freq_dim: width of the sinusoidal timestep embedding.
    """

    latent_dim: int = option(lo=1, hi=1_000_000)
    key_feat_dim: int = option(lo=1, hi=1_000_000)
    hidden: int = option(512, lo=1, hi=1_000_000)
    n_tokens: int = option(8, lo=1, hi=100_000)
    heads: int = option(8, lo=1, hi=10_000)
    depth: int = option(4, lo=1, hi=1000)
    mlp_ratio: float = option(4.0, lo=0.0, lo_open=True, hi=1000.0)
    max_frames: int = option(128, lo=1, hi=1_000_000)
    freq_dim: int = option(256, lo=1, hi=100_000)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.hidden % self.heads:
            raise NinbValueError(f"hidden ({self.hidden}) must be divisible by heads ({self.heads})")
        if self.n_tokens > self.latent_dim:
            raise NinbValueError("n_tokens must not exceed latent_dim")

    @property
    def token_dim(self) -> int:
        """Values per latent token, ``ceil(latent_dim / n_tokens)``."""
        return -(-self.latent_dim // self.n_tokens)


class DiT(nn.Module):
    """Keyframe-conditioned DiT that predicts z0 from (z_t, t).

    Args:
        config: a :class:`DiTConfig`.
    """

    def __init__(self, config: DiTConfig) -> None:
        super().__init__()
        self.config = config
        H, tok = config.hidden, config.token_dim
        self.pad = config.n_tokens * tok - config.latent_dim
        self.x_embed = nn.Linear(tok, H)
        self.pos_embed = nn.Parameter(torch.zeros(1, config.n_tokens, H))
        self.t_embed = TimestepEmbedder(H, config.freq_dim)
        self.key_embed = nn.Linear(config.key_feat_dim, H)
        self.null_token = nn.Parameter(torch.zeros(1, 1, H))
        self.register_buffer("frame_pe", sinusoidal_table(config.max_frames, H), persistent=False)
        self.blocks = nn.ModuleList([DiTBlock(H, config.heads, config.mlp_ratio) for _ in range(config.depth)])
        self.final = FinalLayer(H, tok)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """DiT init: Xavier-uniform Linears, N(0, 0.02) embeddings, adaLN-Zero."""

        def _basic(m: nn.Module) -> None:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

        self.apply(_basic)
        nn.init.normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.null_token, std=0.02)
        nn.init.normal_(self.t_embed.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embed.mlp[2].weight, std=0.02)
        for blk in self.blocks:
            nn.init.zeros_(blk.adaLN_modulation[-1].weight)
            nn.init.zeros_(blk.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.linear.weight)
        nn.init.zeros_(self.final.linear.bias)

    def cast_copy(self, dtype: torch.dtype) -> "DiT":
        """An inference copy with every weight in ``dtype`` (e.g. bfloat16), cached until any
        weight of this model changes. Faster than autocast, which re-casts each weight on
        every call."""
        version = tuple(p._version for p in self.parameters())
        cache = self.__dict__.setdefault("_cast_cache", {})
        hit = cache.get(dtype)
        if hit is not None and hit[0] == version:
            return hit[1]
        self.__dict__["_cast_cache"] = {}
        # ordinary tensors even under inference_mode: DPS and DNO differentiate through the copy
        with torch.inference_mode(False), torch.no_grad():
            twin = copy.deepcopy(self).to(dtype).eval()
        twin.requires_grad_(False)
        self.__dict__["_cast_cache"] = {dtype: (version, twin)}
        return twin

    # ------------------------------------------------------------------ helpers
    def _check(self, z_t: torch.Tensor, key_feats: torch.Tensor, key_mask: torch.Tensor) -> None:
        cfg = self.config
        if z_t.dim() != 2 or z_t.shape[1] != cfg.latent_dim:
            raise ShapeError(f"z_t must have shape (B, {cfg.latent_dim}), got {tuple(z_t.shape)}")
        B = z_t.shape[0]
        if key_feats.dim() != 3 or key_feats.shape[0] != B or key_feats.shape[2] != cfg.key_feat_dim:
            raise ShapeError(f"key_feats must have shape ({B}, T, {cfg.key_feat_dim}), got {tuple(key_feats.shape)}")
        T = key_feats.shape[1]
        if T > cfg.max_frames:
            raise ShapeError(f"key_feats has {T} frames, more than max_frames={cfg.max_frames}")
        if key_mask.shape != (B, T):
            raise ShapeError(f"key_mask must have shape ({B}, {T}), got {tuple(key_mask.shape)}")

    def keyframe_tokens(self, key_feats: torch.Tensor, key_mask: torch.Tensor):
        """Keys/values for cross-attention.

        Only keyframes become tokens: each row's keyframes are packed to the front
        (K = the largest keyframe count in the batch) and padded entries masked, so
        the cost follows the number of keyframes rather than the window length.
        Masked frames never reach attention, so this equals attending over all T
        frames with a padding mask.

        Returns:
            ``(tokens, valid)``: tokens (B, K+1, H) (last one the learned null
            token) and a bool mask (B, K+1), True where attention is allowed.
        """
        B, T, F_ = key_feats.shape
        m = key_mask.to(torch.bool)
        counts = m.sum(1)
        k = int(counts.max()) if B > 0 else 0
        order = torch.argsort((~m).to(torch.int8), dim=1, stable=True)[:, :k]  # keyframe indices first
        valid_k = torch.arange(k, device=m.device)[None, :] < counts[:, None]
        feats = torch.gather(key_feats, 1, order.unsqueeze(-1).expand(-1, -1, F_))
        feats = feats * valid_k.unsqueeze(-1).to(feats.dtype)
        pe = self.frame_pe.to(feats.dtype)[order]
        tok = self.key_embed(feats) + pe
        tok = torch.cat([tok, self.null_token.expand(B, 1, -1).to(tok.dtype)], dim=1)
        valid = torch.cat([valid_k, torch.ones(B, 1, dtype=torch.bool, device=m.device)], dim=1)
        return tok, valid

    def _time_condition(self, t: Union[torch.Tensor, int, float], batch: int, device: torch.device) -> torch.Tensor:
        """Timestep embedding (B, H), or (1, H) when every sample shares the timestep (as in
        sampling): the adaLN modulation then runs once and broadcasts."""
        t = torch.as_tensor(t, device=device)
        if t.dim() == 0:
            t = t.reshape(1)
        elif t.shape != (batch,):
            raise ShapeError(f"t must be a scalar or have shape ({batch},), got {tuple(t.shape)}")
        elif batch > 1 and bool((t == t[0]).all()):
            t = t[:1]
        return self.t_embed(t)

    def _embed_latent(self, z_t: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        x = F.pad(z_t, (0, self.pad)) if self.pad else z_t
        return self.x_embed(x.view(z_t.shape[0], cfg.n_tokens, cfg.token_dim)) + self.pos_embed

    def _unembed(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        out = self.final(x, c).reshape(x.shape[0], cfg.n_tokens * cfg.token_dim)
        return out[:, : cfg.latent_dim]

    # ------------------------------------------------------------------ forward
    def forward(self, z_t: torch.Tensor, t: torch.Tensor, key_feats: torch.Tensor, key_mask: torch.Tensor,
                drop_cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Predict z0.

        Args:
            z_t: noisy latent (B, D).
            t: timesteps (B,) (int or float) or a scalar.
            key_feats: per-frame pose features (B, T, F); only keyframes are read.
            key_mask: (B, T) bool, True at keyframes.
            drop_cond: optional (B,) bool; True drops the whole condition of a
                sample (all keyframes masked, only the null token remains).
        """
        self._check(z_t, key_feats, key_mask)
        B = z_t.shape[0]
        key_mask = key_mask.to(torch.bool)
        if drop_cond is not None:
            drop_cond = torch.as_tensor(drop_cond, dtype=torch.bool, device=key_mask.device)
            if drop_cond.shape != (B,):
                raise ShapeError(f"drop_cond must have shape ({B},), got {tuple(drop_cond.shape)}")
            key_mask = key_mask & ~drop_cond[:, None]
        x = self._embed_latent(z_t)
        c = self._time_condition(t, B, z_t.device)
        context, valid = self.keyframe_tokens(key_feats, key_mask)
        for blk in self.blocks:
            x = blk(x, c, context, valid)
        return self._unembed(x, c)

    def prepare(self, key_feats: torch.Tensor, key_mask: torch.Tensor) -> "PreparedCondition":
        """Bind a keyframe condition for sampling: the keyframe tokens' cross-attention keys and
        values of every block, and the condition-dropped rows' cross-attention output, computed
        once instead of at every step. Not differentiable with respect to the DiT's weights."""
        if key_feats.dim() != 3:
            raise ShapeError(f"key_feats must have shape (B, T, {self.config.key_feat_dim}), got {tuple(key_feats.shape)}")
        self._check(key_feats.new_empty(key_feats.shape[0], self.config.latent_dim), key_feats, key_mask)
        with torch.no_grad():
            context, valid = self.keyframe_tokens(key_feats, key_mask.to(torch.bool))
            kv = [blk.cross.keys_values(context) for blk in self.blocks]
            null = [blk.cross.null_output(self.null_token) for blk in self.blocks]
        return PreparedCondition(valid=valid, kv=kv, null_out=null)

    def forward_prepared(self, z_t: torch.Tensor, t: Union[torch.Tensor, int, float], cond: "PreparedCondition",
                         scale: float = 1.0) -> torch.Tensor:
        """``forward_cfg`` on a condition from :meth:`prepare` (same result, less work per step)."""
        B = cond.batch
        if z_t.dim() != 2 or z_t.shape != (B, self.config.latent_dim):
            raise ShapeError(f"z_t must have shape ({B}, {self.config.latent_dim}), got {tuple(z_t.shape)}")
        x = self._embed_latent(z_t)
        c = self._time_condition(t, B, z_t.device)
        guided = scale != 1.0
        if guided:
            x = torch.cat([x, x])
            if c.shape[0] > 1:
                c = torch.cat([c, c])
        for blk, kv, null in zip(self.blocks, cond.kv, cond.null_out):
            x = blk(x, c, None, cond.valid, kv=kv, null_out=null if guided else None)
        out = self._unembed(x, c)
        if not guided:
            return out
        cond_out, uncond = out[:B], out[B:]
        return uncond + scale * (cond_out - uncond)

    def forward_cfg(self, z_t: torch.Tensor, t: torch.Tensor, key_feats: torch.Tensor, key_mask: torch.Tensor,
                    scale: float) -> torch.Tensor:
        """Classifier-free guidance: ``uncond + scale * (cond - uncond)``.

        Both branches run as one batch of 2B; ``scale == 1`` runs only the
        conditional branch.
        """
        if scale == 1.0:
            return self.forward(z_t, t, key_feats, key_mask)
        B = z_t.shape[0]
        t = torch.as_tensor(t, device=z_t.device)
        if t.dim() == 0:
            t = t.expand(B)
        drop = torch.cat([torch.zeros(B, dtype=torch.bool), torch.ones(B, dtype=torch.bool)]).to(z_t.device)
        out = self.forward(torch.cat([z_t, z_t]), torch.cat([t, t]), torch.cat([key_feats, key_feats]),
                           torch.cat([key_mask, key_mask]), drop_cond=drop)
        cond, uncond = out[:B], out[B:]
        return uncond + scale * (cond - uncond)

    def denoiser(self, key_feats: torch.Tensor, key_mask: torch.Tensor,
                 cfg_scale: float = 1.0) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """Bind a condition: returns ``denoise(z_t, t) -> z0_hat`` for the samplers (CFG at
        ``cfg_scale``; the condition is prepared once, see :meth:`prepare`)."""
        cond = self.prepare(key_feats, key_mask)

        def denoise(z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.forward_prepared(z_t, t, cond, cfg_scale)

        return denoise


@dataclass
class PreparedCondition:
    """A keyframe condition bound to a DiT by :meth:`DiT.prepare`.

    Attributes:
        valid: (B, K+1) bool, the keys each sample may attend to.
        kv: per block, the cross-attention keys and values (B, heads, K+1, H/heads).
        null_out: per block, the cross-attention output (1, 1, H) of a condition-dropped row.
    """

    valid: torch.Tensor
    kv: List[Tuple[torch.Tensor, torch.Tensor]]
    null_out: List[torch.Tensor]

    @property
    def batch(self) -> int:
        return int(self.valid.shape[0])


DIT_PRESETS: Dict[str, Dict[str, Any]] = {
    # The paper: 4 blocks over the 1280-D NeMF latent (8 tokens of 160).
    "paper": dict(hidden=512, n_tokens=8, heads=8, depth=4),
    "small": dict(hidden=256, n_tokens=8, heads=4, depth=4),
    # For CI / smoke tests only.
    "tiny": dict(hidden=64, n_tokens=4, heads=4, depth=2),
}


def dit_from_preset(name: str, latent_dim: int, key_feat_dim: int, **overrides: Any) -> DiT:
    """Build a :class:`DiT` from a named preset (``paper``, ``small``, ``tiny``).

    ``overrides`` replace any :class:`DiTConfig` field of the preset.
    """
    if name not in DIT_PRESETS:
        raise NinbValueError(f"unknown DiT preset {name!r}; choose from {sorted(DIT_PRESETS)}")
    kw: Dict[str, Union[int, float]] = dict(DIT_PRESETS[name])
    kw.update(overrides)
    return DiT(DiTConfig(latent_dim=latent_dim, key_feat_dim=key_feat_dim, **kw))


def save_dit(model: DiT, directory: Union[str, os.PathLike], schedule: Any,
             meta: Optional[Dict[str, Any]] = None) -> Path:
    """Write a DiT checkpoint: ``schedule`` is the noise schedule it was trained with (an
    object with ``to_dict()``, or that dict), stored beside the DiT's config."""
    sched = schedule.to_dict() if hasattr(schedule, "to_dict") else dict(schedule)
    return save_checkpoint(directory, DIT_KIND, {"dit": model.config.to_dict(), "schedule": sched},
                           {"dit": model.state_dict()}, meta=meta)


def load_dit(directory: Union[str, os.PathLike]) -> Tuple[DiT, Dict[str, Any], Dict[str, Any]]:
    """Read a DiT checkpoint -> (the DiT in eval mode, the schedule's config dict, the document).

    The caller builds the schedule (``NoiseSchedule.from_dict``): the models layer knows
    nothing of schedules.
    """
    doc, files = load_checkpoint(directory, DIT_KIND)
    try:
        cfg = DiTConfig.from_dict(doc["config"]["dit"])
        schedule = dict(doc["config"]["schedule"])
        state = files["dit"]
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{directory}: DiT config incomplete ({e!r})") from None
    model = DiT(cfg)
    load_state(model, state, str(directory))
    model.eval()
    return model, schedule, doc
