"""Method checks on the tiny model: the manifold term changes IMG's output and moves ẑ0
toward the re-encoded blend; DPS, DNO and latent-opt each lower keyframe error against ``none``."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from model_fixtures import STEPS, key_error, walk_motion

from ninb.diffusion import DDIMSampler
from ninb.diffusion.sampler import StepContext
from ninb.guidance import GuidanceConfig, KeyframeBatch
from ninb.guidance.img import IMGHooks
from ninb.keyframes import Keyframes
from ninb.ops.geometry import quat_to_matrix


def test_manifold_term_changes_the_output_toward_the_reencoded_blend(tiny_pipe):
    vae = tiny_pipe.vae
    c = walk_motion().slice(0, 128).canonicalize()
    rot = torch.tensor(c.local_rot, dtype=torch.float32)[None].repeat(2, 1, 1, 1)
    root = torch.tensor(c.root_pos, dtype=torch.float32)[None].repeat(2, 1, 1)
    mask = torch.zeros(2, 128, dtype=torch.bool)
    mask[:, [0, 50, 100]] = True
    kb = KeyframeBatch.build(vae, rot, root, mask)
    sampler = DDIMSampler(tiny_pipe.schedule, 4)
    g = GuidanceConfig(inner_steps=1, manifold_scale=0.25, guide_frac=1.0)
    z0 = torch.randn(2, vae.latent_dim, generator=torch.Generator().manual_seed(0))
    ctx = StepContext(step_index=3, t=int(sampler.timesteps[3]) if hasattr(sampler, "timesteps") else 10, t_prev=-1,
                      sampler=sampler)
    img = IMGHooks("img", vae, kb, sampler, g)
    out_img = img.z0(ctx, z0, z0.clone())
    out_geo = IMGHooks("img-geo", vae, kb, sampler, g).z0(ctx, z0, z0.clone())
    assert not torch.allclose(out_img, out_geo)
    q_ref, root_ref = img._reference(z0)
    with torch.no_grad():
        z_inp = vae.normalize_latent(vae.encode_mats(quat_to_matrix(q_ref), root_ref))
    # img = img-geo - manifold_scale * 2 (z0 - z_inp): a step from z0 toward the re-encoded blend
    np.testing.assert_allclose((out_geo - out_img).numpy(), (0.5 * (z0 - z_inp)).numpy(), rtol=1e-4, atol=1e-5)
    assert ((out_img - z_inp).norm(dim=1) < (out_geo - z_inp).norm(dim=1)).all()


def test_img_slerp_differs_from_img_geo_in_one_term(tiny_pipe):
    """img-slerp = img-geo's geometric steps plus the SLERP reference term (same step count)."""
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    kw = dict(length=41, n_samples=1, steps=STEPS, seed=0)
    geo = tiny_pipe.inbetween(keys, method="img-geo", **kw, guidance=dict(final_inner_steps=None))[0]
    sl0 = tiny_pipe.inbetween(keys, method="img-slerp", **kw, guidance=dict(final_inner_steps=None, slerp_scale=0.0))[0]
    sl = tiny_pipe.inbetween(keys, method="img-slerp", **kw, guidance=dict(final_inner_steps=None))[0]
    np.testing.assert_allclose(sl0.root_pos, geo.root_pos, atol=1e-6)  # the term off: exactly img-geo
    assert not np.allclose(sl.root_pos, geo.root_pos, atol=1e-4)


# The tiny model's decoder cannot fit the keys closely (errors ~1.3 m), so the drops are small:
# measured DPS 1.32 -> 1.30 m at 20 steps (its step through the tiny denoiser moves ẑ0 little);
# DNO and latent-opt more.
@pytest.mark.parametrize("method,kw,steps,drop", [("dps", dict(), 20, 0.01),
                                                  ("dno", dict(dno_steps=8, dno_ode_steps=2, dno_lr=0.1), STEPS, 0.02),
                                                  ("latent-opt", dict(lo_steps=30), STEPS, 0.02)])
def test_baselines_lower_keyframe_error_against_none(tiny_pipe, method, kw, steps, drop):
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    common = dict(length=41, n_samples=2, steps=steps, seed=0)
    none = key_error(tiny_pipe.inbetween(keys, method="none", **common, guidance=dict(final_inner_steps=None)), walk, frames)
    got = key_error(tiny_pipe.inbetween(keys, method=method, **common, guidance=dict(final_inner_steps=None, **kw)),
                    walk, frames)
    assert got < none - drop, (method, got, none)
