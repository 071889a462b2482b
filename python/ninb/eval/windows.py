"""The evaluated windows: their joint positions, the foot joints skating is measured on, the
evaluator's view of their labels, and the checks that a prepared dataset fits the model."""

from __future__ import annotations

import os
from typing import List, Optional, Sequence

import numpy as np
import torch

from ..errors import NinbError
from ..motion import same_fps
from .scores import accuracy_topk

__all__ = ["window_positions", "skating_joints", "label_map", "accuracy", "check_data"]


def window_positions(local_rot, root_pos, offsets, parents, batch: int = 2048) -> np.ndarray:
    """Global joint positions (N, T, J, 3) float32 metres by (native) FK, in chunks."""
    from ..kinematics import forward_kinematics

    lr = local_rot.detach().cpu().numpy() if torch.is_tensor(local_rot) else np.asarray(local_rot)
    rp = root_pos.detach().cpu().numpy() if torch.is_tensor(root_pos) else np.asarray(root_pos)
    off = offsets.detach().cpu().numpy() if torch.is_tensor(offsets) else np.asarray(offsets)
    out = [forward_kinematics(lr[i:i + batch].astype(np.float32), rp[i:i + batch].astype(np.float32),
                              off.astype(np.float64), parents)[0] for i in range(0, lr.shape[0], batch)]
    return np.concatenate(out) if out else np.zeros((0,) + lr.shape[1:3] + (3,), np.float32)


def skating_joints(parents, feet: Sequence[int]) -> List[int]:
    """The distal joints of the foot set (toes when feet and toes are listed): one per foot, the
    joints nearest the ground, as HumanML3D's feet 10/11 are. ``mode="both"`` needs every listed
    joint in contact, which an ankle 12 cm above the floor never is."""
    feet = [int(f) for f in feet]
    par = [int(p) for p in np.asarray(parents)]
    leaves = [f for f in feet if not any(par[g] == f for g in feet)]
    return leaves or feet


def label_map(data_labels: Sequence[str], model_labels: Sequence[str], values: np.ndarray) -> np.ndarray:
    """Data label indices -> the evaluator's indices by name (-1 where the evaluator lacks the label)."""
    lut = np.array([list(model_labels).index(n) if n in model_labels else -1 for n in data_labels] or [-1])
    return lut[np.asarray(values, dtype=np.int64)]


def accuracy(logits: np.ndarray, labels: np.ndarray, k: int) -> Optional[float]:
    """Top-``k`` accuracy over the windows whose label the evaluator knows (None: it knows none)."""
    known = labels >= 0
    return accuracy_topk(logits[known], labels[known], k) if known.any() else None


def check_data(pipe, ds, data_dir: os.PathLike) -> None:
    """The dataset's skeleton is the model's and its windows run at the model's frame rate."""
    sk = getattr(pipe, "skeleton", None)
    if sk is not None and (list(sk.names) != list(ds.skeleton.names)
                           or list(np.asarray(sk.parents)) != list(np.asarray(ds.skeleton.parents))):
        raise NinbError(f"--data: {data_dir} has skeleton {ds.skeleton.names[:4]}... ({ds.skeleton.n_joints} joints), "
                        f"the model {list(sk.names)[:4]}... ({len(sk.names)} joints); one skeleton per model")
    fps = float(getattr(pipe, "fps", 30.0))
    if not same_fps(fps, 30.0):
        raise NinbError(f"model runs at {fps} fps; the protocol's windows are 30 fps")
