"""The native kernels on rayon's pool: the numbers do not depend on the thread
count, and a forked child (torch DataLoader workers, multiprocessing "fork")
computes instead of waiting forever for pool threads that fork did not copy."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ninb
from ninb import metrics as M
from ninb.kinematics import forward_kinematics

PYTHON_DIR = Path(ninb.__file__).resolve().parent.parent
PARENTS = [-1, 0, 1, 2, 0, 4, 5]

SCRIPT = """
import sys, numpy as np
from ninb import metrics as M
rng = np.random.default_rng(11)
pos = np.cumsum(rng.normal(scale=0.02, size=(768, 96, 22, 3)), axis=1).astype(np.float32)
pos[..., 1] = np.abs(pos[..., 1])
gt = pos + rng.normal(scale=0.01, size=pos.shape).astype(np.float32)
out = [M.jerk(pos), M.foot_skating_ratio(pos, [10, 11], 30, preset="condmdi"),
       M.keyframe_error(pos, gt, np.arange(0, 96, 8)), M.mpjpe(pos, gt)]
np.savez(sys.argv[1], *out)
"""


def _run(tmp_path: Path, threads: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PYTHON_DIR) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["RAYON_NUM_THREADS"] = str(threads)
    out = tmp_path / f"t{threads}.npz"
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def test_same_numbers_on_one_and_two_threads(tmp_path):
    # 768 x 96 x 22 x 3 values (12 keyframes): every kernel splits the batch over the pool on 2 threads
    one, two = _run(tmp_path, 1), _run(tmp_path, 2)
    assert len(one) == 4
    for k in one:
        np.testing.assert_array_equal(one[k], two[k])


def _inputs():
    rng = np.random.default_rng(2)
    pos = rng.normal(size=(512, 32, 22, 3)).astype(np.float32)
    q = rng.normal(size=(65536, len(PARENTS), 4)).astype(np.float32)
    root = rng.normal(size=(65536, 3)).astype(np.float32)
    off = rng.normal(size=(len(PARENTS), 3))
    return pos, q, root, off


def _all_kernels():
    pos, q, root, off = _inputs()
    return [
        M.jerk(pos),
        M.mpjpe(pos, pos + np.float32(0.1)),
        M.keyframe_error(pos, pos + np.float32(0.1), np.array([0, 31])),
        M.foot_skating_ratio(pos, [3, 4], 30.0),
        *forward_kinematics(q, root, off, PARENTS),
    ]


def _child(queue) -> None:
    queue.put([a.tolist() for a in _all_kernels()])


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="no fork on this platform")
def test_kernels_finish_in_a_forked_child():
    want = _all_kernels()  # the parent's pool has run jobs (and has worker threads) when it forks
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    p = ctx.Process(target=_child, args=(queue,))
    p.start()
    try:
        got = queue.get(timeout=60)
    finally:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()
    assert p.exitcode == 0
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g, dtype=w.dtype), w)
