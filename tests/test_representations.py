"""The representation ablation's latents (an MLD-style transformer VAE, an MMM-style VQ-VAE) and the
MMM baseline: the networks' contracts, each trained briefly through the same commands as the INR,
sampled by the same pipeline and methods, and ``method="mmm"``."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch

from data_paths import fixture, needs_data
from model_fixtures import prepare_fixture_dataset
from ninb.errors import CheckpointError, KeyframeError, NinbError
from ninb.models.mld_vae import MLDConfig, MLDVAENet
from ninb.models.mmm import MaskedCodeTransformer, MMMConfig, fill_codes
from ninb.models.vq_vae import Quantizer, VQConfig, VQVAENet
from ninb.guidance.mmm import known_codes

J, T = 5, 32


def _inputs(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, T, J * 15, generator=g), torch.randn(b, T, 12, generator=g)


@pytest.mark.parametrize("net", [
    MLDVAENet(MLDConfig(n_joints=J, n_contacts=2, window=T, latent_tokens=2, latent_width=8, width=16, layers=1,
                        heads=2)),
    VQVAENet(VQConfig(n_joints=J, n_contacts=2, window=T, width=16, depth=1, code_dim=4, codes=8)),
], ids=["mld", "vq"])
def test_whole_window_decoders_read_frames_and_interpolate_between_them(net):
    """Both decode the whole window; ``decode`` at integer frames is that decode, at a fractional
    frame the linear blend of its neighbours, and root-relative rotations start at the identity."""
    net.eval()
    lx, gx = _inputs()
    mu, logvar = net.encode(lx, gx)
    assert mu.shape == (3, net.cfg.latent_dim) == logvar.shape
    whole = net.decode_window(mu)
    some = net.decode(mu, torch.tensor([0.0, 7.0, 31.0]))
    for k in ("rot6", "root_pos", "root_orient", "contacts"):
        assert torch.allclose(some[k], whole[k][:, [0, 7, 31]], atol=1e-6), k
    half = net.decode(mu, torch.tensor([7.25]))["root_pos"][:, 0]
    assert torch.allclose(half, 0.75 * whole["root_pos"][:, 7] + 0.25 * whole["root_pos"][:, 8], atol=1e-6)
    assert torch.allclose(whole["rot6"][:, :, 0], torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(3, T, 6))
    with pytest.raises(ValueError, match="expected 32 frames"):
        net.encode(lx[:, :16], gx[:, :16])


def test_vq_latents_are_codebook_vectors_and_gradients_pass_straight_through():
    net = VQVAENet(VQConfig(n_joints=J, n_contacts=2, window=T, width=16, depth=1, code_dim=4, codes=8))
    lx, gx = _inputs()
    net.train()
    net.quantize(net.encode_continuous(lx, gx))  # the first training batch initialises the codebook
    net.eval()
    z, logvar = net.encode(lx, gx)
    rows = z.detach().reshape(-1, 4)
    dist = torch.cdist(rows, net.quantizer.codebook)
    assert float(dist.min(1).values.max()) < 1e-5  # every position is a code
    assert float(logvar.max()) <= -20.0
    lx.requires_grad_(True)
    z_st, commit, idx = net.quantize(net.encode_continuous(lx, gx))
    (z_st.sum() + commit).backward()
    assert lx.grad is not None and float(lx.grad.abs().sum()) > 0  # quantization does not stop the gradient
    assert idx.shape == (3, T // 4) and torch.allclose(net.codes_to_latent(idx), z_st.detach(), atol=1e-6)


def test_quantizer_moves_codes_to_their_vectors_and_resets_unused_ones():
    q = Quantizer(4, 2, decay=0.5)
    q.train()
    far = torch.tensor([[10.0, 10.0]]).repeat(8, 1)
    q(far)  # initialises every code at the batch
    near = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.1, 0.1]])
    q.codebook.copy_(torch.tensor([[0.0, 0.0], [50.0, 50.0], [60.0, 60.0], [70.0, 70.0]]))
    q.ema_sum.copy_(q.codebook)
    q.ema_count.fill_(1.0)
    for _ in range(3):
        q(near)
    # code 0 took every vector: its EMA moves towards their mean; the others were unused and are reset
    # to vectors of the batch
    assert float((q.codebook[0] - near.mean(0)).norm()) < 0.05
    for k in (1, 2, 3):
        assert float(torch.cdist(q.codebook[k:k + 1], near).min()) < 1e-6


def test_fill_codes_keeps_the_known_codes_and_fills_every_other():
    cfg = MMMConfig(n_joints=J, window=T, codes=8, positions=8, width=16, layers=1, heads=2)
    tr = MaskedCodeTransformer(cfg).eval()
    idx = torch.randint(0, 8, (2, 8), generator=torch.Generator().manual_seed(0))
    known = torch.zeros(2, 8, dtype=torch.bool)
    known[:, [0, 7]] = True
    with torch.no_grad():
        out = fill_codes(tr, idx, known, torch.Generator().manual_seed(1))
        again = fill_codes(tr, idx, known, torch.Generator().manual_seed(1))
    assert torch.equal(out[known], idx[known])
    assert int(out.max()) < 8 and int(out.min()) >= 0  # no mask token is left
    assert torch.equal(out, again)
    mask = torch.zeros(1, 32, dtype=torch.bool)
    mask[0, [0, 5, 31]] = True
    assert known_codes(mask, 4).nonzero()[:, 1].tolist() == [0, 1, 7]


# --- trained briefly, through the commands ------------------------------------------------------------

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from ninb.train.ldm import LDMTrainConfig, train_ldm
    from ninb.train.mmm import MMMTrainConfig, train_mmm
    from ninb.train.package import add_frame_models, package_model
    from ninb.train.vae import VAETrainConfig, train_vae

    if not fixture("dataset-2_walk_normal_003.bvh").is_file():
        pytest.skip("BVH fixtures not found (set NINB_DATA)")
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("rep")
    prepare_fixture_dataset(root)
    out = {}
    for arch in ("mld", "vq"):
        train_vae(root / "data", root / arch, VAETrainConfig(preset=f"{arch}-tiny", max_steps=6, eval_every=3, batch=8,
                                                             crop=32, threads=1, lr=1e-3), progress=False)
        train_ldm(root / "data", root / arch / "best", root / f"{arch}-ldm",
                  LDMTrainConfig(preset="tiny", max_steps=2, eval_every=2, batch=8, threads=1), progress=False)
        out[arch] = package_model(root / arch / "best", root / f"{arch}-ldm" / "best", root / "data", root / f"{arch}-model")
    res = train_mmm(root / "data", root / "vq" / "best", root / "mmm",
                    MMMTrainConfig(preset="tiny", max_steps=4, eval_every=2, batch=8, threads=1), progress=False)
    assert res["steps"] == 4 and math.isfinite(res["val_loss"])
    add_frame_models(out["vq"], {"mmm": root / "mmm" / "best"})
    out["root"] = root
    return out


@needs_data
@pytest.mark.parametrize("arch", ["mld", "vq"])
def test_each_latent_trains_and_samples_through_the_pipeline_with_img(runs, arch):
    """A model folder of each latent loads as the INR's does; IMG's keyframe steps go through its
    decoder (more of them bring the keys closer), and its manifold step through its encoder."""
    import ninb
    from ninb.demo import demo_keyframes
    from ninb.models.vae import architecture_of

    pipe = ninb.InBetweener.from_pretrained(runs[arch])
    assert architecture_of(pipe.vae.config) == arch
    keys = demo_keyframes(pipe)

    def key_error(method, fis):
        m = pipe.inbetween(keys, method=method, steps=4, seed=0, guidance={"final_inner_steps": fis})[0]
        return float(np.linalg.norm(m.global_positions()[keys.frames] - keys.as_motion().global_positions(),
                                    axis=-1).mean())

    few, many = key_error("img-geo", 6), key_error("img-geo", 60)
    assert many < few
    assert np.isfinite(key_error("img", 6))


@needs_data
def test_mmm_is_a_method_of_a_model_folder_that_ships_it(runs, tmp_path):
    import ninb
    from ninb.demo import demo_keyframes

    pipe = ninb.InBetweener.from_pretrained(runs["vq"])
    keys = demo_keyframes(pipe)
    a = pipe.inbetween(keys, method="mmm", n_samples=2, seed=3)
    b = pipe.inbetween(keys, method="mmm", n_samples=2, seed=3)
    assert len(a) == 2 and all(np.isfinite(m.local_rot).all() for m in a)
    np.testing.assert_array_equal(a[0].local_rot, b[0].local_rot)
    assert not np.array_equal(a[0].local_rot, a[1].local_rot)  # each sample its own draw
    # a folder without it names the command that trains one
    other = ninb.InBetweener.from_pretrained(runs["mld"])
    with pytest.raises((CheckpointError, KeyframeError), match="ninb train mmm"):
        other.inbetween(keys, method="mmm")


@needs_data
def test_bad_representation_inputs_are_named(runs, tmp_path):
    from ninb.models.vae import MotionVAE
    from ninb.train.mmm import MMMTrainConfig, train_mmm

    with pytest.raises(CheckpointError, match="--vq: .* is a mld VAE"):
        train_mmm(runs["root"] / "data", runs["root"] / "mld" / "best", tmp_path / "m", MMMTrainConfig(max_steps=1))
    bad = tmp_path / "bad"
    shutil.copytree(runs["root"] / "mld" / "best", bad)
    doc = (bad / "config.json").read_text().replace('"architecture": "mld"', '"architecture": "rnn"')
    (bad / "config.json").write_text(doc)
    with pytest.raises(CheckpointError, match="config.architecture: 'rnn'"):
        MotionVAE.from_pretrained(bad)
    from ninb.train.vae import VAETrainConfig, train_vae
    with pytest.raises(NinbError, match="--preset vq-tiny: --bandwidth"):
        train_vae(runs["root"] / "data", tmp_path / "v", VAETrainConfig(preset="vq-tiny", bandwidth=8))


@needs_data
def test_the_export_names_a_latent_it_does_not_take(runs, tmp_path):
    import ninb
    from ninb.errors import NinbValueError
    from ninb.export.onnx_export import export_onnx

    with pytest.raises(NinbValueError, match="the export takes INR models; this one's VAE is a vq VAE"):
        export_onnx(ninb.InBetweener.from_pretrained(runs["vq"]), tmp_path / "x")
    assert not (tmp_path / "x").exists()
