"""An MLD-style transformer VAE (Chen et al. 2023, "Executing your Commands via Motion Diffusion in
Latent Space"): the motion latent that the paper's representation ablation sets against the INR.

- The **encoder** is a transformer over the window's frames (the same normalised local and global
  features the INR VAE reads, concatenated per frame) with ``latent_tokens`` learned distribution
  tokens in front for the means and as many for the log-variances; the outputs at those tokens are
  the posterior (``latent_tokens x latent_width`` values each).
- The **decoder** is a transformer whose queries are the window's frame positions and whose memory is
  the latent tokens; its heads give what the INR decoder gives (root-relative global 6D rotations,
  the root orientation and position, foot-contact logits), so :class:`~ninb.models.vae.MotionVAE`,
  training and guidance use it unchanged.

Unlike D(z, t), the decoder's frames attend to each other, so it decodes the whole window at once;
:meth:`MLDVAENet.decode` does that and reads the asked frames from it (linear interpolation between
frames for fractional times). A keyframe step of guidance therefore decodes the whole window, where
the INR decodes only the keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import torch
import torch.nn as nn

from .._config import StrictConfig, option
from ..data.representation import GLOBAL_CHANNELS, LOCAL_CHANNELS_PER_JOINT

__all__ = ["MLDConfig", "MLDVAENet", "MLD_PRESETS", "decoder_heads", "frames_of_window"]


@dataclass
class MLDConfig(StrictConfig):
    """Sizes of the transformer VAE (``architecture`` names it in a checkpoint)."""

    architecture: str = option("mld", choices=("mld",))
    n_joints: int = option(21, lo=2, hi=10_000)
    n_contacts: int = option(4, lo=0, hi=10_000)
    window: int = option(128, lo=16, hi=100_000)
    latent_tokens: int = option(1, lo=1, hi=1024)
    latent_width: int = option(256, lo=1, hi=100_000)
    width: int = option(256, lo=8, hi=100_000)
    layers: int = option(4, lo=1, hi=64)
    heads: int = option(4, lo=1, hi=64)
    mlp_ratio: float = option(2.0, lo=0.5, hi=16.0)
    placement: str = option("first_key", choices=("first_key",))

    @property
    def latent_dim(self) -> int:
        return self.latent_tokens * self.latent_width


MLD_PRESETS: Dict[str, dict] = {
    # MLD's own latent (1 x 256) and a DiT-sized transformer, to train in the INR VAE's budget
    "mld-small": dict(latent_tokens=1, latent_width=256, width=256, layers=4, heads=4),
    "mld-tiny": dict(latent_tokens=1, latent_width=16, width=32, layers=1, heads=2),
}


def decoder_heads(width: int, n_joints: int, n_contacts: int) -> Tuple[nn.Linear, nn.Linear]:
    """The output heads every decoder shares: root-relative 6D rotations of joints 1.., and the root
    orientation (6D), position and contact logits; initialised near the identity rotation."""
    local, glob = nn.Linear(width, (n_joints - 1) * 6), nn.Linear(width, 6 + 3 + n_contacts)
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    with torch.no_grad():
        local.weight.mul_(0.1)
        local.bias.copy_(ident.repeat(n_joints - 1))
        glob.weight.mul_(0.1)
        glob.bias.zero_()
        glob.bias[:6].copy_(ident)
    return local, glob


def split_outputs(local: torch.Tensor, glob: torch.Tensor, n_joints: int) -> Dict[str, torch.Tensor]:
    """Heads' outputs (B, N, ...) -> the decoder's dict (``rot6`` with joint 0 the identity)."""
    b, n = local.shape[:2]
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=local.dtype, device=local.device)
    rot6 = torch.cat([ident.expand(b, n, 1, 6), local.reshape(b, n, n_joints - 1, 6)], dim=2)
    return {"rot6": rot6, "root_orient": glob[..., :6], "root_pos": glob[..., 6:9], "contacts": glob[..., 9:]}


def frames_of_window(out: Dict[str, torch.Tensor], frames: torch.Tensor) -> Dict[str, torch.Tensor]:
    """A whole-window decode (B, T, ...) read at ``frames`` (N,) or (B, N): linear interpolation
    between neighbouring frames, clamped to the window."""
    x = next(iter(out.values()))
    b, t = x.shape[:2]
    f = frames.to(x.dtype)
    if f.dim() == 1:
        f = f.unsqueeze(0).expand(b, -1)
    f = f.clamp(0, t - 1)
    lo = f.floor().long().clamp(max=t - 2) if t > 1 else f.floor().long()
    w = (f - lo.to(f.dtype))
    hi = (lo + 1).clamp(max=t - 1)

    def read(v: torch.Tensor) -> torch.Tensor:
        shape = (b, -1) + (1,) * (v.dim() - 2)
        il = lo.reshape(shape).expand(-1, -1, *v.shape[2:])
        ih = hi.reshape(shape).expand(-1, -1, *v.shape[2:])
        ww = w.reshape(shape)
        return torch.gather(v, 1, il) * (1 - ww) + torch.gather(v, 1, ih) * ww

    return {k: read(v) for k, v in out.items()}


class MLDVAENet(nn.Module):
    """Transformer encoder to distribution tokens; transformer decoder from frame queries."""

    def __init__(self, cfg: MLDConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c_in = cfg.n_joints * LOCAL_CHANNELS_PER_JOINT + GLOBAL_CHANNELS
        w, L = cfg.width, cfg.latent_tokens
        ff = int(w * cfg.mlp_ratio)
        self.inp = nn.Linear(c_in, w)
        self.enc_pos = nn.Parameter(torch.randn(cfg.window, w) * 0.02)
        self.dist_tokens = nn.Parameter(torch.randn(2 * L, w) * 0.02)
        enc = nn.TransformerEncoderLayer(w, cfg.heads, ff, dropout=0.0, activation="gelu", batch_first=True,
                                         norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, cfg.layers, enable_nested_tensor=False)
        self.enc_norm = nn.LayerNorm(w)
        self.to_latent = nn.Linear(w, cfg.latent_width)
        self.from_latent = nn.Linear(cfg.latent_width, w)
        self.dec_pos = nn.Parameter(torch.randn(cfg.window, w) * 0.02)
        dec = nn.TransformerDecoderLayer(w, cfg.heads, ff, dropout=0.0, activation="gelu", batch_first=True,
                                         norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, cfg.layers)
        self.dec_norm = nn.LayerNorm(w)
        self.local_head, self.global_head = decoder_heads(w, cfg.n_joints, cfg.n_contacts)

    def encode(self, local_x: torch.Tensor, global_x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Normalised features (B, T, J*15), (B, T, 12) -> (mu, logvar), each (B, latent_dim)."""
        cfg = self.cfg
        if local_x.shape[1] != cfg.window or global_x.shape[1] != cfg.window:
            raise ValueError(f"encoder input: expected {cfg.window} frames, got {local_x.shape[1]}")
        b = local_x.shape[0]
        h = self.inp(torch.cat([local_x, global_x], -1)) + self.enc_pos
        h = torch.cat([self.dist_tokens.expand(b, -1, -1), h], 1)
        d = self.to_latent(self.enc_norm(self.encoder(h))[:, : 2 * cfg.latent_tokens])
        mu, logvar = d[:, : cfg.latent_tokens], d[:, cfg.latent_tokens:]
        return mu.reshape(b, -1), logvar.reshape(b, -1).clamp(-20.0, 10.0)

    def decode_window(self, z: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Latents (B, D) -> the whole window's outputs (B, T, ...)."""
        cfg = self.cfg
        b = z.shape[0]
        memory = self.from_latent(z.reshape(b, cfg.latent_tokens, cfg.latent_width))
        h = self.dec_norm(self.decoder(self.dec_pos.to(z.dtype).expand(b, -1, -1), memory))
        return split_outputs(self.local_head(h), self.global_head(h), cfg.n_joints)

    def decode(self, z: torch.Tensor, frames: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Decode latents z (B, D) at frames (N,) or (B, N); outputs as the INR decoder's."""
        return frames_of_window(self.decode_window(z), frames)

    def parameter_count(self) -> Dict[str, int]:
        enc = sum(p.numel() for m in (self.inp, self.encoder, self.enc_norm, self.to_latent) for p in m.parameters())
        enc += self.enc_pos.numel() + self.dist_tokens.numel()
        total = sum(p.numel() for p in self.parameters())
        return {"encoder": enc, "decoder": total - enc, "total": total}
