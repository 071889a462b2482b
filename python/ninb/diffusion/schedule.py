"""Stateless, config-serialisable DDPM noise schedules.

The schedule only holds numbers (betas and their cumulative products); it knows
nothing about the denoiser, in the spirit of DiT / improved-diffusion / diffusers
schedulers. All tables are computed in float64 and cast to the dtype of the
tensor they are applied to.

Default: the **linear** schedule (beta 1e-4 -> 0.02 over 1000 steps), which is
what DiT, DPS and MPGD use. The NINB paper does not state its schedule; the
cosine schedule of improved-diffusion (used by CondMDI) is available as
``kind="cosine"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np
import torch

from ninb._config import StrictConfig, option
from ninb.errors import NinbValueError, ShapeError

__all__ = ["NoiseSchedule", "SCHEDULE_KINDS"]

SCHEDULE_KINDS = ("linear", "cosine")


def _linear_betas(num_steps: int, beta_start: float, beta_end: float) -> np.ndarray:
    # improved-diffusion / DiT: rescale the endpoints so that other step counts
    # keep roughly the same total noise as the 1000-step reference schedule.
    scale = 1000.0 / num_steps
    return np.linspace(scale * beta_start, scale * beta_end, num_steps, dtype=np.float64)


def _cosine_betas(num_steps: int, s: float, max_beta: float) -> np.ndarray:
    def alpha_bar(u: float) -> float:
        return math.cos((u + s) / (1.0 + s) * math.pi / 2.0) ** 2

    betas = [
        min(1.0 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
        for i in range(num_steps)
    ]
    return np.asarray(betas, dtype=np.float64)


@dataclass(frozen=True)
class NoiseSchedule(StrictConfig):
    """A discrete DDPM forward process q(z_t | z_0) = N(sqrt(ab_t) z_0, (1 - ab_t) I).

    Args:
        num_steps: number of diffusion steps T (timesteps are 0 .. T-1).
        kind: ``"linear"`` (DiT/DPS/MPGD, default) or ``"cosine"`` (improved-diffusion).
        beta_start: first beta of the linear schedule (for T = 1000).
        beta_end: last beta of the linear schedule (for T = 1000).
        cosine_s: offset ``s`` of the cosine schedule.
        max_beta: clip of the cosine betas.

    Attributes (derived, float64 tensors of shape (T,)):
        betas, alphas, alphas_cumprod, alphas_cumprod_prev,
        sqrt_alphas_cumprod, sqrt_one_minus_alphas_cumprod.
    """

    num_steps: int = option(1000, lo=1, hi=100_000)
    kind: str = option("linear", choices=SCHEDULE_KINDS)
    beta_start: float = option(1e-4, lo=0.0, lo_open=True, hi=1.0)
    beta_end: float = option(0.02, lo=0.0, lo_open=True, hi=1.0)
    cosine_s: float = option(0.008, lo=0.0, hi=1.0)
    max_beta: float = option(0.999, lo=0.0, lo_open=True, hi=1.0)

    betas: torch.Tensor = field(init=False, repr=False, compare=False)
    alphas: torch.Tensor = field(init=False, repr=False, compare=False)
    alphas_cumprod: torch.Tensor = field(init=False, repr=False, compare=False)
    alphas_cumprod_prev: torch.Tensor = field(init=False, repr=False, compare=False)
    sqrt_alphas_cumprod: torch.Tensor = field(init=False, repr=False, compare=False)
    sqrt_one_minus_alphas_cumprod: torch.Tensor = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kind == "linear":
            if not (0.0 < self.beta_start <= self.beta_end < 1.0):
                raise NinbValueError(
                    f"linear schedule needs 0 < beta_start <= beta_end < 1, "
                    f"got {self.beta_start}, {self.beta_end}"
                )
            betas = _linear_betas(self.num_steps, self.beta_start, self.beta_end)
            if betas[-1] >= 1.0:
                raise NinbValueError("linear schedule: rescaled beta_end >= 1; use more steps")
        elif self.kind == "cosine":
            betas = _cosine_betas(self.num_steps, self.cosine_s, self.max_beta)
        else:
            raise NinbValueError(f"kind must be one of {SCHEDULE_KINDS}, got {self.kind!r}")
        alphas = 1.0 - betas
        ab = np.cumprod(alphas)
        ab_prev = np.append(1.0, ab[:-1])
        tables = {
            "betas": betas,
            "alphas": alphas,
            "alphas_cumprod": ab,
            "alphas_cumprod_prev": ab_prev,
            "sqrt_alphas_cumprod": np.sqrt(ab),
            "sqrt_one_minus_alphas_cumprod": np.sqrt(1.0 - ab),
        }
        for name, arr in tables.items():
            object.__setattr__(self, name, torch.from_numpy(np.ascontiguousarray(arr)))

    # ------------------------------------------------------------------ lookup
    def alpha_bar(self, t: int) -> float:
        """ab_t as a Python float; ``t = -1`` gives 1.0 (the clean end of the chain)."""
        if t < 0:
            return 1.0
        if t >= self.num_steps:
            raise NinbValueError(f"timestep {t} out of range [0, {self.num_steps})")
        return float(self.alphas_cumprod[t])

    @staticmethod
    def _extract(table: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """Gather ``table[t]`` and broadcast it to ``like`` (shape (B, 1, ..., 1))."""
        out = table.to(device=like.device)[t.to(device=like.device, dtype=torch.long)]
        out = out.to(dtype=like.dtype)
        return out.reshape(out.shape + (1,) * (like.dim() - out.dim()))

    def q_sample(self, z0: torch.Tensor, t: torch.Tensor, noise: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Sample z_t = sqrt(ab_t) z0 + sqrt(1 - ab_t) noise.

        Args:
            z0: clean latents, shape (B, ...).
            t: integer timesteps, shape (B,) (or a scalar, broadcast to all rows).
            noise: standard normal noise like ``z0``; drawn with ``torch.randn_like`` if None.
        """
        t = torch.as_tensor(t, device=z0.device)
        if t.dim() == 0:
            t = t.expand(z0.shape[0])
        if t.shape != (z0.shape[0],):
            raise ShapeError(f"t must have shape ({z0.shape[0]},), got {tuple(t.shape)}")
        if int(t.min()) < 0 or int(t.max()) >= self.num_steps:
            raise NinbValueError(f"timesteps must lie in [0, {self.num_steps})")
        if noise is None:
            noise = torch.randn_like(z0)
        elif noise.shape != z0.shape:
            raise ShapeError(f"noise shape {tuple(noise.shape)} != z0 shape {tuple(z0.shape)}")
        return (self._extract(self.sqrt_alphas_cumprod, t, z0) * z0
                + self._extract(self.sqrt_one_minus_alphas_cumprod, t, z0) * noise)

    def respace(self, n_steps: int) -> List[int]:
        """Evenly spaced sampling timesteps, descending, for a respaced (DDIM-style) sampler.

        For ``n_steps >= 2`` the list starts at ``T-1`` and ends at ``0`` with
        ``n_steps`` distinct entries (``round(linspace(T-1, 0, n))``); for
        ``n_steps == 1`` it is ``[T-1]`` (a single jump from pure noise to ẑ0).
        ``n_steps == T`` gives every timestep.
        """
        if int(n_steps) != n_steps or not (1 <= n_steps <= self.num_steps):
            raise NinbValueError(f"n_steps must be an integer in [1, {self.num_steps}], got {n_steps!r}")
        n = int(n_steps)
        if n == 1:
            return [self.num_steps - 1]
        ts = np.rint(np.linspace(self.num_steps - 1, 0, n)).astype(np.int64)
        return [int(x) for x in ts]
