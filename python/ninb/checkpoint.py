"""Checkpoints as a folder: ``config.json`` + ``*.safetensors``, never pickle.

``config.json`` carries a format version, the kind of model, its config, any
extra metadata (skeleton, statistics) and the SHA-256 of every weights file,
which is verified on load.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Dict, Optional, Tuple

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ._files import sha256_file
from .errors import CheckpointError

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_VERSION", "sha256_file"]

CHECKPOINT_VERSION = 1


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def save_checkpoint(
    directory: os.PathLike,
    kind: str,
    config: dict,
    tensors: Dict[str, Dict[str, torch.Tensor]],
    meta: Optional[dict] = None,
) -> Path:
    """Write ``tensors`` (file stem -> state dict) and ``config.json`` into ``directory``.

    Files are written to temporaries and renamed, so a crash never leaves a half
    checkpoint behind the name.
    """
    if not tensors:
        raise CheckpointError(f"{directory}: tensors: a checkpoint needs at least one weights file")
    for stem in tensors:
        if not isinstance(stem, str) or not stem or Path(stem).name != stem or stem in (".", ".."):
            raise CheckpointError(f"{directory}: tensors: {stem!r} is not a plain file stem")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    files = {}
    for stem, sd in tensors.items():
        path = d / f"{stem}.safetensors"
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{stem}.")
        os.close(fd)
        save_file({k: v.detach().contiguous().cpu() for k, v in sd.items()}, tmp)
        os.replace(tmp, path)
        files[path.name] = sha256_file(path)
    doc = {"format_version": CHECKPOINT_VERSION, "kind": kind, "config": config, "files": files, "meta": meta or {}}
    _atomic_write_bytes(d / "config.json", json.dumps(doc, indent=1).encode())
    return d


def _weights_path(d: Path, name: object, cfg_path: Path) -> Path:
    """``d / name`` for a plain ``*.safetensors`` file name inside ``d`` (no folders, no
    absolute paths, no ``..``, no symlink that leads out): config.json must never make
    the loader read, hash and report on a file elsewhere."""
    if not isinstance(name, str) or not name or name != Path(name).name or name in (".", "..") or "\\" in name:
        raise CheckpointError(f"{cfg_path}: files: {name!r} is not a file name inside the checkpoint folder")
    if not name.endswith(".safetensors"):
        raise CheckpointError(f"{cfg_path}: files: {name!r} is not a .safetensors file")
    path = d / name
    try:
        inside = path.resolve().parent == d.resolve()
    except (OSError, RuntimeError):
        inside = False
    if not inside:
        raise CheckpointError(f"{path}: leads outside the checkpoint folder (a symlink?)")
    return path


def load_checkpoint(directory: os.PathLike, kind: str) -> Tuple[dict, Dict[str, Dict[str, torch.Tensor]]]:
    """Read a checkpoint folder, verifying version, kind and checksums.

    Returns (config document, file stem -> state dict). Raises
    :class:`~ninb.errors.CheckpointError` naming the file for anything wrong.
    """
    d = Path(directory)
    cfg_path = d / "config.json"
    if not cfg_path.is_file():
        raise CheckpointError(f"{cfg_path}: no config.json (not a ninb checkpoint folder)")
    try:
        doc = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{cfg_path}: unsupported format_version {doc.get('format_version') if isinstance(doc, dict) else doc!r}")
    if doc.get("kind") != kind:
        raise CheckpointError(f"{cfg_path}: holds a {doc.get('kind')!r} checkpoint, expected {kind!r}")
    files = doc.get("files")
    if not isinstance(files, dict) or not files:
        # without it nothing would be verified: a checkpoint always lists its weights
        raise CheckpointError(f"{cfg_path}: files: expected a non-empty map of weights file -> SHA-256, got {files!r}")
    out = {}
    for name, digest in files.items():
        path = _weights_path(d, name, cfg_path)
        if not isinstance(digest, str) or len(digest) != 64:
            raise CheckpointError(f"{cfg_path}: files[{name!r}]: expected a SHA-256 hex digest, got {digest!r}")
        if not path.is_file():
            raise CheckpointError(f"{path}: weights file missing")
        if sha256_file(path) != digest:
            raise CheckpointError(f"{path}: checksum mismatch (corrupted or replaced weights)")
        try:
            out[Path(name).stem] = load_file(str(path))
        except (SafetensorError, OSError, ValueError) as e:
            raise CheckpointError(f"{path}: unreadable safetensors ({e})") from None
        _check_finite(out[Path(name).stem], path)
    return doc, out


def _check_finite(state: Dict[str, torch.Tensor], path: Path) -> None:
    """Weights with NaN or inf sample NaN: refused at load, naming the file and the tensor
    (the checksum only says the file is the one that was written)."""
    for key, t in state.items():
        if t.is_floating_point() and t.numel() and not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{path}: tensor {key!r} holds NaN or infinite values")


def load_state(module: torch.nn.Module, state: Dict[str, torch.Tensor], where: str) -> None:
    """``module.load_state_dict`` with mismatches reported as CheckpointError."""
    try:
        missing, unexpected = module.load_state_dict(state, strict=False)
    except RuntimeError as e:
        raise CheckpointError(f"{where}: weights do not fit the config ({str(e).splitlines()[0]})") from None
    if missing or unexpected:
        raise CheckpointError(f"{where}: weights do not match the config (missing {missing[:3]}, unexpected {unexpected[:3]})")
