"""Reference statistics of the training split, shipped beside the evaluator.

The ``standard`` protocol compares generated windows with the **training** split (a fixed,
large reference, as image FID compares with the training set), not with the test windows
being in-betweened. One file, ``reference_stats.safetensors`` in the evaluator folder, holds:

============================ ==========================================================
``mean`` (E,), ``cov`` (E, E) float64 Gaussian fit of the evaluator embeddings of every
                             training window (FID's reference)
``kid_sample`` (M, E)        float32 embeddings of a seeded subset of M training windows
                             (KID's reference: KID needs samples, not moments)
============================ ==========================================================

Its provenance, the foot-contact calibration measured on the same windows
(:func:`ninb.contacts.calibrate_feet`, valid frames only) and the split's mean per-frame
jerk over valid frames (AUJ's reference) are in ``config.json``'s ``meta.reference_stats``;
its SHA-256 is in ``files``, so :func:`ninb.checkpoint.load_checkpoint` verifies it on every
load of the evaluator.

Build it with ``python -m ninb.eval.reference EVALUATOR_DIR --data cache/bandai``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .._files import sha256_file
from ..checkpoint import _atomic_write_bytes, load_checkpoint
from ..contacts import FootCalibration, calibrate_feet
from ..errors import CheckpointError, NinbError

__all__ = ["ReferenceStats", "REFERENCE_FILE", "build_reference", "load_reference", "valid_jerk_mean", "evaluator_files",
           "check_evaluator_files"]

REFERENCE_FILE = "reference_stats.safetensors"
EVALUATOR_KIND = "ninb.evaluator"


@dataclass
class ReferenceStats:
    """What the standard protocol scores against (see the module docstring)."""

    mean: np.ndarray
    cov: np.ndarray
    kid_sample: np.ndarray
    calibration: FootCalibration
    reference_jerk: float
    meta: dict


def valid_jerk_mean(pos: np.ndarray, valid: np.ndarray) -> tuple:
    """(sum, count) of per-frame jerk magnitudes (m/frame^3) over frames whose 4-frame stencil
    lies inside each window's valid (non-padded) frames; ``pos`` (B, T, J, 3), ``valid`` (B,)."""
    from ..metrics import jerk

    j = np.asarray(jerk(pos), dtype=np.float64)  # (B, T-3)
    m = np.arange(j.shape[1])[None, :] + 3 < np.asarray(valid)[:, None]
    return float(j[m].sum()), int(m.sum())


def build_reference(evaluator_dir: os.PathLike, data_dir: os.PathLike, split: str = "train", kid_size: int = 2048,
                    seed: int = 0, calib_stride: int = 4, log=print) -> dict:
    """Compute the reference statistics of ``split`` and add them to the evaluator folder."""
    from safetensors.torch import save_file

    from ..data.windows import WindowDataset
    from ..models.evaluator import Evaluator
    from ..motion import Motion
    from .windows import window_positions

    d = Path(evaluator_dir)
    ev = Evaluator.from_pretrained(d)
    ds = WindowDataset(data_dir, split)
    t0 = time.time()
    emb = ev.score(ds.local_rot, ds.root_pos)["embedding"].astype(np.float64)
    log(f"embedded {len(ds)} {split} windows in {time.time() - t0:.0f} s")
    rng = np.random.default_rng(seed)
    kid_idx = np.sort(rng.choice(len(ds), min(kid_size, len(ds)), replace=False))
    offsets = torch.tensor(ds.skeleton.offsets, dtype=torch.float32)
    valid = ds.valid.numpy()
    js, jc = 0.0, 0
    motions = []
    for i in range(0, len(ds), 512):
        pos = window_positions(ds.local_rot[i:i + 512], ds.root_pos[i:i + 512], offsets, ds.skeleton.parents)
        s, c = valid_jerk_mean(pos, valid[i:i + 512])
        js, jc = js + s, jc + c
    # windows overlap (stride 32 of 128): every calib_stride-th window still covers each frame
    for i in range(0, len(ds), calib_stride):
        v = int(valid[i])
        motions.append(Motion(ds.skeleton, ds.local_rot[i, :v].double().numpy(), ds.root_pos[i, :v].double().numpy(),
                              30.0, 1.0))
    feet = ds.manifest.get("feet") or ds.skeleton.foot_joints()
    cal = calibrate_feet(motions, joints=[int(f) for f in feet])
    log(f"calibrated {cal.names} rest heights {np.round(cal.rest_height, 4).tolist()} m on {len(motions)} windows")
    tensors = {"mean": torch.from_numpy(emb.mean(0)), "cov": torch.from_numpy(np.cov(emb, rowvar=False)),
               "kid_sample": torch.from_numpy(emb[kid_idx].astype(np.float32))}
    path = d / REFERENCE_FILE
    tmp = d / f".{REFERENCE_FILE}.tmp"
    save_file(tensors, str(tmp))
    os.replace(tmp, path)
    meta = {"split": split, "data": str(data_dir), "source": ds.manifest.get("source"), "windows": len(ds),
            "kid_sample": {"size": int(len(kid_idx)), "seed": seed},
            "calibration": cal.to_dict(), "calibration_windows": len(motions),
            "reference_jerk": js / jc, "reference_jerk_units": "m/frame^3, mean over valid frames of the split",
            "command": f"python -m ninb.eval.reference {evaluator_dir} --data {data_dir} --split {split}",
            "seconds": round(time.time() - t0, 1)}
    cfg_path = d / "config.json"
    doc = json.loads(cfg_path.read_text())
    doc["files"][REFERENCE_FILE] = sha256_file(path)
    doc.setdefault("meta", {})["reference_stats"] = meta
    _atomic_write_bytes(cfg_path, json.dumps(doc, indent=1).encode())
    return meta


def evaluator_files(evaluator_dir: os.PathLike) -> dict:
    """File name -> SHA-256 of the evaluator folder's weights and reference statistics, hashed from
    the files themselves (what a run records, and what ``ninb eval merge`` checks against it)."""
    d = Path(evaluator_dir)
    cfg = d / "config.json"
    try:
        names = sorted(json.loads(cfg.read_text())["files"])
    except FileNotFoundError:
        raise CheckpointError(f"{cfg}: no such evaluator config") from None
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{cfg}: not an evaluator config with a 'files' table ({e!r})") from None
    out = {}
    for name in names:
        try:
            out[name] = sha256_file(d / name)
        except FileNotFoundError:
            raise CheckpointError(f"{d / name}: listed in {cfg} but missing") from None
    return out


def check_evaluator_files(recorded: dict, evaluator_dir: os.PathLike, source: str,
                          now: Optional[dict] = None) -> None:
    """Raise :class:`CheckpointError` naming ``source``, the evaluator's file and both checksums where
    a file of ``evaluator_dir`` does not hash to the checksum ``recorded`` for it (``now``: the
    folder's :func:`evaluator_files`, when already computed)."""
    now = evaluator_files(evaluator_dir) if now is None else now
    for name, sha in sorted(recorded.items()):
        if now.get(name) != sha:
            raise CheckpointError(
                f"{source} was scored with {name} sha256 {sha}, but {Path(evaluator_dir) / name} has sha256 "
                f"{now.get(name, '(none)')}: the evaluator changed since the run; rerun it with this evaluator "
                "or use the one it was scored with")


def load_reference(evaluator_dir: os.PathLike) -> ReferenceStats:
    """The verified reference statistics of an evaluator folder (CheckpointError when absent)."""
    d = Path(evaluator_dir)
    doc, files = load_checkpoint(d, EVALUATOR_KIND)
    st = files.get(Path(REFERENCE_FILE).stem)
    meta: Optional[dict] = doc.get("meta", {}).get("reference_stats")
    if st is None or meta is None:
        raise CheckpointError(f"{d}: no {REFERENCE_FILE} (build it: python -m ninb.eval.reference {d} --data DIR)")
    try:
        kid_sample = st["kid_sample"].float().numpy()
        kid_sample.setflags(write=False)  # read-only: scores.kid computes its kernel once per loaded sample
        return ReferenceStats(st["mean"].double().numpy(), st["cov"].double().numpy(), kid_sample,
                              FootCalibration.from_dict(meta["calibration"]), float(meta["reference_jerk"]), meta)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{d / REFERENCE_FILE}: incomplete reference statistics ({e!r})") from None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("evaluator", help="evaluator checkpoint folder (the file and config entry are added there)")
    p.add_argument("--data", required=True, help="prepared dataset folder of the evaluator's training pool")
    p.add_argument("--split", default="train")
    p.add_argument("--kid-size", type=int, default=2048)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    try:
        meta = build_reference(a.evaluator, a.data, a.split, a.kid_size)
    except NinbError as e:
        raise SystemExit(f"error: {e}")
    print(json.dumps(meta, indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
