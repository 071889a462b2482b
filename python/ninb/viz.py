"""Stick-figure previews (GIF) of motions, keyframes highlighted. Uses Pillow only."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from PIL import Image, ImageDraw

from .errors import NinbError
from .motion import Motion

__all__ = ["render_gif"]


def _project(pos: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """World (…, 3) Y-up -> screen (…, 2) for an orthographic camera."""
    c, s = np.cos(yaw), np.sin(yaw)
    x = c * pos[..., 0] - s * pos[..., 2]
    z = s * pos[..., 0] + c * pos[..., 2]
    y = np.cos(pitch) * pos[..., 1] - np.sin(pitch) * z
    return np.stack([x, y], -1)


def render_gif(motions: Sequence[Motion], path: os.PathLike, key_frames: Optional[Sequence[int]] = None,
               size: int = 320, yaw: float = 0.6, pitch: float = 0.25, overwrite: bool = False) -> Path:
    """Render motions side by side into an animated GIF; keyframe poses are drawn in red.

    Refuses to overwrite ``path`` unless ``overwrite``.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise NinbError(f"{p}: exists; pass overwrite=True to replace it")
    if not motions:
        raise NinbError("render_gif: no motions")
    keys = set(int(k) for k in (key_frames or []))
    pos = [m.global_positions() for m in motions]
    screen = [_project(q, yaw, pitch) for q in pos]
    allp = np.concatenate([s.reshape(-1, 2) for s in screen])
    lo, hi = allp.min(0), allp.max(0)
    span = float((hi - lo).max()) * 1.1 + 1e-6
    centre = (lo + hi) / 2
    n_frames = max(m.n_frames for m in motions)
    w = size * len(motions)
    frames = []
    for t in range(n_frames):
        img = Image.new("RGB", (w, size), (250, 250, 250))
        d = ImageDraw.Draw(img)
        for i, (m, sc) in enumerate(zip(motions, screen)):
            tt = min(t, m.n_frames - 1)
            xy = (sc[tt] - centre) / span * size * 0.9
            xy = np.stack([xy[:, 0] + size / 2 + i * size, size / 2 - xy[:, 1]], -1)
            colour = (210, 40, 40) if tt in keys else (40, 80, 200)
            for j, par in enumerate(m.skeleton.parents):
                if par >= 0:
                    d.line([tuple(xy[par]), tuple(xy[j])], fill=colour, width=3)
            d.text((i * size + 6, 6), f"{m.name or i}  f{tt}", fill=(60, 60, 60))
        frames.append(img)
    frame_ms = int(round(1000.0 / motions[0].fps))
    p.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(p, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0, optimize=False)
    return p
