"""The motion INR VAE: shapes, decoding at any time, determinism, persistence, a tiny overfit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import ninb
from data_paths import cmu_fairmotion, fixture, needs_data
from ninb.data.prepare import feature_stats
from ninb.errors import CheckpointError, KeyframeError, NinbValueError
from ninb.io.bvh import load_bvh
from ninb.models.vae import VAE_PRESETS, MotionVAENet, VAEConfig, time_encoding
from ninb.ops.geometry import quat_to_matrix
from ninb.train.vae import VAETrainConfig, _crops, _placement_frames, _total, place_batch, vae_losses, window_cache
from ninb.models.vae import MotionVAE

pytestmark = needs_data

WALK = "dataset-2_walk_normal_003.bvh"  # 280 frames
WAVE = "dataset-2_wave-left-hand_normal_002.bvh"  # 206 frames


@pytest.fixture(scope="module")
def data():
    torch.set_num_threads(1)
    walk = load_bvh(fixture(WALK), scale=0.01)
    wave = load_bvh(fixture(WAVE), scale=0.01)
    wins = [walk.slice(0, 128), walk.slice(140, 268), wave.slice(0, 128), wave.slice(70, 198)]
    wins = [w.canonicalize(ground=False) for w in wins]
    q = np.stack([w.local_rot for w in wins]).astype(np.float32)
    r = np.stack([w.root_pos for w in wins]).astype(np.float32)
    stats = feature_stats(q, r, walk.skeleton, 30.0)
    return {"walk": walk, "wave": wave, "wins": wins, "q": torch.from_numpy(q), "r": torch.from_numpy(r),
            "stats": stats, "skeleton": walk.skeleton}


def tiny(data, seed: int = 0) -> MotionVAE:
    torch.manual_seed(seed)
    return MotionVAE.from_preset("tiny", data["skeleton"], data["stats"]).eval()


def _decode_shapes(out: dict, b: int, n: int, j: int, f: int) -> None:
    assert out["rot6"].shape == (b, n, j, 6)
    assert out["root_orient"].shape == (b, n, 6)
    assert out["root_pos"].shape == (b, n, 3)
    assert out["contacts"].shape == (b, n, f)
    assert out["local_mats"].shape == (b, n, j, 3, 3)
    assert out["world_pos"].shape == out["rel_pos"].shape == (b, n, j, 3)


# --- shapes --------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_shapes(data, preset):
    torch.manual_seed(0)
    model = MotionVAE.from_preset(preset, data["skeleton"], data["stats"]).eval()
    cfg = model.config
    assert cfg.n_joints == 21 and cfg.n_contacts == 4 and model.window == 128
    assert model.latent_dim == VAE_PRESETS[preset]["z_local"] + VAE_PRESETS[preset]["z_global"]
    with torch.no_grad():
        z = model.encode_arrays(data["q"], data["r"])
        assert z.shape == (4, model.latent_dim) and torch.isfinite(z).all()
        out = model.decode(z)
    _decode_shapes(out, 4, 128, 21, 4)
    # rotations are rotations; the root's root-relative rotation is the identity
    m = out["local_mats"]
    eye = torch.eye(3).expand_as(m)
    torch.testing.assert_close(m @ m.transpose(-1, -2), eye, atol=1e-4, rtol=0)
    torch.testing.assert_close(out["rot6"][:, :, 0], torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(4, 128, 6))
    # the motions it decodes have the model's skeleton
    ms = model.decode_motions(z[:2])
    assert len(ms) == 2 and ms[0].n_frames == 128 and ms[0].skeleton is model.skeleton and ms[0].fps == 30.0


def test_paper_preset_constructs_and_decodes(data):
    torch.manual_seed(0)
    model = MotionVAE.from_preset("paper", data["skeleton"], data["stats"]).eval()
    cfg = model.config
    assert (cfg.z_local, cfg.z_global, cfg.hidden) == (1024, 256, 1024)
    assert cfg.local_layers + cfg.global_layers == 11
    assert model.latent_dim == 1280
    assert len(model.net.local_layers) == 8 and len(model.net.global_layers) == 3
    with torch.no_grad():
        z = torch.randn(2, 1280)
        out = model.decode(z, torch.tensor([0.0, 10.5, 64.0, 127.0]))
    _decode_shapes(out, 2, 4, 21, 4)
    assert torch.isfinite(out["world_pos"]).all()


def test_presets_and_config():
    assert set(VAE_PRESETS) >= {"paper", "small", "tiny"}
    cfg = VAEConfig(**VAE_PRESETS["small"])
    assert VAEConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(NinbValueError, match="unknown option 'unknown_key'"):  # one strict policy (test_configs.py)
        VAEConfig.from_dict({**cfg.to_dict(), "unknown_key": 1})
    with pytest.raises(NinbValueError, match="preset"):
        MotionVAE.from_preset("huge", None, {})  # type: ignore[arg-type]


def test_encoder_wants_128_frames(data):
    model = tiny(data)
    with pytest.raises(ValueError, match="128"):
        model.encode_arrays(data["q"][:, :64], data["r"][:, :64])
    with pytest.raises(NinbValueError, match="128"):
        model.encode(data["walk"].slice(0, 100))


# --- decoding at any time ---------------------------------------------------------------------------
def test_decode_at_arbitrary_times(data):
    model = tiny(data)
    with torch.no_grad():
        z = model.encode_arrays(data["q"][:2], data["r"][:2])
        base = model.decode(z)
        t60 = torch.arange(255, dtype=torch.float32) / 2.0  # 60 fps over the same 128 frames
        up = model.decode(z, t60)
        _decode_shapes(up, 2, 255, 21, 4)
        # the integer times of the 60 fps grid are the 30 fps frames
        for k in ("rot6", "root_orient", "root_pos", "world_pos"):
            torch.testing.assert_close(up[k][:, ::2], base[k], atol=1e-5, rtol=1e-5)
        # per-sample times (B, N), fractional and unsorted
        times = torch.tensor([[3.25, 100.0, 0.5], [127.0, 64.5, 1.0]])
        per = model.decode(z, times)
        _decode_shapes(per, 2, 3, 21, 4)
        for b in range(2):
            one = model.decode(z[b : b + 1], times[b])
            torch.testing.assert_close(per["world_pos"][b], one["world_pos"][0], atol=1e-5, rtol=1e-5)
        # a continuous function of t: half-frame decodes lie near their neighbours
        gap = (up["world_pos"][:, 1:] - up["world_pos"][:, :-1]).norm(dim=-1).max()
        assert gap < 0.5
        ms = model.decode_motions(z, t60, fps=60.0)
    assert ms[0].n_frames == 255 and ms[0].fps == 60.0


def test_time_encoding():
    pe = time_encoding(torch.tensor([0.0, 64.0, 127.5]), 128, 7)
    assert pe.shape == (3, 14)
    t = torch.tensor([0.0, 64.0, 127.5]) / 128 * 2 - 1
    torch.testing.assert_close(pe[:, 0], torch.sin(t))
    torch.testing.assert_close(pe[:, 1], torch.cos(t))
    torch.testing.assert_close(pe[:, 12], torch.sin(64 * t))


# --- determinism ----------------------------------------------------------------------------------------
def test_encode_decode_are_deterministic(data):
    model = tiny(data)
    with torch.no_grad():
        z1 = model.encode_arrays(data["q"], data["r"])
        z2 = model.encode_arrays(data["q"], data["r"])
        assert torch.equal(z1, z2)
        # encode(Motion) canonicalises: the same windows, moved and turned, give the same latents
        moved = [w.transformed(1.0, np.array([2.0, 0.0, -3.0])) for w in data["wins"]]
        z3 = model.encode(moved)
        torch.testing.assert_close(z3, z1, atol=1e-4, rtol=1e-4)
        d1, d2 = model.decode(z1), model.decode(z1)
        for k in d1:
            assert torch.equal(d1[k], d2[k]), k
        # a batch decodes as its members do
        one = model.decode(z1[1:2])
        torch.testing.assert_close(one["world_pos"][0], d1["world_pos"][1], atol=1e-5, rtol=1e-5)
        # sampling is seeded, and differs from the mean
        g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
        s1 = model.encode_arrays(data["q"], data["r"], sample=True, generator=g1)
        s2 = model.encode_arrays(data["q"], data["r"], sample=True, generator=g2)
        assert torch.equal(s1, s2) and not torch.equal(s1, z1)
    # two models from the same seed are the same model
    assert torch.equal(tiny(data).encode_arrays(data["q"], data["r"]).detach(), z1)


def test_latent_normalisation(data):
    model = tiny(data)
    model.latent_mean.copy_(torch.linspace(-1, 1, model.latent_dim))
    model.latent_std.copy_(torch.linspace(0.5, 2, model.latent_dim))
    z = torch.randn(3, model.latent_dim)
    torch.testing.assert_close(model.denormalize_latent(model.normalize_latent(z)), z)
    torch.testing.assert_close(model.normalize_latent(model.latent_mean.expand(3, -1)), torch.zeros(3, model.latent_dim))


# --- checkpoints ----------------------------------------------------------------------------------------
def _trained_looking(data) -> MotionVAE:
    model = tiny(data, seed=3)
    with torch.no_grad():
        for p in model.net.parameters():
            p.add_(0.01 * torch.randn_like(p))
        model.latent_mean.copy_(torch.randn(model.latent_dim))
        model.latent_std.copy_(torch.rand(model.latent_dim) + 0.5)
    model.file_scale = 0.01
    return model


def test_checkpoint_round_trip(data, tmp_path):
    model = _trained_looking(data)
    d = model.save(tmp_path / "vae", meta={"note": "test"})
    assert (d / "config.json").is_file() and (d / "vae.safetensors").is_file() and (d / "vae_stats.safetensors").is_file()
    back = MotionVAE.from_pretrained(d)
    assert back.config == model.config
    assert back.skeleton.same_as(model.skeleton, atol=0) and back.skeleton.names == model.skeleton.names
    assert back.fps == model.fps and back.file_scale == 0.01
    sa, sb = model.net.state_dict(), back.net.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    for k in ("local_mean", "local_std", "global_mean", "global_std", "latent_mean", "latent_std", "offsets"):
        assert torch.equal(getattr(model, k), getattr(back, k)), k
    assert not back.training
    with torch.no_grad():
        assert torch.equal(model.encode_arrays(data["q"], data["r"]), back.encode_arrays(data["q"], data["r"]))
    doc = json.loads((d / "config.json").read_text())
    assert doc["kind"] == "ninb.vae" and doc["meta"]["note"] == "test"
    assert set(doc["files"]) == {"vae.safetensors", "vae_stats.safetensors"}


def test_corrupted_weights_raise_checkpoint_error(data, tmp_path):
    d = _trained_looking(data).save(tmp_path / "vae")
    w = d / "vae.safetensors"
    raw = bytearray(w.read_bytes())
    for k in (len(raw) // 2, len(raw) - 7):
        raw[k] ^= 0xFF
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="vae.safetensors"):
        MotionVAE.from_pretrained(d)


def test_unreadable_weights_with_matching_checksum_raise(data, tmp_path):
    from ninb.checkpoint import sha256_file

    d = _trained_looking(data).save(tmp_path / "vae")
    w = d / "vae.safetensors"
    w.write_bytes(b"\xff" * 64)
    doc = json.loads((d / "config.json").read_text())
    doc["files"]["vae.safetensors"] = sha256_file(w)
    (d / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError):
        MotionVAE.from_pretrained(d)


@pytest.mark.parametrize("edit", ["hidden", "z_local", "local_layers", "n_joints"])
def test_mismatched_config_raises_checkpoint_error(data, tmp_path, edit):
    d = _trained_looking(data).save(tmp_path / "vae")
    doc = json.loads((d / "config.json").read_text())
    doc["config"][edit] += 8 if edit != "local_layers" else 1
    (d / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError):
        MotionVAE.from_pretrained(d)


def test_missing_or_broken_checkpoints_raise(data, tmp_path):
    with pytest.raises(CheckpointError):
        MotionVAE.from_pretrained(tmp_path / "does-not-exist")
    with pytest.raises(CheckpointError):
        MotionVAE.from_pretrained("no-such-shipped-model")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="config.json"):
        MotionVAE.from_pretrained(tmp_path / "empty")
    d = _trained_looking(data).save(tmp_path / "vae")
    (d / "vae_stats.safetensors").unlink()
    with pytest.raises(CheckpointError, match="missing"):
        MotionVAE.from_pretrained(d)
    d2 = _trained_looking(data).save(tmp_path / "vae2")
    (d2 / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="JSON"):
        MotionVAE.from_pretrained(d2)
    assert issubclass(ninb.CheckpointError, ninb.NinbError)


# --- a tiny overfit -------------------------------------------------------------------------------------------
def test_tiny_overfits_four_windows(data):
    torch.manual_seed(0)
    model = MotionVAE.from_preset("tiny", data["skeleton"], data["stats"])
    cache = window_cache(model, data["q"], data["r"])
    cfg = VAETrainConfig(preset="tiny", crop=128)
    opt = torch.optim.Adam(model.net.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    # evaluation at first keys late in the window (lead-ins of 40 and 90 frames) and at 0
    fixed = place_batch(model, cache, torch.tensor([0, 40, 90, 0]))

    def error() -> dict:
        model.eval()
        with torch.no_grad():
            e = vae_losses(model, fixed, cfg, None, g, sample=False)
        model.train()
        return {k: float(v) for k, v in e.items()}

    start = error()
    model.train()
    best = start
    for step in range(1, 1001):
        f = place_batch(model, cache, _placement_frames(cache, cfg, g))
        frames = _crops(f["valid"], 128, cfg.crop, g)
        loss = _total(vae_losses(model, f, cfg, frames, g, sample=False), cfg, 0.0)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
        opt.step()
        if step % 50 == 0:
            best = error()
            if best["pos_l2"] < 0.02 and best["trans_l2"] < 0.1:
                break
    assert start["pos_l2"] > 0.1  # it really had to learn something
    assert best["pos_l2"] < 0.03, f"root-relative position error {100 * best['pos_l2']:.2f} cm after {step} steps"
    assert best["trans_l2"] < 0.15, f"root translation error {100 * best['trans_l2']:.2f} cm after {step} steps"


def test_padded_frames_contribute_nothing_to_any_loss(data):
    torch.manual_seed(0)
    model = MotionVAE.from_preset("tiny", data["skeleton"], data["stats"]).eval()
    valid = torch.tensor([128, 68, 100, 3])
    cache = place_batch(model, window_cache(model, data["q"], data["r"], valid), torch.tensor([0, 30, 99, 2]))
    cfg = VAETrainConfig(preset="tiny")
    g = torch.Generator().manual_seed(0)
    frames = torch.arange(128).expand(4, -1)
    torch.set_grad_enabled(False)
    try:
        _check_padding(model, cache, cfg, frames, valid, g)
    finally:
        torch.set_grad_enabled(True)


def _check_padding(model, cache, cfg, frames, valid, g):
    base = vae_losses(model, cache, cfg, frames, g, sample=False)
    pad = torch.arange(128)[None, :] >= valid[:, None]  # (B, T)
    changed = dict(cache)
    for k in ("rot6", "pos", "contacts", "root_orient", "root_pos"):
        noise = torch.randn_like(cache[k]) * 5.0
        w = pad.reshape(*pad.shape, *([1] * (cache[k].dim() - 2)))
        changed[k] = torch.where(w, cache[k] + noise, cache[k])
    changed["contacts"] = changed["contacts"].clamp(0, 1)
    got = vae_losses(model, changed, cfg, frames, g, sample=False)
    for k in base:
        if k != "kl":
            assert float(got[k]) == pytest.approx(float(base[k]), rel=1e-6, abs=1e-9), k
    # and a real frame does count, in every term (the test can fail)
    real = dict(cache)
    for k in ("rot6", "pos", "contacts", "root_orient", "root_pos"):
        x = cache[k].clone()
        x[1, 20:30] += 0.3 * torch.randn_like(x[1, 20:30])
        real[k] = x.clamp(0, 1) if k == "contacts" else x
    moved = vae_losses(model, real, cfg, frames, g, sample=False)
    for k in ("rot", "ori", "pos", "trans", "contact", "vel", "acc", "detail", "root_vel", "root_acc"):
        assert float(moved[k]) != pytest.approx(float(base[k]), rel=1e-6), k


def _jerk_growth(model: MotionVAE, z: torch.Tensor) -> float:
    """How the third difference of D(z, t) / dt^3 grows from dt = 1/4 to 1/16 frame: about 1
    for a smooth decoder, about (4)^2 = 16 for one with kinks (C0 only) between the samples."""
    def peak(dt: float) -> float:
        t = torch.arange(20.0, 60.0, dt)
        with torch.no_grad():
            x = model.net.decode(z, t)["root_pos"]
        d3 = x[:, 3:] - 3 * x[:, 2:-1] + 3 * x[:, 1:-2] - x[:, :-3]
        return float(d3.abs().amax() / dt**3)
    return peak(1 / 16) / peak(1 / 4)


def test_v2_decoder_is_smooth_in_time_and_v1_is_not(data):
    torch.manual_seed(0)
    z = torch.randn(4, 32)
    smooth = MotionVAE.from_preset("tiny", data["skeleton"], data["stats"])
    relu = MotionVAE.from_preset("tiny", data["skeleton"], data["stats"], activation="relu")
    relu.net.load_state_dict(smooth.net.state_dict())
    assert smooth.config.activation == "silu" and smooth.config.placement == "first_key"
    assert _jerk_growth(smooth, z) < 2.0
    assert _jerk_growth(relu, z) > 4.0


def _format_1_checkpoint(data, d):
    """A checkpoint as ninb 0.x wrote the v1 weights: a ReLU decoder at frame-0 placement, and neither
    ``meta.vae_format`` nor the ``activation`` / ``placement`` config fields."""
    torch.manual_seed(0)
    MotionVAE.from_preset("tiny", data["skeleton"], data["stats"], activation="relu", placement="frame0").save(d)
    doc = json.loads((d / "config.json").read_text())
    del doc["meta"]["vae_format"], doc["config"]["activation"], doc["config"]["placement"]
    (d / "config.json").write_text(json.dumps(doc))
    return d


def test_shipped_checkpoint_is_v2():
    """The shipped default is v2 (EVAL.md): a SiLU decoder at first-key placement,
    recorded as VAE format 2; v1's format stays tested through the synthesized checkpoint below."""
    v2 = MotionVAE.from_pretrained("bandai-small")
    assert v2.config.activation == "silu" and v2.config.placement == "first_key"
    doc = json.loads((ninb.models.hub.WEIGHTS_DIR / "bandai-small" / "vae" / "config.json").read_text())
    assert doc["meta"]["vae_format"] == 2 and doc["config"]["activation"] == "silu"


def test_v1_checkpoint_loads_as_format_1(data, tmp_path):
    v1 = MotionVAE.from_pretrained(_format_1_checkpoint(data, tmp_path / "v1"))
    assert v1.config.activation == "relu" and v1.config.placement == "frame0"


def test_v2_round_trip_and_unknown_formats(data, tmp_path):
    model = tiny(data)
    model.save(tmp_path / "v2")
    doc = json.loads((tmp_path / "v2" / "config.json").read_text())
    assert doc["meta"]["vae_format"] == 2 and doc["config"]["activation"] == "silu"
    back = MotionVAE.from_pretrained(tmp_path / "v2")
    assert back.config == model.config
    z = torch.randn(2, model.latent_dim)
    with torch.no_grad():
        torch.testing.assert_close(back.decode(z)["world_pos"], model.decode(z)["world_pos"])
    # a v1-architecture model saved again keeps its ReLU decoder, now recorded explicitly
    v1 = MotionVAE.from_pretrained(_format_1_checkpoint(data, tmp_path / "v1"))
    v1.save(tmp_path / "v1again")
    assert MotionVAE.from_pretrained(tmp_path / "v1again").config.activation == "relu"
    for fmt, msg in ((3, "newer ninb"), ("2", "vae_format"), (0, "vae_format")):
        d = tmp_path / f"fmt{fmt}"
        model.save(d)
        doc = json.loads((d / "config.json").read_text())
        doc["meta"]["vae_format"] = fmt
        (d / "config.json").write_text(json.dumps(doc))
        with pytest.raises(CheckpointError, match=msg):
            MotionVAE.from_pretrained(d)
    d = tmp_path / "mixed"
    model.save(d)
    doc = json.loads((d / "config.json").read_text())
    del doc["meta"]["vae_format"]
    (d / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="not a format-1 field"):
        MotionVAE.from_pretrained(d)


# --- whole motions ----------------------------------------------------------------------------------------------
def test_reconstruct_keeps_length_skeleton_and_fps(data):
    model = tiny(data)
    m = data["walk"]  # 280 frames: windows at 0, 128 and 152
    out = model.reconstruct(m)
    assert out.n_frames == m.n_frames and out.fps == m.fps
    assert out.skeleton is m.skeleton and out.name == m.name and out.scale == m.scale
    assert np.isfinite(out.local_rot).all()
    # placed where the input is (untrained: only roughly)
    assert np.linalg.norm(out.root_pos[0, [0, 2]] - m.root_pos[0, [0, 2]]) < 1.0
    exact = model.reconstruct(m.slice(0, 128))
    assert exact.n_frames == 128
    # a 60 fps input comes back at 60 fps with its own frame count
    m60 = m.slice(0, 140).resample(60.0)
    back = model.reconstruct(m60)
    assert back.fps == 60.0 and back.n_frames == m60.n_frames


def test_reconstruct_rejects_other_skeletons_and_short_motions(data):
    model = tiny(data)
    cmu = load_bvh(cmu_fairmotion()).slice(0, 600)
    with pytest.raises(KeyframeError, match="skeleton"):
        model.reconstruct(cmu)
    with pytest.raises(KeyframeError):
        model.encode(cmu.resample(30.0).slice(0, 128))
    with pytest.raises(NinbValueError, match="128"):
        model.reconstruct(data["walk"].slice(0, 127))


# --- the training loop end to end (a few steps) ---------------------------------------------------------------
def _prepared(tmp_path, split):
    import shutil

    from ninb.data.prepare import PrepareConfig, prepare_dataset

    src = tmp_path / "src"
    src.mkdir()
    for f, styles in ((WALK, ("normal", "happy", "angry")), (WAVE, ("normal", "happy", "angry"))):
        content = f.split("_")[1]
        for k, s in enumerate(styles):
            shutil.copy(fixture(f), src / f"dataset-2_{content}_{s}_{k:03d}.bvh")
    prepare_dataset(src, tmp_path / "data", PrepareConfig(split=split), progress=False)
    return tmp_path / "data"


def test_train_vae_writes_resumable_checkpoints_with_latent_statistics(tmp_path):
    from ninb.data.windows import WindowDataset
    from ninb.train.vae import train_vae

    data_dir = _prepared(tmp_path, (0.34, 0.33, 0.33))
    out = tmp_path / "run"
    cfg = VAETrainConfig(preset="tiny", max_steps=4, eval_every=2, batch=8, crop=32, threads=1, minutes=5.0)
    metrics = train_vae(data_dir, out, cfg, progress=False)
    assert {"total", "pos_l2", "rot"} <= set(metrics) and np.isfinite(metrics["total"])
    for p in ("best/config.json", "best/vae.safetensors", "last/config.json", "last/optimizer.safetensors",
              "train.log", "train_config.json"):
        assert (out / p).is_file(), p
    best = MotionVAE.from_pretrained(out / "best")
    assert best.file_scale == 0.01 and best.config.z_local == VAE_PRESETS["tiny"]["z_local"]
    # latent statistics: per-dimension mean / std of the encoder means over the training split,
    # each window placed at a first key drawn as in training (seeded)
    from ninb.train.vae import latent_statistics, placed_global_stats, precompute

    train = WindowDataset(data_dir, "train")
    cache = precompute(best, train)
    g = torch.Generator().manual_seed(cfg.seed)
    frames = _placement_frames(cache, cfg, g)
    assert (frames > 0).any(), "no window was placed at a later first key"
    f = place_batch(best, cache, frames)
    with torch.no_grad():
        z = best.net.encode(f["lx"], f["gx"])[0]
    torch.testing.assert_close(best.latent_mean, z.mean(0), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(best.latent_std, z.std(0).clamp_min(1e-4), atol=1e-5, rtol=1e-4)
    # the global feature statistics describe that placement too, not frame 0's
    st = placed_global_stats(best, cache, cfg, cfg.seed)
    torch.testing.assert_close(best.global_mean, st["global_mean"])
    assert not torch.allclose(best.global_std, torch.as_tensor(train.stats["global_std"]), rtol=1e-3)
    before = best.latent_mean.clone()
    latent_statistics(best, cache, cfg, cfg.seed)
    torch.testing.assert_close(best.latent_mean, before)
    doc = json.loads((out / "best" / "config.json").read_text())
    assert doc["meta"]["step"] == 4 and doc["meta"]["params"]["total"] > 0
    # a non-empty --out needs --resume; resuming continues the step count
    with pytest.raises(CheckpointError, match="resume"):
        train_vae(data_dir, out, cfg, progress=False)
    train_vae(data_dir, out, VAETrainConfig(**{**cfg.__dict__, "max_steps": 6}), resume=True, progress=False)
    assert json.loads((out / "last" / "config.json").read_text())["meta"]["step"] == 6


def test_train_vae_decoder_only_keeps_encoder_and_latent_statistics(tmp_path):
    """``--init DIR --decoder-only``: the decoder trains, while the encoder, its input statistics
    and the latent statistics stay the kept VAE's (a DiT trained on its latents still fits); a
    resumed decoder-only run keeps them too; ``--decoder-only`` without ``--init`` is refused."""
    from ninb.errors import NinbError
    from ninb.train.vae import encoder_parameters, train_vae

    data_dir = _prepared(tmp_path, (0.34, 0.33, 0.33))
    base = VAETrainConfig(preset="tiny", max_steps=3, eval_every=100, batch=8, crop=32, threads=1, minutes=5.0)
    train_vae(data_dir, tmp_path / "first", base, progress=False)
    kept = MotionVAE.from_pretrained(tmp_path / "first" / "best")
    cfg = VAETrainConfig(**{**base.__dict__, "decoder_only": True, "lr": 1e-2, "seed": 3})
    train_vae(data_dir, tmp_path / "dec", cfg, progress=False, init=tmp_path / "first" / "best")
    new = MotionVAE.from_pretrained(tmp_path / "dec" / "best")
    a, b = kept.state_dict(), new.state_dict()
    enc = {n for n, p in kept.named_parameters() if any(p is q for q in encoder_parameters(kept))}
    assert enc and all(torch.equal(a[k], b[k]) for k in enc)
    stats = ("local_mean", "local_std", "global_mean", "global_std", "latent_mean", "latent_std")
    assert all(torch.equal(a[k], b[k]) for k in stats)
    changed = [k for k in a if k not in enc and k not in stats and not torch.equal(a[k], b[k])]
    assert any(k.startswith("net.local_layers") for k in changed), changed
    train_vae(data_dir, tmp_path / "dec", VAETrainConfig(**{**cfg.__dict__, "max_steps": 5}), resume=True,
              progress=False, init=tmp_path / "first" / "best")
    again = MotionVAE.from_pretrained(tmp_path / "dec" / "best").state_dict()
    assert all(torch.equal(a[k], again[k]) for k in (*enc, *stats))
    with pytest.raises(NinbError, match="--decoder-only needs --init"):
        train_vae(data_dir, tmp_path / "nope", cfg, progress=False)
    # a VAE of another shape is refused naming --init, before anything is written
    with pytest.raises(CheckpointError, match="--init.*different VAE"):
        train_vae(data_dir, tmp_path / "other", VAETrainConfig(**{**cfg.__dict__, "preset": "small"}), progress=False,
                  init=tmp_path / "first" / "best")
    assert not (tmp_path / "other").exists() or not any((tmp_path / "other").iterdir())


def test_train_vae_refuses_an_empty_validation_split(tmp_path):
    from ninb.errors import NinbError
    from ninb.train.vae import train_vae

    data_dir = _prepared(tmp_path, (1.0, 0.0, 0.0))
    with pytest.raises(NinbError, match="val split"):
        train_vae(data_dir, tmp_path / "run", VAETrainConfig(preset="tiny", max_steps=2, threads=1), progress=False)
    assert not (tmp_path / "run").exists()


# --- decoder fast paths ------------------------------------------------------------------------
def _decode_per_layer(net: MotionVAENet, z: torch.Tensor, frames: torch.Tensor):
    """The decoder written out layer by layer (every skip input projected separately)."""
    cfg = net.cfg
    pe = time_encoding(frames, cfg.window, cfg.bandwidth).unsqueeze(0)
    h = None
    for layer in net.local_layers:
        h = layer(h, layer.w_t(pe), layer.w_z(z[:, : cfg.z_local]).unsqueeze(1))
    local = net.local_head(h)
    g = h
    for layer in net.global_layers:
        g = layer(g, layer.w_t(pe), layer.w_z(z).unsqueeze(1))
    return local, net.global_head(g)


def test_fused_skip_projections_match_per_layer_and_follow_weight_changes(data):
    model = tiny(data)
    net = model.net
    z = torch.randn(3, model.latent_dim, generator=torch.Generator().manual_seed(1))
    frames = torch.tensor([0.0, 5.5, 40.0, 127.0])
    with torch.no_grad():
        out = net.decode(z, frames)
        local, glob = _decode_per_layer(net, z, frames)
        torch.testing.assert_close(out["rot6"][:, :, 1:].reshape(3, 4, -1), local, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out["root_pos"], glob[..., 6:9], rtol=1e-5, atol=1e-5)
        # the cached stacked weights must not go stale when a weight changes in place
        net.local_layers[1].w_z.weight.add_(0.5)
        out2 = net.decode(z, frames)
        local2, _ = _decode_per_layer(net, z, frames)
        torch.testing.assert_close(out2["rot6"][:, :, 1:].reshape(3, 4, -1), local2, rtol=1e-5, atol=1e-5)
        assert not torch.allclose(out2["rot6"], out["rot6"])


def test_fused_skip_projections_train_every_layer(data):
    """In training the stacked weights stay in the graph: each layer's w_t and w_z get gradients."""
    model = tiny(data).train()
    z = torch.randn(2, model.latent_dim, generator=torch.Generator().manual_seed(2), requires_grad=True)
    out = model.net.decode(z, torch.arange(8, dtype=torch.float32))
    (out["rot6"].pow(2).sum() + out["root_pos"].pow(2).sum()).backward()
    for layer in list(model.net.local_layers) + list(model.net.global_layers):
        assert layer.w_t.weight.grad is not None and layer.w_t.weight.grad.abs().sum() > 0
        assert layer.w_z.weight.grad is not None and layer.w_z.weight.grad.abs().sum() > 0
    assert z.grad is not None and torch.isfinite(z.grad).all()


def test_positions_from_global_matches_chain_walk(data):
    from ninb.ops.fk import ancestor_matrix, positions_from_global
    from ninb.ops.geometry import sixd_to_matrix

    g = torch.Generator().manual_seed(4)
    for parents in ([-1, 0, 1, 2, 1, 4, 0, 6], [-1], [-1, 0, 0, 2, 3, -1, 5]):
        j = len(parents)
        rot6 = torch.randn(2, 5, j, 6, generator=g, dtype=torch.float64)
        off = torch.randn(j, 3, generator=g, dtype=torch.float64)
        mats = sixd_to_matrix(rot6)
        want = []
        for k, p in enumerate(parents):
            want.append(off[k].expand(2, 5, 3) if p < 0 else want[p] + mats[:, :, p] @ off[k])
        torch.testing.assert_close(positions_from_global(rot6, off, parents), torch.stack(want, dim=2))
        a = ancestor_matrix(parents)
        assert a.shape == (j, j) and float(a.diagonal()[[k for k, p in enumerate(parents) if p >= 0]].min() if j > 1 else 1) == 1.0


def test_light_decode_keeps_the_loss_fields(data):
    model = tiny(data)
    z = torch.randn(2, model.latent_dim, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        full = model.decode(z, torch.arange(6, dtype=torch.float32))
        light = model.decode(z, torch.arange(6, dtype=torch.float32), full=False)
    assert "local_mats" not in light and "world_pos" not in light
    for k in ("rel_pos", "glob_mats", "root_mats", "root_pos"):
        assert torch.equal(light[k], full[k])


def test_train_vae_more_bands_start_from_the_kept_decoder(tmp_path):
    """``--init DIR --bandwidth N``: a decoder given more time-encoding bands than the kept one's
    decodes the same motion before training (the added bands start at zero weight), then learns
    them; a resumed run keeps the bands; fewer bands than ``--init``'s are refused naming the flag."""
    from ninb.train.vae import train_vae

    data_dir = _prepared(tmp_path, (0.34, 0.33, 0.33))
    base = VAETrainConfig(preset="tiny", max_steps=2, eval_every=100, batch=8, crop=32, threads=1, minutes=5.0)
    train_vae(data_dir, tmp_path / "first", base, progress=False)
    kept = MotionVAE.from_pretrained(tmp_path / "first" / "best")
    bands = kept.config.bandwidth + 1
    wide = MotionVAENet(VAEConfig(**{**kept.config.to_dict(), "bandwidth": bands}))
    wide.load_state_dict(wide.widened_state(kept.net.state_dict(), kept.config.bandwidth))
    z, frames = torch.randn(3, kept.latent_dim), torch.linspace(0, 127, 50)
    with torch.no_grad():
        a, b = kept.net.decode(z, frames), wide.decode(z, frames)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    cfg = VAETrainConfig(**{**base.__dict__, "decoder_only": True, "bandwidth": bands, "lr": 1e-2})
    train_vae(data_dir, tmp_path / "wide", cfg, progress=False, init=tmp_path / "first" / "best")
    new = MotionVAE.from_pretrained(tmp_path / "wide" / "best")
    assert new.config.bandwidth == bands
    added = new.net.local_layers[0].w_t.weight[:, 2 * kept.config.bandwidth:]
    assert added.abs().max() > 0, "the added bands did not train"
    train_vae(data_dir, tmp_path / "wide", VAETrainConfig(**{**cfg.__dict__, "bandwidth": None, "max_steps": 3}),
              resume=True, progress=False, init=tmp_path / "first" / "best")
    assert MotionVAE.from_pretrained(tmp_path / "wide" / "last").config.bandwidth == bands
    with pytest.raises(CheckpointError, match="--bandwidth: .* fewer bands"):
        train_vae(data_dir, tmp_path / "narrow", VAETrainConfig(**{**cfg.__dict__, "bandwidth": bands - 2}),
                  progress=False, init=tmp_path / "first" / "best")


def test_detail_term_is_the_gap_in_mean_jerk_per_joint_and_span(data):
    """``detail``: per joint and span of ``detail_span`` jerk frames inside the real frames,
    |mean jerk of the decoded - of the real positions| (float64 reference), averaged; a span of the
    whole window is one amount per window and joint."""
    from ninb.ops.fk import positions_from_global

    torch.manual_seed(0)
    model = MotionVAE.from_preset("tiny", data["skeleton"], data["stats"]).eval()
    valid = torch.tensor([128, 90, 128, 40])
    f = place_batch(model, window_cache(model, data["q"], data["r"], valid), torch.tensor([0, 10, 50, 2]))
    with torch.no_grad():
        mu, _ = model.net.encode(f["lx"], f["gx"])
        out = model.net.decode(mu, torch.arange(128).float())
        p = positions_from_global(out["rot6"], model.offsets, model.parents).double().numpy()
    g = f["pos"].double().numpy()
    n = valid.numpy()

    def jerk(x, b):  # (T_b - 3, J) over the real frames of window b
        y = x[b, : n[b]]
        return np.abs(y[3:] - 3 * y[2:-1] + 3 * y[1:-2] - y[:-3]).sum(-1)

    for span in (9, 125):
        gaps = []
        for b in range(len(n)):
            jp, jg = jerk(p, b), jerk(g, b)
            for s in range(len(jp) - span + 1):
                gaps.append(np.abs(jp[s:s + span].mean(0) - jg[s:s + span].mean(0)))
        want = np.mean(np.concatenate(gaps))
        cfg = VAETrainConfig(preset="tiny", detail_span=span)
        with torch.no_grad():
            got = vae_losses(model, f, cfg, None, torch.Generator().manual_seed(0), sample=False)["detail"]
        assert float(got) == pytest.approx(want, rel=1e-4), span
        assert want > 0
