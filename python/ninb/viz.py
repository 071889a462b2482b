"""Previews of motions as pictures: an animated GIF, and an MP4 where ``ffmpeg`` is on PATH.

Each motion is drawn in its own tile in perspective, from one camera for all tiles: a ground
grid, its root trajectory on the ground (the part already walked darker), the keyframe poses
as pale red ghosts with a red dot under their root, the pose of the frame in blue (red at a
keyframe), and a timeline under it with the keys ticked. Pillow draws the frames.

Frames are streamed: each is drawn, encoded and written (to the GIF, or piped to ffmpeg)
before the next one, so memory stays at one frame whatever the number of samples or frames
(Pillow's ``save_all`` keeps every frame until the end). Motions are tiled in a grid of at
most :data:`MAX_TILES`. Files are written under a temporary name and renamed at the end.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
from PIL import GifImagePlugin, Image, ImageDraw

from .errors import NinbError, NinbValueError
from .motion import Motion

__all__ = ["render_gif", "render_mp4", "ffmpeg_path", "gif_delays", "MAX_TILES", "MIN_DELAY_CS"]

MAX_TILES = 64  # more samples than this: the first 64 are shown (a 64-tile frame is 2560 x 2560)
_COLUMNS = 8
# browsers and most viewers replace delays under 2/100 s by 1/10 s, so faster motions drop frames
MIN_DELAY_CS = 2
_COLOURS = [(250, 250, 247), (60, 60, 60), (214, 51, 108), (31, 95, 214), (218, 218, 211), (165, 165, 156),
            (160, 186, 236), (242, 182, 203), (31, 95, 214)]
_BG, _TEXT, _KEY, _POSE, _GRID, _AXIS, _PATH, _GHOST, _WALKED = range(len(_COLOURS))
_PALETTE = [c for rgb in _COLOURS for c in rgb]
_CLEAR = len(_COLOURS)  # the GIF's see-through index: pixels a frame keeps from the one before
_FOV = math.radians(40.0)
_TIMELINE = 14  # pixels under each tile's figure for its timeline (tiles of 64 pixels and more)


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


def ffmpeg_path() -> Optional[str]:
    """The ``ffmpeg`` on PATH, or None (the MP4 preview needs it)."""
    return shutil.which("ffmpeg")


def _grid_step(height: float) -> float:
    """Grid spacing in the motion's units: the power of ten nearest to a metre for a figure of
    ``height`` units (1 for metres, 100 for centimetres, 10 for the CMU unit)."""
    if not (height > 0 and math.isfinite(height)):
        return 1.0
    return float(10.0 ** round(math.log10(height / 1.6)))


class _Camera:
    """A perspective camera looking at ``target`` from ``yaw`` / ``pitch`` (radians) at ``dist``."""

    def __init__(self, target: np.ndarray, dist: float, yaw: float, pitch: float) -> None:
        back = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])
        self.eye = target + dist * back
        self.fwd = -back
        right = np.cross(self.fwd, [0.0, 1.0, 0.0])
        self.right = right / max(np.linalg.norm(right), 1e-12)
        self.up = np.cross(self.right, self.fwd)
        self.near = 0.05 * dist

    def project(self, p: np.ndarray) -> np.ndarray:
        """World (…, 3) Y-up -> image-plane (…, 2), y up."""
        d = np.asarray(p, dtype=np.float64) - self.eye
        z = np.maximum(d @ self.fwd, self.near)
        return np.stack([(d @ self.right) / z, (d @ self.up) / z], -1)


class _Preview:
    """What every frame of a preview draws: the tiles' layout and camera, projected once."""

    def __init__(self, motions: Sequence[Motion], key_frames: Optional[Sequence[int]], size: int, yaw: float,
                 pitch: float, step: int) -> None:
        if not motions:
            raise NinbError("preview: no motions")
        if not (isinstance(size, int) and 16 <= size <= 2048):
            raise NinbValueError(f"size: expected an integer tile size in [16, 2048] pixels, got {size!r}")
        self.n_given = len(motions)
        self.shown = list(motions[:MAX_TILES])
        self.keys = sorted(set(int(k) for k in (key_frames or [])))
        self.size, self.step = size, step
        world = [m.global_positions() for m in self.shown]
        if not all(np.isfinite(w).all() for w in world):
            raise NinbValueError("preview: the motions hold non-finite positions")
        every = np.concatenate([w.reshape(-1, 3) for w in world])
        lo, hi = every.min(0), every.max(0)
        self.ground = float(lo[1])
        first = world[0][0]
        height = float(first[:, 1].max() - first[:, 1].min())
        gs = _grid_step(height if height > 0 else float((hi - lo).max()))
        centre = (lo + hi) / 2
        target = np.array([centre[0], self.ground + 0.45 * (hi[1] - lo[1]), centre[2]])
        radius = 0.5 * float(np.linalg.norm(hi - lo)) + 1e-6
        cam = _Camera(target, 1.25 * radius / math.tan(_FOV / 2), yaw, pitch)
        # the ground grid: lines a grid step apart over the floor the motions cover, and a step beyond
        gx = np.arange(math.floor(lo[0] / gs) - 1, math.ceil(hi[0] / gs) + 2) * gs
        gz = np.arange(math.floor(lo[2] / gs) - 1, math.ceil(hi[2] / gs) + 2) * gs
        y = self.ground
        lines = [((x, y, gz[0]), (x, y, gz[-1])) for x in gx] + [((gx[0], y, z), (gx[-1], y, z)) for z in gz]
        grid = cam.project(np.array(lines, dtype=np.float64))
        screen = [cam.project(w) for w in world]
        paths = [cam.project(np.stack([w[:, 0, 0], np.full(len(w), y), w[:, 0, 2]], -1)) for w in world]
        # fit the figures and their paths to the tile (the grid may run past its edges)
        pts = np.concatenate([s.reshape(-1, 2) for s in screen] + paths)
        slo, shi = pts.min(0), pts.max(0)
        self.timeline = _TIMELINE if size >= 64 else 0
        room = size - self.timeline
        scale = 0.9 * min(size / max(shi[0] - slo[0], 1e-9), room / max(shi[1] - slo[1], 1e-9))
        mid = (slo + shi) / 2

        def to_px(a: np.ndarray) -> np.ndarray:
            return np.stack([(a[..., 0] - mid[0]) * scale + size / 2, room / 2 - (a[..., 1] - mid[1]) * scale], -1)

        self.grid = to_px(grid)
        self.axis_x = int(np.argmin(np.abs(gx))) if gx[0] <= 0 <= gx[-1] else -1
        self.axis_z = len(gx) + int(np.argmin(np.abs(gz))) if gz[0] <= 0 <= gz[-1] else -1
        self.screen = [to_px(s) for s in screen]
        self.paths = [to_px(p) for p in paths]
        self.depth = [(w - cam.eye) @ cam.fwd for w in world]  # far bones are drawn first
        self.n_frames = max(m.n_frames for m in self.shown)
        cols = min(_COLUMNS, len(self.shown))
        self.cols, self.rows = cols, math.ceil(len(self.shown) / cols)
        self.note = f"first {len(self.shown)} of {self.n_given}" if self.n_given > len(self.shown) else ""

    def frame(self, t: int, mode: str) -> Image.Image:
        """The picture at frame ``t`` (``mode`` "P" with the palette, or "RGB")."""
        size = self.size
        w, h = size * self.cols, size * self.rows
        if mode == "P":
            img = Image.new("P", (w, h), _BG)
            img.putpalette(_PALETTE + [0] * (768 - len(_PALETTE)))
            col: Callable[[int], Union[int, Tuple[int, ...]]] = lambda c: c  # noqa: E731
        else:
            img = Image.new("RGB", (w, h), _COLOURS[_BG])
            col = lambda c: _COLOURS[c]  # noqa: E731
        d = ImageDraw.Draw(img)
        thick = max(1, round(size / 110))
        for i, m in enumerate(self.shown):
            ox, oy = (i % self.cols) * size, (i // self.cols) * size
            off = np.array([ox, oy])
            for k, seg in enumerate(self.grid):
                a, b = seg + off
                axis = k in (self.axis_x, self.axis_z)
                d.line([tuple(a), tuple(b)], fill=col(_AXIS if axis else _GRID), width=1)
            tt = min(t, m.n_frames - 1)
            path = self.paths[i] + off
            if len(path) > 1:
                d.line([tuple(p) for p in path], fill=col(_PATH), width=thick)
                if tt > 0:
                    d.line([tuple(p) for p in path[:tt + 1]], fill=col(_WALKED), width=thick)
            sc, parents = self.screen[i], m.skeleton.parents
            r = max(1, thick + 1)
            for k in self.keys:
                if k >= m.n_frames:
                    continue
                xy = sc[k] + off
                for j, par in enumerate(parents):
                    if par >= 0:
                        d.line([tuple(xy[par]), tuple(xy[j])], fill=col(_GHOST), width=1)
                cx, cy = path[k]
                d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=col(_KEY))
            is_key = any(k in self.keys for k in range(tt, min(tt + self.step, m.n_frames)))
            xy = sc[tt] + off
            bones = [j for j, par in enumerate(parents) if par >= 0]
            dep = self.depth[i][tt]
            for j in sorted(bones, key=lambda j: -(dep[j] + dep[parents[j]])):
                d.line([tuple(xy[parents[j]]), tuple(xy[j])], fill=col(_KEY if is_key else _POSE), width=thick + 2)
            if size >= 64:
                d.text((ox + 6, oy + 6), f"{m.name or i}  f{tt}", fill=col(_TEXT))
            if self.timeline:
                y0, x0, x1 = oy + size - self.timeline // 2 - 1, ox + 8, ox + size - 8
                last = max(1, m.n_frames - 1)
                d.line([(x0, y0), (x1, y0)], fill=col(_AXIS), width=1)
                for k in self.keys:
                    if k < m.n_frames:
                        x = x0 + (x1 - x0) * k / last
                        d.line([(x, y0 - 4), (x, y0 + 4)], fill=col(_KEY), width=2)
                x = x0 + (x1 - x0) * tt / last
                d.ellipse([x - 3, y0 - 3, x + 3, y0 + 3], fill=col(_KEY if is_key else _POSE))
        if self.note:
            d.text((6, h - 16 - self.timeline), self.note, fill=col(_TEXT))
        return img


def _staged(path: Path, overwrite: bool) -> Tuple[Path, Path]:
    if path.exists() and not overwrite:
        raise NinbError(f"{path}: exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path, path.with_name(f".{path.name}.{os.getpid()}.partial")


def _unlink(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def render_gif(motions: Sequence[Motion], path: os.PathLike, key_frames: Optional[Sequence[int]] = None,
               size: int = 320, yaw: float = 0.6, pitch: float = 0.35, overwrite: bool = False) -> Path:
    """Render motions side by side into an animated GIF at their frame rate (module docstring:
    the picture); ``yaw`` and ``pitch`` (radians) place the camera.

    The file is written under a temporary name and renamed at the end (an error or Ctrl-C
    leaves no partial GIF). Refuses to overwrite ``path`` unless ``overwrite``. Motions faster
    than 50 fps are shown at every k-th frame (a frame is red when a keyframe falls in it).
    """
    p, tmp = _staged(Path(path), overwrite)
    fps = float(motions[0].fps) if motions else 30.0
    step = _frame_step(fps) if math.isfinite(fps) and fps > 0 else 1
    pv = _Preview(motions, key_frames, size, yaw, pitch, step)
    starts = list(range(0, pv.n_frames, step))
    delays = gif_delays(len(starts), fps / step)
    try:
        with open(tmp, "wb") as f:
            first = pv.frame(starts[0], "P")
            header, _ = GifImagePlugin.getheader(first, None, {"loop": 0})
            for chunk in header:
                f.write(chunk)
            prev = None
            for k, t in enumerate(starts):
                frame = first if k == 0 else pv.frame(t, "P")
                cur = np.asarray(frame)
                part, offset, extra = frame, (0, 0), {}  # type: Image.Image, Tuple[int, int], Dict[str, Any]
                if prev is not None:  # only what changed, the rest see-through onto the frame before
                    changed = cur != prev
                    ys, xs = np.nonzero(changed)
                    if len(ys) == 0:
                        ys, xs = np.array([0]), np.array([0])
                    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
                    delta = np.where(changed[y0:y1, x0:x1], cur[y0:y1, x0:x1], _CLEAR).astype(np.uint8)
                    part = Image.fromarray(delta, "P")
                    part.putpalette(_PALETTE + [0] * (768 - len(_PALETTE)))
                    offset, extra = (int(x0), int(y0)), {"transparency": _CLEAR}
                for chunk in GifImagePlugin.getdata(part, offset, duration=10 * delays[k], disposal=1, **extra):
                    f.write(chunk)
                prev = cur
            f.write(b";")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        _unlink(tmp)
        raise
    return p


def _even(img: Image.Image) -> Image.Image:
    """H.264 in yuv420p takes even sizes only: pad one pixel of background where odd."""
    w, h = img.size
    if w % 2 == 0 and h % 2 == 0:
        return img
    out = Image.new("RGB", (w + w % 2, h + h % 2), _COLOURS[_BG])
    out.paste(img, (0, 0))
    return out


def render_mp4(motions: Sequence[Motion], path: os.PathLike, key_frames: Optional[Sequence[int]] = None,
               size: int = 320, yaw: float = 0.6, pitch: float = 0.35, overwrite: bool = False,
               crf: int = 23) -> Path:
    """The picture of :func:`render_gif` as an H.264 MP4 at the motions' own frame rate (every
    frame, whatever the rate), encoded by ``ffmpeg`` (:func:`ffmpeg_path`; a :class:`NinbError`
    names it when it is missing or fails). Same temporary-name and overwrite rules as the GIF."""
    exe = ffmpeg_path()
    if exe is None:
        raise NinbError("render_mp4: ffmpeg is not on PATH (Debian: apt-get install ffmpeg); the GIF needs no ffmpeg")
    if not (isinstance(crf, int) and 0 <= crf <= 51):
        raise NinbValueError(f"crf: expected an integer H.264 quality in [0, 51], got {crf!r}")
    p, tmp = _staged(Path(path), overwrite)
    pv = _Preview(motions, key_frames, size, yaw, pitch, 1)
    fps = float(pv.shown[0].fps)
    if not (math.isfinite(fps) and fps > 0):
        raise NinbValueError(f"fps: expected a positive finite frame rate, got {fps!r}")
    rate = Fraction(fps).limit_denominator(1001)
    first = _even(pv.frame(0, "RGB"))
    cmd = [exe, "-loglevel", "error", "-nostdin", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{first.size[0]}x{first.size[1]}", "-r", f"{rate.numerator}/{rate.denominator}", "-i", "-",
           "-an", "-c:v", "libx264", "-preset", "medium", "-crf", str(crf), "-pix_fmt", "yuv420p",
           "-movflags", "+faststart", "-f", "mp4", str(tmp)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        try:
            for img in _frames(pv, first):
                proc.stdin.write(img.tobytes())  # type: ignore[union-attr]
            proc.stdin.close()  # type: ignore[union-attr]
        except BrokenPipeError:
            pass  # ffmpeg stopped: its status and message are reported below
        err = proc.stderr.read().decode("utf-8", "replace").strip()  # type: ignore[union-attr]
        if proc.wait() != 0:
            raise NinbError(f"render_mp4: ffmpeg failed (exit {proc.returncode}): {err.splitlines()[-1] if err else 'no message'}")
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _unlink(tmp)
        raise
    finally:
        for s in (proc.stdin, proc.stderr):
            if s is not None and not s.closed:
                s.close()
    return p


def _frames(pv: _Preview, first: Image.Image) -> Iterator[Image.Image]:
    yield first
    for t in range(1, pv.n_frames):
        yield _even(pv.frame(t, "RGB"))
