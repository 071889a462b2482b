"""Builders for the evaluation tests: a tiny synthetic prepared dataset and a fake in-betweener.

The dataset folder has exactly the files ``ninb data prepare`` writes (train/val/test
safetensors, stats.safetensors, manifest.json). Motions are procedural walks on a 7-joint
skeleton: the content label sets the forward speed and the leg-swing frequency, the style label
the swing amplitude, so a classifier can separate them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from safetensors.numpy import save_file

from ninb.data.prepare import feature_stats
from ninb.motion import Skeleton

NAMES = ["Hips", "Spine", "Head", "UpperLeg_L", "Foot_L", "UpperLeg_R", "Foot_R"]
PARENTS = [-1, 0, 1, 0, 3, 0, 5]
OFFSETS = [[0, 0, 0], [0, 0.2, 0], [0, 0.3, 0], [0.1, -0.05, 0], [0, -0.8, 0], [-0.1, -0.05, 0], [0, -0.8, 0]]
CONTENT = ["walk", "run", "stand"]
STYLE = ["normal", "tired"]
T = 128
FPS = 30.0


def skeleton() -> Skeleton:
    return Skeleton(list(NAMES), np.asarray(PARENTS), np.asarray(OFFSETS, dtype=np.float64))


def _axis_angle_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(3,) axis, (...,) angles -> (..., 4) xyzw."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    h = 0.5 * angle[..., None]
    return np.concatenate([np.sin(h) * axis, np.cos(h)], axis=-1)


def synth_windows(content: np.ndarray, style: np.ndarray, rng: np.random.Generator):
    """(N,) labels -> local_rot (N, T, 7, 4) float32, root_pos (N, T, 3) float32."""
    n = len(content)
    t = np.arange(T) / FPS
    speed = np.array([1.2, 3.0, 0.0])[content]
    freq = np.array([1.0, 2.2, 0.3])[content]
    amp = np.array([0.45, 0.2])[style]
    phase = rng.uniform(0, 2 * np.pi, n)
    swing = amp[:, None] * np.sin(2 * np.pi * freq[:, None] * t[None] + phase[:, None])  # (N, T)
    rot = np.zeros((n, T, len(NAMES), 4))
    rot[..., 3] = 1.0
    rot[:, :, 0] = _axis_angle_quat([0, 1, 0], 0.05 * np.sin(2 * np.pi * freq[:, None] * t[None]))
    rot[:, :, 1] = _axis_angle_quat([1, 0, 0], 0.1 * amp[:, None] * np.ones_like(swing))
    rot[:, :, 3] = _axis_angle_quat([1, 0, 0], swing)
    rot[:, :, 5] = _axis_angle_quat([1, 0, 0], -swing)
    rot[:, :, 4] = _axis_angle_quat([1, 0, 0], 0.3 * np.abs(swing))
    rot[:, :, 6] = _axis_angle_quat([1, 0, 0], 0.3 * np.abs(swing))
    root = np.zeros((n, T, 3))
    root[..., 1] = 0.9 + 0.02 * np.sin(4 * np.pi * freq[:, None] * t[None])
    root[..., 2] = speed[:, None] * t[None]
    root += rng.normal(0, 0.002, root.shape)
    return rot.astype(np.float32), root.astype(np.float32)


def make_dataset(folder: Path, n_train: int = 24, n_val: int = 6, n_test: int = 12, seed: int = 0) -> Path:
    """Write a tiny prepared cache into ``folder`` and return it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sk = skeleton()
    counts = {}
    clip0 = 0
    train_arrays = None
    for split, n in (("train", n_train), ("val", n_val), ("test", n_test)):
        content = np.arange(n) % len(CONTENT)
        style = (np.arange(n) // len(CONTENT)) % len(STYLE)
        rot, root = synth_windows(content, style, rng)
        arr = {
            "local_rot": rot, "root_pos": root,
            "content": content.astype(np.int64), "style": style.astype(np.int64),
            "clip": np.arange(clip0, clip0 + n, dtype=np.int64), "start": np.zeros(n, np.int64),
            "valid": np.full(n, T, np.int64), "mirrored": np.zeros(n, np.int64),
        }
        clip0 += n
        save_file(arr, str(folder / f"{split}.safetensors"))
        counts[split] = {"clips": n, "windows": n}
        if split == "train":
            train_arrays = arr
    counts["dropped_clips"] = 0
    stats = feature_stats(train_arrays["local_rot"], train_arrays["root_pos"], sk, FPS)
    save_file(stats, str(folder / "stats.safetensors"))
    manifest = {
        "format_version": 1, "source": "synthetic", "config": {},
        "skeleton": sk.to_dict(), "feet": sk.foot_joints(), "file_scale": 1.0,
        "content_labels": CONTENT, "style_labels": STYLE, "counts": counts,
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


class FakeInBetweener:
    """Stands in for ``ninb.pipeline.InBetweener`` in protocol tests.

    ``sample_windows`` returns the ground truth it was built with (looked up by the keyframe
    content of each row) plus seeded noise whose size depends on the method, so methods differ
    and the same seed reproduces the same output.
    """

    METHOD_NOISE = {"slerp": 0.0, "latent-opt": 0.02, "dno": 0.03, "dps": 0.04, "none": 0.05, "img": 0.01,
                    "img-geo": 0.015, "img-slerp": 0.012}

    def __init__(self, gt_rot: torch.Tensor, gt_root: torch.Tensor, fps: float = FPS) -> None:
        self.gt_rot = gt_rot
        self.gt_root = gt_root
        self.skeleton = skeleton()
        self.fps = fps
        self.calls = []

    def _lookup(self, key_rot: torch.Tensor, key_root: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        idx = []
        for b in range(key_rot.shape[0]):
            m = key_mask[b]
            d = ((self.gt_root[:, m] - key_root[b, m]) ** 2).sum((-1, -2)) + \
                ((self.gt_rot[:, m] - key_rot[b, m]) ** 2).sum((-1, -2, -3))
            idx.append(int(torch.argmin(d)))
        return torch.tensor(idx)

    def sample_windows(self, key_rot, key_root, key_mask, method: str, steps: int = 100, cfg: float = 1.2,
                       seed: Optional[int] = None, **method_kwargs):
        if method not in self.METHOD_NOISE:
            raise ValueError(f"unknown method {method}")
        assert key_rot.shape[1] == T and key_mask.dtype == torch.bool
        self.calls.append((method, int(key_rot.shape[0]), steps, seed))
        idx = self._lookup(key_rot, key_root, key_mask)
        g = torch.Generator().manual_seed(0 if seed is None else int(seed))
        s = self.METHOD_NOISE[method]
        rot = self.gt_rot[idx] + s * torch.randn(self.gt_rot[idx].shape, generator=g)
        rot = rot / rot.norm(dim=-1, keepdim=True)
        root = self.gt_root[idx] + s * torch.randn(self.gt_root[idx].shape, generator=g)
        km = key_mask.unsqueeze(-1)
        root = torch.where(km, key_root, root)
        rot = torch.where(km.unsqueeze(-1), key_rot, rot)
        return rot, root


def build_model(root: Path) -> Path:
    """A tiny model folder (vae/, dit/, evaluator/ with reference statistics) on the synthetic
    skeleton of ``eval_fixtures``, loadable by name in any process (what a Ray worker does)."""
    from ninb.data.windows import WindowDataset
    from ninb.diffusion import NoiseSchedule
    from ninb.eval.reference import build_reference
    from ninb.guidance import key_feature_dim
    from ninb.models import dit_from_preset
    from ninb.models.dit import save_dit
    from ninb.models.evaluator import Evaluator, EvaluatorConfig
    from ninb.models.vae import MotionVAE

    data = make_dataset(root / "data", n_train=8, n_val=3, n_test=8)
    train = WindowDataset(data, "train")
    model = root / "model"
    torch.manual_seed(0)
    vae = MotionVAE.from_preset("tiny", train.skeleton, train.stats, activation="relu")
    vae.save(model / "vae")
    dit = dit_from_preset("tiny", vae.latent_dim, key_feature_dim(train.skeleton.n_joints))
    with torch.no_grad():  # a zero-initialised adaLN would predict z0 = 0 whatever the noise and keys
        for lin in [b.adaLN_modulation[-1] for b in dit.blocks] + [dit.final.adaLN_modulation[-1], dit.final.linear]:
            torch.nn.init.normal_(lin.weight, std=0.05)
            torch.nn.init.normal_(lin.bias, std=0.05)
    save_dit(dit, model / "dit", NoiseSchedule())
    ev = Evaluator(EvaluatorConfig(n_joints=7, n_content=3, n_style=2, widths=[16, 16, 16, 16], embed_dim=16),
                   skeleton(), content_labels=CONTENT, style_labels=STYLE)
    ev.fit_normalisation(train.local_rot, train.root_pos)
    ev.save(model / "evaluator")
    build_reference(model / "evaluator", data, split="train", kid_size=8, log=lambda *a: None)
    return model
