"""The DDIM sampler (any eta) over an x0-predicting denoiser.

The denoiser is any callable ``denoise(z_t, t) -> z0_hat`` where ``t`` is a
LongTensor of shape (B,); classifier-free guidance is expected to be folded in
already (see :meth:`ninb.models.dit.DiT.denoiser`).

One step (:meth:`DDIMSampler.step`) returns ``(z_prev, z0_hat)``, with a hook on each
(:class:`SamplerHooks`, as diffusers' and DiT's samplers expose both): ``z0`` may replace
the prediction before the update (MPGD / IMG guidance, Algorithm 1 of the paper) and
``z_prev`` may move the next latent after it (DPS). Guidance methods are hooks, not
copies of the loop. The denoiser runs under ``torch.no_grad()`` unless the hooks ask for
its graph (``denoiser_grad``: DPS differentiates through it); hooks run in the caller's
grad mode, may use ``torch.enable_grad()`` and autograd through a decoder freely, and
whatever they return is detached.

Randomness: ``generator`` is one ``torch.Generator`` or a list with one per batch row.
With a list, row k's initial noise and its noise at every step come from generator k
only, so a sample does not depend on how many are drawn beside it.

Update rules, for a respaced pair (t, t_prev) with ab = alphas_cumprod,
ab_prev = ab[t_prev] (1 for t_prev = -1):

eps = (z_t - sqrt(ab) z0') / sqrt(1 - ab);
z_prev = sqrt(ab_prev) z0' + sqrt(1 - ab_prev - sigma^2) eps + sigma n,
sigma = eta sqrt((1-ab_prev)/(1-ab)) sqrt(1 - ab/ab_prev), where z0' is the (hooked)
prediction. The last step (t_prev = -1) returns z0' itself. With eta = 1 and all T steps
this is the DDPM posterior step of the paper's Algorithm 1.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Callable, Iterator, List, Optional, Sequence, Tuple, Union

import torch
from torch.utils.checkpoint import checkpoint as _checkpoint

from ninb import cancellation
from ninb.diffusion.noise import Generators, randn_rows
from ninb.diffusion.schedule import NoiseSchedule
from ninb.errors import NinbValueError, ShapeError

__all__ = [
    "Denoiser",
    "Generators",
    "SamplerHooks",
    "StepContext",
    "SampleState",
    "DDIMSampler",
    "ddim_differentiable",
]

Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class StepContext:
    """Where a hook is called: the step, its timesteps and the sampler (for its schedule)."""

    step_index: int
    t: int
    t_prev: int
    sampler: "DDIMSampler"

    @property
    def last(self) -> bool:
        """True on the final step (whose ẑ0 is the output)."""
        return self.t_prev < 0


class SamplerHooks:
    """The two hooks of a sampling step; the base class changes nothing.

    Attributes:
        denoiser_grad: run the denoiser with autograd on, from a ``z_t`` leaf that
            requires grad, and pass its graph-carrying output to :meth:`z_prev`.
    """

    denoiser_grad: bool = False

    def z0(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """The prediction to step towards (default: the denoiser's, ``z0``)."""
        return z0

    def z_prev(self, ctx: StepContext, z_t: torch.Tensor, z0: torch.Tensor, z_prev: torch.Tensor) -> torch.Tensor:
        """The next latent (default: the update's, ``z_prev``). With ``denoiser_grad``,
        ``z_t`` is the leaf the denoiser ran from and ``z0`` its raw output with the graph."""
        return z_prev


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
    """DDIM sampler (any eta) over an x0-predicting denoiser.

    Args:
        schedule: the training noise schedule.
        steps: number of sampling steps (respaced with :meth:`NoiseSchedule.respace`)
            or an explicit strictly decreasing list of timesteps.
        eta: DDIM stochasticity (0 = deterministic, 1 = DDPM-like).
    """

    def __init__(self, schedule: NoiseSchedule, steps: Union[int, Sequence[int]] = 50,
                 eta: float = 0.0) -> None:
        if not (eta >= 0.0 and math.isfinite(eta)):
            raise NinbValueError(f"eta must be a finite number >= 0, got {eta!r}")
        self.schedule = schedule
        self.eta = float(eta)
        self.timesteps: List[int] = _timesteps(schedule, steps)
        # Per-step coefficients, computed in float64 Python floats.
        self._coef: List[Tuple[float, ...]] = []
        for i, t in enumerate(self.timesteps):
            t_prev = self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1
            ab, ab_prev = schedule.alpha_bar(t), schedule.alpha_bar(t_prev)
            sigma = self.eta * math.sqrt((1 - ab_prev) / (1 - ab)) * math.sqrt(max(1 - ab / ab_prev, 0.0))
            c_eps = math.sqrt(max(1 - ab_prev - sigma ** 2, 0.0))
            self._coef.append((math.sqrt(ab), math.sqrt(1 - ab), math.sqrt(ab_prev), c_eps, sigma))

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
               noise: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Apply the update rule for one step given the (possibly guided) prediction.

        Args:
            step_index: index into :attr:`timesteps`.
            z_t: current latent.
            z0_hat: the prediction to step towards (z0').
            noise: standard normal noise like ``z_t``; required when :meth:`noise_std` > 0.
        """
        if step_index == len(self.timesteps) - 1:
            return z0_hat
        std = self.noise_std(step_index)
        if std > 0 and noise is None:
            raise NinbValueError("this step is stochastic: pass noise")
        sab, s1mab, sab_prev, c_eps, _ = self._coef[step_index]
        eps = (z_t - sab * z0_hat) / s1mab
        out = sab_prev * z0_hat + c_eps * eps
        if std > 0:
            out = out + std * noise
        return out

    def step(self, step_index: int, z_t: torch.Tensor, denoise: Denoiser, *, generator: Generators = None,
             hooks: Optional[SamplerHooks] = None, differentiable: bool = False) -> Tuple[torch.Tensor, torch.Tensor]:
        """One step from ``z_t`` -> ``(z_prev, z0_hat)`` (see the module docstring).

        Args:
            step_index: index into :attr:`timesteps`.
            z_t: the current latent (B, ...).
            denoise: ``denoise(z_t, t) -> z0_hat`` with ``t`` a LongTensor (B,).
            generator: the step's noise source (one generator or one per row).
            hooks: the :class:`SamplerHooks` of a guidance method.
            differentiable: keep the whole step in the caller's autograd graph (no
                ``no_grad``, nothing detached): what noise optimisation (DNO) backpropagates.
        """
        st = self._step(step_index, z_t, denoise, generator, hooks, differentiable)
        return st.z_prev, st.z0_hat

    def _step(self, i: int, z: torch.Tensor, denoise: Denoiser, generator: Generators,
              hooks: Optional[SamplerHooks], differentiable: bool) -> SampleState:
        t, t_prev = self.timesteps[i], self.t_prev(i)
        ctx = StepContext(i, t, t_prev, self)
        t_vec = torch.full((z.shape[0],), t, device=z.device, dtype=torch.long)
        grad = hooks is not None and hooks.denoiser_grad and not differentiable
        z_in = z.detach().requires_grad_(True) if grad else z
        if differentiable:
            z0_out = denoise(z_in, t_vec)
        else:
            with torch.enable_grad() if grad else torch.no_grad():
                z0_out = denoise(z_in, t_vec)
        if z0_out.shape != z.shape:
            raise ShapeError(f"denoiser returned shape {tuple(z0_out.shape)}, expected {tuple(z.shape)}")
        z0_raw = z0_out if differentiable else z0_out.detach()
        z0 = z0_raw
        if hooks is not None:
            z0 = hooks.z0(ctx, z, z0_raw)
            if z0.shape != z.shape:
                raise ShapeError(f"hook returned shape {tuple(z0.shape)}, expected {tuple(z.shape)}")
            if not differentiable:
                z0 = z0.detach()
        noise = randn_rows(z.shape, generator, z.device, z.dtype) if self.noise_std(i) > 0 else None
        z_prev = self.update(i, z if differentiable else z.detach(), z0, noise)
        if hooks is not None:
            z_prev = hooks.z_prev(ctx, z_in, z0_out, z_prev)
            if z_prev.shape != z.shape:
                raise ShapeError(f"hook returned shape {tuple(z_prev.shape)}, expected {tuple(z.shape)}")
            if not differentiable:
                z_prev = z_prev.detach()
        return SampleState(i, t, t_prev, z, z0, z0_raw, z_prev)

    def sample_loop_progressive(
        self,
        denoise: Denoiser,
        shape: Sequence[int],
        *,
        generator: Generators = None,
        device: Union[str, torch.device, None] = None,
        dtype: torch.dtype = torch.float32,
        z_T: Optional[torch.Tensor] = None,
        hooks: Optional[SamplerHooks] = None,
        progress: bool = False,
    ) -> Iterator[SampleState]:
        """Run the sampler, yielding a :class:`SampleState` after every step.

        Args:
            denoise: ``denoise(z_t, t) -> z0_hat`` with ``t`` a LongTensor (B,).
            shape: latent shape (B, D, ...).
            generator: RNG for the initial noise and the per-step noise, one generator or
                one per row (same seeds -> identical trajectory). Its device may differ
                from ``device``.
            device: where the latents live (defaults to ``z_T``'s device, else CPU).
            dtype: latent dtype when ``z_T`` is not given.
            z_T: initial noise; drawn from ``generator`` if None.
            hooks: optional :class:`SamplerHooks` (guidance).
            progress: show a tqdm progress bar.
        """
        shape = tuple(int(s) for s in shape)
        if z_T is not None:
            if tuple(z_T.shape) != shape:
                raise ShapeError(f"z_T has shape {tuple(z_T.shape)}, expected {shape}")
            device = torch.device(device) if device is not None else z_T.device
            z = z_T.to(device)
        else:
            z = randn_rows(shape, generator, device, dtype)
        indices: Iterator[int] = iter(range(len(self.timesteps)))
        if progress:
            from tqdm.auto import tqdm

            indices = iter(tqdm(range(len(self.timesteps)), desc="ddim sampling"))
        for i in indices:
            cancellation.check()
            state = self._step(i, z, denoise, generator, hooks, differentiable=False)
            yield state
            z = state.z_prev

    def sample(
        self,
        denoise: Denoiser,
        shape: Sequence[int],
        *,
        generator: Generators = None,
        device: Union[str, torch.device, None] = None,
        dtype: torch.dtype = torch.float32,
        z_T: Optional[torch.Tensor] = None,
        hooks: Optional[SamplerHooks] = None,
        progress: bool = False,
    ) -> torch.Tensor:
        """Run the whole chain and return the final latent (see :meth:`sample_loop_progressive`)."""
        final: Optional[torch.Tensor] = None
        for state in self.sample_loop_progressive(denoise, shape, generator=generator, device=device,
                                                  dtype=dtype, z_T=z_T, hooks=hooks, progress=progress):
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
    sampler = DDIMSampler(schedule, steps, eta=0.0)
    z = z_T
    for i in range(len(sampler)):

        def one(z_in: torch.Tensor, i: int = i) -> torch.Tensor:
            return sampler.step(i, z_in, denoise, differentiable=True)[0]

        cancellation.check()

        if use_checkpoint and torch.is_grad_enabled():
            z = _checkpoint(one, z, use_reentrant=False)
        else:
            z = one(z)
    return z
