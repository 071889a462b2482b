"""ONNX export (``ninb.export``): onnxruntime against torch on the graphs and on a whole
sampling run, the manifest, and refused arguments."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil

import numpy as np
import pytest
import torch

from model_fixtures import walk_motion
from rig_files import RIGS, needs_rigs

import ninb
from ninb.cli import main
from ninb.diffusion import DDIMSampler, NoiseSchedule
from ninb.errors import NinbValueError
from ninb.export import OPSETS, export_onnx
from ninb.export.reference import reference_inbetween
from ninb.guidance import key_feature_dim
from ninb.guidance.conditioning import KeyframeBatch, reads_channel_masks
from ninb.guidance.steps import make_denoiser
from ninb.models import dit_from_preset
from ninb.models.dit import save_dit

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

FRAMES = [0, 40, 80, 120]
STEPS = 6


@pytest.fixture(scope="module")
def masked_pipe(tiny_model_dir, tmp_path_factory):
    """The tiny model with a DiT that reads channel-masked tokens (as ``bandai-small``'s)."""
    d = tmp_path_factory.mktemp("masked") / "model"
    shutil.copytree(tiny_model_dir, d)
    pipe = ninb.InBetweener.from_pretrained(d)
    torch.manual_seed(3)
    dit = dit_from_preset("tiny", pipe.vae.latent_dim, 2 * key_feature_dim(pipe.skeleton.n_joints))
    with torch.no_grad():
        for blk in dit.blocks:
            torch.nn.init.normal_(blk.adaLN_modulation[-1].weight, std=0.05)
        torch.nn.init.normal_(dit.final.linear.weight, std=0.05)
    save_dit(dit, d / "dit", NoiseSchedule())
    return ninb.InBetweener.from_pretrained(d)


def _ort(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _batch(pipe):
    keys = ninb.Keyframes.from_motion(walk_motion(), FRAMES)
    grid = pipe._check_keyframes(keys, pipe.window, False, "keyframes")
    rot, root, mask, _ = pipe._canonical_batch([keys], [grid])
    tokens = "zero" if reads_channel_masks(pipe.dit, pipe.skeleton.n_joints) else None
    return keys, KeyframeBatch.build(pipe.vae, rot, root, mask, partial_tokens=tokens)


def _ort_sample(dit, manifest, feats, mask, z):
    """The runtime's sampler (DDIM with CFG over the exported step) in numpy."""
    s = manifest["sampler"]
    ab = s["alpha_bar"]
    for i, t in enumerate(s["timesteps"]):
        cfg = manifest["cfg"] if s["guided"][i] else 1.0
        z0 = dit.run(None, {"z_t": z, "t": np.array([t], np.float32), "key_feats": feats, "key_mask": mask,
                            "cfg": np.array([cfg], np.float32)})[0]
        if i + 1 == len(ab):
            return z0
        eps = (z - np.sqrt(ab[i]) * z0) / np.sqrt(1 - ab[i])
        z = (np.sqrt(ab[i + 1]) * z0 + np.sqrt(1 - ab[i + 1]) * eps).astype(np.float32)
    return z


@pytest.mark.parametrize("opset", OPSETS)
@pytest.mark.parametrize("which", ["plain", "masked"])
def test_onnxruntime_matches_torch(tiny_pipe, masked_pipe, tmp_path, opset, which):
    pipe = tiny_pipe if which == "plain" else masked_pipe
    man_path = pipe.export_onnx(tmp_path / "x", steps=STEPS, cfg=1.7, opset=opset)
    manifest = json.loads(man_path.read_text())
    dit, dec = _ort(tmp_path / "x/dit_step.onnx"), _ort(tmp_path / "x/decoder.onnx")
    _, kb = _batch(pipe)
    feats, mask = kb.feats.numpy().astype(np.float32), kb.mask.float().numpy()
    gcfg = dataclasses.replace(pipe.guidance, denoiser_precision="fp32")
    denoise = make_denoiser(pipe.dit, kb.feats, kb.mask, 1.7, gcfg, keep=kb.feat_keep)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for t in (999, 500, 3):  # one guided step at three noise levels
            z = rng.standard_normal((1, pipe.vae.latent_dim)).astype(np.float32)
            want = denoise(torch.from_numpy(z), torch.tensor([t])).numpy()
            got = dit.run(None, {"z_t": z, "t": np.array([t], np.float32), "key_feats": feats, "key_mask": mask,
                                 "cfg": np.array([1.7], np.float32)})[0]
            assert np.abs(got - want).max() < 1e-4 * max(1.0, np.abs(want).max())
            assert np.abs(want).max() > 1e-3  # the step moves the latent

        # a whole run from the same noise: torch's sampler and the exported graphs
        noise = rng.standard_normal((1, pipe.vae.latent_dim)).astype(np.float32)
        sampler = DDIMSampler(pipe.schedule, STEPS, eta=0.0)
        z_torch = sampler.sample(denoise, (1, pipe.vae.latent_dim), z_T=torch.from_numpy(noise)).numpy()
        z_ort = _ort_sample(dit, manifest, feats, mask, noise)
        assert np.abs(z_ort - z_torch).max() < 1e-4
        out = pipe.vae.decode(pipe.vae.denormalize_latent(torch.from_numpy(z_torch)), torch.arange(pipe.window, dtype=torch.float32))
        mats, root = dec.run(None, {"z": z_torch})
        assert mats.shape == (1, pipe.window, pipe.skeleton.n_joints, 3, 3)
        assert np.abs(mats - out["local_mats"].numpy()).max() < 1e-4
        assert np.abs(root - out["root_pos"].numpy()).max() < 1e-4


def test_masked_key_embedding_has_no_broadcast_concat(masked_pipe, tmp_path):
    """The channel-masked key embedding is exported without concatenating the broadcast mask:
    tract's declutter pass evaluates Expand -> Concat -> MatMul wrongly (the runtime's torch
    parity test, ``cargo test -p ninb-runtime samples_match_torch``, fails by 2e-2 m with it)."""
    import onnx

    export_onnx(masked_pipe, tmp_path / "x", steps=STEPS)
    g = onnx.load(str(tmp_path / "x/dit_step.onnx")).graph
    expanded = {o for n in g.node if n.op_type == "Expand" for o in n.output}
    multiplied = {i for n in g.node if n.op_type in ("MatMul", "Gemm") for i in n.input}
    concats = [n for n in g.node if n.op_type == "Concat" and expanded & set(n.input)]
    assert concats  # the null token is still broadcast and concatenated (not into a MatMul)
    assert not [n.name for n in concats if multiplied & set(n.output)]


def test_manifest_describes_the_sampler(masked_pipe, tmp_path):
    path = export_onnx(masked_pipe, tmp_path / "x", steps=STEPS)
    m = json.loads(path.read_text())
    assert m["format"] == "ninb-onnx-export" and m["method"] == "none" and m["opset"] == 17
    s = m["sampler"]
    assert s["timesteps"] == DDIMSampler(masked_pipe.schedule, STEPS).timesteps
    assert s["steps"] == STEPS == len(s["alpha_bar"]) == len(s["guided"]) and all(s["guided"])
    assert s["alpha_bar"][0] == pytest.approx(masked_pipe.schedule.alpha_bar(s["timesteps"][0]))
    assert s["default_steps"] == getattr(masked_pipe, "default_steps", 100)
    assert m["cfg"] == masked_pipe.default_cfg("none")
    assert m["skeleton"]["names"] == list(masked_pipe.skeleton.names)
    assert len(m["key_features"]["mean"]) == key_feature_dim(masked_pipe.skeleton.n_joints)
    from ninb.rig import JointMap

    assert JointMap.from_dict(m["joint_map"]).indices(masked_pipe.skeleton)["hips"] == 0
    ref = np.array(m["reference_pose"])
    assert ref.shape == (masked_pipe.skeleton.n_joints, 4)
    assert np.allclose(np.linalg.norm(ref, axis=1), 1.0) and not np.allclose(ref[1:, 3], 1.0)
    for g in m["graphs"].values():
        assert hashlib.sha256((tmp_path / "x" / g["file"]).read_bytes()).hexdigest() == g["sha256"]


def test_reference_follows_the_pipeline_placement(tiny_pipe):
    """The torch reference is the pipeline's method ``none`` in the keys' placement."""
    keys, _ = _batch(tiny_pipe)
    noise = np.random.default_rng(1).standard_normal((2, tiny_pipe.vae.latent_dim)).astype(np.float32)
    a, b = reference_inbetween(tiny_pipe, keys, noise, steps=STEPS)
    assert a.n_frames == tiny_pipe.window and not np.allclose(a.root_pos, b.root_pos)
    # the first key's placement: the sample starts near the key's root, not at the origin
    start = keys.as_motion().root_pos[0]
    assert np.linalg.norm(a.root_pos[0, [0, 2]] - start[[0, 2]]) < np.linalg.norm(start[[0, 2]]) + 0.5


def test_refused_arguments(tiny_pipe, tmp_path):
    with pytest.raises(NinbValueError, match="opset"):
        export_onnx(tiny_pipe, tmp_path / "a", opset=11)
    with pytest.raises(NinbValueError, match="steps"):
        export_onnx(tiny_pipe, tmp_path / "a", steps=0)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "keep.txt").write_text("mine")
    with pytest.raises(NinbValueError, match="not empty"):
        export_onnx(tiny_pipe, tmp_path / "b", steps=2)
    assert (tmp_path / "b" / "keep.txt").read_text() == "mine"


def test_cli_export(tiny_model_dir, tmp_path, capsys):
    assert main(["export", "onnx", "--model", str(tiny_model_dir), "--out", str(tmp_path / "x"), "--steps", "4",
                 "--opset", "15"]) == 0
    m = json.loads((tmp_path / "x" / "manifest.json").read_text())
    assert m["opset"] == 15 and m["sampler"]["steps"] == 4
    assert main(["export", "onnx", "--model", str(tiny_model_dir), "--out", str(tmp_path / "x")]) == 2
    assert "not empty" in capsys.readouterr().err


def test_large_weights_are_stored_as_float16(masked_pipe, tmp_path, monkeypatch):
    """Initialisers of HALF_MIN_ELEMENTS or more are float16 behind a Cast; the step computes the
    denoiser with those weights rounded to float16, in float32."""
    import copy

    import onnx

    from ninb.export import onnx_export

    full = export_onnx(masked_pipe, tmp_path / "full", steps=STEPS).parent
    monkeypatch.setattr(onnx_export, "HALF_MIN_ELEMENTS", 64)
    half = export_onnx(masked_pipe, tmp_path / "half", steps=STEPS).parent
    g = onnx.load(str(half / "dit_step.onnx")).graph
    f16 = [i for i in g.initializer if i.data_type == onnx.TensorProto.FLOAT16]
    assert f16 and all(int(np.prod(i.dims)) >= 64 for i in f16)
    assert {n.input[0] for n in g.node if n.op_type == "Cast"} >= {i.name for i in f16}
    for name in ("dit_step.onnx", "decoder.onnx"):
        assert (half / name).stat().st_size < 0.8 * (full / name).stat().st_size
    rounded = copy.deepcopy(masked_pipe.dit)
    with torch.no_grad():
        for p in rounded.parameters():
            if p.numel() >= 64:
                p.copy_(p.half().float())
    _, kb = _batch(masked_pipe)
    feats, mask = kb.feats.numpy().astype(np.float32), kb.mask.float().numpy()
    gcfg = dataclasses.replace(masked_pipe.guidance, denoiser_precision="fp32")
    dit = _ort(half / "dit_step.onnx")
    z = np.random.default_rng(2).standard_normal((1, masked_pipe.vae.latent_dim)).astype(np.float32)
    with torch.no_grad():
        want = make_denoiser(rounded, kb.feats, kb.mask, 1.7, gcfg, keep=kb.feat_keep)(torch.from_numpy(z), torch.tensor([400])).numpy()
        exact = make_denoiser(masked_pipe.dit, kb.feats, kb.mask, 1.7, gcfg, keep=kb.feat_keep)(torch.from_numpy(z), torch.tensor([400])).numpy()
    got = dit.run(None, {"z_t": z, "t": np.array([400], np.float32), "key_feats": feats, "key_mask": mask,
                         "cfg": np.array([1.7], np.float32)})[0]
    assert np.abs(got - want).max() < 1e-4 * max(1.0, np.abs(want).max())
    assert np.abs(got - exact).max() > 1e-6  # the weights were rounded


@needs_rigs
def test_reference_on_another_rig(tiny_pipe):
    """Keys on the Mixamo rig: the reference retargets them, samples, and returns the motion on
    the rig, whose every joint meets the keys with ``exact``."""
    from ninb.io.bvh import load_bvh
    from ninb.kinematics import forward_kinematics

    src = load_bvh(RIGS / "mixamo.bvh")
    keys = ninb.Keyframes(src.skeleton, np.array([0, 60, 120]), src.local_rot[[0, 20, 40]], src.root_pos[[0, 20, 40]],
                          tiny_pipe.fps, 1.0)
    noise = np.random.default_rng(4).standard_normal((1, tiny_pipe.vae.latent_dim)).astype(np.float32)
    with pytest.raises(ninb.errors.KeyframeError):
        reference_inbetween(tiny_pipe, keys, noise, steps=STEPS)
    m = reference_inbetween(tiny_pipe, keys, noise, steps=STEPS, rig="auto", exact=True)[0]
    assert m.skeleton.names == src.skeleton.names and m.n_frames == tiny_pipe.window
    got = forward_kinematics(m.local_rot, m.root_pos, np.ascontiguousarray(m.skeleton.offsets), m.skeleton.parents)[0]
    want = forward_kinematics(keys.local_rot, keys.root_pos * 0.01, np.ascontiguousarray(src.skeleton.offsets) * 0.01,
                              src.skeleton.parents)[0]
    assert np.abs(got[[0, 60, 120]] - want).max() < 1e-3
    assert np.abs(got[30] - want[0]).max() > 1e-3
