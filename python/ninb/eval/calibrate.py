"""Pick guidance strengths on the **validation** split (never the test split).

    python -m ninb.eval.calibrate MODEL_DIR --data cache/bandai --windows 24 --steps 50

For each candidate setting it samples the validation windows with Random K=5 and
Start/End K=2 keyframes and reports the keyframe error (m) and AUJ; the chosen
values become the model card's guidance defaults.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from typing import Optional

import numpy as np
import torch

from .. import metrics
from ..kinematics import forward_kinematics
from ..pipeline import InBetweener
from ..data.windows import WindowDataset

__all__ = ["keyframe_masks", "score_method"]


def keyframe_masks(n: int, t: int, setting: str, seed: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    m = np.zeros((n, t), dtype=bool)
    for i in range(n):
        if setting.startswith("random"):
            k = int(setting[len("random"):])
            m[i, rng.choice(t, size=k, replace=False)] = True
        else:
            k = int(setting[len("startend"):])
            m[i, : (k + 1) // 2] = True
            m[i, t - k // 2 :] = True
    return torch.from_numpy(m)


def score_method(pipe: InBetweener, ds: WindowDataset, idx: np.ndarray, setting: str, method: str, steps: int,
                 seed: int = 0, cfg: Optional[float] = None, **kw) -> dict:
    q, r = ds.batch(torch.from_numpy(idx))
    mask = keyframe_masks(len(idx), q.shape[1], setting, seed)
    t0 = time.time()
    oq, orr = pipe.sample_windows(q, r, mask, method=method, steps=steps, cfg=cfg, seed=seed, guidance=kw)
    dt = time.time() - t0
    sk = pipe.skeleton
    gen = forward_kinematics(oq.double().numpy(), orr.double().numpy(), sk.offsets, sk.parents)[0]
    gt = forward_kinematics(q.double().numpy(), r.double().numpy(), sk.offsets, sk.parents)[0]
    ref = float(metrics.jerk(gt).mean())
    return {
        "keyframe_error": float(metrics.keyframe_error(gen, gt, mask.numpy()).mean()),
        "auj": float(metrics.auj(gen, ref)),
        "auj_real": float(metrics.auj(gt, ref)),
        "seconds": dt,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model")
    p.add_argument("--data", required=True)
    p.add_argument("--windows", type=int, default=24)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--grid", default=None, help='JSON dict of lists, e.g. {"geo_scale": [0.25, 0.5]}')
    p.add_argument("--methods", default="none,img-geo,img,dps")
    p.add_argument("--settings", default="random5,startend2")
    p.add_argument("--split", default="val", help="val for choosing settings; test only to report the chosen ones")
    p.add_argument("--cfg", type=float, default=None, help="default: the model's for the method")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    pipe = InBetweener.from_pretrained(a.model)
    ds = WindowDataset(a.data, a.split)
    idx = np.random.default_rng(0).choice(len(ds), size=min(a.windows, len(ds)), replace=False)
    grid = json.loads(a.grid) if a.grid else {}
    keys = sorted(grid)
    for combo in itertools.product(*[grid[k] for k in keys]) if keys else [()]:
        kw = dict(zip(keys, combo))
        for setting in a.settings.split(","):
            for method in a.methods.split(","):
                res = score_method(pipe, ds, idx, setting, method, a.steps, cfg=a.cfg, **kw)
                print(json.dumps({"setting": setting, "method": method, **kw, **{k: round(v, 4) for k, v in res.items()}}), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
