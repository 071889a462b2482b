"""Benchmark: ``ninb.load_bvh`` over the whole Bandai pool, against a
numpy-assisted pure-Python loader doing the same job in the same run.

    .venv/bin/python benches/bench_bvh.py [--repeat 5] [--threads 2]

The pool is ``dataset-2.tar.xz`` plus ``dataset-1-train.tar.xz`` (2,724 clips),
extracted once into the git-ignored ``cache/bvh-pool/`` (not timed); files are
read from disk with the page cache warm. ``RAYON_NUM_THREADS`` is 1 unless set,
so ``load_bvh`` runs on one thread; ``load_bvh_many`` gets ``--threads``.

Rows (each pass covers the whole pool; median and range over ``--repeat``
passes, interleaved so that a busy moment of the shared machine hits every row):

- ``load_bvh``: one file at a time, path -> Motion;
- ``read_raw`` + ``motion_from_raw``: the same split in two calls, to show where
  the time goes (parse -> ``RawBvh``, then the Motion built from it);
- ``load_bvh_many``: all paths in one call on ``--threads`` threads;
- the baseline, ``numpy_load`` below: hierarchy with a Python token loop, the
  motion block with ``np.loadtxt``, then Euler -> quaternions, the moving
  ``joint_Root`` composed with Hips and sign continuity, all vectorised numpy
  (checked against ``load_bvh`` on a sample of the pool before timing).
  Its parse alone (``numpy_parse``) is reported too.

MB/s is pool bytes over wall seconds; "CPU" is the process CPU time of the pass
(all threads), the steadier number on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tarfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Tuple

os.environ.setdefault("RAYON_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import ninb  # noqa: E402
from ninb.io.bvh import motion_from_raw  # noqa: E402
from ninb.io.raw import read_raw  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ARCHIVES = ("dataset-2.tar.xz", "dataset-1-train.tar.xz")


def pool(data: Path, cache: Path) -> List[Path]:
    """Every ``.bvh`` of the two archives, extracted under ``cache`` once."""
    for name in ARCHIVES:
        dest = cache / name.split(".")[0]
        done = dest / ".complete"
        if not done.exists():
            dest.mkdir(parents=True, exist_ok=True)
            with tarfile.open(data / "bandai" / name, "r:xz") as tf:
                members = [m for m in tf if m.isfile() and m.name.lower().endswith(".bvh")]
                tf.extractall(dest, members=members, filter="data")
            done.write_text("ok")
    return sorted(cache.rglob("*.bvh"))


# --- the baseline: a numpy-assisted pure-Python BVH loader -----------------------------
_AX = {"X": 0, "Y": 1, "Z": 2}


def numpy_parse(text: str):
    """(names, parents, offsets (J,3), channels, frame_time, frames (T,C)) of BVH text."""
    head, _, motion = text.partition("MOTION")
    tok = head.split()
    names: List[str] = []
    parents: List[int] = []
    offsets: List[List[float]] = []
    channels: List[List[str]] = []
    stack: List[int] = []
    i, in_end = 1, False  # tok[0] == "HIERARCHY"
    while i < len(tok):
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            names.append(tok[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            stack.append(len(names) - 1)
            i += 3  # name, "{"
        elif t == "End":
            in_end = True
            i += 3  # "Site", "{"
        elif t == "OFFSET":
            if not in_end:
                offsets[stack[-1]] = [float(v) for v in tok[i + 1 : i + 4]]
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            channels[stack[-1]] = tok[i + 2 : i + 2 + n]
            i += 2 + n
        elif t == "}":
            if in_end:
                in_end = False
            else:
                stack.pop()
            i += 1
        else:
            raise ValueError(f"unexpected token {t!r}")
    lines = motion.split("\n", 3)
    n_frames = int(lines[1].split(":")[1])
    frame_time = float(lines[2].split(":")[1])
    n_ch = sum(len(c) for c in channels)
    # np.loadtxt over the lines: the fastest numpy reader of the motion block tried here
    # (174 MB per CPU-second, against 120 for np.fromstring(sep=" ") and 96 for str.split + np.array)
    frames = np.loadtxt(lines[3].splitlines(), dtype=np.float64, ndmin=2).reshape(n_frames, n_ch)
    return names, np.array(parents), np.array(offsets), channels, frame_time, frames


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def numpy_load(text: str, scale: float) -> Tuple[np.ndarray, np.ndarray]:
    """(local rotations (T, J, 4) xyzw, root positions (T, 3)) as ``load_bvh`` gives them
    for a Bandai clip: the joint_Root -> Hips chain composed into the root."""
    names, parents, offsets, channels, _, frames = numpy_parse(text)
    t_len, n = frames.shape[0], len(names)
    rot = np.zeros((t_len, n, 4))
    rot[..., 3] = 1.0
    trans = np.broadcast_to(offsets, (t_len, n, 3)).copy()
    col = 0
    for j, chans in enumerate(channels):
        for c in chans:
            v = frames[:, col]
            if c.endswith("position"):
                trans[:, j, _AX[c[0]]] = v
            else:
                half = np.radians(v) * 0.5
                q = np.zeros((t_len, 4))
                q[:, _AX[c[0]]] = np.sin(half)
                q[:, 3] = np.cos(half)
                rot[:, j] = _qmul(rot[:, j], q)
            col += 1
    root = 1 if n > 1 and list(parents).count(0) == 1 else 0
    root_pos = trans[:, 0] + _qrot(rot[:, 0], trans[:, root]) if root else trans[:, 0]
    local = rot[:, root:].copy()
    if root:
        local[:, 0] = _qmul(rot[:, 0], rot[:, 1])
    flips = np.cumsum(np.sum(local[1:] * local[:-1], -1) < 0, axis=0) % 2
    local[1:] *= (1 - 2 * flips)[..., None]
    return local, root_pos * scale


# --- timing --------------------------------------------------------------------------------------
def timed(fn: Callable[[], object]) -> Tuple[float, float]:
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.environ.get("NINB_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--cache", default=str(ROOT / "cache" / "bvh-pool"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scale", type=float, default=0.01)
    args = ap.parse_args()

    files = pool(Path(args.data), Path(args.cache))
    paths = [str(p) for p in files]
    total_mb = sum(p.stat().st_size for p in files) / 1e6
    for p in files:  # warm the page cache: the passes measure parsing, not the disk
        p.read_bytes()
    s = args.scale
    has_many = hasattr(ninb, "load_bvh_many")
    sample = paths[::25] + [p for p in paths if "dataset-1" in p]  # dataset-1 holds the moving joint_Roots
    diff = 0.0
    for p in sample:
        m = ninb.load_bvh(p, scale=s)
        q, r = numpy_load(Path(p).read_text(), s)
        diff = max(diff, float(np.abs(m.local_rot - q).max()), float(np.abs(m.root_pos - r).max()))
    assert diff < 1e-9, f"the baseline does not compute what load_bvh does (max diff {diff})"

    rows: Dict[str, Callable[[], object]] = {
        "load_bvh (1 thread)": lambda: [ninb.load_bvh(p, scale=s) for p in paths],
        "read_raw (parse only)": lambda: [read_raw(p) for p in paths],
    }
    raws = [read_raw(p) for p in paths]
    rows["motion_from_raw (Motion from parsed RawBvh)"] = lambda: [motion_from_raw(r, scale=s) for r in raws]
    if has_many:
        rows[f"load_bvh_many ({args.threads} threads)"] = lambda: ninb.load_bvh_many(paths, scale=s, threads=args.threads)
    rows["baseline numpy_load (1 thread)"] = lambda: [numpy_load(Path(p).read_text(), s) for p in paths]
    rows["baseline numpy_parse only"] = lambda: [numpy_parse(Path(p).read_text()) for p in paths]

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
          f"RAYON_NUM_THREADS={os.environ['RAYON_NUM_THREADS']}, numpy {np.__version__}")
    print(f"pool: {len(paths)} files, {total_mb:.1f} MB; {args.repeat} interleaved passes per row; "
          f"baseline == load_bvh on {len(sample)} files (max diff {diff:.1e})")
    times: Dict[str, List[Tuple[float, float]]] = {k: [] for k in rows}
    loads = []
    for _ in range(args.repeat):
        for k, fn in rows.items():
            times[k].append(timed(fn))
        loads.append(os.getloadavg()[0])
    print(f"load average (1 min) after each pass: {', '.join(f'{v:.2f}' for v in loads)}")
    med = {}
    for k, ts in times.items():
        walls = sorted(t for t, _ in ts)
        med[k] = statistics.median(walls)
        cpu = statistics.median(c for _, c in ts)
        print(f"{k:46s} {total_mb / med[k]:7.1f} MB/s median  [{total_mb / walls[-1]:.1f} .. "
              f"{total_mb / walls[0]:.1f}]  wall {med[k]:6.2f} s  cpu {cpu:6.2f} s = {total_mb / cpu:6.1f} MB/cpu-s")
    one, base = med["load_bvh (1 thread)"], med["baseline numpy_load (1 thread)"]
    print(f"load_bvh / numpy_load (same job): {base / one:.2f}x;  "
          f"load_bvh / numpy_parse (parse only): {med['baseline numpy_parse only'] / one:.2f}x")


if __name__ == "__main__":
    main()
