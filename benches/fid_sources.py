"""Where an FID gap comes from: FID of real windows, of VAE round trips and of time-smoothed real windows.

    PYTHONPATH=python .venv/bin/python benches/fid_sources.py --data cache/bandai-v2 \\
        --evaluator runs/evaluator_v2/best --vae bandai-small runs/vae_v2/best [--split test] [--n 128]

Every row embeds the split's windows (as stored: placed at frame 0) with ``--evaluator`` and scores
them against its training-split reference (the standard protocol's FID), on all windows and on a
seeded subset of ``--n`` (the size of a protocol run, so the floor matches that run's):

* the real windows (the floor);
* each ``--vae``'s round trip: encode (posterior mean), decode all frames — what that decoder's
  samples could score at best;
* the real windows smoothed in time by a Gaussian of sigma 1, 2, 3 frames (quaternions
  hemisphere-aligned, filtered, renormalised; root positions filtered), with their mean jerk over
  the real one's (valid frames only, as the protocol) — what over-smoothing alone costs.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main(argv=None) -> int:
    from scipy.ndimage import gaussian_filter1d

    from ninb.data.windows import WindowDataset
    from ninb.eval.windows import window_positions
    from ninb.eval.reference import load_reference, valid_jerk_mean
    from ninb.eval.scores import fid
    from ninb.models.evaluator import Evaluator
    from ninb.models.hub import resolve_model_dir
    from ninb.models.vae import MotionVAE

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--evaluator", required=True, help="evaluator folder or shipped model name")
    p.add_argument("--vae", nargs="*", default=[], help="VAE folders or shipped model names")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--n", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    ev_dir = resolve_model_dir(a.evaluator, "evaluator")
    ev, ref = Evaluator.from_pretrained(ev_dir), load_reference(ev_dir)
    ds = WindowDataset(a.data, a.split)
    n_all = len(ds.valid)
    sub = np.random.default_rng(a.seed).choice(n_all, min(a.n, n_all), replace=False)
    sk = ds.skeleton
    offsets = torch.tensor(sk.offsets, dtype=torch.float32)

    valid = ds.valid.numpy()

    def jerk(q, r) -> float:
        """Mean jerk over valid (non-padded) frames, as the standard protocol takes it."""
        pos = window_positions(np.asarray(q, np.float32), np.asarray(r, np.float32), offsets, sk.parents)
        total, count = valid_jerk_mean(pos.astype(np.float64), valid)
        return total / max(count, 1)

    def row(name, q, r, jerk_ratio=None) -> None:
        e = ev.score(torch.as_tensor(q, dtype=torch.float32), torch.as_tensor(r, dtype=torch.float32))["embedding"]
        e = e.astype(np.float64)
        extra = "" if jerk_ratio is None else f" | {jerk_ratio:.2f}"
        print(f"| {name} | {fid(e, (ref.mean, ref.cov)):.1f} | {fid(e[sub], (ref.mean, ref.cov)):.1f}{extra} |", flush=True)

    q0, r0 = ds.local_rot.numpy(), ds.root_pos.numpy()
    j0 = jerk(q0, r0)
    print(f"{a.data} {a.split}: {n_all} windows, subset {len(sub)} (seed {a.seed}); evaluator {ev_dir}")
    print(f"\n| motion | FID, all {n_all} | FID, {len(sub)} | jerk / real |\n| --- | ---: | ---: | ---: |")
    row("real windows (floor)", q0, r0, 1.0)
    for name in a.vae:
        vae = MotionVAE.from_pretrained(resolve_model_dir(name, "vae")).eval()
        qs, rs = [], []
        with torch.no_grad():
            for i in range(0, n_all, 64):
                q, r = ds.batch(torch.arange(i, min(i + 64, n_all)))
                qq, rr = vae.decode_arrays(vae.encode_arrays(q, r))
                qs.append(qq)
                rs.append(rr)
        q, r = torch.cat(qs).numpy(), torch.cat(rs).numpy()
        row(f"VAE round trip: {name}", q, r, jerk(q, r) / j0)
    aligned = q0.copy()
    for t in range(1, aligned.shape[1]):
        s = np.sign((aligned[:, t] * aligned[:, t - 1]).sum(-1, keepdims=True))
        aligned[:, t] *= np.where(s == 0, 1.0, s)
    for sigma in (1, 2, 3):
        q = gaussian_filter1d(aligned, sigma, axis=1, mode="nearest")
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        r = gaussian_filter1d(r0, sigma, axis=1, mode="nearest")
        row(f"real, smoothed (sigma {sigma} frames)", q, r, jerk(q, r) / j0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
