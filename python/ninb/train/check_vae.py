"""Reconstruction checks of a trained VAE against its targets (<= 2.5 cm, mean jerk
<= 1.15x the real data's), on whole windows placed at several first-key frames.

    python -m ninb.train.check_vae --vae runs/vae/best --data cache/bandai-v2 --split val

Per placement frame it prints the world-position reconstruction error (MPJPE, cm), the mean
jerk of the reconstructions over that of the real windows, and the share of the jerk-weighted
error power above 4 Hz. Only windows without a padded tail are used. The placement is
:func:`ninb.motion.place_windows`, the convention of training and ``inbetween``.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Dict, List, Sequence

import numpy as np
import torch

from ..data.windows import WindowDataset
from ..errors import NinbError
from ..kinematics import forward_kinematics
from ..metrics import jerk
from ..models.vae import MotionVAE
from ..motion import place_windows

__all__ = ["check_reconstruction", "placed_reconstruction"]


def _high_share(err: np.ndarray, fps: float, cut: float = 4.0) -> float:
    """Share of the power of the third difference of ``err`` (B, T, J, 3) above ``cut`` Hz.

    A Hann taper comes first: without it the jump between a window's ends leaks power to every
    frequency, and weighted by the jerk response (~f^6) that leakage alone puts ~99 % of even a
    1 Hz sine's power above 4 Hz."""
    t = err.shape[1]
    f = np.fft.rfftfreq(t, 1.0 / fps)
    taper = np.hanning(t)[None, :, None, None]
    x = np.fft.rfft((err - err.mean(1, keepdims=True)) * taper, axis=1)
    p = (np.abs(x) ** 2).sum(axis=(0, 2, 3)) * (2 * np.sin(np.pi * f / fps)) ** 6
    return float(p[f > cut].sum() / max(p.sum(), 1e-30))


@torch.no_grad()
def placed_reconstruction(vae: MotionVAE, q: np.ndarray, r: np.ndarray, frame: int):
    """Windows ``q`` (B, T, J, 4), ``r`` (B, T, 3) placed at ``frame`` (the training and ``inbetween``
    convention), encoded and decoded: (real, reconstructed) world joint positions, (B, T, J, 3) float64."""
    sk = vae.skeleton
    rot, root, _, _ = place_windows(q, r, np.full(len(q), int(frame)), sk)
    z = vae.encode_arrays(torch.from_numpy(rot).float(), torch.from_numpy(root).float())
    qq, rr = vae.decode_arrays(z)
    real = forward_kinematics(rot, root, sk.offsets, sk.parents)[0]
    rec = forward_kinematics(qq.double().numpy(), rr.double().numpy(), sk.offsets, sk.parents)[0]
    return real, rec


@torch.no_grad()
def check_reconstruction(vae: MotionVAE, ds: WindowDataset, frames: Sequence[int] = (0, 32, 69, 100),
                         windows: int = 96, seed: int = 0) -> List[Dict[str, float]]:
    """One row per placement frame: ``frame``, ``mpjpe_cm``, ``jerk_ratio``, ``high_share``."""
    full = np.flatnonzero(ds.valid.numpy() >= vae.window)
    if len(full) == 0:
        raise NinbError(f"--data: the {ds.split} split has no whole {vae.window}-frame windows")
    idx = np.random.default_rng(seed).permutation(full)[:windows]
    q = ds.local_rot[idx].double().numpy()
    r = ds.root_pos[idx].double().numpy()
    rows = []
    for f in frames:
        if not 0 <= int(f) < vae.window:
            raise NinbError(f"--frames: {f} is outside the {vae.window}-frame window")
        real, rec = placed_reconstruction(vae, q, r, int(f))
        rows.append({"frame": int(f), "windows": len(idx),
                     "mpjpe_cm": float(100 * np.linalg.norm(rec - real, axis=-1).mean()),
                     "jerk_ratio": float(jerk(rec).mean() / max(float(jerk(real).mean()), 1e-12)),
                     "high_share": _high_share(rec - real, vae.fps)})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vae", required=True, help="VAE checkpoint folder or shipped model name")
    p.add_argument("--data", required=True, help="prepared dataset folder")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--windows", type=int, default=96)
    p.add_argument("--frames", default="0,32,69,100", help="placement frames, comma separated")
    p.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    a = p.parse_args(argv)
    torch.set_num_threads(max(1, a.threads))
    rows = check_reconstruction(MotionVAE.from_pretrained(a.vae), WindowDataset(a.data, a.split),
                                [int(x) for x in a.frames.split(",")], a.windows)
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
