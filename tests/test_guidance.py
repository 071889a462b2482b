"""Guidance building blocks on the tiny model: ``KeyframeBatch``, ``keyframe_loss``, the
Gaussian keyframe weights, ``GuidanceConfig`` and ``run_method``; IMG-geo pulls toward keyframes."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from model_fixtures import FAST, STEPS, key_error, walk_motion

from ninb.errors import KeyframeError, NinbValueError
from ninb.guidance import METHODS, GuidanceConfig, KeyframeBatch, key_feature_dim, keyframe_loss, run_method
from ninb.keyframes import Keyframes

T = 128


def _window_batch(frames_per_sample, start=0):
    """A canonical fixture window per sample with the given keyframes."""
    m = walk_motion()
    c = m.slice(start, start + T).canonicalize()
    b = len(frames_per_sample)
    rot = torch.tensor(c.local_rot, dtype=torch.float32)[None].repeat(b, 1, 1, 1)
    root = torch.tensor(c.root_pos, dtype=torch.float32)[None].repeat(b, 1, 1)
    mask = torch.zeros(b, T, dtype=torch.bool)
    for i, fr in enumerate(frames_per_sample):
        mask[i, fr] = True
    return rot, root, mask


@pytest.fixture(scope="module")
def vae(tiny_pipe):
    return tiny_pipe.vae


# --- KeyframeBatch ------------------------------------------------------------------------------
def test_build_derives_features_and_frames(vae):
    rot, root, mask = _window_batch([[0, 40, 127], [10, 90]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    j = vae.skeleton.n_joints
    assert kb.batch == 2 and kb.length == T
    assert kb.feats.shape == (2, T, key_feature_dim(j))
    assert torch.isfinite(kb.feats).all()
    assert (kb.feats[~mask] == 0).all()
    assert kb.key_frames.tolist() == [[0, 40, 127], [10, 90, 0]]
    assert kb.key_valid.tolist() == [[True, True, True], [True, True, False]]
    # poses at keyframes are kept
    torch.testing.assert_close(kb.root_pos[mask], root[mask])
    tg = kb.targets(j)
    assert tg["rel_pos"].shape == (2, 3, j, 3) and tg["glob_mats"].shape == (2, 3, j, 3, 3)
    assert tg["root_mats"].shape == (2, 3, 3, 3) and tg["root_pos"].shape == (2, 3, 3)
    torch.testing.assert_close(tg["root_pos"][0], root[0, [0, 40, 127]], atol=1e-5, rtol=0)


def test_build_ignores_values_at_non_keyframes(vae):
    rot, root, mask = _window_batch([[0, 64]])
    rot2, root2 = rot.clone(), root.clone()
    rot2[:, 1:64] = float("nan")
    root2[:, 70:] = float("nan")
    a = KeyframeBatch.build(vae, rot, root, mask)
    b = KeyframeBatch.build(vae, rot2, root2, mask)
    torch.testing.assert_close(a.feats, b.feats)
    assert torch.isfinite(b.local_rot).all() and torch.isfinite(b.root_pos).all()


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda r, p, m: (r, p, m.clone().fill_(False)), "at least one keyframe"),
        (lambda r, p, m: (r.clone().index_fill_(1, torch.tensor([0]), float("nan")), p, m), "NaN"),
        (lambda r, p, m: (r.clone().index_fill_(1, torch.tensor([40]), 0.0), p, m), "zero quaternion"),
        (lambda r, p, m: (r[:, :, :-1], p, m), "key_rot: expected shape"),
        (lambda r, p, m: (r, p[:, :-1], m), "key_root: expected shape"),
        (lambda r, p, m: (r, p, m[0]), "key_mask: expected shape"),
        (lambda r, p, m: (torch.cat([r, r[:, :1]], 1), torch.cat([p, p[:, :1]], 1), torch.cat([m, m[:, :1]], 1)), "at most 128"),
    ],
)
def test_build_rejects_bad_input(vae, edit, words):
    rot, root, mask = _window_batch([[0, 40]])
    with pytest.raises(KeyframeError, match=words):
        KeyframeBatch.build(vae, *edit(rot, root, mask))


def test_weights_are_one_at_keyframes_and_decay(vae):
    rot, root, mask = _window_batch([[0, 40, 127], [64]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    for window in (3, 9, 31):
        w = kb.weights(window)
        assert w.shape == (2, T)
        torch.testing.assert_close(w[mask], torch.ones(int(mask.sum())))
        assert (w >= 0).all() and (w <= 1 + 1e-6).all()
        assert w[1, 64] > w[1, 66] > w[1, 70] and w[1, 62] > w[1, 58]
        assert w[1, 0] < 1e-3  # far from the only keyframe
    assert kb.weights(3)[1, 67] < kb.weights(31)[1, 67]  # wider window, wider bump


def test_slerp_reference_passes_through_keyframes(vae):
    rot, root, mask = _window_batch([[0, 50, 127]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    r, p = kb.slerp_reference()
    torch.testing.assert_close(p[mask], root[mask], atol=1e-5, rtol=0)
    dots = (r[mask] * rot[mask]).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-5, rtol=0)


# --- keyframe_loss ---------------------------------------------------------------------------
def test_keyframe_loss_is_nonnegative_per_sample(vae):
    rot, root, mask = _window_batch([[0, 40, 127], [10, 90], [64]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    g = torch.Generator().manual_seed(0)
    z = vae.denormalize_latent(torch.randn(3, vae.latent_dim, generator=g))
    loss = keyframe_loss(vae, z, kb)
    assert loss.shape == (3,)
    assert torch.isfinite(loss).all() and (loss >= 0).all() and (loss > 0).all()


def test_keyframe_loss_decreases_under_gradient_steps(vae):
    """A random tiny decoder cannot reach the keyframes, but the loss must go down along its gradient."""
    rot, root, mask = _window_batch([[0, 40, 127], [10, 90]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    g = torch.Generator().manual_seed(1)
    z0 = torch.randn(2, vae.latent_dim, generator=g)
    # one small plain gradient step
    x = z0.clone().requires_grad_(True)
    first = keyframe_loss(vae, x, kb)
    (grad,) = torch.autograd.grad(first.sum(), x)
    with torch.no_grad():
        stepped = keyframe_loss(vae, z0 - 1e-3 * grad / grad.norm(dim=-1, keepdim=True), kb)
    assert (stepped < first.detach()).all(), (first, stepped)
    # a few Adam steps
    z = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=0.2)
    for _ in range(10):
        loss = keyframe_loss(vae, z, kb)
        opt.zero_grad()
        loss.sum().backward()
        opt.step()
    with torch.no_grad():
        last = keyframe_loss(vae, z, kb)
    assert (last < 0.985 * first.detach()).all(), (first, last)


def test_keyframe_loss_is_per_sample_independent(vae):
    """Each row's loss depends only on its own latent and keyframes (padding masked out)."""
    frames = [[0, 40, 127], [10, 90]]
    rot, root, mask = _window_batch(frames)
    kb = KeyframeBatch.build(vae, rot, root, mask)
    g = torch.Generator().manual_seed(2)
    z = torch.randn(2, vae.latent_dim, generator=g)
    both = keyframe_loss(vae, z, kb)
    for i in range(2):
        kb_i = KeyframeBatch.build(vae, rot[i : i + 1], root[i : i + 1], mask[i : i + 1])
        torch.testing.assert_close(keyframe_loss(vae, z[i : i + 1], kb_i), both[i : i + 1], atol=1e-5, rtol=1e-5)
    z2 = z.clone()
    z2[1] += 1.0
    changed = keyframe_loss(vae, z2, kb)
    torch.testing.assert_close(changed[0], both[0])
    assert not torch.allclose(changed[1], both[1])
    # gradients do not leak across rows
    x = z.clone().requires_grad_(True)
    keyframe_loss(vae, x, kb)[0].backward()
    assert x.grad[0].abs().sum() > 0 and (x.grad[1] == 0).all()


def test_keyframe_loss_weights(vae):
    rot, root, mask = _window_batch([[0, 64]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    z = vae.denormalize_latent(torch.randn(1, vae.latent_dim, generator=torch.Generator().manual_seed(3)))
    zero = keyframe_loss(vae, z, kb, {"pos": 0.0, "trans": 0.0, "rot": 0.0, "ori": 0.0})
    assert float(zero) == 0.0
    parts = [keyframe_loss(vae, z, kb, {k: float(k == p) for k in ("pos", "trans", "rot", "ori")}) for p in ("pos", "trans", "rot", "ori")]
    full = keyframe_loss(vae, z, kb)
    torch.testing.assert_close(full, 10.0 * parts[0] + parts[1] + parts[2] + parts[3], atol=1e-5, rtol=1e-5)


# --- config and run_method --------------------------------------------------------------------
def test_guidance_config_round_trip():
    c = GuidanceConfig(geo_scale=0.3, inner_steps=4, loss_weights={"pos": 1.0, "trans": 2.0, "rot": 3.0, "ori": 4.0})
    assert GuidanceConfig.from_dict(c.to_dict()) == c
    assert GuidanceConfig.from_dict({"geo_scale": 0.1}).geo_scale == 0.1
    with pytest.raises(NinbValueError, match="unknown option 'bogus'"):  # one strict policy for every config
        GuidanceConfig.from_dict({"geo_scale": 0.1, "bogus": 1})
    d = GuidanceConfig()
    assert (d.guide_frac, d.lo_steps, d.lo_lr, d.dno_steps, d.dno_ode_steps) == (0.3, 600, 0.1, 300, 10)


def test_retired_guidance_keys_load_only_with_the_behaviour_they_had_by_default():
    """A model card written with ``cfg_frac``, ``step_schedule`` or ``detach_inp`` at the value
    that is now the only behaviour still loads; any other value is refused, not ignored."""
    old = GuidanceConfig.from_dict({"geo_scale": 0.2, "cfg_frac": 1.0, "step_schedule": "constant", "detach_inp": True})
    assert old == GuidanceConfig(geo_scale=0.2)
    for key, value in (("cfg_frac", 0.5), ("step_schedule", "mpgd"), ("detach_inp", False), ("detach_inp", 1)):
        with pytest.raises(NinbValueError, match=rf"^{key}: not an option of GuidanceConfig"):
            GuidanceConfig.from_dict({key: value})
    with pytest.raises(TypeError):
        GuidanceConfig(cfg_frac=1.0)


def test_run_method_rejects_unknown(tiny_pipe):
    rot, root, mask = _window_batch([[0, 40]])
    kb = KeyframeBatch.build(tiny_pipe.vae, rot, root, mask)
    with pytest.raises(NinbValueError, match="method: expected one of"):
        run_method("IMG", tiny_pipe.vae, tiny_pipe.dit, tiny_pipe.schedule, kb)


@pytest.mark.parametrize("method", METHODS)
def test_run_method_shapes(tiny_pipe, method):
    rot, root, mask = _window_batch([[0, 40, 127], [20]])
    kb = KeyframeBatch.build(tiny_pipe.vae, rot, root, mask)
    gcfg = GuidanceConfig(**FAST)
    q, r = run_method(method, tiny_pipe.vae, tiny_pipe.dit, tiny_pipe.schedule, kb, steps=STEPS,
                      generator=torch.Generator().manual_seed(0), gcfg=gcfg, frame_models=tiny_pipe.frame_model)
    assert q.shape == (2, T, tiny_pipe.skeleton.n_joints, 4) and r.shape == (2, T, 3)
    assert q.dtype == torch.float32 and torch.isfinite(q).all() and torch.isfinite(r).all()


# --- guidance pulls toward the keyframes ---------------------------------------------------------
def test_img_geo_reduces_keyframe_error_vs_none(tiny_pipe):
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    kw = dict(length=41, n_samples=2, steps=STEPS, seed=0)
    none = key_error(tiny_pipe.inbetween(keys, method="none", **kw), walk, frames)
    geo = key_error(tiny_pipe.inbetween(keys, method="img-geo", **kw, guidance=dict(geo_scale=10.0, guide_frac=1.0, inner_steps=10)),
                    walk, frames)
    assert geo < none - 0.02, (geo, none)


def test_latent_opt_reduces_keyframe_loss_with_more_steps(tiny_pipe):
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    few = key_error(tiny_pipe.inbetween(keys, length=41, method="latent-opt", guidance=dict(lo_steps=1)), walk, frames)
    more = key_error(tiny_pipe.inbetween(keys, length=41, method="latent-opt", guidance=dict(lo_steps=30)), walk, frames)
    assert more < few, (more, few)


def test_bf16_denoiser_is_close_to_fp32_and_option_is_checked(tiny_pipe):
    from ninb.guidance.methods import make_denoiser

    rot, root, mask = _window_batch([[0, 40, 127]])
    kb = KeyframeBatch.build(tiny_pipe.vae, rot, root, mask)
    dit = tiny_pipe.dit
    z = torch.randn(1, tiny_pipe.vae.latent_dim, generator=torch.Generator().manual_seed(0))
    t = torch.full((1,), 500)
    with torch.no_grad():
        ref = dit.forward_cfg(z, t, kb.feats, kb.mask, 1.2)
        half = make_denoiser(dit, kb.feats, kb.mask, 1.2, GuidanceConfig(denoiser_precision="bf16"))(z, t)
        same = make_denoiser(dit, kb.feats, kb.mask, 1.2, GuidanceConfig(denoiser_precision="fp32"))(z, t)
    assert half.dtype == torch.float32
    torch.testing.assert_close(same, ref, rtol=1e-5, atol=1e-5)
    assert float((half - ref).norm() / ref.norm().clamp_min(1e-12)) < 0.05
    assert float((half - ref).norm()) > 0  # it really ran in bfloat16
    with pytest.raises(NinbValueError, match="denoiser_precision"):
        make_denoiser(dit, kb.feats, kb.mask, 1.2, GuidanceConfig(denoiser_precision="half"))


def test_bf16_copy_is_cached_and_follows_weight_changes(tiny_pipe):
    dit = tiny_pipe.dit
    a = dit.cast_copy(torch.bfloat16)
    assert dit.cast_copy(torch.bfloat16) is a
    assert all(p.dtype == torch.bfloat16 for p in a.parameters())
    w = dit.final.linear.bias
    saved = w.detach().clone()
    with torch.no_grad():
        w.add_(1.0)
    try:
        b = dit.cast_copy(torch.bfloat16)
        assert b is not a
        torch.testing.assert_close(b.final.linear.bias.float(), w.detach(), rtol=1e-2, atol=1e-2)
    finally:
        with torch.no_grad():
            w.copy_(saved)  # bit for bit: the session's model is shared with every later test


def test_world_loss_term_is_the_keyframe_error_metric(vae):
    """With only the ``world`` weight, the loss is the native keyframe-error metric (mean joint
    L2 of global positions at the keyframes) between the decoded motion and the keyframe poses."""
    from ninb import metrics
    from ninb.kinematics import forward_kinematics

    rot, root, mask = _window_batch([[0, 40, 127], [10, 90]])
    kb = KeyframeBatch.build(vae, rot, root, mask)
    z = torch.randn(2, vae.latent_dim, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        loss = keyframe_loss(vae, z, kb, {"pos": 0, "trans": 0, "rot": 0, "ori": 0, "world": 1.0})
        q, r = vae.decode_arrays(z)
    sk = vae.skeleton
    gen = forward_kinematics(q.double().numpy(), r.double().numpy(), sk.offsets, sk.parents)[0]
    gt = forward_kinematics(rot.double().numpy(), root.double().numpy(), sk.offsets, sk.parents)[0]
    want = metrics.keyframe_error(gen, gt, mask.numpy())
    np.testing.assert_allclose(loss.numpy(), want, rtol=1e-3, atol=1e-5)
    with pytest.raises(KeyframeError, match="loss_weights"):
        keyframe_loss(vae, z, kb, {"wrld": 1.0})


def test_final_inner_steps_refine_the_output(tiny_pipe):
    """Extra geometric steps at the last sampling step (whose ẑ0' is the output) pull the result
    further toward the keyframes; ``None`` means the same count as every other guided step."""
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    kw = dict(length=41, n_samples=2, steps=STEPS, seed=0, method="img-geo")
    same = key_error(tiny_pipe.inbetween(keys, **kw, guidance=dict(inner_steps=1, final_inner_steps=None)), walk, frames)
    one = key_error(tiny_pipe.inbetween(keys, **kw, guidance=dict(inner_steps=1, final_inner_steps=1)), walk, frames)
    more = key_error(tiny_pipe.inbetween(keys, **kw, guidance=dict(inner_steps=1, final_inner_steps=25)), walk, frames)
    assert same == pytest.approx(one, rel=1e-6)
    # the tiny model's decoder cannot fit the keys closely; the measured drop is 1.23 -> 1.15 m
    assert more < one - 0.03, (more, one)


#: per GuidanceConfig field: a method that reads it (ninb.guidance.registry.method_options) and a value
#: other than its default
OPTION_CASES = {
    "eta": ("none", 1.0),
    "geo_scale": ("img-geo", 1e-3),  # small scales: on the tiny model larger steps hit max_step_rms
    "manifold_scale": ("img", 2.0),
    "slerp_scale": ("img-slerp", 1e-3),
    "max_step_rms": ("img-geo", 1e-3),
    "window": ("img", 0),
    "guide_frac": ("img-geo", 1.0),
    "inner_steps": ("img-geo", 1),
    "final_inner_steps": ("img-geo", None),
    "refine_steps": ("none", 5),
    "dps_scale": ("dps", 1e-3),
    "recon_scale": ("condmdi", 2.0),
    "dno_steps": ("dno", 8),  # not STEPS: without the option the optimisers take `steps` iterations
    "dno_lr": ("dno", 0.5),
    "dno_ode_steps": ("dno", 3),
    "lo_steps": ("latent-opt", 8),
    "lo_lr": ("latent-opt", 0.5),
    "denoiser_precision": ("none", None),  # the precision "auto" does not pick on this CPU
    "loss_weights": ("img-geo", {"pos": 0.0, "trans": 0.0, "rot": 1.0, "ori": 0.0, "world": 0.0}),
}


def test_the_option_cases_cover_every_guidance_option():
    import dataclasses

    assert set(OPTION_CASES) == {f.name for f in dataclasses.fields(GuidanceConfig)}


@pytest.mark.parametrize("name", sorted(OPTION_CASES))
def test_every_guidance_option_changes_the_output_of_a_method_that_reads_it(tiny_pipe, name):
    from ninb.guidance.steps import _bf16_native

    from ninb.guidance.registry import method_options

    method, value = OPTION_CASES[name]
    assert name in method_options(method)  # the registry lists the option beside the method
    if name == "denoiser_precision":
        value = "fp32" if _bf16_native() else "bf16"
    walk = walk_motion()
    keys = Keyframes.from_motion(walk, [0, 20, 40])
    fast = {k: v for k, v in FAST.items() if k != name}
    kw = dict(length=41, method=method, steps=STEPS, seed=0)
    (base,) = tiny_pipe.inbetween(keys, **kw, guidance=fast)
    (other,) = tiny_pipe.inbetween(keys, **kw, guidance={**fast, name: value})
    moved = max(np.abs(base.local_rot - other.local_rot).max(), np.abs(base.root_pos - other.root_pos).max())
    assert moved > 1e-5, f"{name}={value!r} did not change {method}'s output"
