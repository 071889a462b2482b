"""File digests shared by the checkpoint checks and the output sets' ``run.json``."""

from __future__ import annotations

import hashlib
import os

__all__ = ["sha256_file"]


def sha256_file(path: "os.PathLike[str] | str") -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks (weights need not fit in memory twice)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
