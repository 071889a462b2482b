"""Benchmark: in-betweening on a user's own rig against the model's own skeleton, on the same
held-out Bandai clips, keys and seeds.

    .venv/bin/python benches/bench_rig.py [--clips 8] [--steps 100] [--threads 1] [--no-exact] [--no-real-rigs]

The "user's rig" is each test clip made into another rig whose true motion is known: every
joint frame rotated by a constant random rotation (the offsets turned with it, so positions are
unchanged and no local rotation is the model's), every joint renamed (``Char:L_Thigh``, ...), in
inches, written as a BVH file and loaded the way a user loads one (``ninb.load_bvh``, no scale:
the unit is inferred from the rig's height). Both paths run ``InBetweener.inbetween`` with the
user's defaults (rig="auto") on keys at frames 0, 40, 80, 120 and compare, in metres, the key
error (every joint, world space), the mean jerk of all joints and the foot skating ratio
(:func:`ninb.metrics.foot_skating_ratio`, presets paper and condmdi, on the evaluation's toe
joints with heights above the clip's lowest toe, and the toes' mean sliding speed while in
contact, which the ratios, zero on most clips, leave out) of the output; the retargeting time is that of the rig path's keys onto the model and the outputs back
(:func:`ninb.rig.adapter.adapt_keysets`, :meth:`RigContext.back`), over an in-between's time,
and the rig path's whole time over the native path's. A second table in-betweens each real rig
of the shared data (``other/``, its first 121 frames) and the public rigs of ``tests/rig_hierarchies.py`` as ``ninb inbetween FILE`` does, keys at
the first, middle and last of its frames on the model's frames, checks the BVH written is on the input's hierarchy and,
with ``exact=True``, how far any joint of the rig is from its key.

Clips: the first ``--clips`` test-split clips of 121 frames or more of the prepared cache's
manifest (``cache/bandai-v2``), read from ``dataset-2.tar.xz``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import sys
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


def slide(pos, feet, fps, height=0.05):
    """Mean horizontal speed (m/s) of the ``feet`` joints over the frame pairs where a joint is
    below ``height`` at both frames (in contact): foot sliding as a number, where the skating
    ratios count frames past a speed threshold."""
    p = pos[:, feet]
    v = np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * fps
    contact = (p[1:, :, 1] < height) & (p[:-1, :, 1] < height)
    return float(v[contact].mean()) if contact.any() else 0.0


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
    ap.add_argument("--no-exact", dest="exact", action="store_false",
                    help="leave out the exact=True pass on the user's rig (its key error)")
    ap.add_argument("--no-real-rigs", dest="real_rigs", action="store_false",
                    help="leave out the table of the real rigs (the shared data's other/ and tests/rig_hierarchies.py)")
    a = ap.parse_args()
    import torch

    import ninb
    from ninb.io.bvh import load_bvh, load_bvh_bytes, save_bvh
    from ninb.keyframes import Keyframes
    from ninb.eval.windows import skating_joints
    from ninb.metrics import foot_skating_ratio, jerk
    from ninb.rig.adapter import adapt_keysets

    torch.set_num_threads(a.threads)
    pipe = ninb.InBetweener.from_pretrained("bandai-small", threads=a.threads)
    rng = np.random.default_rng(0)
    rows = {"native": [], "rig": []}
    t_ib, t_rt, t_path = [], [], {"native": [], "rig": []}
    exact_err = []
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
                t_path[kind].append(dt)
                if kind == "rig":
                    t1 = time.perf_counter()
                    km, ctx = adapt_keysets([keys], pipe.skeleton, "auto", pipe._reference_pose())
                    from ninb.motion import Motion
                    ctx[0].back([Motion(pipe.skeleton, np.repeat(km[0].local_rot[:1], 121, 0),
                                        np.repeat(km[0].root_pos[:1], 121, 0), keys.fps)])
                    t_rt.append(time.perf_counter() - t1)
                    t_ib.append(dt)
                    if a.exact:  # every joint of the user's rig at every key (the output in metres, the file in inches)
                        ex = pipe.inbetween(keys, length=121, n_samples=1, steps=a.steps, seed=i, exact=True)[0]
                        hit = ex.global_positions()[FRAMES]
                        want = user.global_positions()[FRAMES] * INCH
                        exact_err.append(float(np.linalg.norm(hit - want, axis=-1).max()))
                pos = out.global_positions()
                truth = native.global_positions()
                key_err = float(np.linalg.norm(pos[FRAMES] - truth[FRAMES], axis=-1).mean())
                # the evaluation's skating joints (toes) of the native skeleton, the same joints on both rigs
                # (renaming keeps the order), heights from the clip's own ground (its lowest toe)
                feet = skating_joints(native.skeleton.parents, native.skeleton.foot_joints())
                low = pos.copy()
                low[..., 1] -= truth[:, feet, 1].min()
                skate = float(foot_skating_ratio(low[None], feet, out.fps, preset="paper")[0])
                either = float(foot_skating_ratio(low[None], feet, out.fps, preset="condmdi")[0])
                rows[kind].append((key_err, float(jerk(pos[None]).mean()), skate, either, slide(low, feet, out.fps)))
    nat, rig = np.array(rows["native"]), np.array(rows["rig"])
    print(f"host: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; {a.clips} clips, "
          f"{a.steps} steps, keys at {FRAMES}, 121 frames")
    print("| path | key error (cm) | jerk (m/frame^3, mean) | foot skating (paper) | foot skating (condmdi) | contact sliding (cm/s) |")
    print("|---|---|---|---|---|---|")
    for name, r in (("model's skeleton (native)", nat), ("user's rig (re-rested, renamed, inches)", rig)):
        print(f"| {name} | {100 * r[:, 0].mean():.2f} | {r[:, 1].mean():.5f} | {r[:, 2].mean():.4f} | {r[:, 3].mean():.4f} | {100 * r[:, 4].mean():.2f} |")

    def ratio(k: int) -> str:
        return f"{rig[:, k].mean() / nat[:, k].mean():.3f}x" if nat[:, k].mean() > 0 else \
            ("1x (both 0)" if rig[:, k].mean() == 0 else "inf (native 0)")

    print(f"| rig vs native | {100 * (rig[:, 0].mean() - nat[:, 0].mean()):+.2f} cm | {ratio(1)} | {ratio(2)} | {ratio(3)} | {ratio(4)} |")
    print(f"retargeting (keys onto the model, the output back): {1000 * np.median(t_rt):.1f} ms median, "
          f"{100 * np.median(np.array(t_rt) / np.array(t_ib)):.1f} % of the in-between's {np.median(t_ib):.2f} s; "
          f"rig path / native path time, median over clips: "
          f"{np.median(np.array(t_path['rig']) / np.array(t_path['native'])):.3f}x")
    if exact_err:
        print(f"exact=True on the user's rig: every joint at every key within {1e6 * max(exact_err):.2f} um "
              f"(max over {len(exact_err)} clips)")
    if a.real_rigs:
        real_rigs(pipe, a.steps)


#: frames of the shared data's files kept (their first ones), as tests/rig_files.py cuts them
SHARED_FRAMES = 121


def grid_keys(n_frames: int, fps: float, model_fps: float) -> list:
    """First, middle and last of a file's frames that fall on the model's frames (as a user
    picks ``--frames`` for ``ninb inbetween``)."""
    on = [f for f in range(n_frames) if abs(f * model_fps / fps - round(f * model_fps / fps)) < 1e-3]
    return sorted({on[0], on[len(on) // 2], on[-1]})


def real_rigs(pipe, steps: int) -> None:
    """Each real rig of the shared data's ``other/`` (its first ``SHARED_FRAMES`` frames) and of
    tests/rig_hierarchies.py the way ``ninb inbetween FILE --frames ...`` takes it: detected, units
    inferred, in-betweened, written as BVH and read back on the input's hierarchy; and with
    ``exact=True``, the largest distance of any joint of the rig from its key at the keys."""
    from ninb.io.bvh import load_bvh, save_bvh
    from ninb.keyframes import Keyframes
    from ninb.rig.commands import load_rig_motion

    print()
    print("| real rig | joints | preset | unit inferred | height | keys | BVH on the input's hierarchy | "
          "exact=True: max key error |")
    print("|---|---|---|---|---|---|---|---|")
    repo = Path(__file__).resolve().parents[1]
    shared = Path(os.environ.get("NINB_DATA") or repo.parent / "shared" / "data") / "other"
    sys.path.insert(0, str(repo / "tests"))
    from rig_hierarchies import write_rigs

    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as rigs:
        files = sorted(shared.glob("*.bvh")) + sorted(write_rigs(Path(rigs)))
        for path in files:
            motion, rec = load_rig_motion(path, None, "auto", pipe.skeleton)
            motion = motion.slice(0, min(motion.n_frames, SHARED_FRAMES))
            frames = grid_keys(motion.n_frames, motion.fps, pipe.fps)
            length = max(frames[-1] + 1, 30)
            keys = Keyframes.from_motion(motion, frames)
            out = pipe.inbetween(keys, length=length, steps=steps, seed=0)[0]
            exact = pipe.inbetween(keys, length=length, steps=steps, seed=0, exact=True)[0]
            err = float(np.linalg.norm(exact.global_positions()[frames] - motion.global_positions()[frames],
                                       axis=-1).max())
            dst = Path(tmp) / path.name
            save_bvh(out, dst)
            src, got = load_bvh(path).skeleton, load_bvh(dst).skeleton
            same = (got.names == src.names and np.array_equal(got.parents, src.parents)
                    and np.allclose(got.offsets, src.offsets, atol=1e-4) and got.channels == src.channels)
            print(f"| {path.name} | {src.n_joints} | {rec['preset'] or '(names + topology)'} | {rec['unit']} | "
                  f"{rec['height_m']:.2f} m | {frames} | {'yes' if same else 'NO'} | {1e6 * err:.2f} µm |",
                  flush=True)


if __name__ == "__main__":
    main()
