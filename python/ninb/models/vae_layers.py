"""The layers of the motion INR VAE: two convolutional encoders and the implicit decoder D(z, t).

- The **local encoder** reads the 128-frame window of normalised joint features
  (positions, velocities, 6D rotations, angular velocities; J*15 channels) and
  gives z_l; the **global encoder** reads the root trajectory (orientation 6D,
  translation, velocity; 12 channels) and gives z_g.
- The **decoder** is an MLP over a positional encoding of continuous time t
  (frame / 128 * 2 - 1, frequencies 2^k for k < 7, as NeMF) with the input
  [PE(t), z_l] re-fed to every layer. The local layers output root-relative
  global 6D joint rotations; the global layers also see z_g and output the root
  orientation, the root translation and foot-contact logits.

The decoder's activation is a config choice: ``relu`` (format 1, the shipped v1 weights) is
piecewise linear in t, so each unit that crosses zero puts a kink into the decoded curves (a
jerk spike); ``silu`` (format 2, the default) is smooth, so D(z, t) is smooth in t and its
velocity and acceleration, which the v2 losses supervise, are continuous. The encoding's top
frequency, 2^(bandwidth-1) rad per unit of t, is 4.8 Hz at bandwidth 7 on a 128-frame window at
30 fps; 2.5 % of the real joint-position power lies above it. An eighth band alone does not bring the
detail back (a decoder-only fine-tune with it kept 0.61x the real jerk, as without it); the loss does
(``ninb train vae --w-detail``, EVAL.md "The VAE").

Skip inputs are applied as W_h h + W_t PE(t) + W_z z: the W_z z part is the same
for every time of a window, so it is computed once per window, and a decode costs
about hidden^2 multiply-adds per layer and time point.

The network knows nothing of files, skeleton names or statistics: that is
:class:`ninb.models.vae.MotionVAE`, which holds it next to its presets; the sizes are
:class:`VAEConfig`, defined here beside the network they shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .._config import StrictConfig, option
from ..errors import NinbValueError
from ..data.representation import GLOBAL_CHANNELS, LOCAL_CHANNELS_PER_JOINT

__all__ = ["MotionVAENet", "VAEConfig", "time_encoding"]


@dataclass
class VAEConfig(StrictConfig):
    """Sizes of the VAE (checked on construction; ``from_dict`` rejects unknown keys)."""

    n_joints: int = option(21, lo=2, hi=10_000)
    n_contacts: int = option(4, lo=0, hi=10_000)
    window: int = option(128, lo=16, hi=100_000)
    z_local: int = option(256, lo=1, hi=1_000_000)
    z_global: int = option(32, lo=1, hi=1_000_000)
    hidden: int = option(320, lo=1, hi=1_000_000)
    local_layers: int = option(5, lo=1, hi=1000)
    global_layers: int = option(2, lo=1, hi=1000)
    enc_local_channels: List[int] = option(default_factory=lambda: [256, 256, 384, 384], lo=1, hi=1_000_000)
    enc_global_channels: List[int] = option(default_factory=lambda: [64, 128, 128, 128], lo=1, hi=1_000_000)
    bandwidth: int = option(7, lo=1, hi=64)
    activation: str = option("silu", choices=("relu", "silu"))
    # what the training windows were placed at: "frame0" (format 1) or "first_key" (format 2)
    placement: str = option("first_key", choices=("frame0", "first_key"))

    @property
    def latent_dim(self) -> int:
        return self.z_local + self.z_global


def time_encoding(frames: torch.Tensor, window: int, bandwidth: int) -> torch.Tensor:
    """Positional encoding of (fractional) frame indices: t = f / window * 2 - 1,
    [sin(2^k t), cos(2^k t)] for k < bandwidth, interleaved -> (..., 2*bandwidth)."""
    t = frames.to(torch.float32) / window * 2.0 - 1.0
    freqs = 2.0 ** torch.arange(bandwidth, dtype=t.dtype, device=t.device)
    ang = t.unsqueeze(-1) * freqs
    return torch.stack([ang.sin(), ang.cos()], dim=-1).flatten(-2)


class _ConvEncoder(nn.Module):
    """Four stride-2 residual conv levels over time (128 -> 8), then mu / logvar heads."""

    def __init__(self, c_in: int, channels: Sequence[int], window: int, z: int) -> None:
        super().__init__()
        levels = []
        c = c_in
        for c_out in channels:
            levels.append(
                nn.ModuleDict(
                    {
                        "down": nn.Conv1d(c, c_out, 4, 2, 1, padding_mode="reflect"),
                        "conv": nn.Conv1d(c_out, c_out, 3, 1, 1, padding_mode="reflect"),
                    }
                )
            )
            c = c_out
        self.levels = nn.ModuleList(levels)
        t = window // (2 ** len(channels))
        self.head = nn.Linear(c * t, 2 * z)
        self.window = window

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        # x: (B, T, C)
        h = x.transpose(1, 2)
        for lv in self.levels:
            h = F.gelu(lv["down"](h))
            h = h + F.gelu(lv["conv"](h))
        mu, logvar = self.head(h.flatten(1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-20.0, 10.0)


_ACTIVATIONS = {"relu": F.relu_, "silu": F.silu}


class _SkipLayer(nn.Module):
    """Linear([h, PE(t), z]) -> LayerNorm -> activation, with the z part computed once per window."""

    def __init__(self, h_in: int, pe_dim: int, z_dim: int, h_out: int, activation: str = "relu") -> None:
        super().__init__()
        self.act = _ACTIVATIONS[activation]
        self.w_h = nn.Linear(h_in, h_out, bias=True) if h_in > 0 else None
        self.w_t = nn.Linear(pe_dim, h_out, bias=False)
        self.w_z = nn.Linear(z_dim, h_out, bias=h_in == 0)
        self.norm = nn.LayerNorm(h_out)

    def forward(self, h: Optional[torch.Tensor], pe_proj: torch.Tensor, z_proj: torch.Tensor) -> torch.Tensor:
        # h: (B, N, H) or None; pe_proj: (B or 1, N, H); z_proj: (B, 1, H)
        if self.w_h is not None and h is not None:
            y = self.w_h(h)
            y += pe_proj  # in place: fewer (B, N, H) temporaries on the hot path
            y += z_proj
        else:
            y = pe_proj + z_proj
        return self.act(self.norm(y))


class MotionVAENet(nn.Module):
    """Encoders and INR decoder; knows nothing of files, skeleton names or statistics."""

    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        j = cfg.n_joints
        self.local_encoder = _ConvEncoder(j * LOCAL_CHANNELS_PER_JOINT, cfg.enc_local_channels, cfg.window, cfg.z_local)
        self.global_encoder = _ConvEncoder(GLOBAL_CHANNELS, cfg.enc_global_channels, cfg.window, cfg.z_global)
        pe = 2 * cfg.bandwidth
        h = cfg.hidden
        self.local_layers = nn.ModuleList(
            [_SkipLayer(0 if k == 0 else h, pe, cfg.z_local, h, cfg.activation) for k in range(cfg.local_layers)]
        )
        self.global_layers = nn.ModuleList(
            [_SkipLayer(h, pe, cfg.z_local + cfg.z_global, h, cfg.activation) for _ in range(cfg.global_layers)]
        )
        self.local_head = nn.Linear(h, (j - 1) * 6)
        self.global_head = nn.Linear(h, 6 + 3 + cfg.n_contacts)
        # start near the identity rotation so early training is stable
        with torch.no_grad():
            ident = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
            self.local_head.weight.mul_(0.1)
            self.local_head.bias.copy_(ident.repeat(j - 1))
            self.global_head.weight.mul_(0.1)
            self.global_head.bias.zero_()
            self.global_head.bias[:6].copy_(ident)

    # --- encoder ---
    def encode(self, local_x: torch.Tensor, global_x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Normalised features (B, T, J*15), (B, T, 12) -> (mu, logvar), each (B, z_l + z_g)."""
        if local_x.shape[1] != self.cfg.window or global_x.shape[1] != self.cfg.window:
            raise ValueError(f"encoder input: expected {self.cfg.window} frames, got {local_x.shape[1]}")
        mu_l, lv_l = self.local_encoder(local_x)
        mu_g, lv_g = self.global_encoder(global_x)
        return torch.cat([mu_l, mu_g], -1), torch.cat([lv_l, lv_g], -1)

    # --- decoder ---
    def _skip_weights(self) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every skip layer's PE(t) weights, and the z weights and biases of the local and of the
        global layers, each stacked into one matrix so a decode makes three products instead of
        two per layer. Cached while no weight changes and none needs a gradient (inference and
        guidance, where the weights are frozen); rebuilt in the graph for training."""
        layers = list(self.local_layers) + list(self.global_layers)
        params = [p for l in layers for p in (l.w_t.weight, l.w_z.weight, l.w_z.bias) if p is not None]
        grad = torch.is_grad_enabled() and any(p.requires_grad for p in params)
        key = tuple((p.data_ptr(), p._version, p.dtype, p.device) for p in params)
        cached = self.__dict__.get("_skip_cache")
        if not grad and cached is not None and cached[0] == key:
            return cached[1]

        def zb(group):
            w = torch.cat([l.w_z.weight for l in group])
            b = torch.cat([l.w_z.bias if l.w_z.bias is not None else l.w_z.weight.new_zeros(l.w_z.out_features)
                           for l in group])
            return w, b

        def build():
            w_zl, b_zl = zb(self.local_layers)
            w_zg, b_zg = zb(self.global_layers)
            return (torch.cat([l.w_t.weight for l in layers]), w_zl, b_zl, w_zg, b_zg)

        if grad:
            self.__dict__.pop("_skip_cache", None)
            return build()
        # built as ordinary tensors even under inference_mode, so a later autograd pass
        # (guidance) can use the cache
        with torch.inference_mode(False), torch.no_grad():
            out = build()
        self.__dict__["_skip_cache"] = (key, out)
        return out

    def decode(self, z: torch.Tensor, frames: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Decode latents z (B, D) at frames (N,) shared by the batch or (B, N) per sample.

        Returns ``rot6`` (B, N, J, 6) root-relative global rotations (joint 0 is the
        identity), ``root_orient`` (B, N, 6), ``root_pos`` (B, N, 3), ``contacts``
        (B, N, F) logits.
        """
        cfg = self.cfg
        b = z.shape[0]
        z_l = z[:, : cfg.z_local]
        pe = time_encoding(frames, cfg.window, cfg.bandwidth).to(z.dtype)
        if pe.dim() == 2:
            pe = pe.unsqueeze(0)
        w_t, w_zl, b_zl, w_zg, b_zg = self._skip_weights()
        n_local = len(self.local_layers)
        pe_p = (pe @ w_t.to(z.dtype).T).split(cfg.hidden, dim=-1)
        zl_p = F.linear(z_l, w_zl.to(z.dtype), b_zl.to(z.dtype)).unsqueeze(1).split(cfg.hidden, dim=-1)
        zg_p = F.linear(z, w_zg.to(z.dtype), b_zg.to(z.dtype)).unsqueeze(1).split(cfg.hidden, dim=-1)
        h = None
        for k, layer in enumerate(self.local_layers):
            h = layer(h, pe_p[k], zl_p[k])
        local = self.local_head(h)
        n = local.shape[1]
        ident = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=z.dtype, device=z.device)
        rot6 = torch.cat([ident.expand(b, n, 1, 6), local.reshape(b, n, cfg.n_joints - 1, 6)], dim=2)
        g = h
        for k, layer in enumerate(self.global_layers):
            g = layer(g, pe_p[n_local + k], zg_p[k])
        out = self.global_head(g)
        return {
            "rot6": rot6,
            "root_orient": out[..., :6],
            "root_pos": out[..., 6:9],
            "contacts": out[..., 9:],
        }

    def widened_state(self, state: Dict[str, torch.Tensor], bandwidth: int) -> Dict[str, torch.Tensor]:
        """``state`` of a net (or of a module holding one) of this config but ``bandwidth`` (at most
        this net's) time-encoding bands, with this net's bands: the added bands' columns of every
        ``w_t`` are zero, so the decoder computes the same function of (z, t) and training starts
        from it. Every other entry is kept as it is."""
        if bandwidth > self.cfg.bandwidth:
            raise NinbValueError(f"bandwidth: {bandwidth} is more than this decoder's {self.cfg.bandwidth}")
        out = dict(state)
        for k, v in state.items():
            if k.endswith(".w_t.weight"):
                w = v.new_zeros(v.shape[0], 2 * self.cfg.bandwidth)
                w[:, : 2 * bandwidth] = v  # bands are interleaved (sin, cos) per frequency, lowest first
                out[k] = w
        return out

    def parameter_count(self) -> Dict[str, int]:
        enc = sum(p.numel() for m in (self.local_encoder, self.global_encoder) for p in m.parameters())
        total = sum(p.numel() for p in self.parameters())
        return {"encoder": enc, "decoder": total - enc, "total": total}
