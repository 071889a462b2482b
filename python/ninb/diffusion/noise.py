"""Noise for samplers and training: one generator, or one per batch row.

With a list of generators, row k comes from generator k alone, so a sample drawn among n
others equals the same sample drawn alone (what per-sample seeds rely on).
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import torch

from ninb.diffusion.schedule import NoiseSchedule
from ninb.errors import NinbValueError

__all__ = ["Generators", "randn_rows", "training_targets"]

Generators = Union[torch.Generator, Sequence[torch.Generator], None]


def randn_rows(shape: Sequence[int], generator: Generators, device: Union[str, torch.device, None] = None,
               dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Standard normal noise of ``shape`` (B, ...), drawn on the generator's device and moved
    to ``device``; with a list of B generators, row k comes from generator k alone."""
    shape = tuple(int(s) for s in shape)
    device = torch.device(device) if device is not None else torch.device("cpu")
    if generator is None or isinstance(generator, torch.Generator):
        gen_device = generator.device if generator is not None else device
        return torch.randn(shape, generator=generator, device=gen_device, dtype=dtype).to(device)
    gens = list(generator)
    if not shape or len(gens) != shape[0] or not all(isinstance(g, torch.Generator) for g in gens):
        raise NinbValueError(
            f"generator: expected a torch.Generator or a list of {shape[0] if shape else '?'} (one per row), "
            f"got {len(gens)} items"
        )
    rows = [torch.randn(shape[1:], generator=g, device=g.device, dtype=dtype).to(device) for g in gens]
    return torch.stack(rows) if rows else torch.empty(shape, dtype=dtype, device=device)


def training_targets(
    schedule: NoiseSchedule,
    z0: torch.Tensor,
    generator: Optional[torch.Generator] = None,
) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draw a training triple with uniform timesteps.

    Returns:
        ``(t, noise, z_t)``: LongTensor (B,) uniform in [0, T), standard normal
        noise like ``z0``, and ``z_t = q_sample(z0, t, noise)``. The x0-prediction
        loss is then ``mse(denoiser(z_t, t, ...), z0)``.
    """
    gen_device = generator.device if generator is not None else z0.device
    t = torch.randint(0, schedule.num_steps, (z0.shape[0],), generator=generator, device=gen_device)
    t = t.to(z0.device)
    noise = randn_rows(z0.shape, generator, z0.device, z0.dtype)
    return t, noise, schedule.q_sample(z0, t, noise)
