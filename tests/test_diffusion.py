"""Tests of the noise schedule and the DDIM sampler (tiny, CPU-only)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from ninb.diffusion import DDIMSampler, NoiseSchedule, SamplerHooks, ddim_differentiable, randn_rows, training_targets
from ninb.errors import NinbValueError, ShapeError

MU = torch.tensor([1.0, -0.5, 0.25], dtype=torch.float64)
SIG = 0.5


def gaussian_posterior_mean(schedule: NoiseSchedule):
    """Exact E[z0 | z_t] for z0 ~ N(MU, SIG^2 I): the ideal x0-denoiser."""

    def denoise(z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        ab = schedule.alphas_cumprod.to(z_t.dtype)[t].unsqueeze(-1)
        mu = MU.to(z_t.dtype)
        k = ab.sqrt() * SIG ** 2 / (ab * SIG ** 2 + 1 - ab)
        return mu + k * (z_t - ab.sqrt() * mu)

    return denoise


def nonlinear_denoiser(z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return torch.tanh(z_t) * (1 + t.to(z_t.dtype).unsqueeze(-1) / 1000) + 0.1


# ---------------------------------------------------------------- schedule
@pytest.mark.parametrize("kind", ["linear", "cosine"])
def test_schedule_values(kind: str) -> None:
    s = NoiseSchedule(kind=kind)
    ab = s.alphas_cumprod
    assert s.betas.dtype == torch.float64 and ab.shape == (1000,)
    assert bool((ab[1:] < ab[:-1]).all()) and 0 < float(ab[-1]) < float(ab[0]) < 1
    torch.testing.assert_close(ab, torch.cumprod(1 - s.betas, 0))
    torch.testing.assert_close(s.alphas_cumprod_prev[1:], ab[:-1])
    assert float(ab[-1]) < 1e-3  # z_T is essentially pure noise
    if kind == "linear":
        assert float(s.betas[0]) == pytest.approx(1e-4) and float(s.betas[-1]) == pytest.approx(0.02)
    assert s.alpha_bar(-1) == 1.0 and s.alpha_bar(0) == pytest.approx(float(ab[0]))


def test_schedule_default_and_roundtrip() -> None:
    s = NoiseSchedule()
    assert s.kind == "linear" and s.num_steps == 1000
    for sched in (s, NoiseSchedule(kind="cosine", num_steps=500)):
        d = json.loads(json.dumps(sched.to_dict()))
        s2 = NoiseSchedule.from_dict(d)
        assert s2 == sched
        torch.testing.assert_close(s2.alphas_cumprod, sched.alphas_cumprod)
    with pytest.raises(NinbValueError):
        NoiseSchedule(kind="sigmoid")
    with pytest.raises(NinbValueError):
        NoiseSchedule.from_dict({"num_steps": 10, "what": 1})


def test_q_sample_statistics() -> None:
    s = NoiseSchedule()
    g = torch.Generator().manual_seed(0)
    n = 20000
    z0 = torch.full((n, 2), 2.0)
    for tt in (0, 300, 999):
        t = torch.full((n,), tt)
        zt = s.q_sample(z0, t, torch.randn(n, 2, generator=g))
        ab = s.alpha_bar(tt)
        assert zt.mean().item() == pytest.approx(2 * math.sqrt(ab), abs=0.03)
        assert zt.std().item() == pytest.approx(math.sqrt(1 - ab), abs=0.03)
    zt = s.q_sample(z0[:4], torch.tensor(10), torch.zeros(4, 2))  # scalar t, zero noise
    torch.testing.assert_close(zt, z0[:4] * math.sqrt(s.alpha_bar(10)))
    with pytest.raises(ShapeError):
        s.q_sample(z0[:4], torch.zeros(3, dtype=torch.long))
    with pytest.raises(NinbValueError):
        s.q_sample(z0[:4], torch.full((4,), 1000))


@pytest.mark.parametrize("n", [1, 2, 20, 50, 100, 999, 1000])
def test_respace(n: int) -> None:
    ts = NoiseSchedule().respace(n)
    assert len(ts) == n and ts[0] == 999
    assert all(b < a for a, b in zip(ts, ts[1:]))
    if n > 1:
        assert ts[-1] == 0
        gaps = [a - b for a, b in zip(ts, ts[1:])]
        assert max(gaps) - min(gaps) <= 1  # uniform up to rounding
    if n == 1000:
        assert ts == list(range(999, -1, -1))
    for bad in (0, 1001):
        with pytest.raises(NinbValueError):
            NoiseSchedule().respace(bad)


def test_training_targets() -> None:
    s = NoiseSchedule()
    z0 = torch.randn(64, 5)
    t, noise, zt = training_targets(s, z0, torch.Generator().manual_seed(1))
    assert t.dtype == torch.long and t.shape == (64,) and 0 <= int(t.min()) and int(t.max()) < 1000
    assert noise.shape == z0.shape
    torch.testing.assert_close(zt, s.q_sample(z0, t, noise))
    t2, noise2, _ = training_targets(s, z0, torch.Generator().manual_seed(1))
    assert torch.equal(t, t2) and torch.equal(noise, noise2)


# ---------------------------------------------------------------- samplers
@pytest.mark.parametrize("eta,steps", [(0.0, 200), (0.5, 250), (1.0, 500)])
def test_gaussian_data_model(eta: float, steps: int) -> None:
    # With the exact posterior-mean denoiser the samplers must recover N(MU, SIG^2).
    # (Few-step samplers under-disperse by a few percent, hence >= 200 steps here.)
    s = NoiseSchedule()
    sampler = DDIMSampler(s, steps, eta=eta)
    g = torch.Generator().manual_seed(1)
    z = sampler.sample(gaussian_posterior_mean(s), (3000, 3), generator=g, dtype=torch.float64)
    torch.testing.assert_close(z.mean(0), MU, atol=0.035, rtol=0)
    torch.testing.assert_close(z.std(0), torch.full((3,), SIG, dtype=torch.float64), atol=0.035, rtol=0)


class Z0Hook(SamplerHooks):
    """A ẑ0 hook from a function ``fn(i, t, t_prev, z_t, z0) -> z0``."""

    def __init__(self, fn):
        self.fn = fn

    def z0(self, ctx, z_t, z0):
        return self.fn(ctx.step_index, ctx.t, ctx.t_prev, z_t, z0)


def _trajectory(sampler: DDIMSampler, seed: int, hook=None):
    g = torch.Generator().manual_seed(seed)
    return list(sampler.sample_loop_progressive(nonlinear_denoiser, (3, 4), generator=g,
                                                dtype=torch.float64, hooks=Z0Hook(hook) if hook else None))


def test_ddim_eta1_full_matches_algorithm1_coefficients() -> None:
    # with eta = 1 over all T steps, a DDIM step is the DDPM posterior step of the paper's Algorithm 1
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 1000, eta=1.0)
    for i in (10, 500, 998):
        t = sampler.timesteps[i]
        ab, ab_prev, alpha, beta = (s.alpha_bar(t), s.alpha_bar(t - 1), float(s.alphas[t]), float(s.betas[t]))
        z_t, z0 = torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64)
        n = torch.randn(2, 3, dtype=torch.float64)
        expect = (math.sqrt(alpha) * (1 - ab_prev) / (1 - ab) * z_t + math.sqrt(ab_prev) * beta / (1 - ab) * z0
                  + math.sqrt((1 - ab_prev) / (1 - ab) * beta) * n)
        torch.testing.assert_close(sampler.update(i, z_t, z0, noise=n), expect, rtol=1e-9, atol=1e-9)
    assert sampler.t_prev(999) == -1


def test_seed_determinism() -> None:
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 20, eta=0.5)
    a = sampler.sample(nonlinear_denoiser, (4, 6), generator=torch.Generator().manual_seed(3))
    b = sampler.sample(nonlinear_denoiser, (4, 6), generator=torch.Generator().manual_seed(3))
    c = sampler.sample(nonlinear_denoiser, (4, 6), generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.allclose(a, c)
    # eta = 0 is deterministic given z_T
    z_T = torch.randn(4, 6)
    d0 = DDIMSampler(s, 20)
    assert torch.equal(d0.sample(nonlinear_denoiser, (4, 6), z_T=z_T, generator=torch.Generator().manual_seed(1)),
                       d0.sample(nonlinear_denoiser, (4, 6), z_T=z_T, generator=torch.Generator().manual_seed(2)))


def test_hook_called_each_step_and_used() -> None:
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 20, eta=0.5)
    calls = []
    target = torch.full((2, 3), 0.7)

    def hook(i, t, t_prev, z_t, z0):
        calls.append((i, t, t_prev))
        assert not z0.requires_grad
        with torch.enable_grad():  # guidance may use autograd inside the hook
            z = z0.clone().requires_grad_(True)
            (g,) = torch.autograd.grad((z - target).pow(2).sum(), z)
        return (z - 0.5 * g).detach()  # a full step: z0' == target

    states = list(sampler.sample_loop_progressive(nonlinear_denoiser, (2, 3), hooks=Z0Hook(hook),
                                                  generator=torch.Generator().manual_seed(0)))
    ts = sampler.timesteps
    assert calls == [(i, ts[i], ts[i + 1] if i + 1 < len(ts) else -1) for i in range(20)]
    for st in states:
        torch.testing.assert_close(st.z0_hat, target)
        assert not torch.allclose(st.z0_raw, target)
    torch.testing.assert_close(states[-1].z_prev, target)  # the last step returns z0'


def test_a_hooked_step_derives_its_noise_from_the_hooked_prediction() -> None:
    s = NoiseSchedule()
    z_T = torch.randn(2, 3)
    sampler = DDIMSampler(s, 10)

    def hook(i, t, t_prev, z_t, z0):
        return z0 + 0.3

    st = next(sampler.sample_loop_progressive(nonlinear_denoiser, (2, 3), hooks=Z0Hook(hook), z_T=z_T))
    torch.testing.assert_close(st.z0_hat, st.z0_raw + 0.3)
    ab, ab_prev = s.alpha_bar(st.t), s.alpha_bar(st.t_prev)
    eps = (z_T - math.sqrt(ab) * st.z0_hat) / math.sqrt(1 - ab)
    torch.testing.assert_close(st.z_prev, math.sqrt(ab_prev) * st.z0_hat + math.sqrt(1 - ab_prev) * eps)


def test_step_returns_next_latent_and_prediction() -> None:
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 8, eta=0.7)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    states = list(sampler.sample_loop_progressive(nonlinear_denoiser, (2, 3), generator=g1))
    z = randn_rows((2, 3), g2)
    for i, st in enumerate(states):
        z_prev, z0 = sampler.step(i, z, nonlinear_denoiser, generator=g2)
        torch.testing.assert_close(z0, st.z0_hat)
        torch.testing.assert_close(z_prev, st.z_prev)
        z = z_prev


def test_z_prev_hook_sees_the_update_and_replaces_it() -> None:
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 10, eta=0.5)
    seen = []

    class Shift(SamplerHooks):
        def z_prev(self, ctx, z_t, z0, z_prev):
            seen.append((ctx.step_index, ctx.last, z_prev.clone()))
            return z_prev + 1.0

    states = list(sampler.sample_loop_progressive(nonlinear_denoiser, (2, 3), hooks=Shift(),
                                                  generator=torch.Generator().manual_seed(0)))
    assert [i for i, _, _ in seen] == list(range(10)) and [last for _, last, _ in seen] == [False] * 9 + [True]
    for (i, _, before), st in zip(seen, states):
        torch.testing.assert_close(st.z_prev, before + 1.0)
    for a, b in zip(states, states[1:]):
        assert torch.equal(b.z_t, a.z_prev)  # the hooked latent is where the next step starts


def test_denoiser_grad_hooks_get_the_denoiser_graph() -> None:
    """What DPS needs: the gradient of a loss on ẑ0(z_t) with respect to z_t."""
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 4)
    grads = []

    class Grad(SamplerHooks):
        denoiser_grad = True

        def z_prev(self, ctx, z_t, z0, z_prev):
            assert z_t.requires_grad and z0.requires_grad
            with torch.enable_grad():
                (g,) = torch.autograd.grad(z0.pow(2).sum(), z_t)
            grads.append(g)
            return z_prev - 0.1 * g

    with torch.no_grad():  # the sampler turns autograd on for the denoiser itself
        out = sampler.sample(nonlinear_denoiser, (2, 3), hooks=Grad(), generator=torch.Generator().manual_seed(0))
    assert len(grads) == 4 and all(g.abs().sum() > 0 for g in grads) and not out.requires_grad


def test_one_generator_per_row_makes_rows_independent_of_the_batch() -> None:
    s = NoiseSchedule()
    sampler = DDIMSampler(s, 10, eta=1.0)

    def gens(seeds):
        return [torch.Generator().manual_seed(k) for k in seeds]

    four = sampler.sample(nonlinear_denoiser, (4, 3), generator=gens([10, 11, 12, 13]))
    one = sampler.sample(nonlinear_denoiser, (1, 3), generator=gens([12]))
    torch.testing.assert_close(one[0], four[2], rtol=0, atol=0)
    swapped = sampler.sample(nonlinear_denoiser, (2, 3), generator=gens([13, 10]))
    torch.testing.assert_close(swapped, four[[3, 0]], rtol=0, atol=0)
    with pytest.raises(NinbValueError, match="one per row"):
        sampler.sample(nonlinear_denoiser, (4, 3), generator=gens([1, 2]))


def test_sampler_validation_and_explicit_timesteps() -> None:
    s = NoiseSchedule()
    with pytest.raises(NinbValueError):
        DDIMSampler(s, 10, eta=-1.0)
    with pytest.raises(NinbValueError):
        DDIMSampler(s, [10, 20])
    with pytest.raises(ShapeError):
        DDIMSampler(s, 5).sample(nonlinear_denoiser, (2, 3), z_T=torch.zeros(2, 4))
    assert DDIMSampler(s, np.int64(20)).timesteps == s.respace(20)
    sm = DDIMSampler(s, [999, 500, 0])
    assert len(sm) == 3 and sm.t_prev(2) == -1
    out = sm.sample(nonlinear_denoiser, (2, 3), progress=False, generator=torch.Generator().manual_seed(0))
    assert out.shape == (2, 3) and out.dtype == torch.float32


def test_ddim_differentiable_matches_sampler_and_grads_flow() -> None:
    s = NoiseSchedule()
    lin = torch.nn.Linear(4, 4)

    def denoise(z, t):
        return torch.tanh(lin(z)) * (1 - t.to(z.dtype).unsqueeze(-1) / 2000)

    z_T = torch.randn(3, 4, requires_grad=True)
    out = ddim_differentiable(denoise, z_T, 10, s)
    with torch.no_grad():
        ref = DDIMSampler(s, 10).sample(denoise, (3, 4), z_T=z_T.detach())
    torch.testing.assert_close(out.detach(), ref)
    out.pow(2).sum().backward()
    g_plain = z_T.grad.clone()
    assert g_plain.abs().sum() > 0 and lin.weight.grad.abs().sum() > 0
    z_T.grad = None
    ddim_differentiable(denoise, z_T, 10, s, use_checkpoint=True).pow(2).sum().backward()
    torch.testing.assert_close(z_T.grad, g_plain)


def test_ddim_differentiable_gradcheck() -> None:
    s = NoiseSchedule()
    torch.manual_seed(0)
    w = torch.randn(3, 3, dtype=torch.float64) * 0.5

    def denoise(z, t):
        return torch.sin(z @ w) + 0.01 * t.to(z.dtype).unsqueeze(-1) / 1000

    z_T = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z: ddim_differentiable(denoise, z, 3, s), (z_T,))
    assert torch.autograd.gradcheck(lambda z: ddim_differentiable(denoise, z, 3, s, use_checkpoint=True), (z_T,))


def test_dit_end_to_end_sampling() -> None:
    from ninb.models import dit_from_preset

    torch.manual_seed(0)
    m = dit_from_preset("tiny", latent_dim=24, key_feat_dim=5).eval()
    feats = torch.randn(2, 8, 5)
    mask = torch.zeros(2, 8, dtype=torch.bool)
    mask[:, [0, 7]] = True
    sampler = DDIMSampler(NoiseSchedule(), 5)
    z = sampler.sample(m.denoiser(feats, mask, cfg_scale=1.5), (2, 24), generator=torch.Generator().manual_seed(0))
    assert z.shape == (2, 24) and torch.isfinite(z).all()
