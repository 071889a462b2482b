"""VAE reconstruction quality on a prepared split.

For every window: encode (posterior mean), decode all 128 frames, and compare with
the real window: mean global joint position error (cm), parent-relative joint
rotation error of the non-root joints (degrees, geodesic), root translation error
(cm), and the foot-skating ratio (both presets) and AUJ of the reconstructions
next to those of the real windows (AUJ reference: the real windows' mean jerk).

With an ``evaluator`` (a folder with reference statistics, :mod:`ninb.eval.reference`), also the
FID and KID of the reconstructions and, beside them, of the real windows themselves (the floor:
the same windows scored unchanged) against the training split's reference, and both windows'
mean jerk over valid frames relative to the reference's: how far the decoder alone sits from the
data, the level no sampler on this VAE can go below.
"""

from __future__ import annotations

import json
import time
from typing import Dict

import numpy as np
import torch

from .. import metrics
from ..ops.geometry import geodesic_angle, matrix_to_quat, quat_to_matrix
from ..data.windows import WindowDataset
from ..models.vae import MotionVAE

__all__ = ["evaluate_reconstruction"]


@torch.no_grad()
def evaluate_reconstruction(vae: MotionVAE, data_dir, split: str = "test", batch: int = 128,
                            evaluator=None) -> Dict[str, float]:
    ds = WindowDataset(data_dir, split)
    t0 = time.time()
    real_pos, rec_pos, rec_rot, rec_root = [], [], [], []
    rot_err, trans_err = [], []
    for i in range(0, len(ds), batch):
        q, r = ds.batch(torch.arange(i, min(i + batch, len(ds))))
        z = vae.encode_arrays(q, r)
        out = vae.decode(z)
        if evaluator is not None:
            rec_rot.append(matrix_to_quat(out["local_mats"]).float())
            rec_root.append(out["root_pos"].float())
        rec_pos.append(out["world_pos"].double().numpy())
        mats = quat_to_matrix(q)
        real_world = vae.features(mats, r)["world_pos"]
        real_pos.append(real_world.double().numpy())
        rot_err.append(geodesic_angle(out["local_mats"][:, :, 1:], mats[:, :, 1:]).mean((1, 2)).numpy())
        trans_err.append((out["root_pos"] - r).norm(dim=-1).mean(1).numpy())
    real = np.concatenate(real_pos)
    rec = np.concatenate(rec_pos)
    from .windows import skating_joints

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
    }
    if evaluator is not None:
        res.update(_scores(evaluator, ds, torch.cat(rec_rot), torch.cat(rec_root), real, rec))
    res["seconds"] = time.time() - t0
    return res


def _scores(evaluator_dir, ds: WindowDataset, rot: torch.Tensor, root: torch.Tensor, real: np.ndarray,
            rec: np.ndarray) -> Dict[str, float]:
    from ..models.evaluator import Evaluator
    from .reference import load_reference, valid_jerk_mean
    from .scores import fid, kid
    from .tasks import ProtocolParams

    ev, ref, p = Evaluator.from_pretrained(evaluator_dir), load_reference(evaluator_dir), ProtocolParams()
    valid = ds.valid.numpy()
    out: Dict[str, float] = {}
    for name, (q, r, pos) in (("real", (ds.local_rot.float(), ds.root_pos.float(), real)), ("rec", (rot, root, rec))):
        emb = ev.score(q, r)["embedding"].astype(np.float64)
        out[f"fid_{name}"] = fid(emb, (ref.mean, ref.cov))
        out[f"kid_{name}"], out[f"kid_std_{name}"] = kid(emb, ref.kid_sample, p.kid_subsets, p.kid_subset_size, seed=p.seed)
        s, c = valid_jerk_mean(pos, valid)
        out[f"jerk_ratio_{name}"] = s / max(c, 1) / ref.reference_jerk
    return out


def main(argv=None) -> int:  # python -m ninb.eval.reconstruction MODEL DATA [SPLIT]
    import argparse

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("model", help="VAE checkpoint folder or shipped model name")
    p.add_argument("data", help="prepared dataset folder")
    p.add_argument("--split", default="test")
    p.add_argument("--evaluator", default=None, help="evaluator folder with reference statistics: adds FID/KID")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    vae = MotionVAE.from_pretrained(a.model)
    print(json.dumps(evaluate_reconstruction(vae, a.data, a.split, evaluator=a.evaluator), indent=1))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
