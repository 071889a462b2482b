"""Where models live: a shipped model name (``bandai-small``) or a checkpoint folder.

One small module so that every model's ``from_pretrained`` (VAE, DiT, evaluator, the
pipeline) resolves names the same way and none of them imports another to do it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Union

from ..errors import CheckpointError

__all__ = ["WEIGHTS_DIR", "shipped_models", "resolve_model_dir"]

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def shipped_models() -> List[str]:
    """Names of the models shipped in the package (folders under ``ninb/weights``)."""
    if not WEIGHTS_DIR.is_dir():
        return []
    return sorted(q.name for q in WEIGHTS_DIR.iterdir() if q.is_dir())


def resolve_model_dir(name_or_dir: Union[str, os.PathLike], sub: str = "") -> Path:
    """A shipped model name or a folder -> the folder (its ``sub`` folder when it has one).

    A folder given by path wins over a shipped name; a folder without ``sub`` is returned as
    is (a bare VAE or evaluator checkpoint folder).
    """
    p = Path(name_or_dir)
    if p.is_dir():
        return p / sub if sub and (p / sub).is_dir() else p
    shipped = WEIGHTS_DIR / str(name_or_dir)
    if str(name_or_dir) and shipped.is_dir():
        return shipped / sub if sub else shipped
    raise CheckpointError(
        f"{name_or_dir}: neither a folder nor a shipped model (shipped: {', '.join(shipped_models()) or 'none'})"
    )
