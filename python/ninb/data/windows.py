"""The prepared window cache (``ninb data prepare``) as a dataset, for training and evaluation."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file

from ..errors import NinbError
from ..motion import Skeleton

__all__ = ["WindowDataset"]


class WindowDataset:
    """One split of a prepared cache (``ninb data prepare``), held in memory."""

    def __init__(self, data_dir: os.PathLike, split: str) -> None:
        d = Path(data_dir)
        man = d / "manifest.json"
        if not man.is_file():
            raise NinbError(f"--data: {d} has no manifest.json; run `ninb data prepare` first")
        self.manifest = json.loads(man.read_text())
        path = d / f"{split}.safetensors"
        if not path.is_file():
            raise NinbError(f"--data: {path} is missing")
        arr = load_file(str(path))
        self.local_rot = arr["local_rot"]
        self.root_pos = arr["root_pos"]
        self.content = arr["content"]
        self.style = arr["style"]
        self.valid = arr["valid"]
        self.clip = arr["clip"]
        self.mirrored = arr["mirrored"]
        self.skeleton = Skeleton.from_dict(self.manifest["skeleton"])
        st = load_file(str(d / "stats.safetensors"))
        self.stats = {k: v.numpy() for k, v in st.items()}
        self.split = split

    def __len__(self) -> int:
        return int(self.local_rot.shape[0])

    def batch(self, idx: torch.Tensor):
        return self.local_rot[idx], self.root_pos[idx]
