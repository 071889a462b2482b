"""The metric kernels' helper threads: `NINB_SPINCOUNT` and the same numbers
whether helpers are awake (small calls go parallel) or asleep (serial)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ninb
from ninb import metrics as M

PYTHON_DIR = Path(ninb.__file__).resolve().parent.parent

SCRIPT = """
import sys, numpy as np
from ninb import metrics as M
rng = np.random.default_rng(11)
pos = np.cumsum(rng.normal(scale=0.02, size=(64, 96, 22, 3)), axis=1).astype(np.float32)
pos[..., 1] = np.abs(pos[..., 1])
gt = pos + rng.normal(scale=0.01, size=pos.shape).astype(np.float32)
kf = np.array([0, 17, 50, 95])
for _ in range(3):  # later calls find the helpers awake (unless they sleep at once)
    out = [M.jerk(pos), M.foot_skating_ratio(pos, [10, 11], 30, preset="condmdi"),
           M.keyframe_error(pos, gt, kf), M.mpjpe(pos, gt)]
np.savez(sys.argv[1], *out)
"""


def _run(tmp_path: Path, spincount: "str | None", name: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PYTHON_DIR) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("NINB_SPINCOUNT", None)
    if spincount is not None:
        env["NINB_SPINCOUNT"] = spincount
    env["RAYON_NUM_THREADS"] = "2"
    return subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / name)], env=env,
                          capture_output=True, text=True, timeout=120)


def test_same_numbers_with_helpers_awake_and_asleep(tmp_path):
    for spin, name in [(None, "awake.npz"), ("0", "asleep.npz")]:
        r = _run(tmp_path, spin, name)
        assert r.returncode == 0, r.stderr
    a, b = np.load(tmp_path / "awake.npz"), np.load(tmp_path / "asleep.npz")
    assert len(a.files) == 4
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize("bad", ["abc", "-1", "1.5", "", "18446744073709551616"])
def test_bad_spincount_is_a_clear_error(tmp_path, bad):
    r = _run(tmp_path, bad, "x.npz")
    assert r.returncode != 0
    assert "NinbValueError" in r.stderr and "NINB_SPINCOUNT" in r.stderr and repr(bad) in r.stderr


def test_spincount_check_accepts_whole_numbers():
    for ok in [None, "0", " 300000 ", "18446744073709551615"]:
        ninb._check_spincount(ok)


def test_small_calls_match_after_many_back_to_back_calls():
    # back-to-back calls keep the helpers awake, so calls above ~32k values (here 79k) run
    # in parallel chunks: every sample must still get its own exact number
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(200, 32, 22, 3)).astype(np.float32)
    gt = pos + rng.normal(scale=0.1, size=pos.shape).astype(np.float32)
    kf = np.array([0, 9, 31])
    first = M.keyframe_error(pos, gt, kf)
    for _ in range(200):
        np.testing.assert_array_equal(M.keyframe_error(pos, gt, kf), first)
    for b in range(0, 200, 37):
        np.testing.assert_array_equal(M.keyframe_error(pos[b:b + 1], gt[b:b + 1], kf), first[b:b + 1])


def _child_metrics(q):
    rng = np.random.default_rng(2)
    pos = rng.normal(size=(256, 32, 22, 3)).astype(np.float32)
    from ninb import _native

    out = [M.keyframe_error(pos, pos + 0.1, np.array([0, 31])).tolist(), M.jerk(pos).shape]
    q.put(out + [_native.metric_team_stats()])


def test_metrics_work_in_a_forked_child():
    # the helper threads do not exist in a fork: the child's calls run on its own
    # thread (never touching the parent's team) and must give the right numbers
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("no fork on this platform")
    rng = np.random.default_rng(2)
    pos = rng.normal(size=(256, 32, 22, 3)).astype(np.float32)
    want = M.keyframe_error(pos, pos + 0.1, np.array([0, 31]))
    for _ in range(50):  # the parent's helpers are awake when it forks
        M.jerk(pos)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_metrics, args=(q,))
    p.start()
    got, shape, stats = q.get(timeout=60)
    p.join(timeout=60)
    assert p.exitcode == 0
    np.testing.assert_array_equal(np.array(got, dtype=np.float32), want)
    assert tuple(shape) == (256, 29)
    from ninb import _native

    assert tuple(stats) == _native.metric_team_stats()  # the child posted nothing
