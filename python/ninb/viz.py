"""Stick-figure previews (GIF) of motions, keyframes highlighted. Uses Pillow only.

The GIF is streamed: each frame is drawn, encoded and written before the next one, so memory
stays at one frame whatever the number of samples or frames (Pillow's ``save_all`` keeps
every frame until the end). Motions are tiled in a grid of at most :data:`MAX_TILES`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
from PIL import GifImagePlugin, Image, ImageDraw

from .errors import NinbError, NinbValueError
from .motion import Motion

__all__ = ["render_gif", "gif_delays", "MAX_TILES", "MIN_DELAY_CS"]

MAX_TILES = 64  # more samples than this: the first 64 are shown (a 64-tile frame is 2560 x 2560)
_COLUMNS = 8
# browsers and most viewers replace delays under 2/100 s by 1/10 s, so faster motions drop frames
MIN_DELAY_CS = 2
_PALETTE = [250, 250, 250, 60, 60, 60, 210, 40, 40, 40, 80, 200]  # background, text, keyframe, in-between
_BG, _TEXT, _KEY, _POSE = range(4)


def gif_delays(n_frames: int, fps: float) -> List[int]:
    """Per-frame GIF delays in 1/100 s whose running sum tracks ``k / fps`` to the nearest
    centisecond, so the average frame time is ``1 / fps`` (a constant ``round(100 / fps)``
    plays 30 fps 11 % fast). Requires ``fps <= 100 / MIN_DELAY_CS``; see :func:`_frame_step`."""
    if not (math.isfinite(fps) and fps > 0):
        raise NinbValueError(f"fps: expected a positive finite frame rate, got {fps!r}")
    edges = [int(math.floor(100.0 * k / fps + 0.5)) for k in range(n_frames + 1)]
    return [max(1, b - a) for a, b in zip(edges[:-1], edges[1:])]


def _frame_step(fps: float) -> int:
    """Show every k-th frame so that a frame lasts at least MIN_DELAY_CS."""
    return max(1, math.ceil(fps * MIN_DELAY_CS / 100.0 - 1e-9))


def _project(pos: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """World (…, 3) Y-up -> screen (…, 2) for an orthographic camera."""
    c, s = np.cos(yaw), np.sin(yaw)
    x = c * pos[..., 0] - s * pos[..., 2]
    z = s * pos[..., 0] + c * pos[..., 2]
    y = np.cos(pitch) * pos[..., 1] - np.sin(pitch) * z
    return np.stack([x, y], -1)


def render_gif(motions: Sequence[Motion], path: os.PathLike, key_frames: Optional[Sequence[int]] = None,
               size: int = 320, yaw: float = 0.6, pitch: float = 0.25, overwrite: bool = False) -> Path:
    """Render motions side by side into an animated GIF at their frame rate; keyframe poses in red.

    The file is written under a temporary name and renamed at the end (an error or Ctrl-C
    leaves no partial GIF). Refuses to overwrite ``path`` unless ``overwrite``. Motions faster
    than 50 fps are shown at every k-th frame (a frame is red when a keyframe falls in it).
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise NinbError(f"{p}: exists; pass overwrite=True to replace it")
    if not motions:
        raise NinbError("render_gif: no motions")
    if not (isinstance(size, int) and 16 <= size <= 2048):
        raise NinbValueError(f"size: expected an integer tile size in [16, 2048] pixels, got {size!r}")
    shown = list(motions[:MAX_TILES])
    keys = set(int(k) for k in (key_frames or []))
    screen = [_project(m.global_positions(), yaw, pitch) for m in shown]
    lo = np.min([s.reshape(-1, 2).min(0) for s in screen], 0)
    hi = np.max([s.reshape(-1, 2).max(0) for s in screen], 0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise NinbValueError("render_gif: the motions hold non-finite positions")
    span = float((hi - lo).max()) * 1.1 + 1e-6
    centre = (lo + hi) / 2
    n_frames = max(m.n_frames for m in shown)
    fps = float(shown[0].fps)
    step = _frame_step(fps)
    starts = list(range(0, n_frames, step))
    delays = gif_delays(len(starts), fps / step)
    cols = min(_COLUMNS, len(shown))
    rows = math.ceil(len(shown) / cols)
    note = f"first {len(shown)} of {len(motions)}" if len(motions) > len(shown) else ""

    def draw(t: int) -> Image.Image:
        img = Image.new("P", (size * cols, size * rows), _BG)
        img.putpalette(_PALETTE + [0] * (768 - len(_PALETTE)))
        d = ImageDraw.Draw(img)
        for i, (m, sc) in enumerate(zip(shown, screen)):
            ox, oy = (i % cols) * size, (i // cols) * size
            tt = min(t, m.n_frames - 1)
            xy = (sc[tt] - centre) / span * size * 0.9
            xy = np.stack([xy[:, 0] + size / 2 + ox, oy + size / 2 - xy[:, 1]], -1)
            is_key = any(k in keys for k in range(tt, min(tt + step, m.n_frames)))
            for j, par in enumerate(m.skeleton.parents):
                if par >= 0:
                    d.line([tuple(xy[par]), tuple(xy[j])], fill=_KEY if is_key else _POSE, width=3)
            d.text((ox + 6, oy + 6), f"{m.name or i}  f{tt}", fill=_TEXT)
        if note:
            d.text((6, size * rows - 16), note, fill=_TEXT)
        return img

    tmp = p.with_name(f".{p.name}.{os.getpid()}.partial")
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(tmp, "wb") as f:
            first = draw(starts[0])
            header, _ = GifImagePlugin.getheader(first, None, {"loop": 0})
            for chunk in header:
                f.write(chunk)
            for k, t in enumerate(starts):
                frame = first if k == 0 else draw(t)
                for chunk in GifImagePlugin.getdata(frame, duration=10 * delays[k], disposal=1):
                    f.write(chunk)
            f.write(b";")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return p
