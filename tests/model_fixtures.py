"""A tiny in-betweening model folder (``vae/``, ``dit/``, ``model.json``) for the tests.

The VAE is the ``tiny`` preset on the Bandai skeleton with feature statistics of a
fixture walk (random ReLU weights, whose decodings vary with the latent); the DiT is the ``tiny``
preset with its adaLN-Zero / output layers re-initialised randomly (a zero-initialised DiT would
predict z0 = 0 for every input). Neither is trained: tests that need a trained model's behaviour
use the shipped ``bandai-small``. ``model.json``
carries demo poses taken from a fixture, as a shipped model card does.

The session fixtures ``tiny_model_dir`` / ``tiny_pipe`` live in ``conftest.py`` (every test
module sees them without importing anything); this module holds the plain helpers they use.
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Dict

import numpy as np
import torch

import ninb as _ninb
from data_paths import fixture
from ninb.data.prepare import feature_stats
from ninb.diffusion import NoiseSchedule
from ninb.guidance import key_feature_dim
from ninb.io.bvh import load_bvh
from ninb.models import dit_from_preset
from ninb.motion import Motion
from ninb.models.dit import save_dit
from ninb.models.vae import MotionVAE

WALK = fixture("dataset-2_walk_normal_003.bvh")
SCALE = 0.01

# the folder holding the `ninb` package actually under test (the source tree in development,
# site-packages after `pip install .`), so subprocesses import the same build
PYTHON_DIR = Path(_ninb.__file__).resolve().parent.parent

_CACHE: Dict[str, object] = {}


def require_fixture(path: Path) -> Path:
    assert path.is_file(), f"BVH fixture {path} not found (set NINB_DATA to the shared data folder)"
    return path


def smooth_miss(m: Motion, deg: float = 3.0, root: float = 0.02, seed: int = 0) -> Motion:
    """A real clip with smooth low-frequency errors (``deg`` degrees per joint, ``root`` metres of
    root), the way a sampled in-between misses its keys."""
    from ninb.rotations import axis_angle_to_quat, quat_mul

    rng = np.random.default_rng(seed)
    t = np.arange(m.n_frames)[:, None] / m.n_frames
    aa = np.zeros((m.n_frames, m.n_joints, 3))
    off = np.zeros((m.n_frames, 3))
    for k in (1, 2, 3):
        amp = rng.normal(0, np.deg2rad(deg) / k, (m.n_joints, 3))  # drawn before the phase, as always
        aa += amp * np.sin(2 * np.pi * k * t[..., None] + rng.uniform(0, 6.3, (m.n_joints, 3)))
        off += rng.normal(0, root / k, 3) * np.sin(2 * np.pi * k * t + rng.uniform(0, 6.3, 3))
    return Motion(m.skeleton, quat_mul(axis_angle_to_quat(aa), m.local_rot), m.root_pos + off, m.fps, m.scale,
                  m.units, m.name)


def walk_motion() -> Motion:
    if "walk" not in _CACHE:
        _CACHE["walk"] = load_bvh(require_fixture(WALK), scale=SCALE)
    return _CACHE["walk"].copy()  # type: ignore[union-attr]


def _windows(m: Motion, t: int = 128, stride: int = 64):
    starts = range(0, m.n_frames - t + 1, stride)
    rot = np.stack([m.local_rot[s : s + t] for s in starts])
    root = np.stack([m.canonicalize(frame=s).root_pos[s : s + t] for s in starts])
    return rot, root


def build_tiny_model(directory: Path, seed: int = 0) -> Path:
    """Write a tiny model folder into ``directory`` and return it."""
    torch.manual_seed(seed)
    m = walk_motion()
    sk = m.skeleton
    rot, root = _windows(m)
    stats = feature_stats(rot, root, sk, 30.0)
    vae = MotionVAE.from_preset("tiny", sk, stats, activation="relu")  # random-init SiLU varies too little with z for the seed tests
    vae.file_scale = SCALE
    vae.save(directory / "vae")

    dit = dit_from_preset("tiny", vae.latent_dim, key_feature_dim(sk.n_joints))
    with torch.no_grad():
        layers = [blk.adaLN_modulation[-1] for blk in dit.blocks] + [dit.final.adaLN_modulation[-1], dit.final.linear]
        for lin in layers:
            torch.nn.init.normal_(lin.weight, std=0.05)
            torch.nn.init.normal_(lin.bias, std=0.05)
    save_dit(dit, directory / "dit", NoiseSchedule())

    # the motion-space baselines, untrained but with the walk's feature statistics and outputs
    # that vary with their inputs (zero-initialised output layers would return the mean)
    from ninb.models.frames import frame_features, frame_model_from_preset, save_frame_model

    x = frame_features(torch.as_tensor(rot, dtype=torch.float32), torch.as_tensor(root, dtype=torch.float32))
    for kind in ("condmdi", "tst"):
        fm = frame_model_from_preset(kind, "tiny", sk.n_joints, 128)
        with torch.no_grad():
            fm.feat_mean.copy_(x.reshape(-1, x.shape[-1]).mean(0))
            fm.feat_std.copy_(x.reshape(-1, x.shape[-1]).std(0).clamp_min(1e-2))
            for mod in fm.modules():
                if isinstance(mod, torch.nn.Linear) and mod.out_features == x.shape[-1]:
                    torch.nn.init.normal_(mod.weight, std=0.02)
        save_frame_model(fm, directory / kind, schedule=NoiseSchedule().to_dict() if kind == "condmdi" else None)
    # the MMM baseline: an untrained tiny transformer over a tiny VQ-VAE whose codebook holds encoder
    # outputs of the walk (one training-mode pass), so the decoded codes differ
    from ninb.models.mmm import MMM, save_mmm
    from ninb.ops.geometry import quat_to_matrix

    vq = MotionVAE.from_preset("vq-tiny", sk, stats)
    vq.file_scale = SCALE
    vq.net.train()
    with torch.no_grad():
        lx, gx = vq.normalized_inputs(vq.features(quat_to_matrix(torch.as_tensor(rot, dtype=torch.float32)),
                                                  torch.as_tensor(root, dtype=torch.float32)))
        vq.net.quantize(vq.net.encode_continuous(lx, gx))
    vq.net.eval()
    save_mmm(MMM.from_preset("tiny", vq), directory / "mmm")

    poses = [{"local_rot": m.local_rot[f].tolist(), "root_pos": m.root_pos[f].tolist()} for f in (0, 60)]
    card = {"name": "tiny-test", "demo": {"poses": poses, "frames": [0, 40], "offset": [0.0, 0.0, 2.0]}}
    (directory / "model.json").write_text(json.dumps(card))
    return directory


def prepare_fixture_dataset(root: Path, padded_tail: bool = False) -> Path:
    """``root/data``: a prepared dataset of two fixture clips, each under three style names (and, with
    ``padded_tail``, a short run clip whose window has a padded tail), split 34/33/33 %."""
    import shutil

    from ninb.data.prepare import PrepareConfig, prepare_dataset

    src = root / "src"
    src.mkdir()
    for f in ("dataset-2_walk_normal_003.bvh", "dataset-2_wave-left-hand_normal_002.bvh"):
        content = f.split("_")[1]
        for k, s in enumerate(("normal", "happy", "angry")):
            shutil.copy(require_fixture(fixture(f)), src / f"dataset-2_{content}_{s}_{k:03d}.bvh")
    if padded_tail:
        shutil.copy(require_fixture(fixture("dataset-2_run_normal_001.bvh")), src / "dataset-2_run_normal_001.bvh")
    prepare_dataset(src, root / "data", PrepareConfig(split=(0.34, 0.33, 0.33)), progress=False)
    return root / "data"


# settings that keep every method to a fraction of a second on the tiny model
STEPS = 5
FAST = dict(dno_steps=2, dno_ode_steps=2, lo_steps=3)


def tiny_model_dir_cached(tmp_path_factory) -> Path:
    """The session's tiny model folder (built on first use)."""
    if "dir" not in _CACHE:
        _CACHE["dir"] = build_tiny_model(tmp_path_factory.mktemp("tiny_model"))
    return _CACHE["dir"]  # type: ignore[return-value]


def tiny_pipe_cached(model_dir: Path):
    """The session's InBetweener over the tiny model."""
    from ninb.pipeline import InBetweener

    if "pipe" not in _CACHE:
        _CACHE["pipe"] = InBetweener.from_pretrained(model_dir)
    return _CACHE["pipe"]


def key_error(motions, ref: Motion, frames, per_motion: bool = False):
    """The keyframe error (m) of ``motions`` against ``ref`` at ``frames``, as the product scores it
    (:func:`ninb.metrics.keyframe_error`: the mean joint error at each key, then over the keys);
    the mean over the motions, or with ``per_motion`` one value per motion."""
    from ninb.metrics import keyframe_error

    f = np.asarray(frames)
    pos = np.stack([m.global_positions()[f] for m in motions])
    gt = np.repeat(ref.global_positions()[f][None], len(motions), 0)
    err = keyframe_error(pos, gt, np.arange(len(f)))
    return err if per_motion else float(np.mean(err))


@contextmanager
def serving(app, timeout: float = 60.0):
    """A fastapi ``TestClient`` of ``app``, yielded once ``/health`` answers 200 (the model warm)."""
    from fastapi.testclient import TestClient

    with TestClient(app) as c:
        t = time.monotonic()
        while c.get("/health").status_code != 200:
            assert time.monotonic() - t < timeout, "service not ready"
            time.sleep(0.05)
        yield c
