"""The 3-D motion viewer: a self-contained HTML page of motions and their keyframes.

``ninb view`` writes it for BVH files or an output folder, ``ninb inbetween --preview`` and
``ninb demo`` beside their GIF, and ``ninb serve`` answers its interactive form at ``/``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence

from ..keyframes import Keyframes
from ..motion import Motion
from .page import scene_page, service_page, write_page
from .scene import build_scene

__all__ = ["build_scene", "scene_page", "service_page", "write_page", "motions_page", "write_motions_page"]


def motions_page(motions: Sequence[Motion], keys: Optional[Keyframes] = None, title: str = "ninb view",
                 names: Optional[Sequence[str]] = None) -> str:
    """The page of ``motions`` with the keyframes ``keys`` marked on the timeline and drawn as
    ghosts (partial keys: marked, and the first motion's poses at them drawn)."""
    frames = keys.frames.tolist() if keys is not None else None
    ghosts = keys.positions if keys is not None and not keys.is_partial else None
    return scene_page(build_scene(motions, frames, key_positions=ghosts, names=names, title=title))


def write_motions_page(motions: Sequence[Motion], path: os.PathLike, keys: Optional[Keyframes] = None,
                       title: str = "ninb view", overwrite: bool = False) -> Path:
    """Write :func:`motions_page` to ``path`` (the preview page beside the GIF)."""
    return write_page(motions_page(motions, keys, title), path, overwrite=overwrite)
