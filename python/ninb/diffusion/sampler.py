"""Model-agnostic DDIM / DDPM samplers over an x0-predicting denoiser.

The denoiser is any callable ``denoise(z_t, t) -> z0_hat`` where ``t`` is a
LongTensor of shape (B,); classifier-free guidance is expected to be folded in
already (see :meth:`ninb.models.dit.DiT.denoiser`).

A per-step *hook* ``hook(step_index, t, t_prev, z_t, z0_hat) -> z0_hat`` may
replace the prediction before the update: this is where MPGD / IMG guidance
(Algorithm 1 of the paper) plugs in. The denoiser is always called under
``torch.no_grad()``; the hook runs in the caller's grad mode and receives a
detached ``z0_hat``, so it may use ``torch.enable_grad()`` and autograd through
a decoder freely.

Update rules, for a respaced pair (t, t_prev) with ab = alphas_cumprod,
ab_prev = ab[t_prev] (1 for t_prev = -1):

* ``mode="ddim"``: eps = (z_t - sqrt(ab) z0) / sqrt(1 - ab);
  z_prev = sqrt(ab_prev) z0' + sqrt(1 - ab_prev - sigma^2) eps + sigma n,
  sigma = eta sqrt((1-ab_prev)/(1-ab)) sqrt(1 - ab/ab_prev).
  ``eps_from="guided"`` computes eps from the hooked z0'; ``"unguided"`` from
  the raw denoiser output (MPGD's pixel-space sampler).
* ``mode="ddpm"``: the posterior mean step of Algorithm 1 generalised to
  respaced steps, with a = ab/ab_prev, b = 1 - a:
  z_prev = c1 z0' + c2 z_t + std n, c1 = sqrt(ab_prev) b/(1-ab),
  c2 = sqrt(a)(1-ab_prev)/(1-ab), std = sqrt((1-ab_prev)/(1-ab) b). eta is ignored.

The last step (t_prev = -1) returns z0' itself. With eta = 1 and all T steps,
DDIM equals the DDPM mode exactly (up to rounding).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Callable, Iterator, List, Optional, Sequence, Tuple, Union

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from ninb.diffusion.schedule import NoiseSchedule
from ninb.errors import NinbValueError, ShapeError

__all__ = [
    "Denoiser",
    "Hook",
    "SampleState",
    "DDIMSampler",
    "ddim_differentiable",
    "training_targets",
]

Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
Hook = Callable[[int, int, int, torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class SampleState:
    """What :meth:`DDIMSampler.sample_loop_progressive` yields after each step.

    Attributes:
        step_index: 0-based index into the respaced timestep list.
        t: the timestep the denoiser was evaluated at.
        t_prev: the next timestep (-1 on the last step).
        z_t: the latent the step started from.
        z0_hat: the prediction actually used for the update (after the hook).
        z0_raw: the denoiser's own prediction (before the hook).
        z_prev: the latent after the step (equals ``z0_hat`` on the last step).
    """

    step_index: int
    t: int
    t_prev: int
    z_t: torch.Tensor
    z0_hat: torch.Tensor
    z0_raw: torch.Tensor
    z_prev: torch.Tensor


def _randn(shape: Sequence[int], generator: Optional[torch.Generator], device: torch.device,
           dtype: torch.dtype) -> torch.Tensor:
    """Standard normal noise drawn on the generator's device, then moved to ``device``."""
    gen_device = generator.device if generator is not None else device
    return torch.randn(tuple(shape), generator=generator, device=gen_device, dtype=dtype).to(device)


def _timesteps(schedule: NoiseSchedule, steps: Union[int, Sequence[int]]) -> List[int]:
    if isinstance(steps, numbers.Integral) and not isinstance(steps, bool):
        return schedule.respace(int(steps))
    ts = [int(x) for x in steps]
    if not ts:
        raise NinbValueError("timestep list is empty")
    if any(b >= a for a, b in zip(ts, ts[1:])):
        raise NinbValueError("timesteps must be strictly decreasing")
    if ts[0] >= schedule.num_steps or ts[-1] < 0:
        raise NinbValueError(f"timesteps must lie in [0, {schedule.num_steps})")
    return ts


class DDIMSampler:
    """DDIM (any eta) or respaced-DDPM sampler over an x0-predicting denoiser.

    Args:
        schedule: the training noise schedule.
        steps: number of sampling steps (respaced with :meth:`NoiseSchedule.respace`)
            or an explicit strictly decreasing list of timesteps.
        eta: DDIM stochasticity (0 = deterministic, 1 = DDPM-like). Ignored by ``mode="ddpm"``.
        mode: ``"ddim"`` or ``"ddpm"`` (posterior-mean step of the paper's Algorithm 1).
        eps_from: ``"guided"`` (default) or ``"unguided"``: which z0 the DDIM
            noise estimate is derived from when a hook changes it.
    """

    def __init__(self, schedule: NoiseSchedule, steps: Union[int, Sequence[int]] = 50,
                 eta: float = 0.0, mode: str = "ddim", eps_from: str = "guided") -> None:
        if mode not in ("ddim", "ddpm"):
            raise NinbValueError(f"mode must be 'ddim' or 'ddpm', got {mode!r}")
        if eps_from not in ("guided", "unguided"):
            raise NinbValueError(f"eps_from must be 'guided' or 'unguided', got {eps_from!r}")
        if not (eta >= 0.0 and math.isfinite(eta)):
            raise NinbValueError(f"eta must be a finite number >= 0, got {eta!r}")
        self.schedule = schedule
        self.eta = float(eta)
        self.mode = mode
        self.eps_from = eps_from
        self.timesteps: List[int] = _timesteps(schedule, steps)
        # Per-step coefficients, computed in float64 Python floats.
        self._coef: List[Tuple[float, ...]] = []
        for i, t in enumerate(self.timesteps):
            t_prev = self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1
            ab, ab_prev = schedule.alpha_bar(t), schedule.alpha_bar(t_prev)
            if mode == "ddim":
                sigma = self.eta * math.sqrt((1 - ab_prev) / (1 - ab)) * math.sqrt(max(1 - ab / ab_prev, 0.0))
                c_eps = math.sqrt(max(1 - ab_prev - sigma ** 2, 0.0))
                self._coef.append((math.sqrt(ab), math.sqrt(1 - ab), math.sqrt(ab_prev), c_eps, sigma))
            else:
                a = ab / ab_prev
                b = 1 - a
                c1 = math.sqrt(ab_prev) * b / (1 - ab)
                c2 = math.sqrt(a) * (1 - ab_prev) / (1 - ab)
                std = math.sqrt(max((1 - ab_prev) / (1 - ab) * b, 0.0))
                self._coef.append((c1, c2, std))

    def __len__(self) -> int:
        return len(self.timesteps)

    def t_prev(self, step_index: int) -> int:
        """The timestep after ``step_index`` (-1 for the last one)."""
        return self.timesteps[step_index + 1] if step_index + 1 < len(self.timesteps) else -1

    def noise_std(self, step_index: int) -> float:
        """The std of the fresh noise added at ``step_index`` (0 on the last step)."""
        if step_index == len(self.timesteps) - 1:
            return 0.0
        return self._coef[step_index][-1]

    def update(self, step_index: int, z_t: torch.Tensor, z0_hat: torch.Tensor,
               z0_raw: Optional[torch.Tensor] = None, noise: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Apply the update rule for one step given the (possibly guided) prediction.

        Args:
            step_index: index into :attr:`timesteps`.
            z_t: current latent.
            z0_hat: the prediction to step towards (z0').
            z0_raw: the unguided prediction (used only by ``eps_from="unguided"``).
            noise: standard normal noise like ``z_t``; required when :meth:`noise_std` > 0.
        """
        if step_index == len(self.timesteps) - 1:
            return z0_hat
        std = self.noise_std(step_index)
        if std > 0 and noise is None:
            raise NinbValueError("this step is stochastic: pass noise")
        if self.mode == "ddim":
            sab, s1mab, sab_prev, c_eps, sigma = self._coef[step_index]
            z0_eps = z0_hat if (self.eps_from == "guided" or z0_raw is None) else z0_raw
            eps = (z_t - sab * z0_eps) / s1mab
            out = sab_prev * z0_hat + c_eps * eps
        else:
            c1, c2, _ = self._coef[step_index]
            out = c1 * z0_hat + c2 * z_t
        if std > 0:
            out = out + std * noise
        return out

    def sample_loop_progressive(
        self,
        denoise: Denoiser,
        shape: Sequence[int],
        *,
        generator: Optional[torch.Generator] = None,
        device: Union[str, torch.device, None] = None,
        dtype: torch.dtype = torch.float32,
        z_T: Optional[torch.Tensor] = None,
        hook: Optional[Hook] = None,
        progress: bool = False,
    ) -> Iterator[SampleState]:
        """Run the sampler, yielding a :class:`SampleState` after every step.

        Args:
            denoise: ``denoise(z_t, t) -> z0_hat`` with ``t`` a LongTensor (B,).
            shape: latent shape (B, D, ...).
            generator: RNG for the initial noise and the per-step noise
                (same seed -> identical trajectory). Its device may differ from ``device``.
            device: where the latents live (defaults to ``z_T``'s device, else CPU).
            dtype: latent dtype when ``z_T`` is not given.
            z_T: initial noise; drawn from ``generator`` if None.
            hook: optional ``hook(step_index, t, t_prev, z_t, z0_hat) -> z0_hat``.
            progress: show a tqdm progress bar.
        """
        shape = tuple(int(s) for s in shape)
        if z_T is not None:
            if tuple(z_T.shape) != shape:
                raise ShapeError(f"z_T has shape {tuple(z_T.shape)}, expected {shape}")
            device = torch.device(device) if device is not None else z_T.device
            z = z_T.to(device)
        else:
            device = torch.device(device) if device is not None else torch.device("cpu")
            z = _randn(shape, generator, device, dtype)
        indices: Iterator[int] = iter(range(len(self.timesteps)))
        if progress:
            from tqdm.auto import tqdm

            indices = iter(tqdm(range(len(self.timesteps)), desc=f"{self.mode} sampling"))
        for i in indices:
            t = self.timesteps[i]
            t_prev = self.t_prev(i)
            t_vec = torch.full((shape[0],), t, device=device, dtype=torch.long)
            with torch.no_grad():
                z0_raw = denoise(z, t_vec)
            if z0_raw.shape != z.shape:
                raise ShapeError(f"denoiser returned shape {tuple(z0_raw.shape)}, expected {tuple(z.shape)}")
            z0_raw = z0_raw.detach()
            z0 = z0_raw
            if hook is not None:
                z0 = hook(i, t, t_prev, z, z0_raw)
                if z0.shape != z.shape:
                    raise ShapeError(f"hook returned shape {tuple(z0.shape)}, expected {tuple(z.shape)}")
                z0 = z0.detach()
            noise = _randn(shape, generator, device, z.dtype) if self.noise_std(i) > 0 else None
            z_prev = self.update(i, z, z0, z0_raw, noise)
            yield SampleState(i, t, t_prev, z, z0, z0_raw, z_prev)
            z = z_prev

    def sample(
        self,
        denoise: Denoiser,
        shape: Sequence[int],
        *,
        generator: Optional[torch.Generator] = None,
        device: Union[str, torch.device, None] = None,
        dtype: torch.dtype = torch.float32,
        z_T: Optional[torch.Tensor] = None,
        hook: Optional[Hook] = None,
        progress: bool = False,
    ) -> torch.Tensor:
        """Run the whole chain and return the final latent (see :meth:`sample_loop_progressive`)."""
        final: Optional[torch.Tensor] = None
        for state in self.sample_loop_progressive(denoise, shape, generator=generator, device=device,
                                                  dtype=dtype, z_T=z_T, hook=hook, progress=progress):
            final = state.z_prev
        assert final is not None
        return final


def ddim_differentiable(
    denoise: Denoiser,
    z_T: torch.Tensor,
    steps: Union[int, Sequence[int]],
    schedule: Optional[NoiseSchedule] = None,
    *,
    use_checkpoint: bool = False,
) -> torch.Tensor:
    """Deterministic (eta = 0) DDIM from ``z_T`` that keeps the autograd graph.

    Used for diffusion noise optimisation (DNO): gradients of a loss on the
    returned ẑ0 flow back to ``z_T`` (and to the denoiser's parameters).

    Args:
        denoise: ``denoise(z_t, t) -> z0_hat``.
        z_T: initial noise, typically a leaf with ``requires_grad=True``.
        steps: number of respaced steps, or an explicit decreasing timestep list.
        schedule: the noise schedule (default: ``NoiseSchedule()``).
        use_checkpoint: recompute each step in the backward pass
            (``torch.utils.checkpoint``) instead of storing activations.
    """
    schedule = schedule if schedule is not None else NoiseSchedule()
    sampler = DDIMSampler(schedule, steps, eta=0.0, mode="ddim")
    z = z_T
    B = z_T.shape[0]
    for i, t in enumerate(sampler.timesteps):
        t_vec = torch.full((B,), t, device=z_T.device, dtype=torch.long)

        def step(z_in: torch.Tensor, i: int = i, t_vec: torch.Tensor = t_vec) -> torch.Tensor:
            return sampler.update(i, z_in, denoise(z_in, t_vec))

        if use_checkpoint and torch.is_grad_enabled():
            z = _checkpoint(step, z, use_reentrant=False)
        else:
            z = step(z)
    return z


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
    noise = _randn(z0.shape, generator, z0.device, z0.dtype)
    return t, noise, schedule.q_sample(z0, t, noise)
