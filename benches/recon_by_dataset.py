"""VAE reconstruction error per source dataset, on whole windows placed at given first-key frames.

    PYTHONPATH=python .venv/bin/python benches/recon_by_dataset.py VAE [VAE ...] --data cache/bandai-v2 \\
        --split val [--frames 0,69] [--windows N]

``VAE``: a VAE checkpoint folder (a run's ``best/``, a model folder's ``vae/``) or a shipped model
name. Per VAE and placement frame: the mean world-position error (MPJPE, cm) of the windows without a
padded tail, per source dataset (the clip name's prefix: ``dataset-1``, ``dataset-2``) and over all,
with the window counts. ``check_vae`` reports the all-window figure on a 96-window sample; this one
shows where the error lives (issue 12: the dataset-1 takes).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def reconstruction_by_dataset(vae, ds, frames, windows=None, batch: int = 64) -> dict:
    from ninb.train.check_vae import placed_reconstruction

    clips = ds.manifest["clips"]
    dataset = np.array([clips[int(i)]["name"].split("_", 1)[0] for i in ds.clip])
    full = np.flatnonzero(ds.valid.numpy() >= vae.window)
    if windows is not None:
        full = np.sort(np.random.default_rng(0).permutation(full)[:windows])
    out = {}
    for f in frames:
        errs = []
        for lo in range(0, len(full), batch):
            idx = full[lo:lo + batch]
            real, rec = placed_reconstruction(vae, ds.local_rot[idx].double().numpy(), ds.root_pos[idx].double().numpy(), int(f))
            errs.append(100 * np.linalg.norm(rec - real, axis=-1).mean(axis=(1, 2)))
        e, d = np.concatenate(errs), dataset[full]
        row = {k: {"windows": int((d == k).sum()), "mpjpe_cm": round(float(e[d == k].mean()), 2)} for k in sorted(set(d))}
        row["all"] = {"windows": int(len(e)), "mpjpe_cm": round(float(e.mean()), 2)}
        out[str(int(f))] = row
    return out


def main(argv=None) -> int:
    from ninb.data.windows import WindowDataset
    from ninb.models.vae import MotionVAE

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("vae", nargs="+")
    p.add_argument("--data", default="cache/bandai-v2")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--frames", default="0,69", help="placement frames, comma separated")
    p.add_argument("--windows", type=int, default=None, help="a random sample of this many windows (default: all)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    ds = WindowDataset(a.data, a.split)
    frames = [int(f) for f in a.frames.split(",")]
    res = {v: reconstruction_by_dataset(MotionVAE.from_pretrained(v), ds, frames, a.windows) for v in a.vae}
    print(json.dumps({"split": a.split, "data": a.data, "results": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
