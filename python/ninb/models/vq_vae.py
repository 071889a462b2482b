"""An MMM-style 1D-CNN VQ-VAE (Pinyoanuntapong et al. 2024, "MMM: Generative Masked Motion Model",
after T2M-GPT's tokenizer): the motion latent the paper's representation ablation sets against the
INR, and the tokenizer of the ``mmm`` baseline (:mod:`ninb.models.mmm`).

- The **encoder** convolves the window's frames (the normalised local and global features the INR
  VAE reads) down in time by ``2 ** downsample`` with dilated residual blocks, to ``code_dim``
  channels per code position (128 frames -> 32 positions by default).
- The **quantizer** snaps each position to the nearest of ``codes`` codebook vectors. Training uses
  the straight-through estimator and a commitment loss; the codebook follows the encoder outputs by
  exponential moving averages, and a code no position chose for a while is reset to a random encoder
  output of the batch (code resets), so the whole codebook stays in use.
- The **decoder** mirrors the encoder (nearest upsampling) and its heads give what the INR decoder
  gives, so :class:`~ninb.models.vae.MotionVAE`, training and guidance use it unchanged.

As a latent for diffusion, ``encode`` gives the quantized vectors (flattened position-major: a DiT
token of 8 holds 4 consecutive positions); a sampled latent is decoded as it is, unquantized, so the
guidance's gradients through the decoder stay continuous. Like the transformer VAE it decodes whole
windows and reads the asked frames from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .._config import StrictConfig, option
from ..data.representation import GLOBAL_CHANNELS, LOCAL_CHANNELS_PER_JOINT
from .mld_vae import decoder_heads, frames_of_window, split_outputs

__all__ = ["VQConfig", "VQVAENet", "VQ_PRESETS"]

#: the log-variance ``encode`` reports: a VQ latent is a point, not a distribution
POINT_LOGVAR = -20.0


@dataclass
class VQConfig(StrictConfig):
    """Sizes of the VQ-VAE (``architecture`` names it in a checkpoint)."""

    architecture: str = option("vq", choices=("vq",))
    n_joints: int = option(21, lo=2, hi=10_000)
    n_contacts: int = option(4, lo=0, hi=10_000)
    window: int = option(128, lo=16, hi=100_000)
    width: int = option(256, lo=8, hi=100_000)
    downsample: int = option(2, lo=0, hi=6)
    depth: int = option(3, lo=1, hi=16)
    code_dim: int = option(32, lo=1, hi=100_000)
    codes: int = option(512, lo=2, hi=1_000_000)
    ema_decay: float = option(0.99, lo=0.0, hi=0.9999)
    placement: str = option("first_key", choices=("first_key",))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window % (2 ** self.downsample):
            raise ValueError(f"window: {self.window} frames is not a multiple of 2 ** downsample ({2 ** self.downsample})")

    @property
    def positions(self) -> int:
        return self.window // (2 ** self.downsample)

    @property
    def latent_dim(self) -> int:
        return self.positions * self.code_dim


VQ_PRESETS: Dict[str, dict] = {
    # MMM's tokenizer (4x down in time, 32-dim codes), a 512-code book for a dataset of this size
    "vq-small": dict(width=256, downsample=2, depth=3, code_dim=32, codes=512),
    "vq-tiny": dict(width=32, downsample=2, depth=1, code_dim=8, codes=16),
}


class _Residual(nn.Module):
    """Dilated residual conv blocks (dilations 9, 3, 1 for depth 3)."""

    def __init__(self, width: int, depth: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.ReLU(), nn.Conv1d(width, width, 3, 1, 3 ** d, dilation=3 ** d), nn.ReLU(),
                          nn.Conv1d(width, width, 1))
            for d in reversed(range(depth)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for b in self.blocks:
            x = x + b(x)
        return x


class Quantizer(nn.Module):
    """Nearest-code quantization with an EMA codebook and code resets."""

    def __init__(self, codes: int, dim: int, decay: float) -> None:
        super().__init__()
        self.decay = decay
        self.register_buffer("codebook", torch.zeros(codes, dim))
        self.register_buffer("ema_count", torch.zeros(codes))
        self.register_buffer("ema_sum", torch.zeros(codes, dim))
        self.register_buffer("ready", torch.zeros((), dtype=torch.bool))

    def indices(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C) vectors -> (N,) nearest code indices."""
        book = self.codebook.to(x.dtype)
        d = x.pow(2).sum(1, keepdim=True) - 2 * x @ book.T + book.pow(2).sum(1)[None]
        return d.argmin(1)

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        return F.embedding(idx, self.codebook)

    @torch.no_grad()
    def _update(self, x: torch.Tensor, idx: torch.Tensor) -> None:
        """One EMA step of the codebook towards the vectors that chose each code; codes chosen less
        than once per step on average are reset to random vectors of ``x``."""
        k = self.codebook.shape[0]
        if not bool(self.ready):
            pick = torch.randint(0, x.shape[0], (k,), device=x.device)
            self.codebook.copy_(x[pick])
            self.ema_sum.copy_(x[pick])
            self.ema_count.fill_(1.0)
            self.ready.fill_(True)
            return
        onehot = F.one_hot(idx, k).to(x.dtype)
        self.ema_count.mul_(self.decay).add_(onehot.sum(0), alpha=1 - self.decay)
        self.ema_sum.mul_(self.decay).add_(onehot.T @ x, alpha=1 - self.decay)
        used = (self.ema_count >= 1.0)[:, None]
        fresh = x[torch.randint(0, x.shape[0], (k,), device=x.device)]
        self.codebook.copy_(torch.where(used, self.ema_sum / self.ema_count.clamp_min(1e-6)[:, None], fresh))
        self.ema_sum.copy_(torch.where(used, self.ema_sum, fresh))
        self.ema_count.masked_fill_(~used[:, 0], 1.0)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(N, C) -> (straight-through quantized (N, C), commitment loss, code indices (N,))."""
        if self.training:
            self._update(x.detach().float(), self.indices(x.detach()))
        idx = self.indices(x.detach())
        q = self.lookup(idx).to(x.dtype)
        commit = F.mse_loss(x, q.detach())
        return x + (q - x).detach(), commit, idx


class VQVAENet(nn.Module):
    """Conv encoder -> quantizer -> conv decoder."""

    def __init__(self, cfg: VQConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        c_in = cfg.n_joints * LOCAL_CHANNELS_PER_JOINT + GLOBAL_CHANNELS
        enc = [nn.Conv1d(c_in, w, 3, 1, 1), nn.ReLU()]
        for _ in range(cfg.downsample):
            enc += [nn.Conv1d(w, w, 4, 2, 1), _Residual(w, cfg.depth)]
        enc.append(nn.Conv1d(w, cfg.code_dim, 3, 1, 1))
        self.encoder = nn.Sequential(*enc)
        self.quantizer = Quantizer(cfg.codes, cfg.code_dim, cfg.ema_decay)
        dec = [nn.Conv1d(cfg.code_dim, w, 3, 1, 1), nn.ReLU()]
        for _ in range(cfg.downsample):
            dec += [_Residual(w, cfg.depth), nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(w, w, 3, 1, 1)]
        dec += [nn.Conv1d(w, w, 3, 1, 1), nn.ReLU()]
        self.decoder = nn.Sequential(*dec)
        self.local_head, self.global_head = decoder_heads(w, cfg.n_joints, cfg.n_contacts)

    def encode_continuous(self, local_x: torch.Tensor, global_x: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, T, ...) -> encoder outputs (B, positions, code_dim), unquantized."""
        if local_x.shape[1] != self.cfg.window or global_x.shape[1] != self.cfg.window:
            raise ValueError(f"encoder input: expected {self.cfg.window} frames, got {local_x.shape[1]}")
        return self.encoder(torch.cat([local_x, global_x], -1).transpose(1, 2)).transpose(1, 2)

    def quantize(self, z_e: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, P, C) -> (quantized latents (B, P*C), commitment loss, code indices (B, P))."""
        b, p, c = z_e.shape
        q, commit, idx = self.quantizer(z_e.reshape(b * p, c))
        return q.reshape(b, p * c), commit, idx.reshape(b, p)

    def encode(self, local_x: torch.Tensor, global_x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """-> (quantized latents (B, D), a point log-variance): the interface of the KL VAEs."""
        z, _, _ = self.quantize(self.encode_continuous(local_x, global_x))
        return z, torch.full_like(z, POINT_LOGVAR)

    def codes(self, local_x: torch.Tensor, global_x: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, T, ...) -> the nearest code index of each position (B, P)."""
        z_e = self.encode_continuous(local_x, global_x)
        b, p, c = z_e.shape
        return self.quantizer.indices(z_e.reshape(b * p, c)).reshape(b, p)

    def codes_to_latent(self, idx: torch.Tensor) -> torch.Tensor:
        """Code indices (B, P) -> latents (B, P*C)."""
        return self.quantizer.lookup(idx).reshape(idx.shape[0], -1)

    def decode_window(self, z: torch.Tensor) -> Dict[str, torch.Tensor]:
        cfg = self.cfg
        b = z.shape[0]
        h = self.decoder(z.reshape(b, cfg.positions, cfg.code_dim).transpose(1, 2)).transpose(1, 2)
        return split_outputs(self.local_head(h), self.global_head(h), cfg.n_joints)

    def decode(self, z: torch.Tensor, frames: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Decode latents z (B, D) at frames (N,) or (B, N); outputs as the INR decoder's."""
        return frames_of_window(self.decode_window(z), frames)

    def parameter_count(self) -> Dict[str, int]:
        enc = sum(p.numel() for p in self.encoder.parameters())
        total = sum(p.numel() for p in self.parameters())
        return {"encoder": enc, "decoder": total - enc, "total": total}
