"""Measure the pitfalls the standard protocol guards against (docs/evaluation.md, 1, 4, 5, 6, 8).

    python -m ninb.eval.findings --data cache/bandai [--fixtures ../shared/data/bandai/fixtures]

1. FID floor of N-window real subsets (against all test windows, as ``quick`` did, and against the
   training reference of the standard protocol) and KID's, which does not fall with N;
4. foot skating of real windows and of synthetically sliding ones, fixed 5 cm against calibrated;
5. padded windows and what they do to the mean jerk;
6. where frame-0-canonical windows put the first keyframe, against ``inbetween_batch``;
8. the fixture clips' split in the dataset-2 manifest.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

__all__ = ["main"]


def _fid_floor(ev, ds_test, ds_val, ref, draws: int) -> None:
    from .scores import fid, gaussian_stats, kid

    te = ev.score(ds_test.local_rot, ds_test.root_pos)["embedding"]
    va = ev.score(ds_val.local_rot, ds_val.root_pos)["embedding"]
    st, rs = gaussian_stats(te), (ref.mean, ref.cov)
    print(f"F1 test vs train FID {fid(te, rs):.2f}; val vs train {fid(va, rs):.2f}; val vs test {fid(va, te):.2f}")
    km, ks = kid(te, ref.kid_sample, 50, 1000)
    print(f"F1 KID test vs train sample {km:.4f} (std over 50 subsets {ks:.4f})")
    rng = np.random.default_rng(0)
    for n in (16, 32, 64, 128, 256):
        f1, f2, k = [], [], []
        for r in range(draws):
            i = rng.choice(len(te), n, replace=False)
            f1.append(fid(te[i], st))
            f2.append(fid(te[i], rs))
            k.append(kid(te[i], ref.kid_sample, 20, 1000, seed=r)[0])
        print(f"F1 N={n} ({draws} draws): FID vs all-test {np.mean(f1):.1f} +- {np.std(f1):.1f}; vs train "
              f"{np.mean(f2):.1f} +- {np.std(f2):.1f}; KID vs train {np.mean(k):.3f} +- {np.std(k):.3f}")


def main(argv=None) -> int:
    from .. import metrics as M
    from ..contacts import skating_ratio
    from ..data.windows import WindowDataset
    from ..keyframes import Keyframes
    from ..models.evaluator import Evaluator
    from ..models.hub import resolve_model_dir
    from ..motion import Motion
    from ..pipeline import InBetweener
    from .windows import skating_joints, window_positions
    from .reference import load_reference, valid_jerk_mean
    from .settings import get_setting

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--model", default="bandai-small")
    p.add_argument("--fixtures", default=str(Path(os.environ.get("NINB_DATA", "../shared/data")) / "bandai" / "fixtures"))
    p.add_argument("--draws", type=int, default=20)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    ev_dir = resolve_model_dir(a.model, "evaluator")
    ev, ref = Evaluator.from_pretrained(ev_dir), load_reference(ev_dir)
    ds, dv = WindowDataset(a.data, "test"), WindowDataset(a.data, "val")
    _fid_floor(ev, ds, dv, ref, a.draws)

    sk = ds.skeleton
    pos = window_positions(ds.local_rot, ds.root_pos, torch.tensor(sk.offsets, dtype=torch.float32),
                           sk.parents).astype(np.float64)
    valid = ds.valid.numpy()
    feet = skating_joints(sk.parents, ds.manifest["feet"])
    cal = ref.calibration
    print("F4 rest heights (m):", dict(zip(cal.names, np.round(cal.rest_height, 4).tolist())), "margin", cal.margin)
    print("F4 toe heights of the test windows, quantiles 5/25/50 %:", np.round(np.quantile(pos[:, :, feet, 1], [.05, .25, .5]), 4).tolist())
    slide = pos.copy()
    slide[..., 0] += (np.arange(pos.shape[1]) / 30.0)[None, :, None]  # the whole body dragged at 1 m/s
    for pre in ("paper", "condmdi"):
        r = [M.foot_skating_ratio(x, feet, 30.0, preset=pre).mean() for x in (pos, slide)]
        c = [skating_ratio(x, cal, preset=pre, fps=30.0, skeleton=sk).mean() for x in (pos, slide)]
        print(f"F4 {pre}: real test windows fixed-5cm {r[0]:.4f}, calibrated {c[0]:.4f}; sliding 1 m/s fixed "
              f"{r[1]:.4f}, calibrated {c[1]:.4f}")

    pad = valid < pos.shape[1]
    s, c = valid_jerk_mean(pos, valid)
    print(f"F5 padded windows {pad.sum()} of {len(valid)} ({100 * pad.mean():.1f} %), padded frames "
          f"{int((pos.shape[1] - valid).sum())} of {valid.size * pos.shape[1]}; mean jerk all frames "
          f"{np.asarray(M.jerk(pos)).mean():.5f}, valid frames {s / c:.5f} (train, valid frames {ref.reference_jerk:.5f})")

    m = get_setting("random5").mask(len(ds), pos.shape[1], seed=0)
    first = m.argmax(1)
    d0 = np.linalg.norm(ds.root_pos.numpy()[np.arange(len(ds)), first][:, [0, 2]], axis=1)
    yaw = []
    for i in range(len(ds)):
        mo = Motion(sk, ds.local_rot[i].double().numpy(), ds.root_pos[i].double().numpy(), 30.0)
        yaw.append(np.degrees(abs(mo.canonical_transform(int(first[i]))[0])))
    yaw = np.minimum(np.array(yaw) % 360, 360 - np.array(yaw) % 360)
    pipe = InBetweener.from_pretrained(a.model)
    i = int(np.argmax(d0))
    mo = Motion(sk, ds.local_rot[i].double().numpy(), ds.root_pos[i].double().numpy(), 30.0)
    f = np.flatnonzero(m[i])
    _, kt, _, _ = pipe._canonical_batch([Keyframes.from_motion(mo, f)], [f])
    print(f"F6 random5 (seed 0): first key at frame median {np.median(first):.0f}; frame-0 canonical places it at "
          f"|xz| median {np.median(d0):.3f} m (max {d0.max():.2f} m), heading median {np.median(yaw):.1f} deg "
          f"(max {yaw.max():.0f}) off +Z; window {i} (first key {int(first[i])}): root xz "
          f"{[round(float(x), 3) for x in ds.root_pos[i, first[i]][[0, 2]]]} frame-0 canonical, "
          f"{[round(float(x), 3) for x in kt[0, first[i]][[0, 2]]]} in inbetween_batch")

    split = {c["name"]: (c["split"], c["frames"]) for c in ds.manifest["clips"]}
    fx = sorted(x for x in os.listdir(a.fixtures) if x.endswith(".bvh")) if os.path.isdir(a.fixtures) else []
    print("F8 fixtures in the dataset-2 manifest (split, frames):", json.dumps({x: split.get(x, "not in it") for x in fx}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
