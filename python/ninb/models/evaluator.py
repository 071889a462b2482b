"""The motion evaluator: a temporal-conv encoder that classifies content and style of 128-frame windows.

It is trained separately from the generative model (``ninb train evaluator``); its penultimate
**256-D** embedding is the feature space of FID, Diversity and Multimodality, and its content
accuracy on generated motions is our semantic-consistency score (the analogue of R-precision).

Per-frame input (``C = 12 J + 10`` channels for J joints), computed from (local_rot, root_pos) with
the evaluator's own skeleton, the same quantities as :func:`ninb.data.representation.compute_features`:

* root-relative joint positions (J*3) and their velocities (J*3),
* root-relative global joint rotations, 6D (J*6),
* the root's global orientation, 6D (6), its velocity (3) and its height (1).

Channels are normalised with the mean/std of the training split, stored in the checkpoint, so
normalisation always comes from the model and never from the data being scored.

Network: 4 Conv1d layers (kernel 5, GELU; strides 2, 1, 2, 2; widths 128, 128, 192, 256), mean and
max pooling over time, ``Linear(512, 256)`` = the embedding, then GELU, dropout and one linear head
each for content and style.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .._config import StrictConfig, option
from ..checkpoint import load_checkpoint, load_state, save_checkpoint
from ..data.representation import finite_velocity
from ..errors import CheckpointError, ShapeError
from ..motion import Skeleton
from ..ops.fk import fk_matrices
from ..ops.geometry import matrix_to_6d, quat_to_matrix
from .hub import resolve_model_dir

__all__ = ["EvaluatorConfig", "Evaluator", "evaluator_channels", "EVALUATOR_KIND"]

EVALUATOR_KIND = "ninb.evaluator"


def evaluator_channels(n_joints: int) -> int:
    return 12 * n_joints + 10


@dataclass
class EvaluatorConfig(StrictConfig):
    """Sizes of the evaluator (checked on construction; ``from_dict`` rejects unknown keys)."""

    n_joints: int = option(lo=1, hi=10_000)
    n_content: int = option(lo=1, hi=1_000_000)
    n_style: int = option(lo=1, hi=1_000_000)
    widths: List[int] = option(default_factory=lambda: [128, 128, 192, 256], lo=1, hi=1_000_000)
    strides: List[int] = option(default_factory=lambda: [2, 1, 2, 2], lo=1, hi=64)
    kernel: int = option(5, lo=1, hi=1000)
    embed_dim: int = option(256, lo=1, hi=1_000_000)
    dropout: float = option(0.2, lo=0.0, hi=0.99)
    window: int = option(128, lo=1, hi=100_000)
    fps: float = option(30.0, lo=0.0, lo_open=True, hi=10_000.0)


class Evaluator(nn.Module):
    """Content/style classifier whose penultimate layer is the evaluation embedding."""

    def __init__(
        self,
        config: EvaluatorConfig,
        skeleton: Skeleton,
        feature_mean: Optional[np.ndarray] = None,
        feature_std: Optional[np.ndarray] = None,
        content_labels: Optional[Sequence[str]] = None,
        style_labels: Optional[Sequence[str]] = None,
        feet: Optional[Sequence[int]] = None,
    ) -> None:
        super().__init__()
        if skeleton.n_joints != config.n_joints:
            raise ShapeError(f"evaluator: config has {config.n_joints} joints, skeleton {skeleton.n_joints}")
        if len(config.widths) != len(config.strides):
            raise ShapeError("evaluator: widths and strides differ in length")
        self.config = config
        self.skeleton = skeleton
        self.content_labels = list(content_labels or [str(i) for i in range(config.n_content)])
        self.style_labels = list(style_labels or [str(i) for i in range(config.n_style)])
        self.feet = list(feet) if feet is not None else skeleton.foot_joints()
        c = evaluator_channels(config.n_joints)
        self.register_buffer("feature_mean", torch.as_tensor(np.zeros(c) if feature_mean is None else feature_mean,
                                                             dtype=torch.float32).reshape(c))
        self.register_buffer("feature_std", torch.as_tensor(np.ones(c) if feature_std is None else feature_std,
                                                            dtype=torch.float32).reshape(c))
        self.register_buffer("offsets", torch.as_tensor(skeleton.offsets, dtype=torch.float32))
        self._offsets_np = np.asarray(skeleton.offsets, dtype=np.float64)
        layers: List[nn.Module] = []
        cin = c
        for w, s in zip(config.widths, config.strides):
            layers += [nn.Conv1d(cin, w, config.kernel, stride=s, padding=config.kernel // 2), nn.GELU()]
            cin = w
        self.conv = nn.Sequential(*layers)
        self.proj = nn.Linear(2 * cin, config.embed_dim)
        self.drop = nn.Dropout(config.dropout)
        self.content_head = nn.Linear(config.embed_dim, config.n_content)
        self.style_head = nn.Linear(config.embed_dim, config.n_style)

    @property
    def embed_dim(self) -> int:
        return self.config.embed_dim

    # --- features --------------------------------------------------------------------
    def raw_features(self, local_rot: torch.Tensor, root_pos: torch.Tensor) -> torch.Tensor:
        """(B, T, J, 4) xyzw quaternions + (B, T, 3) root positions -> (B, T, C) unnormalised."""
        if local_rot.ndim != 4 or local_rot.shape[2:] != (self.config.n_joints, 4):
            raise ShapeError(f"local_rot: expected (B, T, {self.config.n_joints}, 4), got {tuple(local_rot.shape)}")
        if root_pos.shape != local_rot.shape[:2] + (3,):
            raise ShapeError(f"root_pos: expected {tuple(local_rot.shape[:2]) + (3,)}, got {tuple(root_pos.shape)}")
        lr = local_rot.to(self.offsets.dtype)
        rp = root_pos.to(self.offsets.dtype)
        b, t, j = lr.shape[:3]
        if torch.is_grad_enabled() and (lr.requires_grad or rp.requires_grad):
            # differentiable path (pure torch FK)
            mats = quat_to_matrix(lr)
            unified = torch.cat([torch.eye(3, dtype=mats.dtype).expand(b, t, 1, 3, 3), mats[:, :, 1:]], dim=2)
            pos, glob = fk_matrices(unified, torch.zeros_like(rp), self.offsets, self.skeleton.parents)
            rot6, root6 = matrix_to_6d(glob), matrix_to_6d(mats[:, :, 0])
        else:
            # native FK (multithreaded Rust): root-relative = root rotation identity, no translation
            from ..kinematics import forward_kinematics
            from ..rotations import quat_to_6d

            q = lr.detach().cpu().numpy().copy()
            root6 = torch.from_numpy(quat_to_6d(q[:, :, 0]))
            q[:, :, 0] = (0.0, 0.0, 0.0, 1.0)
            p, g = forward_kinematics(q, np.zeros((b, t, 3), np.float32), self._offsets_np, self.skeleton.parents)
            pos = torch.from_numpy(p)
            rot6 = torch.from_numpy(quat_to_6d(g))
        return torch.cat(
            [pos.reshape(b, t, -1), finite_velocity(pos, self.config.fps).reshape(b, t, -1),
             rot6.reshape(b, t, -1), root6, finite_velocity(rp, self.config.fps), rp[..., 1:2]], dim=-1)

    def features(self, local_rot: torch.Tensor, root_pos: torch.Tensor) -> torch.Tensor:
        """Normalised (B, T, C) network input."""
        return (self.raw_features(local_rot, root_pos) - self.feature_mean) / self.feature_std

    # --- network ---------------------------------------------------------------------
    def forward_features(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Normalised (B, T, C) -> (embedding (B, E), content logits, style logits)."""
        h = self.conv(x.transpose(1, 2))
        emb = self.proj(torch.cat([h.mean(-1), h.amax(-1)], dim=-1))
        z = self.drop(F.gelu(emb))
        return emb, self.content_head(z), self.style_head(z)

    def forward(self, local_rot: torch.Tensor, root_pos: torch.Tensor):
        return self.forward_features(self.features(local_rot, root_pos))

    @torch.no_grad()
    def score(self, local_rot, root_pos, batch: int = 512) -> Dict[str, np.ndarray]:
        """Embeddings and logits of many windows in eval mode, in chunks: numpy arrays
        ``embedding`` (N, E), ``content_logits`` (N, Cc), ``style_logits`` (N, Cs)."""
        was = self.training
        self.eval()
        lr = torch.as_tensor(np.asarray(local_rot) if not torch.is_tensor(local_rot) else local_rot)
        rp = torch.as_tensor(np.asarray(root_pos) if not torch.is_tensor(root_pos) else root_pos)
        outs: Dict[str, list] = {"embedding": [], "content_logits": [], "style_logits": []}
        try:
            for i in range(0, lr.shape[0], batch):
                e, c, s = self(lr[i:i + batch].float(), rp[i:i + batch].float())
                outs["embedding"].append(e.numpy())
                outs["content_logits"].append(c.numpy())
                outs["style_logits"].append(s.numpy())
        finally:
            self.train(was)
        if not outs["embedding"]:
            return {"embedding": np.zeros((0, self.embed_dim), np.float32),
                    "content_logits": np.zeros((0, self.config.n_content), np.float32),
                    "style_logits": np.zeros((0, self.config.n_style), np.float32)}
        return {k: np.concatenate(v) for k, v in outs.items()}

    def embed(self, local_rot, root_pos) -> torch.Tensor:
        """(B, E) evaluation embedding (eval mode, no grad)."""
        return torch.from_numpy(self.score(local_rot, root_pos)["embedding"])

    def classify(self, local_rot, root_pos) -> Tuple[torch.Tensor, torch.Tensor]:
        """(content logits (B, Cc), style logits (B, Cs)) (eval mode, no grad)."""
        s = self.score(local_rot, root_pos)
        return torch.from_numpy(s["content_logits"]), torch.from_numpy(s["style_logits"])

    # --- statistics ------------------------------------------------------------------
    @torch.no_grad()
    def fit_normalisation(self, local_rot: torch.Tensor, root_pos: torch.Tensor, batch: int = 256,
                          min_std: float = 1e-2) -> None:
        """Set the feature mean/std from training windows (floored std for constant channels)."""
        s = torch.zeros(self.feature_mean.shape, dtype=torch.float64)
        s2 = torch.zeros_like(s)
        n = 0
        for i in range(0, local_rot.shape[0], batch):
            f = self.raw_features(local_rot[i:i + batch], root_pos[i:i + batch]).double().reshape(-1, s.shape[0])
            s += f.sum(0)
            s2 += (f * f).sum(0)
            n += f.shape[0]
        mean = s / max(n, 1)
        std = (s2 / max(n, 1) - mean * mean).clamp_min(0).sqrt().clamp_min(min_std)
        self.feature_mean.copy_(mean.float())
        self.feature_std.copy_(std.float())

    # --- persistence -----------------------------------------------------------------
    def save(self, directory: os.PathLike, meta: Optional[dict] = None) -> Path:
        net = {k: v for k, v in self.state_dict().items() if k not in ("feature_mean", "feature_std", "offsets")}
        stats = {"feature_mean": self.feature_mean, "feature_std": self.feature_std}
        return save_checkpoint(
            directory, EVALUATOR_KIND, self.config.to_dict(), {"evaluator": net, "evaluator_stats": stats},
            meta={"skeleton": self.skeleton.to_dict(), "content_labels": self.content_labels,
                  "style_labels": self.style_labels, "feet": self.feet, "embedding_size": self.embed_dim,
                  **(meta or {})},
        )

    @classmethod
    def from_pretrained(cls, name_or_dir: Union[str, os.PathLike]) -> "Evaluator":
        """Load a checkpoint folder, or a shipped model name (``weights/<name>/evaluator``)."""
        d = resolve_model_dir(name_or_dir, "evaluator")
        doc, files = load_checkpoint(d, EVALUATOR_KIND)
        try:
            cfg = EvaluatorConfig.from_dict(doc["config"])
            meta = doc["meta"]
            st = files["evaluator_stats"]
            model = cls(cfg, Skeleton.from_dict(meta["skeleton"]), st["feature_mean"].numpy(), st["feature_std"].numpy(),
                        meta.get("content_labels"), meta.get("style_labels"), meta.get("feet"))
            net = files["evaluator"]
        except (KeyError, TypeError, ValueError, ShapeError) as e:
            raise CheckpointError(f"{d}: evaluator config or statistics incomplete ({e!r})") from None
        net = dict(net)
        net["feature_mean"], net["feature_std"], net["offsets"] = model.feature_mean, model.feature_std, model.offsets
        load_state(model, net, str(d))
        model.meta = meta
        model.eval()
        return model
