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

    @property
    def source_names(self) -> list:
        """The sources ``ninb data prepare`` read, in the order it was given them (manifest ``sources``)."""
        return [s["path"] for s in self.manifest.get("sources", [])] or list(self.manifest.get("source", []))

    def sources(self) -> torch.Tensor:
        """(N,) int64: each window's source, an index into :attr:`source_names`."""
        per_clip = torch.tensor([int(c.get("source", 0)) for c in self.manifest["clips"]], dtype=torch.long)
        return per_clip[self.clip.long()]

    def window_weights(self, source_weights) -> torch.Tensor:
        """(N,) float64 drawing weights of the windows: source ``i``'s windows weigh
        ``source_weights[i]`` each (one positive factor per source, :attr:`source_names`' order)."""
        names = self.source_names
        if len(source_weights) != max(1, len(names)):
            raise NinbError(f"--source-weights: {len(source_weights)} factor(s) for the {max(1, len(names))} "
                            f"source(s) of this prepared data ({', '.join(names) or 'one source'}); give one per source")
        return torch.tensor([float(w) for w in source_weights], dtype=torch.float64)[self.sources()]

    def batch(self, idx: torch.Tensor):
        return self.local_rot[idx], self.root_pos[idx]
