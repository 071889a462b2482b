"""VAE reconstruction per source dataset: position error and detail (jerk), with intervals, on whole
windows placed at given first-key frames.

    PYTHONPATH=python .venv/bin/python benches/recon_by_dataset.py VAE [VAE ...] --data cache/bandai-v2 \\
        --split val [--frames 0,69] [--windows N] [--json OUT]

``VAE``: a VAE checkpoint folder (a run's ``best/``, a model folder's ``vae/``) or a shipped model
name. Per VAE, placement frame and source dataset (the clip name's prefix: ``dataset-1``,
``dataset-2``) and over all windows without a padded tail:

- ``mpjpe_cm``: the mean world-position error;
- ``jerk_ratio``: the reconstructions' mean jerk over the real windows' (1 is real detail, below 1 smoother);
- ``peak_ratio``: the same for each window's peak jerk (its largest frame);

each with its 95 % bootstrap interval over windows, and for every VAE after the first the paired
difference from the first on the same windows and draws (``d_mpjpe_cm``, ``d_jerk_ratio``).
``check_vae`` reports the all-window figures on a 96-window sample; this one shows where they live.
"""

from __future__ import annotations

import argparse
import json
from typing import Dict, List

import numpy as np
import torch

DRAWS = 2000


def per_window(vae, ds, frames, windows=None, batch: int = 64) -> Dict[str, np.ndarray]:
    """Per window and placement frame: position error (cm), mean and peak jerk of the reconstruction
    and of the real window; and the windows' source dataset."""
    from ninb.metrics import jerk
    from ninb.train.check_vae import placed_reconstruction

    clips = ds.manifest["clips"]
    dataset = np.array([clips[int(i)]["name"].split("_", 1)[0] for i in ds.clip])
    full = np.flatnonzero(ds.valid.numpy() >= vae.window)
    if windows is not None:
        full = np.sort(np.random.default_rng(0).permutation(full)[:windows])
    out: Dict[str, np.ndarray] = {"dataset": dataset[full]}
    for f in frames:
        cols: Dict[str, List[np.ndarray]] = {k: [] for k in ("err", "jerk", "jerk_real", "peak", "peak_real")}
        for lo in range(0, len(full), batch):
            idx = full[lo:lo + batch]
            real, rec = placed_reconstruction(vae, ds.local_rot[idx].double().numpy(), ds.root_pos[idx].double().numpy(), int(f))
            cols["err"].append(100 * np.linalg.norm(rec - real, axis=-1).mean(axis=(1, 2)))
            j_rec, j_real = jerk(rec), jerk(real)
            cols["jerk"].append(j_rec.mean(1))
            cols["jerk_real"].append(j_real.mean(1))
            cols["peak"].append(j_rec.max(1))
            cols["peak_real"].append(j_real.max(1))
        for k, v in cols.items():
            out[f"{f}/{k}"] = np.concatenate(v)
    return out


def _interval(draws: np.ndarray) -> List[float]:
    from ninb.eval.scores import percentile_interval

    return [round(x, 4) for x in percentile_interval(draws)]


def summarise(runs: Dict[str, Dict[str, np.ndarray]], frames) -> dict:
    """The per-dataset figures of every VAE, and each one's paired differences from the first."""
    from ninb.eval.scores import ratio_of_means_draws

    first = next(iter(runs))
    out: dict = {}
    for name, w in runs.items():
        res: dict = {}
        for f in frames:
            row = {}
            for d in [*sorted(set(w["dataset"])), "all"]:
                sel = np.ones(len(w["dataset"]), bool) if d == "all" else w["dataset"] == d
                one = np.ones(int(sel.sum()))

                def draws(num, den, k=f"{f}/"):
                    return ratio_of_means_draws(w[k + num][sel], one if den is None else w[k + den][sel], DRAWS, 0)

                err, jr, pr = draws("err", None), draws("jerk", "jerk_real"), draws("peak", "peak_real")
                cell = {"windows": int(sel.sum()),
                        "mpjpe_cm": round(float(w[f"{f}/err"][sel].mean()), 3), "mpjpe_ci": _interval(err),
                        "jerk_ratio": round(float(w[f"{f}/jerk"][sel].mean() / w[f"{f}/jerk_real"][sel].mean()), 4),
                        "jerk_ci": _interval(jr),
                        "peak_ratio": round(float(w[f"{f}/peak"][sel].mean() / w[f"{f}/peak_real"][sel].mean()), 4),
                        "peak_ci": _interval(pr)}
                if name != first:
                    b = runs[first]
                    b_err = ratio_of_means_draws(b[f"{f}/err"][sel], one, DRAWS, 0)
                    b_jr = ratio_of_means_draws(b[f"{f}/jerk"][sel], b[f"{f}/jerk_real"][sel], DRAWS, 0)
                    cell["d_mpjpe_cm"] = round(float(w[f"{f}/err"][sel].mean() - b[f"{f}/err"][sel].mean()), 3)
                    cell["d_mpjpe_ci"] = _interval(err - b_err)
                    cell["d_jerk_ratio"] = round(cell["jerk_ratio"] - float(b[f"{f}/jerk"][sel].mean() / b[f"{f}/jerk_real"][sel].mean()), 4)
                    cell["d_jerk_ci"] = _interval(jr - b_jr)
                row[d] = cell
            res[str(int(f))] = row
        out[name] = res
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
    p.add_argument("--json", default=None, help="also write the figures to this file")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    ds = WindowDataset(a.data, a.split)
    frames = [int(f) for f in a.frames.split(",")]
    runs = {v: per_window(MotionVAE.from_pretrained(v), ds, frames, a.windows) for v in a.vae}
    doc = {"split": a.split, "data": a.data, "results": summarise(runs, frames)}
    text = json.dumps(doc, indent=1)
    print(text)
    if a.json:
        with open(a.json, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
