"""Tests of the keyframe-conditioned DiT denoiser (small, CPU-only)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from ninb.errors import NinbValueError, ShapeError
from ninb.models import DIT_PRESETS, DiT, DiTConfig, dit_from_preset

F_DIM = 12
T_FRAMES = 16


def _reinit_zero_layers(model: DiT, seed: int = 0) -> None:
    """Randomise the adaLN-Zero / final layers so the network is not trivially zero."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for blk in model.blocks:
            lin = blk.adaLN_modulation[-1]
            lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) * 0.1)
            lin.bias.copy_(torch.randn(lin.bias.shape, generator=g) * 0.5)
        for lin in (model.final.adaLN_modulation[-1], model.final.linear):
            lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) * 0.1)
            lin.bias.copy_(torch.randn(lin.bias.shape, generator=g) * 0.1)


def _inputs(B: int, D: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(B, D, generator=g)
    t = torch.randint(0, 1000, (B,), generator=g)
    feats = torch.randn(B, T_FRAMES, F_DIM, generator=g)
    mask = torch.rand(B, T_FRAMES, generator=g) < 0.3
    mask[:, 0] = True
    return z, t, feats, mask


@pytest.fixture(scope="module")
def tiny() -> DiT:
    torch.manual_seed(0)
    m = dit_from_preset("tiny", latent_dim=40, key_feat_dim=F_DIM).eval()
    _reinit_zero_layers(m)
    return m


@pytest.mark.parametrize("name,D", [("tiny", 40), ("tiny", 37), ("small", 96), ("paper", 1280)])
def test_preset_shapes(name: str, D: int) -> None:
    torch.manual_seed(0)
    m = dit_from_preset(name, latent_dim=D, key_feat_dim=F_DIM).eval()
    for k, v in DIT_PRESETS[name].items():
        assert getattr(m.config, k) == v
    z, t, feats, mask = _inputs(2, D)
    with torch.no_grad():
        out = m(z, t, feats, mask)
    assert out.shape == (2, D)
    if name == "paper":
        assert m.config.token_dim == 160 and m.pad == 0


def test_adaln_zero_output_is_exactly_zero_at_init() -> None:
    torch.manual_seed(0)
    m = dit_from_preset("tiny", latent_dim=40, key_feat_dim=F_DIM)
    z, t, feats, mask = _inputs(3, 40)
    out = m(z, t, feats, mask)
    assert torch.count_nonzero(out) == 0
    # Every block is the identity at init: gates are exactly zero.
    for blk in m.blocks:
        mod = blk.adaLN_modulation(torch.randn(2, m.config.hidden))
        assert torch.count_nonzero(mod) == 0
    # ...while the non-zero layers are initialised (Xavier / normal), not left at zero.
    assert m.x_embed.weight.abs().sum() > 0 and m.blocks[0].attn.qkv.weight.abs().sum() > 0
    assert m.t_embed.mlp[0].weight.std().item() == pytest.approx(0.02, rel=0.1)
    # Gradients still reach the zero-initialised output layer.
    (out - 1).pow(2).sum().backward()
    assert m.final.linear.weight.grad.abs().sum() > 0


def test_masked_frames_do_not_matter_unmasked_do(tiny: DiT) -> None:
    z, t, feats, mask = _inputs(4, 40, seed=1)
    with torch.no_grad():
        ref = tiny(z, t, feats, mask)
        feats2 = feats.clone()
        feats2[~mask] = torch.randn(int((~mask).sum()), F_DIM) * 100
        assert torch.equal(tiny(z, t, feats2, mask), ref)
        feats3 = feats.clone()
        feats3[mask] += 1.0
        assert not torch.allclose(tiny(z, t, feats3, mask), ref, atol=1e-4)
        # Changing which frames are keyframes matters too (frame PE / attention set).
        mask2 = mask.clone()
        mask2[:, 5] = ~mask2[:, 5]
        assert not torch.allclose(tiny(z, t, feats, mask2), ref, atol=1e-4)


def test_rows_are_independent(tiny: DiT) -> None:
    z, t, feats, mask = _inputs(3, 40, seed=2)
    with torch.no_grad():
        full = tiny(z, t, feats, mask)
        one = tiny(z[1:2], t[1:2], feats[1:2], mask[1:2])
    torch.testing.assert_close(full[1:2], one, rtol=1e-5, atol=1e-5)


def test_drop_cond_equals_all_masked(tiny: DiT) -> None:
    z, t, feats, mask = _inputs(4, 40, seed=3)
    drop = torch.tensor([True, False, True, False])
    with torch.no_grad():
        dropped = tiny(z, t, feats, mask, drop_cond=drop)
        mask_off = mask.clone()
        mask_off[drop] = False
        assert torch.equal(dropped, tiny(z, t, feats, mask_off))
        assert torch.equal(dropped[~drop], tiny(z, t, feats, mask)[~drop])
        # An unconditional sample ignores its features entirely (only the null token).
        other = torch.randn_like(feats)
        assert torch.equal(tiny(z, t, other, torch.zeros_like(mask)), tiny(z, t, feats, torch.zeros_like(mask)))


def test_cfg(tiny: DiT) -> None:
    z, t, feats, mask = _inputs(3, 40, seed=4)
    with torch.no_grad():
        cond = tiny(z, t, feats, mask)
        assert torch.equal(tiny.forward_cfg(z, t, feats, mask, 1.0), cond)
        uncond = tiny(z, t, feats, mask, drop_cond=torch.ones(3, dtype=torch.bool))
        s = 2.5
        torch.testing.assert_close(tiny.forward_cfg(z, t, feats, mask, s), uncond + s * (cond - uncond),
                                   rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(tiny.forward_cfg(z, t, feats, mask, 0.0), uncond, rtol=1e-4, atol=1e-5)
        den = tiny.denoiser(feats, mask, cfg_scale=s)
        torch.testing.assert_close(den(z, t), tiny.forward_cfg(z, t, feats, mask, s))


@pytest.mark.parametrize("scale", [1.0, 1.2, 3.0])
@pytest.mark.parametrize("shared_t", [True, False])
def test_prepared_condition_matches_forward_cfg(tiny: DiT, scale: float, shared_t: bool) -> None:
    """The sampling fast path (cached keys/values, constant null-token output for the
    unconditional rows, one adaLN row for a shared timestep) computes the same function."""
    z, t, feats, mask = _inputs(5, 40, seed=11)
    mask[1] = False
    mask[1, 7] = True  # one keyframe only: padded keys in the packed batch
    if shared_t:
        t = torch.full((5,), 321)
    with torch.no_grad():
        cond = tiny.prepare(feats, mask)
        assert cond.batch == 5
        got = tiny.forward_prepared(z, t, cond, scale)
        torch.testing.assert_close(got, tiny.forward_cfg(z, t, feats, mask, scale), rtol=1e-4, atol=1e-5)
    with pytest.raises(ShapeError, match="z_t"):
        tiny.forward_prepared(z[:2], t[:2], cond, scale)


def test_small_attention_path_matches_fused_kernel() -> None:
    from ninb.models.dit import attend

    g = torch.Generator().manual_seed(3)
    q, k, v = (torch.randn(4, 2, 8, 16, generator=g) for _ in range(3))
    valid = torch.rand(4, 8, generator=g) < 0.6
    valid[:, -1] = True
    ref = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=valid[:, None, None, :])
    torch.testing.assert_close(attend(q, k, v, valid), ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(attend(q, k, v, None), torch.nn.functional.scaled_dot_product_attention(q, k, v),
                               rtol=1e-5, atol=1e-5)


def test_timestep_matters_and_scalar_t(tiny: DiT) -> None:
    z, _, feats, mask = _inputs(2, 40, seed=5)
    with torch.no_grad():
        a = tiny(z, torch.tensor([10, 10]), feats, mask)
        b = tiny(z, torch.tensor([900, 900]), feats, mask)
        assert not torch.allclose(a, b, atol=1e-4)
        assert torch.equal(tiny(z, 10, feats, mask), a)


def test_config_roundtrip_and_validation() -> None:
    cfg = DiTConfig(latent_dim=40, key_feat_dim=F_DIM, hidden=64, heads=4, depth=2, max_frames=64)
    assert DiTConfig.from_dict(cfg.to_dict()) == cfg
    m1 = DiT(cfg)
    m2 = DiT(DiTConfig.from_dict(cfg.to_dict()))
    m2.load_state_dict(m1.state_dict())  # same architecture, same keys
    with pytest.raises(NinbValueError):
        DiTConfig(latent_dim=40, key_feat_dim=F_DIM, hidden=65, heads=4)
    with pytest.raises(NinbValueError):
        DiTConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(NinbValueError):
        dit_from_preset("huge", 40, F_DIM)
    with pytest.raises(ShapeError):
        m1(torch.zeros(1, 41), torch.zeros(1), torch.zeros(1, 4, F_DIM), torch.ones(1, 4, dtype=torch.bool))
    with pytest.raises(ShapeError):  # more frames than max_frames
        m1(torch.zeros(1, 40), torch.zeros(1), torch.zeros(1, 65, F_DIM), torch.ones(1, 65, dtype=torch.bool))


def test_training_step_reduces_loss() -> None:
    torch.manual_seed(0)
    m = dit_from_preset("tiny", latent_dim=40, key_feat_dim=F_DIM)
    z, t, feats, mask = _inputs(8, 40, seed=6)
    target = torch.randn(8, 40)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(10):
        loss = nn.functional.mse_loss(m(z, t, feats, mask), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]


def test_prepare_rejects_bad_condition_shapes(tiny: DiT) -> None:
    _, _, feats, mask = _inputs(2, 40, seed=12)
    with pytest.raises(ShapeError, match="key_feats"):
        tiny.prepare(feats[:, :, 0], mask)
    with pytest.raises(ShapeError, match="key_feats"):
        tiny.prepare(feats[..., :-1], mask)
    with pytest.raises(ShapeError, match="key_mask"):
        tiny.prepare(feats, mask[:, :-1])
