"""``ninb demo``: the shipped model end to end on keyframes that come with the model.

The model card (``model.json``) stores a few representative poses of its training
data. The demo places the first at the origin and the second 3 m ahead, 100
frames later, samples in-betweens, and writes BVH files, a preview GIF (and MP4 where ffmpeg is on PATH) and a 3-D preview page.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from .errors import CheckpointError
from .keyframes import Keyframes
from .pipeline import InBetweener
from .view import write_motions_page
from .viz import ffmpeg_path, render_gif, render_mp4

__all__ = ["demo_keyframes", "run_demo"]


def demo_keyframes(pipe: InBetweener) -> Keyframes:
    """The model card's first two demo poses, the second moved ``offset`` (3 m) ahead."""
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


def run_demo(model: str, out: Path, n_samples: int = 4, method: str = "img", steps: Optional[int] = None, seed: int = 0,
             progress: bool = True, record: Optional[Dict[str, Any]] = None) -> List[Path]:
    """Sample the demo and write ``demo_<method>_NN.bvh``, ``preview.gif``, ``preview.mp4`` (where ffmpeg is on PATH), ``preview.html`` and ``run.json``
    into the new folder ``out``, all or nothing (:class:`ninb.outputs.OutputSet`).

    ``record`` adds entries to ``run.json`` (the CLI passes its options). Returns the paths
    written, ``run.json`` last.
    """
    from .io.bvh import save_bvh
    from .outputs import OutputSet, deferred_interrupts, model_record

    with OutputSet(out, overwrite=False) as s:  # checked (and staged) before loading or sampling anything
        with deferred_interrupts():  # see ninb.outputs.deferred_interrupts
            pipe = InBetweener.from_pretrained(model)
        keys = demo_keyframes(pipe)
        if steps is None:
            steps = pipe.default_steps  # the model's default sampler, recorded in run.json as sampled
        length = int(keys.frames.max()) + 1
        samples = pipe.inbetween(keys, length=length, n_samples=n_samples, method=method, steps=steps, seed=seed,
                                 progress=progress)
        for i, m in enumerate(samples):
            s.write(f"demo_{method}_{i:02d}.bvh", functools.partial(save_bvh, m))
        s.write("preview.gif", functools.partial(render_gif, samples, key_frames=keys.frames.tolist()))
        if ffmpeg_path():
            s.write("preview.mp4", functools.partial(render_mp4, samples, key_frames=keys.frames.tolist()))
        s.write("preview.html", functools.partial(write_motions_page, samples, keys=keys, title="ninb demo"))
        doc = {"command": "demo", "seed": seed, "n_samples": n_samples, "method": method, "steps": steps,
               "cfg": pipe.default_cfg(method), "length": length, "frames": keys.frames.tolist(), "fps": float(keys.fps),
               "scale": float(keys.scale),
               **model_record(model, pipe.directory), **(record or {})}
        return s.commit(doc)
