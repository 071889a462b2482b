"""``ninb demo``: the shipped model end to end on keyframes that come with the model.

The model card (``model.json``) stores a few representative poses of its training
data. The demo places the first at the origin and the second 3 m ahead, 100
frames later, samples in-betweens, and writes BVH files and a preview GIF.
"""

from __future__ import annotations

from pathlib import Path
from typing import List

import numpy as np

from .errors import CheckpointError
from .keyframes import Keyframes
from .pipeline import InBetweener
from .viz import render_gif

__all__ = ["demo_keyframes", "run_demo"]


def demo_keyframes(pipe: InBetweener) -> Keyframes:
    demo = pipe.card.get("demo")
    if not demo or len(demo.get("poses", [])) < 2:
        raise CheckpointError(f"{pipe.directory}: model.json has no demo poses")
    poses = demo["poses"]
    frames = [int(f) for f in demo.get("frames", [0, 100])]
    rot = np.array([p["local_rot"] for p in poses[: len(frames)]], dtype=np.float64)
    root = np.array([p["root_pos"] for p in poses[: len(frames)]], dtype=np.float64)
    ahead = np.array(demo.get("offset", [0.0, 0.0, 3.0]), dtype=np.float64)
    root[-1, [0, 2]] = root[0, [0, 2]] + ahead[[0, 2]]
    # the model's file scale, so the demo BVH are written in the training data's units
    # (the skeleton's root OFFSET is kept in file units; scale 1 would mix metres and those)
    return Keyframes.from_poses(pipe.skeleton, frames, rot, root, fps=pipe.fps, scale=pipe.vae.file_scale)


def run_demo(model: str, out: Path, n_samples: int = 4, method: str = "img", steps: int = 100, seed: int = 0,
             progress: bool = True) -> List[Path]:
    pipe = InBetweener.from_pretrained(model)
    keys = demo_keyframes(pipe)
    length = int(keys.frames.max()) + 1
    samples = pipe.inbetween(keys, length=length, n_samples=n_samples, method=method, steps=steps, seed=seed,
                             progress=progress)
    out.mkdir(parents=True, exist_ok=False)
    from .io.bvh import save_bvh

    paths = []
    for i, m in enumerate(samples):
        p = out / f"demo_{method}_{i:02d}.bvh"
        save_bvh(m, p)
        paths.append(p)
    paths.append(render_gif(samples, out / "preview.gif", key_frames=keys.frames.tolist()))
    return paths
