"""Speed of the native kinematics and metric kernels vs torch / numpy / scipy.

Run:  RAYON_NUM_THREADS=2 .venv/bin/python benches/bench_kernels.py [--quick]
      RAYON_NUM_THREADS=2 .venv/bin/python benches/bench_kernels.py --metrics [--runs 5] [--sweep]
      RAYON_NUM_THREADS=1 .venv/bin/python benches/bench_kernels.py --cpu
      PYTHONPATH=OTHER/python ... times another checkout's build with the same script

``--cpu`` prints the process CPU time of one call of each native kernel (best of repeats, B=256,
T=128, J=22 float32): on a shared machine it moves much less with the load than wall time does.

Uses 2 threads on both sides (rayon pool and torch intra-op). Prints a
markdown table (median of repeats, milliseconds). Shapes: B=256, T=128, J=22
(SMPL/HumanML-like chain) plus a small sweep over B and T.
"""

from __future__ import annotations

import os

os.environ.setdefault("RAYON_NUM_THREADS", "2")

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation, Slerp

from ninb import metrics as M
from ninb.kinematics import forward_kinematics, slerp_reference_batched
from ninb.rotations import quat_to_6d
from ninb.ops import fk_torch

torch.set_num_threads(2)

# SMPL 22-joint parents (HumanML3D order)
PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]


def times(f, repeat=7, warmup=2, clock=time.perf_counter):
    """Seconds of `repeat` calls of f on `clock`, after `warmup` untimed calls."""
    for _ in range(warmup):
        f()
    ts = []
    for _ in range(repeat):
        t0 = clock()
        f()
        ts.append(clock() - t0)
    return ts


def timeit(f, repeat=7, warmup=2):
    return float(np.median(times(f, repeat, warmup))) * 1e3


def bandwidth_gbs():
    a = np.ones(64 * 2**20 // 4, dtype=np.float32)  # 64 MiB
    b = np.empty_like(a)
    ms = timeit(lambda: np.copyto(b, a), repeat=9)
    return 2 * a.nbytes / (ms * 1e-3) / 1e9  # read + write


def fk_inputs(b, t, j=22, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(b, t, j, 4)).astype(np.float32)
    root = rng.normal(size=(b, t, 3)).astype(np.float32)
    off = rng.normal(size=(j, 3))
    return q, root, off


def bench_fk(b, t, rows, bw, with_floor=False, repeat=7):
    q, root, off = fk_inputs(b, t)
    qt, rt = torch.from_numpy(q), torch.from_numpy(root)
    offt = torch.from_numpy(off).float()
    nat = timeit(lambda: forward_kinematics(q, root, off, PARENTS), repeat)
    tor = timeit(lambda: fk_torch(qt, rt, offt, PARENTS), repeat)
    rows.append((f"FK forward f32 B={b} T={t}", nat, tor, "torch fk_torch (CPU)"))
    if with_floor:
        n = b * t
        nbytes = n * 22 * 4 * 4 + n * 3 * 4 + n * 22 * 3 * 4 + n * 22 * 4 * 4
        floor = nbytes / (bw * 1e9) * 1e3
        return nat, floor, nbytes
    return nat, None, None


def bench_slerp(rows, b=256, t=128, j=22, k=8, scipy_sets=8):
    rng = np.random.default_rng(2)
    kf = np.stack([np.sort(rng.choice(t, size=k, replace=False)) for _ in range(b)])
    kr = rng.normal(size=(b, k, j, 4))
    kr /= np.linalg.norm(kr, axis=-1, keepdims=True)
    kt = rng.normal(size=(b, k, 3))
    nat = timeit(lambda: slerp_reference_batched(kf, kr, kt, t), 7) / b

    def scipy_one(i):
        times = np.clip(np.arange(t), kf[i, 0], kf[i, -1])
        out = np.empty((t, j, 4))
        for jj in range(j):
            out[:, jj] = Slerp(kf[i], Rotation.from_quat(kr[i, :, jj]))(times).as_quat()
        root = np.stack([np.interp(np.arange(t), kf[i], kt[i, :, c]) for c in range(3)], -1)
        return out, root

    sp = timeit(lambda: [scipy_one(i) for i in range(scipy_sets)], 3, 1) / scipy_sets
    rows.append((f"SLERP reference per set (T={t}, J={j}, K={k}; native batched B={b})", nat, sp, "scipy Slerp per joint"))


# Numpy baselines: for each metric several vectorised formulations are timed and
# the fastest one is the baseline (so the comparison is against numpy's best).


def np_jerk_a(pos):
    d3 = pos[:, 3:] - 3 * pos[:, 2:-1] + 3 * pos[:, 1:-2] - pos[:, :-3]
    return np.abs(d3).sum(-1).max(-1)


def np_jerk_b(pos):
    return np.abs(np.diff(pos, n=3, axis=1)).sum(-1).max(-1)


def _d3_inplace(pos):
    # fewer temporaries: (d - a) + 3 (b - c), in place
    d3 = pos[:, 3:] - pos[:, :-3]
    tmp = pos[:, 1:-2] - pos[:, 2:-1]
    tmp *= 3
    d3 += tmp
    return d3


def _l1_xyz(d3):
    # |.| in place, xyz sum as two strided adds (a reduction over an axis of 3 is slow)
    np.abs(d3, out=d3)
    s = d3[..., 0] + d3[..., 1]
    s += d3[..., 2]
    return s


def _max_joints(s):
    # max over the (short, innermost) joint axis as J - 1 strided np.maximum
    # passes: 2x faster than s.max(-1), whose inner loop is only J long
    m = s[..., 0].copy()
    for k in range(1, s.shape[-1]):
        np.maximum(m, s[..., k], out=m)
    return m


def np_jerk_c(pos):
    return _l1_xyz(_d3_inplace(pos)).max(-1)


def np_jerk_d(pos):
    return _max_joints(_l1_xyz(_d3_inplace(pos)))


def np_jerk_e(pos):
    return _max_joints(_l1_xyz(np.diff(pos, n=3, axis=1)))


def np_skate(pos, feet=(10, 11), fps=20.0):
    fp = pos[:, :, list(feet)]
    v = np.linalg.norm(fp[:, 1:][..., [0, 2]] - fp[:, :-1][..., [0, 2]], axis=-1) * fps
    h = fp[..., 1]
    contact = (h[:, :-1] < 0.05) & (h[:, 1:] < 0.05)
    vbar = uniform_filter1d(v, 5, axis=1, mode="constant")
    sk = contact & (v > 0.5) & (vbar > 0.5)
    return sk.any(-1).sum(1) / (pos.shape[1] - 1)


def np_skate_b(pos, feet=(10, 11), fps=20.0):
    # the feet gathered once into contiguous (B, F, xyz, T) lines: the time
    # differences and the filter (axis=-1) then run over contiguous memory;
    # the horizontal speed as sqrt(dx^2 + dz^2) (what linalg.norm computes)
    fp = np.ascontiguousarray(np.take(pos, list(feet), axis=2).transpose(0, 2, 3, 1))
    dx = fp[:, :, 0, 1:] - fp[:, :, 0, :-1]
    dz = fp[:, :, 2, 1:] - fp[:, :, 2, :-1]
    dx *= dx
    dz *= dz
    dx += dz
    v = np.sqrt(dx, out=dx)
    v *= fps
    h = fp[:, :, 1]
    contact = (h[..., :-1] < 0.05) & (h[..., 1:] < 0.05)
    vbar = uniform_filter1d(v, 5, axis=-1, mode="constant")
    sk = contact & (v > 0.5) & (vbar > 0.5)
    return sk.any(1).sum(1) / (pos.shape[1] - 1)


def np_kpe_a(pos, gt, kf):
    err = np.linalg.norm(pos[:, kf] - gt[:, kf], axis=-1).mean(-1)
    return err.mean(1)


def np_kpe_b(pos, gt, kf):
    d = pos[:, kf] - gt[:, kf]
    return np.sqrt(np.einsum("bkjc,bkjc->bkj", d, d)).mean((1, 2))


def np_kpe_c(pos, gt, kf):
    # np.take (faster than fancy indexing), then MPJPE's in-place strided form
    d = np.take(pos, kf, axis=1)
    d -= np.take(gt, kf, axis=1)
    d *= d
    s = d[..., 0] + d[..., 1]
    s += d[..., 2]
    np.sqrt(s, out=s)
    return s.reshape(s.shape[0], -1).mean(1)


def np_mpjpe_a(pos, gt):
    return np.linalg.norm(pos - gt, axis=-1).mean((1, 2))


def np_mpjpe_b(pos, gt):
    d = pos - gt
    return np.sqrt(np.einsum("btjc,btjc->btj", d, d)).mean((1, 2))


def np_mpjpe_c(pos, gt):
    d = pos - gt
    d *= d
    s = d[..., 0] + d[..., 1]
    s += d[..., 2]
    np.sqrt(s, out=s)
    return s.reshape(s.shape[0], -1).mean(1)


def timeit_pair(f, g, repeat=15, warmup=2):
    """Median ms of f and g, timed interleaved (f, g, f, g, ...) so that load
    changes on the shared machine hit both sides alike."""
    for _ in range(warmup):
        f()
        g()
    tf, tg = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        t1 = time.perf_counter()
        g()
        t2 = time.perf_counter()
        tf.append(t1 - t0)
        tg.append(t2 - t1)
    return float(np.median(tf)) * 1e3, float(np.median(tg)) * 1e3


def fastest(cands, repeat=9):
    """The fastest of several equivalent numpy formulations: (name, f). The
    candidates are timed round-robin (one call of each per round), so load
    changes on the shared machine hit all of them alike; median per candidate."""
    for _, f in cands:
        f()
    ts: list = [[] for _ in cands]
    for _ in range(repeat):
        for k, (_, f) in enumerate(cands):
            t0 = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t0)
    med = [float(np.median(x)) * 1e3 for x in ts]
    print("  numpy formulations: " + ", ".join(f"{name} {t:.3f} ms" for t, (name, _) in zip(med, cands)))
    k = int(np.argmin(med))
    return cands[k]


def bench_metrics(rows, b=256, t=128, j=22, bw=None, repeat=15):
    rng = np.random.default_rng(3)
    pos = np.cumsum(rng.normal(scale=0.02, size=(b, t, j, 3)), axis=1).astype(np.float32)
    pos[..., 1] = np.abs(pos[..., 1])
    gt = pos + rng.normal(scale=0.01, size=pos.shape).astype(np.float32)
    # six keyframes; at T=128: 0, 20, 45, 70, 100, 127
    kf = np.unique(np.round(np.array([0, 20, 45, 70, 100, 127]) / 127 * (t - 1)).astype(np.int64))
    for f in (np_jerk_a, np_jerk_b, np_jerk_c, np_jerk_d, np_jerk_e):
        np.testing.assert_allclose(M.jerk(pos), f(pos), rtol=1e-4, atol=1e-6)
    for f in (np_skate, np_skate_b):
        np.testing.assert_allclose(M.foot_skating_ratio(pos, [10, 11], 20, preset="condmdi"), f(pos), atol=1e-6)
    for f in (np_kpe_a, np_kpe_b, np_kpe_c):
        np.testing.assert_allclose(M.keyframe_error(pos, gt, kf), f(pos, gt, kf), rtol=1e-5)
    for f in (np_mpjpe_a, np_mpjpe_b, np_mpjpe_c):
        np.testing.assert_allclose(M.mpjpe(pos, gt), f(pos, gt), rtol=1e-5)
    jk = fastest([("d3 formula", lambda: np_jerk_a(pos)), ("np.diff n=3", lambda: np_jerk_b(pos)),
                  ("in-place d3, strided xyz sum", lambda: np_jerk_c(pos)),
                  ("in-place d3, strided xyz sum, strided joint max", lambda: np_jerk_d(pos)),
                  ("np.diff n=3, strided xyz sum, strided joint max", lambda: np_jerk_e(pos))])
    sk = fastest([("fancy index, linalg.norm + scipy uniform_filter1d", lambda: np_skate(pos)),
                  ("np.take, feet-major lines, sqrt + scipy uniform_filter1d", lambda: np_skate_b(pos))])
    kp = fastest([("linalg.norm", lambda: np_kpe_a(pos, gt, kf)), ("einsum", lambda: np_kpe_b(pos, gt, kf)),
                  ("np.take, in-place, strided xyz sum", lambda: np_kpe_c(pos, gt, kf))])
    mp = fastest([("linalg.norm", lambda: np_mpjpe_a(pos, gt)), ("einsum", lambda: np_mpjpe_b(pos, gt)),
                  ("in-place, strided xyz sum", lambda: np_mpjpe_c(pos, gt))])
    cases = [
        ("jerk", lambda: M.jerk(pos), jk),
        ("foot skating (condmdi)", lambda: M.foot_skating_ratio(pos, [10, 11], 20, preset="condmdi"), sk),
        ("keyframe error (K=6)", lambda: M.keyframe_error(pos, gt, kf), kp),
        ("MPJPE", lambda: M.mpjpe(pos, gt), mp),
    ]
    for name, nat, (how, ref) in cases:
        tn, tr = timeit_pair(nat, ref, repeat)
        rows.append((f"{name} f32 B={b} T={t}", tn, tr, f"vectorised numpy ({how})"))
    if bw:
        # memory-traffic floor: every byte the kernel must read, at the copy bandwidth
        fb = pos.nbytes
        fl = {"jerk": fb, "MPJPE": 2 * fb, "keyframe error (K=6)": 2 * b * len(kf) * j * 3 * 4,
              "foot skating (condmdi)": b * t * 64}  # 2 feet: one 64-byte cache line per frame
        print(f"metric memory-traffic floors at {bw:.1f} GB/s: "
              + ", ".join(f"{k} {v / 1e6:.2f} MB -> {v / (bw * 1e9) * 1e3:.3f} ms" for k, v in fl.items()))


def bench_cpu(b=256, t=128, j=22, repeat=7):
    """CPU ms (this process, all threads) of one native call per kernel, best of `repeat`."""
    q, root, off = fk_inputs(b, t, j)
    pos, _ = forward_kinematics(q, root, off, PARENTS)
    gt = pos + np.float32(0.01)
    kf = np.array([0, 20, 45, 70, 100, 127])
    calls = {
        "FK forward": lambda: forward_kinematics(q, root, off, PARENTS),
        "quat_to_6d": lambda: quat_to_6d(q),
        "jerk": lambda: M.jerk(pos),
        "foot skating (condmdi)": lambda: M.foot_skating_ratio(pos, [10, 11], 20, preset="condmdi"),
        "keyframe error (K=6)": lambda: M.keyframe_error(pos, gt, kf),
        "MPJPE": lambda: M.mpjpe(pos, gt),
    }
    print(f"CPU ms per call, f32 B={b} T={t} J={j} (best of {repeat}):")
    for name, f in calls.items():
        print(f"| {name} | {min(times(f, repeat, warmup=1, clock=time.process_time)) * 1e3:.2f} |")


#: (B, T) shapes of the scaling sweep, around B=256, T=128
SWEEP = [(32, 128), (1024, 128), (256, 64), (256, 256)]


def print_rows(rows):
    print()
    print("| kernel | native ms | baseline ms | speed-up | baseline |")
    print("| --- | ---: | ---: | ---: | --- |")
    for name, n, b, base in rows:
        print(f"| {name} | {n:.3f} | {b:.3f} | {b / n:.1f}x | {base} |")
    print()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the sweep")
    ap.add_argument("--metrics", action="store_true", help="only the metric kernels")
    ap.add_argument("--runs", type=int, default=1, help="with --metrics: repeat the whole comparison (formulation choice + timed pairs)")
    ap.add_argument("--sweep", action="store_true", help="with --metrics: then one run at each sweep shape (B, T)")
    ap.add_argument("--cpu", action="store_true", help="only the CPU time of each native kernel")
    args = ap.parse_args()
    if args.cpu:
        print(f"ninb from {Path(M.__file__).parent}; RAYON_NUM_THREADS={os.environ['RAYON_NUM_THREADS']}; "
              f"load average {os.getloadavg()[0]:.2f}")
        bench_cpu()
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"RAYON_NUM_THREADS={os.environ['RAYON_NUM_THREADS']}, torch threads={torch.get_num_threads()}, "
          f"torch {torch.__version__}, numpy {np.__version__}")
    print("load average (1, 5, 15 min) at start: %.2f %.2f %.2f" % os.getloadavg())
    print(f"ninb from {Path(M.__file__).parent}")
    bw = bandwidth_gbs()
    print(f"measured copy bandwidth (read+write, 64 MiB np.copyto): {bw:.1f} GB/s")
    rows: list = []
    if args.metrics:
        for r in range(args.runs):
            run_rows: list = []
            bench_metrics(run_rows, bw=bw if r == 0 else None)
            if args.runs > 1:
                print(f"run {r + 1}/{args.runs}: " + ", ".join(f"{n.split(' f32')[0]} {b / t:.1f}x" for n, t, b, _ in run_rows)
                      + " (load %.2f)" % os.getloadavg()[0])
            rows.append(run_rows)
        if args.runs == 1:
            print_rows(rows[0])
        else:
            # per kernel: median native / baseline ms over the runs, and the range of the ratios
            med_rows = []
            for k in range(len(rows[0])):
                name = rows[0][k][0]
                base = " / ".join(dict.fromkeys(r[k][3] for r in rows))
                tn = float(np.median([r[k][1] for r in rows]))
                tb = float(np.median([r[k][2] for r in rows]))
                ratios = [r[k][2] / r[k][1] for r in rows]
                med_rows.append((f"{name} (median of {args.runs} runs; ratio {min(ratios):.1f}-{max(ratios):.1f}x)", tn, tb, base))
            print_rows(med_rows)
        if args.sweep:
            sweep_rows: list = []
            for b, t in SWEEP:
                bench_metrics(sweep_rows, b=b, t=t)
            print_rows(sweep_rows)
        print("load average (1, 5, 15 min) at end: %.2f %.2f %.2f" % os.getloadavg())
        return
    nat, floor, nbytes = bench_fk(256, 128, rows, bw, with_floor=True)
    bench_slerp(rows)
    bench_metrics(rows, bw=bw)
    if not args.quick:
        for b, t in SWEEP:
            bench_fk(b, t, rows, bw, repeat=5)
        for b, t in SWEEP:
            bench_slerp(rows, b=b, t=t)
        for b, t in SWEEP:
            bench_metrics(rows, b=b, t=t)
    print_rows(rows)
    print(f"FK memory-traffic floor at B=256 T=128 J=22 f32: {nbytes / 1e6:.1f} MB in+out / {bw:.1f} GB/s = "
          f"{floor:.2f} ms; measured {nat:.2f} ms = {floor / nat * 100:.0f}% of the floor")


if __name__ == "__main__":
    main()
