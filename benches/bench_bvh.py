"""Benchmark: parse the whole Bandai BVH pool with ninb's Rust parser, and
compare with the pure-Python PyPI ``bvh`` package on a subset.

    PYTHONPATH=python .venv/bin/python benches/bench_bvh.py [--data DIR] [--py-files 50] [--repeat 3]

The tar.xz is extracted once to /tmp (kept for later runs); only parsing is
timed. ``bvh`` only tokenizes (frames stay lists of str), so its timing adds
the float conversion of the frames (``np.array(frames, dtype=float)``) to be
comparable; its MB/s on the subset is extrapolated to the whole pool.
"""

from __future__ import annotations

import argparse
import os
import platform
import tarfile
import time
from pathlib import Path

import numpy as np

from ninb import _native
from ninb.io.raw import read_raw_many

ROOT = Path(__file__).resolve().parents[1]


def extract(tar_path: Path, dest: Path) -> list[Path]:
    done = dest / ".complete"
    if not done.exists():
        dest.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with tarfile.open(tar_path, "r:xz") as tf:
            members = [m for m in tf if m.isfile() and m.name.lower().endswith(".bvh")]
            tf.extractall(dest, members=members, filter="data")
        done.write_text("ok")
        print(f"extracted {len(members)} files in {time.perf_counter() - t0:.1f} s (not timed below)")
    return sorted(p for p in dest.rglob("*.bvh"))


CPU: dict = {}


def best_of(fn, repeat, key=None):
    """Best wall time of `repeat` runs; also records the process CPU time
    (all threads) of that run under CPU[key] (the machine is shared, so CPU
    seconds are the steadier number)."""
    best = None
    out = None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        t, c = time.perf_counter() - t0, time.process_time() - c0
        if best is None or t < best[0]:
            best = (t, c)
    if key:
        CPU[key] = best[1]
    return best[0], out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.environ.get("NINB_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--dest", default="/tmp/ninb_bench_bandai")
    ap.add_argument("--py-files", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    files = extract(Path(args.data) / "bandai" / "dataset-2.tar.xz", Path(args.dest))
    paths = [str(p) for p in files]
    sizes = [p.stat().st_size for p in files]
    total_mb = sum(sizes) / 1e6
    # warm the page cache so the timings measure parsing, not the disk
    blobs = [(p, Path(p).read_bytes()) for p in paths]

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
          f"rayon threads = {os.environ.get('RAYON_NUM_THREADS', 'default (all cores)')}")
    print(f"pool: {len(paths)} files, {total_mb:.1f} MB")

    t_bytes, raws = best_of(lambda: _native.read_bvh_many_bytes(blobs), args.repeat, "bytes")
    n_values = sum(r["frames"].size for r in raws)
    n_frames = sum(r["frames"].shape[0] for r in raws)
    del raws
    print(f"ninb read_bvh_many_bytes (in-memory, parallel): {t_bytes:.2f} s  "
          f"{total_mb / t_bytes:.0f} MB/s  [cpu {CPU['bytes']:.2f} s]  ({n_frames} frames, {n_values / 1e6:.1f} M values)")
    t_files, raws = best_of(lambda: _native.read_bvh_many(paths), args.repeat, "files")
    del raws
    print(f"ninb read_bvh_many (files, parallel):           {t_files:.2f} s  {total_mb / t_files:.0f} MB/s  [cpu {CPU['files']:.2f} s]")
    t_raw, raws = best_of(lambda: read_raw_many(paths), 1)
    del raws
    print(f"ninb.io.raw.read_raw_many (-> RawBvh):          {t_raw:.2f} s  {total_mb / t_raw:.0f} MB/s")
    t_one, _ = best_of(lambda: [_native.read_bvh_bytes(b, p) for p, b in blobs], args.repeat, "one")
    print(f"ninb read_bvh_bytes one by one (1 thread):      {t_one:.2f} s  {total_mb / t_one:.0f} MB/s  [cpu {CPU['one']:.2f} s = {total_mb / CPU['one']:.0f} MB per CPU-s]")

    try:
        from bvh import Bvh
    except ImportError:
        print("PyPI 'bvh' not installed (pip install bvh): no comparison")
        return
    rng = np.random.default_rng(0)
    idx = sorted(rng.choice(len(paths), size=min(args.py_files, len(paths)), replace=False))
    sub_mb = sum(sizes[i] for i in idx) / 1e6
    c0, t0 = time.process_time(), time.perf_counter()
    for i in idx:
        m = Bvh(blobs[i][1].decode())
        np.array(m.frames, dtype=np.float64)
    t_py, c_py = time.perf_counter() - t0, time.process_time() - c0
    py_mbs = sub_mb / t_py
    print(f"PyPI bvh 0.3 (pure Python) on {len(idx)} random files ({sub_mb:.1f} MB): {t_py:.2f} s  "
          f"{py_mbs:.2f} MB/s  [cpu {c_py:.2f} s = {sub_mb / c_py:.2f} MB per CPU-s] -> whole pool extrapolated {total_mb / py_mbs:.0f} s")
    print(f"speed-up: {total_mb / t_bytes / py_mbs:.0f}x (parallel, in-memory), "
          f"{total_mb / t_files / py_mbs:.0f}x (parallel, files), {total_mb / t_one / py_mbs:.0f}x (1 thread); "
          f"per CPU-second (1 thread vs Python): {(total_mb / CPU['one']) / (sub_mb / c_py):.0f}x")


if __name__ == "__main__":
    main()
