"""The building blocks of the DiT denoiser: sinusoidal embeddings, attention, adaLN-Zero blocks.

Kept apart from :mod:`ninb.models.dit` (config, presets, the model, save/load) so that each
file has one job; nothing here knows the latent or the keyframes.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["timestep_embedding", "sinusoidal_table", "TimestepEmbedder", "attend", "Attention", "DiTBlock",
           "FinalLayer"]


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """DiT / ADM sinusoidal timestep embedding: ``[cos(t f), sin(t f)]`` of width ``dim``."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


def sinusoidal_table(n: int, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Transformer sinusoidal positional table of shape (n, dim) for positions 0..n-1."""
    return timestep_embedding(torch.arange(n, dtype=torch.float32), dim, max_period)


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class TimestepEmbedder(nn.Module):
    """256-D sinusoid -> Linear -> SiLU -> Linear, to width ``hidden``."""

    def __init__(self, hidden: int, freq_dim: int = 256) -> None:
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        emb = timestep_embedding(t, self.freq_dim).to(self.mlp[0].weight.dtype)
        return self.mlp(emb)


# Above this many query x key pairs per head the fused kernel wins; below it (the DiT's
# 8 latent tokens against a handful of keyframes) its fixed cost is ~3x the plain math.
_MATH_ATTENTION_MAX_PAIRS = 4096


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_valid: Optional[torch.Tensor]) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v over (B, heads, N, d) tensors; ``key_valid`` (B, M) bool masks keys.

    Every row must keep at least one valid key (the DiT's null token guarantees it).
    """
    mask = key_valid[:, None, None, :] if key_valid is not None else None
    if q.is_cuda or q.shape[-2] * k.shape[-2] > _MATH_ATTENTION_MAX_PAIRS:
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    s = (q @ k.transpose(-1, -2)) * (q.shape[-1] ** -0.5)
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    return s.softmax(-1).to(v.dtype) @ v


class Attention(nn.Module):
    """Multi-head attention; self- or cross-."""

    def __init__(self, hidden: int, heads: int, cross: bool) -> None:
        super().__init__()
        self.heads = heads
        self.cross = cross
        if cross:
            self.q = nn.Linear(hidden, hidden)
            self.kv = nn.Linear(hidden, 2 * hidden)
        else:
            self.qkv = nn.Linear(hidden, 3 * hidden)
        self.proj = nn.Linear(hidden, hidden)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        B, N, H = x.shape
        return x.view(B, N, self.heads, H // self.heads).transpose(1, 2)

    def keys_values(self, context: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Cross-attention keys and values of ``context`` (B, M, H), each (B, heads, M, H/heads):
        constant over the sampling steps, so samplers compute them once."""
        k, v = self.kv(context).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def forward(self, x: torch.Tensor, context: Optional[torch.Tensor] = None,
                key_valid: Optional[torch.Tensor] = None,
                kv: Optional[Tuple[torch.Tensor, torch.Tensor]] = None) -> torch.Tensor:
        B, N, H = x.shape
        if self.cross:
            q = self._split(self.q(x))
            if kv is None:
                assert context is not None
                kv = self.keys_values(context)
            k, v = kv
        else:
            q, k, v = (self._split(y) for y in self.qkv(x).chunk(3, dim=-1))
        out = attend(q, k, v, key_valid)
        return self.proj(out.transpose(1, 2).reshape(B, N, H))

    def null_output(self, null_token: torch.Tensor) -> torch.Tensor:
        """The output for a query that may attend only to ``null_token`` (1, 1, H): the softmax
        over one key is 1, so it is proj(v_null) whatever the query."""
        _, v = self.kv(null_token).chunk(2, dim=-1)
        return self.proj(v)


class DiTBlock(nn.Module):
    """adaLN-Zero block: self-attention, cross-attention to keyframes, MLP."""

    def __init__(self, hidden: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(hidden, heads, cross=False)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.cross = Attention(hidden, heads, cross=True)
        self.norm3 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        mlp_hidden = int(hidden * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(hidden, mlp_hidden), nn.GELU(approximate="tanh"),
                                 nn.Linear(mlp_hidden, hidden))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 9 * hidden))

    def forward(self, x: torch.Tensor, c: torch.Tensor, context: Optional[torch.Tensor],
                key_valid: torch.Tensor, kv: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
                null_out: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``c`` (B or 1, H). With ``null_out`` (1, 1, H) the rows past ``key_valid``'s batch are
        condition-dropped: their cross-attention output is ``null_out`` without computing it."""
        (sh_a, sc_a, g_a, sh_c, sc_c, g_c, sh_m, sc_m, g_m) = self.adaLN_modulation(c).chunk(9, dim=-1)
        x = x + g_a.unsqueeze(1) * self.attn(_modulate(self.norm1(x), sh_a, sc_a))
        h = _modulate(self.norm2(x), sh_c, sc_c)
        if null_out is None:
            cross = self.cross(h, context, key_valid, kv=kv)
        else:
            n = key_valid.shape[0]
            cross = torch.cat([self.cross(h[:n], context, key_valid, kv=kv),
                               null_out.to(h.dtype).expand(x.shape[0] - n, x.shape[1], -1)])
        x = x + g_c.unsqueeze(1) * cross
        x = x + g_m.unsqueeze(1) * self.mlp(_modulate(self.norm3(x), sh_m, sc_m))
        return x


class FinalLayer(nn.Module):
    """adaLN (shift, scale) + Linear back to token values."""

    def __init__(self, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(hidden, out_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 2 * hidden))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return self.linear(_modulate(self.norm(x), shift, scale))
