"""File digests shared by the checkpoint checks and the output sets' ``run.json``, and the one
atomic write of the evaluation's results files."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable

__all__ = ["sha256_file", "atomic_write", "write_json_atomic"]


def sha256_file(path: "os.PathLike[str] | str") -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks (weights need not fit in memory twice)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write(path: "os.PathLike[str] | str", write: Callable[[Path], None]) -> None:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it onto ``path``: a reader
    (or a resumed run) sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def write_json_atomic(path: "os.PathLike[str] | str", doc: Any) -> None:
    """``doc`` as indented JSON at ``path``, atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(doc, indent=1)))
