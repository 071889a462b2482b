"""``ninb train ldm`` on a tiny model: latents of windows placed at their first key, the same
placement as ``inbetween``, and a resumable run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from data_paths import needs_data
from model_fixtures import prepare_fixture_dataset
from ninb.data.windows import WindowDataset
from ninb.errors import CheckpointError
from ninb.guidance.conditioning import raw_key_features
from ninb.models.dit import load_dit
from ninb.models.vae import MotionVAE
from ninb.motion import place_windows
from ninb.ops.geometry import quat_to_matrix
from ninb.train.ldm import LDMTrainConfig, placed_batch, precompute_latents, sample_training_masks, train_ldm
from ninb.train.vae import VAETrainConfig, train_vae

pytestmark = needs_data


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ldm")
    prepare_fixture_dataset(root, padded_tail=True)
    train_vae(root / "data", root / "vae", VAETrainConfig(preset="tiny", max_steps=3, eval_every=2, batch=8, crop=32,
                                                           threads=1), progress=False)
    return root


def test_latents_are_those_of_the_window_placed_at_its_first_key(run):
    vae = MotionVAE.from_pretrained(run / "vae" / "best")
    ds = WindowDataset(run / "data", "train")
    c = precompute_latents(vae, ds)
    g = torch.Generator().manual_seed(3)
    mask = sample_training_masks(len(ds), 128, LDMTrainConfig(), g, c["valid"])
    frames = torch.argmax(mask.int(), dim=1)
    assert (frames >= 32).any() and (frames == 0).any()
    z0, raw = placed_batch(vae, c, frames)
    # the full path: place the stored windows with the one convention, then encode them whole
    rot, root, _, _ = place_windows(ds.local_rot.double().numpy(), ds.root_pos.double().numpy(), frames.numpy(),
                                    ds.skeleton)
    q, r = torch.from_numpy(rot).float(), torch.from_numpy(root).float()
    with torch.no_grad():
        want = vae.normalize_latent(vae.encode_arrays(q, r))
        want_raw = raw_key_features(vae.features(quat_to_matrix(q), r))
    torch.testing.assert_close(z0, want, atol=2e-4, rtol=1e-4)
    torch.testing.assert_close(raw, want_raw.float(), atol=2e-4, rtol=1e-4)
    ar = torch.arange(len(ds))
    assert raw[ar, frames][:, -3:][:, [0, 2]].abs().max() < 1e-4  # first key's root at the origin


def test_train_ldm_runs_and_resumes(run):
    out = run / "ldm"
    cfg = LDMTrainConfig(preset="tiny", max_steps=3, eval_every=2, batch=8, threads=1)
    res = train_ldm(run / "data", run / "vae" / "best", out, cfg, progress=False)
    assert np.isfinite(res["val"]) and res["steps"] == 3
    for p in ("best/config.json", "last/config.json", "last_ema/config.json", "last/optimizer.safetensors", "train.log"):
        assert (out / p).is_file(), p
    dit, _, _ = load_dit(out / "best")
    assert dit.config.latent_dim == MotionVAE.from_pretrained(run / "vae" / "best").latent_dim
    with pytest.raises(CheckpointError, match="resume"):
        train_ldm(run / "data", run / "vae" / "best", out, cfg, progress=False)
    train_ldm(run / "data", run / "vae" / "best", out, LDMTrainConfig(**{**cfg.__dict__, "max_steps": 5}),
              resume=True, progress=False)
    assert json.loads((out / "last" / "config.json").read_text())["meta"]["step"] == 5


def test_check_vae_reports_each_placement(run):
    from ninb.errors import NinbError
    from ninb.train.check_vae import _high_share, check_reconstruction

    vae = MotionVAE.from_pretrained(run / "vae" / "best")
    ds = WindowDataset(run / "data", "train")
    rows = check_reconstruction(vae, ds, frames=(0, 90), windows=4)
    assert [r["frame"] for r in rows] == [0, 90] and all(r["windows"] == 4 for r in rows)
    assert all(np.isfinite([r["mpjpe_cm"], r["jerk_ratio"], r["high_share"]]).all() for r in rows)
    with pytest.raises(NinbError, match="outside"):
        check_reconstruction(vae, ds, frames=(128,), windows=2)
    # the spectral share: a 1 Hz error has none of its jerk power above 4 Hz, a 10 Hz one all
    t = np.arange(128)[None, :, None, None] / 30.0
    assert _high_share(np.sin(2 * np.pi * 1.0 * t) * np.ones((1, 1, 2, 3)), 30.0) < 0.05
    assert _high_share(np.sin(2 * np.pi * 10.0 * t) * np.ones((1, 1, 2, 3)), 30.0) > 0.95


def test_train_ldm_starts_from_init_weights(run):
    """``--init``: a new run starts from a kept DiT's weights (fresh optimiser and schedule); a DiT of
    another shape is refused by name."""
    from ninb.models.dit import dit_from_preset, save_dit
    from ninb.diffusion import NoiseSchedule

    first = run / "ldm_first"
    cfg = LDMTrainConfig(preset="tiny", max_steps=2, eval_every=2, batch=8, threads=1, ema=0.5)
    train_ldm(run / "data", run / "vae" / "best", first, cfg, progress=False)
    kept, _, _ = load_dit(first / "best")
    # another seed (another fresh initialisation) and ema=1.0, which keeps the EMA at its starting
    # weights: the second run's best is the kept DiT only if --init was loaded
    cfg = LDMTrainConfig(**{**cfg.__dict__, "ema": 1.0, "seed": 1})
    second = run / "ldm_second"
    train_ldm(run / "data", run / "vae" / "best", second, cfg, progress=False, init=first / "best")
    ema, _, _ = load_dit(second / "best")
    for (name, a), b in zip(kept.state_dict().items(), ema.state_dict().values()):
        assert torch.equal(a, b), name
    assert json.loads((second / "train_config.json").read_text())["init"] == str(first / "best")
    other = dit_from_preset("tiny", kept.config.latent_dim, kept.config.key_feat_dim, depth=3)
    save_dit(other, run / "other_dit", NoiseSchedule())
    with pytest.raises(CheckpointError, match="--init.*depth 3"):
        train_ldm(run / "data", run / "vae" / "best", run / "ldm_third", cfg, progress=False, init=run / "other_dit")
    assert not (run / "ldm_third").exists() or not any((run / "ldm_third").iterdir())  # nothing written


def test_training_with_source_weights_runs_and_checks_their_count(run):
    """Both trainers take one drawing weight per source (here one) and refuse a wrong count before writing."""
    from ninb.errors import NinbError

    cfg = LDMTrainConfig(preset="tiny", max_steps=2, eval_every=2, batch=8, threads=1, source_weights=[3.0])
    res = train_ldm(run / "data", run / "vae" / "best", run / "ldm_w", cfg, progress=False)
    assert res["steps"] == 2 and json.loads((run / "ldm_w" / "train_config.json").read_text())["source_weights"] == [3.0]
    with pytest.raises(NinbError, match="--source-weights: 2 factor"):
        train_vae(run / "data", run / "vae_w", VAETrainConfig(preset="tiny", max_steps=1, batch=8, crop=32, threads=1,
                                                              source_weights=[1.0, 2.0]), progress=False)
    assert not (run / "vae_w").exists()


def test_the_cli_run_leaves_a_model_folder_and_a_run_folder_names_the_command(run, capsys):
    """``ninb train ldm`` ends with OUT/model, a folder ``ninb inbetween --model`` takes; the run's
    own checkpoint is refused with the command that makes a model folder of it."""
    from ninb.cli import main
    from ninb.keyframes import Keyframes
    from ninb.pipeline import InBetweener

    out = run / "ldm_cli"
    assert main(["train", "ldm", "--data", str(run / "data"), "--vae", str(run / "vae" / "best"), "--out", str(out),
                 "--preset", "tiny", "--max-steps", "2", "--batch", "8", "--threads", "1",
                 "--quiet"]) == 0
    assert f"model folder {out / 'model'}" in capsys.readouterr().out
    pipe = InBetweener.from_pretrained(out / "model")
    card = json.loads((out / "model" / "model.json").read_text())
    assert card["window"] == pipe.window and card["fps"] == pipe.fps and len(card["demo"]["poses"]) == 2
    ds = WindowDataset(run / "data", "test")
    from ninb.motion import Motion

    m = Motion(pipe.skeleton, ds.local_rot[0].double().numpy(), ds.root_pos[0].double().numpy(), pipe.fps)
    (s,) = pipe.inbetween(Keyframes.from_motion(m, [0, 30]), length=31, steps=2, seed=0, rig=None)
    assert s.n_frames == 31 and np.isfinite(s.root_pos).all()
    for folder, command in ((out / "best", "ninb package --vae VAE --dit"), (out, f"its model folder is {out / 'model'}"),
                            (run / "vae" / "best", "ninb train ldm --vae")):
        with pytest.raises(CheckpointError, match=command.replace(".", r"\.")):
            InBetweener.from_pretrained(folder)
