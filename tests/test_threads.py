"""The thread policy (ninb.threads): which count it picks, the overrides, that it restores
torch's setting and that ``import ninb`` sets OpenMP's waits before torch loads.
Selection only: the speed it buys is measured in benches/bench_contention.py."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest
import torch

from model_fixtures import PYTHON_DIR, STEPS, walk_motion

import ninb.pipeline as pipeline_mod
from ninb import threads
from ninb.errors import NinbValueError
from ninb.keyframes import Keyframes

R = threads.ROWS_PER_THREAD


@pytest.mark.parametrize("rows, cores, want", [
    (1, 2, 1), (4, 2, 1), (R - 1, 2, 1), (2 * R, 2, 2), (10**6, 2, 2),
    (4, 16, 1), (3 * R, 16, 3), (10**6, 16, 16), (2 * R, 1, 1),
])
def test_auto_gives_one_thread_per_block_of_rows_up_to_the_cores(rows, cores, want):
    assert threads.choose_threads(rows, "auto", cores=cores) == want


def test_explicit_and_off_settings():
    assert threads.choose_threads(1, 3, cores=2) == 3
    assert threads.choose_threads(10**6, "off", cores=2) is None


def test_precedence_call_then_instance_then_env(monkeypatch):
    monkeypatch.setenv("NINB_THREADS", "5")
    assert threads.resolve() == 5
    assert threads.resolve(None, 2) == 2
    assert threads.resolve(1, 2) == 1
    assert threads.resolve("off", 2) == "off"
    monkeypatch.setenv("NINB_THREADS", "off")
    assert threads.resolve() == "off"
    monkeypatch.delenv("NINB_THREADS")
    assert threads.resolve() == "auto"


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5", "9999"])
def test_bad_env_values_name_the_variable(monkeypatch, value):
    monkeypatch.setenv("NINB_THREADS", value)
    with pytest.raises(NinbValueError, match="NINB_THREADS"):
        threads.resolve()


def test_sampling_threads_sets_and_restores():
    torch.set_num_threads(2)
    with threads.sampling_threads(1, "auto") as n:
        assert n == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with threads.sampling_threads(1, "off") as n:
        assert n is None and torch.get_num_threads() == 2
    with pytest.raises(RuntimeError):
        with threads.sampling_threads(1, 1):
            raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


def test_each_python_thread_sets_and_restores_its_own_count():
    """OpenMP keeps the count per calling thread: a serving thread's call must not change
    the count another thread samples with, nor leave its own changed."""
    torch.set_num_threads(2)
    inside, release = threading.Barrier(2), threading.Event()
    seen = {}

    def worker():
        torch.set_num_threads(2)
        with threads.sampling_threads(1, 1):
            seen["inside"] = torch.get_num_threads()
            inside.wait()
            release.wait()
        seen["after"] = torch.get_num_threads()

    t = threading.Thread(target=worker)
    t.start()
    inside.wait()
    assert torch.get_num_threads() == 2  # this thread's count is untouched while the worker samples
    release.set()
    t.join()
    assert seen == {"inside": 1, "after": 2}


def test_inbetween_samples_under_the_policy(tiny_pipe, monkeypatch):
    """The count seen inside the sampler is the policy's (one thread per block), the
    instance's or the call's."""
    keys = Keyframes.from_motion(walk_motion(), [0, 40])
    seen = []
    real = pipeline_mod.run_method

    def spy(*a, **k):
        seen.append(torch.get_num_threads())
        return real(*a, **k)

    monkeypatch.setattr(pipeline_mod, "run_method", spy)
    torch.set_num_threads(2)
    tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0, threads="auto")
    assert seen == [1]
    seen.clear()
    tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0, threads=2)
    monkeypatch.setenv("NINB_THREADS", "2")
    tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0)
    monkeypatch.setenv("NINB_THREADS", "off")
    torch.set_num_threads(1)
    tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0)
    assert seen == [2, 2, 1]
    assert torch.get_num_threads() == 1


def _fresh(code: str, **env) -> str:
    e = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "NINB_THREADS")}
    e.update(env)
    e["PYTHONPATH"] = str(PYTHON_DIR)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=120,
                          check=True).stdout.strip()


def test_import_ninb_sets_the_waits_before_torch():
    code = ("import ninb, os; print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'), "
            "ninb.threads.describe()['wait_policy'])")
    assert _fresh(code) == "PASSIVE None passive"
    assert _fresh(code, NINB_THREADS="2") == "PASSIVE None passive"  # an explicit count: passive waits
    code = "import ninb, os; print(os.environ.get('OMP_WAIT_POLICY'), ninb.threads.describe()['wait_policy'])"
    assert _fresh(code, OMP_WAIT_POLICY="ACTIVE").startswith("ACTIVE kept")
    assert _fresh(code, NINB_THREADS="off").startswith("None off")
    late = "import torch, ninb, os; print(os.environ.get('OMP_WAIT_POLICY'), ninb.threads.describe()['wait_policy'])"
    assert _fresh(late).startswith("None too late")


def test_parallel_workers_only_under_auto():
    assert threads.parallel_workers(3, "auto", cores=2) == 2
    assert threads.parallel_workers(1, "auto", cores=8) == 1
    assert threads.parallel_workers(5, "auto", cores=8) == 5
    assert threads.parallel_workers(4, 2, cores=8) == 1
    assert threads.parallel_workers(4, "off", cores=8) == 1


def test_run_parallel_keeps_order_uses_other_threads_and_reraises():
    import threading
    import time

    names = []

    def task(i):
        def run():
            names.append(threading.current_thread().name)
            time.sleep(0.02 * (5 - i))  # later tasks finish first
            return i * i
        return run

    assert threads.run_parallel([task(i) for i in range(5)], 2) == [0, 1, 4, 9, 16]
    assert len(set(names)) == 2
    started = []

    def boom():
        raise RuntimeError("task 1 failed")

    def slow(i):
        def run():
            started.append(i)
            time.sleep(0.05)
            return i
        return run

    with pytest.raises(RuntimeError, match="task 1 failed"):
        threads.run_parallel([slow(0), boom] + [slow(i) for i in range(2, 8)], 2)
    assert len(started) < 7  # the failure stopped the rest from starting


def test_the_default_gives_the_same_bits_busy_or_idle(tiny_pipe):
    """docs/reproducibility.md: under the default policy the load never moves the thread
    count, so a call gives the same bits beside a busy process and on free cores, also for a
    long (chained) request, whose 6-row GEMMs round differently on two threads."""
    import time
    import numpy as np

    walk = walk_motion()
    for keys, length in ((Keyframes.from_motion(walk, [0, 20, 40]), 41), (Keyframes.from_motion(walk, [10, 150, 260]), 270)):
        kw = dict(length=length, n_samples=2, method="img", steps=STEPS, seed=9, guidance=dict(inner_steps=1, final_inner_steps=1))
        idle = tiny_pipe.inbetween(keys, **kw)
        child = subprocess.Popen([sys.executable, "-c", "while True: pass"])  # a competing busy process
        try:
            time.sleep(0.2)
            busy = tiny_pipe.inbetween(keys, **kw)
        finally:
            child.kill()
            child.wait()
        for a, b in zip(busy, idle):
            assert np.array_equal(a.local_rot, b.local_rot) and np.array_equal(a.root_pos, b.root_pos), length
