"""The motion-space baselines ``condmdi`` and ``tst``: representation, models,
sampling behind the common API, training, checkpoints, bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from model_fixtures import STEPS, walk_motion

import ninb
from ninb.errors import CheckpointError, KeyframeError
from ninb.models.frames import (frame_features, frame_model_from_preset, from_frame_features,
                                load_frame_model, save_frame_model)


@pytest.fixture(scope="module")
def walk():
    return walk_motion().slice(0, 128)


def test_frame_features_round_trip_rotations_and_root(walk):
    q = torch.as_tensor(walk.local_rot[None], dtype=torch.float64)
    r = torch.as_tensor(walk.root_pos[None], dtype=torch.float64)
    q2, r2 = from_frame_features(frame_features(q, r), walk.n_joints)
    dot = (q2 * q / q.norm(dim=-1, keepdim=True)).sum(-1).abs()  # q and -q are one rotation
    assert float(dot.min()) > 1 - 1e-9
    torch.testing.assert_close(r2, r)


@pytest.mark.parametrize("method", ["condmdi", "tst"])
def test_keys_are_hit_and_the_motion_is_in_the_keys_world_frame(tiny_pipe, walk, method):
    moved = walk.transformed(0.7, np.array([2.0, 0.0, -1.0]))
    frames = [5, 60, 120]
    keys = ninb.Keyframes.from_motion(moved, frames)
    out = tiny_pipe.inbetween(keys, length=128, n_samples=2, method=method, steps=STEPS, seed=0)
    g = moved.global_positions()[frames]
    err = [np.linalg.norm(m.global_positions()[frames] - g, axis=-1).max() for m in out]
    if method == "tst":  # keys re-imposed after stage 2
        assert max(err) < 1e-4
    else:  # the last step's prediction (this model is untrained), not written over the keys
        assert 1e-4 < min(err), err
        exact = tiny_pipe.inbetween(keys, length=128, method=method, steps=STEPS, seed=0, exact=True)[0]
        assert np.abs(exact.global_positions()[frames] - g).max() < 1e-4
    same = np.abs(out[0].root_pos - out[1].root_pos).max()
    assert (same == 0.0) == (method == "tst")  # tst is deterministic, condmdi samples


def test_condmdi_reconstruction_guidance_changes_the_samples(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 64, 127])
    kw = dict(length=128, method="condmdi", steps=STEPS, seed=4)
    a = tiny_pipe.inbetween(keys, **kw)[0]
    b = tiny_pipe.inbetween(keys, **kw, guidance=dict(recon_scale=0.0))[0]
    assert np.abs(a.root_pos - b.root_pos).max() > 1e-6


def test_partial_keys_are_refused_by_name(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 64], joints=["Hips", "Foot_L"])
    for method in ("condmdi", "tst"):
        with pytest.raises(KeyframeError, match=f"method {method}: full-body"):
            tiny_pipe.inbetween(keys, length=128, method=method, steps=STEPS, seed=0)


def test_a_model_folder_without_the_checkpoint_says_how_to_train_one(tiny_model_dir, tmp_path, walk):
    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    shutil.rmtree(d / "tst")
    pipe = ninb.InBetweener.from_pretrained(d)
    assert pipe.has_frame_model("condmdi") and not pipe.has_frame_model("tst")
    keys = ninb.Keyframes.from_motion(walk, [0, 64])
    with pytest.raises(CheckpointError, match="ninb train tst"):
        pipe.inbetween(keys, length=128, method="tst", steps=STEPS, seed=0)
    from ninb.eval.settings import default_methods

    assert "condmdi" in default_methods(pipe) and "tst" not in default_methods(pipe)


def test_checkpoint_round_trip_and_wrong_kind(tmp_path):
    m = frame_model_from_preset("tst", "tiny", 5, 16)
    save_frame_model(m, tmp_path / "tst")
    back, _ = load_frame_model(tmp_path / "tst", "tst")
    for (k, v), (k2, v2) in zip(m.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)
    with pytest.raises(CheckpointError):
        load_frame_model(tmp_path / "tst", "condmdi")
    with pytest.raises(CheckpointError, match="unknown preset"):
        frame_model_from_preset("tst", "huge", 5, 16)


def test_shipping_stores_half_weights_and_float32_statistics(tiny_model_dir, tmp_path):
    """``ninb package --condmdi/--tst``: the weights as float16, the feature
    statistics exact; the shipped model loads and predicts as the run did (to float16 rounding);
    an existing one is kept unless --overwrite; a folder without a model is refused."""
    from safetensors import safe_open

    from ninb.cli import main

    package_main = lambda argv: main(["package", *argv])  # noqa: E731

    run = tmp_path / "run"
    m = frame_model_from_preset("tst", "tiny", 5, 16)
    with torch.no_grad():
        m.feat_mean.copy_(torch.linspace(-1.0, 1.0, m.n_features) + 1e-4)
        m.feat_std.copy_(torch.linspace(0.3, 2.0, m.n_features))
        for w in m.parameters():  # a trained-like model (the zero-initialised output layers predict nothing)
            w.add_(0.1 * torch.randn_like(w))
    save_frame_model(m, run)
    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    assert package_main(["--tst", str(run), "--out", str(d)]) == 2  # tst/ is there already
    assert package_main(["--tst", str(run), "--out", str(d), "--overwrite"]) == 0
    shipped, _ = load_frame_model(d / "tst", "tst")
    assert torch.equal(shipped.feat_mean, m.feat_mean) and torch.equal(shipped.feat_std, m.feat_std)
    files = list((d / "tst").glob("*.safetensors"))
    with safe_open(str(files[0]), "pt") as f:
        dtypes = {k: f.get_tensor(k).dtype for k in f.keys()}
    assert dtypes["feat_mean"] == torch.float32 and torch.float16 in dtypes.values()
    x, mask = torch.randn(2, 16, m.n_features), torch.zeros(2, 16, dtype=torch.bool)
    mask[:, [0, 15]] = True
    with torch.no_grad():
        a, b = m(x, x, mask)[1], shipped(x, x, mask)[1]
    assert 0 < (a - b).abs().max() < 2e-2 * a.abs().max()  # float16 rounding, no more
    assert package_main(["--tst", str(run), "--out", str(tmp_path / "empty")]) == 2  # no model.json


@pytest.mark.timeout(600)
@pytest.mark.parametrize("kind", ["condmdi", "tst"])
def test_training_lowers_the_loss_and_resumes(kind, tmp_path):
    """A few steps on a tiny prepared dataset (the walk fixture): the validation loss falls, and
    a resumed run continues from its step count."""
    from ninb.data.prepare import PrepareConfig, prepare_dataset
    from ninb.train.frames import FrameTrainConfig, train_frame_model

    src = tmp_path / "bvh"
    src.mkdir()
    w = walk_motion()
    for i in range(4):
        ninb.save_bvh(w.slice(i * 10, i * 10 + 200), src / f"dataset-2_walk_normal_00{i}.bvh")
    data = tmp_path / "data"
    prepare_dataset(src, data, PrepareConfig(split=(0.5, 0.25, 0.25), seed=0, mirror=False), progress=False)
    cfg = FrameTrainConfig(preset="tiny", max_steps=40, minutes=10, batch=8, eval_every=20, threads=1, lr=3e-3)
    out = tmp_path / kind
    first = train_frame_model(kind, data, out, cfg, progress=False)
    assert first["steps"] == 40 and np.isfinite(first["val_loss"])
    log = (out / "train.log").read_text()
    import re

    vals = [float(v) for v in re.findall(r"step \d+ val ([0-9.]+)$", log, re.M)]
    assert len(vals) == 2 and vals[1] < vals[0], vals
    more = train_frame_model(kind, data, out, FrameTrainConfig.from_dict({**cfg.to_dict(), "max_steps": 60}),
                             resume=True, progress=False)
    assert more["steps"] == 60
    model, doc = load_frame_model(out / "best", kind)
    assert doc["meta"]["skeleton"]["names"] == list(w.skeleton.names)
