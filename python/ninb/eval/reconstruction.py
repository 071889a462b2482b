"""VAE reconstruction quality on a prepared split (issue 4's report).

For every window: encode (posterior mean), decode all 128 frames, and compare with
the real window: mean global joint position error (cm), parent-relative joint
rotation error of the non-root joints (degrees, geodesic), root translation error
(cm), and the foot-skating ratio (both presets) and AUJ of the reconstructions
next to those of the real windows (AUJ reference: the real windows' mean jerk).
"""

from __future__ import annotations

import json
import time
from typing import Dict

import numpy as np
import torch

from .. import metrics
from ..ops.geometry import geodesic_angle, quat_to_matrix
from ..data.windows import WindowDataset
from ..models.vae import MotionVAE

__all__ = ["evaluate_reconstruction"]


@torch.no_grad()
def evaluate_reconstruction(vae: MotionVAE, data_dir, split: str = "test", batch: int = 128) -> Dict[str, float]:
    ds = WindowDataset(data_dir, split)
    t0 = time.time()
    real_pos, rec_pos = [], []
    rot_err, trans_err = [], []
    for i in range(0, len(ds), batch):
        q, r = ds.batch(torch.arange(i, min(i + batch, len(ds))))
        z = vae.encode_arrays(q, r)
        out = vae.decode(z)
        rec_pos.append(out["world_pos"].double().numpy())
        mats = quat_to_matrix(q)
        real_world = vae.features(mats, r)["world_pos"]
        real_pos.append(real_world.double().numpy())
        rot_err.append(geodesic_angle(out["local_mats"][:, :, 1:], mats[:, :, 1:]).mean((1, 2)).numpy())
        trans_err.append((out["root_pos"] - r).norm(dim=-1).mean(1).numpy())
    real = np.concatenate(real_pos)
    rec = np.concatenate(rec_pos)
    from .protocol import skating_joints

    feet = skating_joints(vae.skeleton.parents, vae.feet)  # toes: as the evaluation protocol
    ref_jerk = float(metrics.jerk(real).mean())
    res = {
        "windows": int(len(ds)),
        "position_error_cm": 100.0 * float(metrics.mpjpe(rec, real).mean()),
        "rotation_error_deg": float(np.degrees(np.concatenate(rot_err).mean())),
        "translation_error_cm": 100.0 * float(np.concatenate(trans_err).mean()),
        "foot_skating_paper_real": float(metrics.foot_skating_ratio(real, feet, vae.fps, preset="paper").mean()),
        "foot_skating_paper_rec": float(metrics.foot_skating_ratio(rec, feet, vae.fps, preset="paper").mean()),
        "foot_skating_condmdi_real": float(metrics.foot_skating_ratio(real, feet, vae.fps, preset="condmdi").mean()),
        "foot_skating_condmdi_rec": float(metrics.foot_skating_ratio(rec, feet, vae.fps, preset="condmdi").mean()),
        "auj_real": float(metrics.auj(real, ref_jerk)),
        "auj_rec": float(metrics.auj(rec, ref_jerk)),
        "peak_jerk_real": float(metrics.peak_jerk(real)),
        "peak_jerk_rec": float(metrics.peak_jerk(rec)),
        "reference_jerk": ref_jerk,
        "seconds": time.time() - t0,
    }
    return res


def main(argv=None) -> int:  # python -m ninb.eval.reconstruction MODEL DATA [SPLIT]
    import argparse

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("model", help="VAE checkpoint folder or shipped model name")
    p.add_argument("data", help="prepared dataset folder")
    p.add_argument("--split", default="test")
    a = p.parse_args(argv)
    torch.set_num_threads(2)
    vae = MotionVAE.from_pretrained(a.model)
    print(json.dumps(evaluate_reconstruction(vae, a.data, a.split), indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
