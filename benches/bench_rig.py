"""Benchmark: in-betweening on a user's own rig against the model's own skeleton, on the same
held-out Bandai clips, keys and seeds.

    .venv/bin/python benches/bench_rig.py [--clips 8] [--steps 100] [--threads 1]

The "user's rig" is each test clip made into another rig whose true motion is known: every
joint frame rotated by a constant random rotation (the offsets turned with it, so positions are
unchanged and no local rotation is the model's), every joint renamed (``Char:L_Thigh``, ...), in
inches, written as a BVH file and loaded the way a user loads one (``ninb.load_bvh``, no scale:
the unit is inferred from the rig's height). Both paths run ``InBetweener.inbetween`` with the
user's defaults (rig="auto") on keys at frames 0, 40, 80, 120 and compare, in metres, the key
error (every joint, world space), the mean jerk of all joints and the foot skating ratio
(:func:`ninb.metrics.foot_skating_ratio`, paper preset) of the output; the retargeting time is
that of the rig path's keys onto the model and the outputs back
(:func:`ninb.rig.adapter.adapt_keysets`, :meth:`RigContext.back`), over an in-between's time.

Clips: the first ``--clips`` test-split clips of 121 frames or more of the prepared cache's
manifest (``cache/bandai-v2``), read from ``dataset-2.tar.xz``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

NAMES = {"Hips": "Pelvis", "Spine": "Spine_01", "Chest": "Spine_02", "Neck": "Neck_01", "Head": "Head",
         **{f"{a}_{s}": f"{s}_{b}" for s in "LR" for a, b in (
             ("Shoulder", "Clavicle"), ("UpperArm", "UpperArm"), ("LowerArm", "Forearm"), ("Hand", "Hand"),
             ("UpperLeg", "Thigh"), ("LowerLeg", "Calf"), ("Foot", "Foot"), ("Toes", "Toe"))}}
INCH = 0.0254
FRAMES = [0, 40, 80, 120]


def rerest(motion, rng):
    """The motion on a rig with every joint frame turned by a constant rotation, renamed, in inches."""
    from ninb.motion import Motion
    from ninb.rotations import matrix_to_quat, quat_to_matrix
    from ninb.skeleton import Skeleton
    from scipy.spatial.transform import Rotation

    sk = motion.skeleton
    c = Rotation.random(sk.n_joints, random_state=rng).as_matrix()
    local = quat_to_matrix(np.ascontiguousarray(motion.local_rot))
    new = np.empty_like(local)
    off = np.empty_like(sk.offsets)
    for j, p in enumerate(sk.parents):
        cp = np.eye(3) if p < 0 else c[p]
        new[:, j] = cp.T @ local[:, j] @ c[j]
        off[j] = cp.T @ sk.offsets[j]
    ends = [None if e is None else c[j].T @ np.asarray(e) / INCH for j, e in enumerate(sk.end_sites)]
    rig = Skeleton([f"Char:{NAMES[n]}" for n in sk.names], sk.parents, off / INCH, ends)
    return Motion(rig, matrix_to_quat(np.ascontiguousarray(new)), motion.root_pos / INCH, motion.fps, 1.0, "in")


def clips(n, data):
    man = json.loads(Path("cache/bandai-v2/manifest.json").read_text()) if Path("cache/bandai-v2").exists() else \
        json.loads(Path("/work/main/cache/bandai-v2/manifest.json").read_text())
    want = [c["name"] for c in man["clips"] if c["split"] == "test" and c["frames"] >= 121 and c["source"] == 0]
    want = set(sorted(want)[:n])
    out = {}
    with tarfile.open(data / "bandai" / "dataset-2.tar.xz") as tar:
        for m in tar:
            base = os.path.basename(m.name)
            if base in want:
                out[base] = tar.extractfile(m).read()
                if len(out) == len(want):
                    break
    return [out[k] for k in sorted(out)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=8)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", default=os.environ.get("NINB_DATA", "../shared/data"))
    a = ap.parse_args()
    import torch

    import ninb
    from ninb.io.bvh import load_bvh, load_bvh_bytes, save_bvh
    from ninb.keyframes import Keyframes
    from ninb.metrics import foot_skating_ratio, jerk
    from ninb.rig.adapter import adapt_keysets

    torch.set_num_threads(a.threads)
    pipe = ninb.InBetweener.from_pretrained("bandai-small", threads=a.threads)
    rng = np.random.default_rng(0)
    rows = {"native": [], "rig": []}
    t_ib, t_rt = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, text in enumerate(clips(a.clips, Path(a.data))):
            native = load_bvh_bytes(text, f"clip_{i}.bvh", scale=0.01).slice(0, 121)
            path = Path(tmp) / f"rig_{i}.bvh"
            save_bvh(rerest(native, rng), path)
            user = load_bvh(path)
            for kind, motion in (("native", native), ("rig", user)):
                keys = Keyframes.from_motion(motion, FRAMES)
                t0 = time.perf_counter()
                out = pipe.inbetween(keys, length=121, n_samples=1, steps=a.steps, seed=i)[0]
                dt = time.perf_counter() - t0
                if kind == "rig":
                    t1 = time.perf_counter()
                    km, ctx = adapt_keysets([keys], pipe.skeleton, "auto", pipe._reference_pose())
                    from ninb.motion import Motion
                    ctx[0].back([Motion(pipe.skeleton, np.repeat(km[0].local_rot[:1], 121, 0),
                                        np.repeat(km[0].root_pos[:1], 121, 0), keys.fps)])
                    t_rt.append(time.perf_counter() - t1)
                    t_ib.append(dt)
                pos = out.global_positions()
                truth = native.global_positions()
                key_err = float(np.linalg.norm(pos[FRAMES] - truth[FRAMES], axis=-1).mean())
                feet = out.skeleton.foot_joints()
                skate = float(foot_skating_ratio(pos[None], feet, out.fps)[0])
                rows[kind].append((key_err, float(jerk(pos[None]).mean()), skate))
    nat, rig = np.array(rows["native"]), np.array(rows["rig"])
    print(f"host: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; {a.clips} clips, "
          f"{a.steps} steps, keys at {FRAMES}, 121 frames")
    print("| path | key error (cm) | jerk (m/frame^3, mean) | foot skating | ")
    print("|---|---|---|---|")
    for name, r in (("model's skeleton (native)", nat), ("user's rig (re-rested, renamed, inches)", rig)):
        print(f"| {name} | {100 * r[:, 0].mean():.2f} | {r[:, 1].mean():.4f} | {r[:, 2].mean():.3f} |")
    print(f"| rig - native | {100 * (rig[:, 0].mean() - nat[:, 0].mean()):+.2f} cm | "
          f"{rig[:, 1].mean() / nat[:, 1].mean():.3f}x | {rig[:, 2].mean() / max(nat[:, 2].mean(), 1e-9):.3f}x |")
    print(f"retargeting (keys onto the model, the output back): {1000 * np.median(t_rt):.1f} ms median, "
          f"{100 * np.median(np.array(t_rt) / np.array(t_ib)):.1f} % of the in-between's {np.median(t_ib):.2f} s")


if __name__ == "__main__":
    main()
