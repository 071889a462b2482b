"""Data-parallel training (``torchrun -m ninb.cli train ...``, :mod:`ninb.distributed`) on CPU/gloo.

Two processes with ``--batch B`` must train as one process with ``--batch 2B``: every rank draws
the global batch and its random numbers and keeps its rows, DDP averages the gradients. So the
loss curves, the weights, the EMA and the VAE's latent statistics of the two runs agree up to
float32 rounding.

Tolerance: relative 1e-4 on every step's loss (5e-4 on the VAE's latent statistics) and 1e-4
absolute on the weights. What differs is only the order of float32 sums: DDP adds two
4-window mean gradients where one process reduces 8 windows in one kernel, and CPU matrix
kernels block 4 and 8 rows differently; that is ~1e-7 relative per step (4.7e-7 measured after
8 steps of the LDM), and Adam's per-weight normalisation keeps it from growing over a few
steps. A real defect (ranks drawing their own batches or noise, unsynchronised gradients,
a per-rank learning rate) moves the curve by 1e-2 or more from the first step on.

All 2-process runs share one ``torchrun`` launch: this file is also the worker it starts
(``python -m torch.distributed.run ... tests/test_ddp.py JOBS.json``), which runs the CLI
commands of ``JOBS.json`` one after the other on every rank, each command joining and leaving
the process group as ``torchrun -m ninb.cli train ...`` does. The one-process runs are the same
CLI commands, run here.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List

import pytest


STEPS, RESUMED = 6, 9


def _ldm(data: Path, vae: Path, out: Path, batch: int, steps: int, resume: bool = False) -> List[str]:
    return ["train", "ldm", "--data", str(data), "--vae", str(vae), "--out", str(out), "--preset", "tiny",
            "--batch", str(batch), "--max-steps", str(steps), "--log-every", "1", "--threads", "1",
            "--device", "cpu", "--minutes", "600", "--quiet"] + (["--resume"] if resume else [])


def _vae(data: Path, out: Path, batch: int) -> List[str]:
    return ["train", "vae", "--data", str(data), "--out", str(out), "--preset", "tiny", "--batch", str(batch),
            "--max-steps", str(STEPS), "--log-every", "1", "--threads", "1", "--device", "cpu", "--minutes", "600",
            "--quiet"]


def _evaluator(data: Path, out: Path, batch: int) -> List[str]:
    return ["train", "evaluator", "--data", str(data), "--out", str(out), "--batch", str(batch), "--max-epochs", "2",
            "--dropout", "0", "--threads", "1", "--device", "cpu", "--quiet"]


def _curve(run: Path, term: str) -> Dict[int, float]:
    """Per-step values of a logged loss term (train.log, ``--log-every 1``)."""
    out = {}
    for line in (run / "train.log").read_text().splitlines():
        m = re.search(rf" step (\d+) .*\b{term} (\S+)", line)
        if m and " val " not in line:
            out[int(m.group(1))] = float(m.group(2))
    return out


def _replica_spreads(run: Path) -> List[float]:
    lines = [l for l in (run / "train.log").read_text().splitlines() if "replicas: 2 process(es)" in l]
    assert lines, f"{run}/train.log has no replica check of a 2-process run"
    return [float(x) for x in re.findall(r"by (?:at most )?(\S+?)(?:,|$)", lines[-1])]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    import shutil

    import torch

    from eval_fixtures import make_dataset
    from model_fixtures import PYTHON_DIR
    from ninb.cli import main
    from ninb.train.vae import VAETrainConfig, train_vae

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ddp")
    data = make_dataset(root / "data", n_train=32, n_val=8, n_test=4)
    train_vae(data, root / "vae0", VAETrainConfig(preset="tiny", max_steps=2, eval_every=100, batch=8, crop=32,
                                                  threads=1), progress=False, device="cpu")
    vae = root / "vae0" / "best"
    two = [_ldm(data, vae, root / "ldm2", 4, STEPS), _ldm(data, vae, root / "ldm2", 4, RESUMED, resume=True),
           _vae(data, root / "vae2", 4), _evaluator(data, root / "ev2", 4)]
    jobs = root / "jobs.json"
    jobs.write_text(json.dumps(two))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(PYTHON_DIR), os.environ.get("PYTHONPATH", "")])}
    t0, c0 = time.time(), os.times()
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                           __file__, str(jobs)], capture_output=True, text=True, env=env, timeout=600)
    c1 = os.times()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    cpu = c1.children_user - c0.children_user + c1.children_system - c0.children_system
    print(f"\ntorchrun (2 processes, {len(two)} commands): {time.time() - t0:.1f} s wall, {cpu:.1f} s CPU")
    # the same commands in one process with the doubled batch
    assert main(_ldm(data, vae, root / "ldm1", 8, STEPS)) == 0
    shutil.copytree(root / "ldm1", root / "ldm1-at-6")
    assert main(_ldm(data, vae, root / "ldm1", 8, RESUMED, resume=True)) == 0
    assert main(_vae(data, root / "vae1", 8)) == 0
    assert main(_evaluator(data, root / "ev1", 8)) == 0
    return root


def _close(a: Dict[int, float], b: Dict[int, float], rtol: float) -> float:
    assert a.keys() == b.keys() and a, (sorted(a), sorted(b))
    worst = max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-12) for k in a)
    assert worst < rtol, (worst, a, b)
    return worst


def _weights(path: Path):
    from safetensors.torch import load_file

    files = sorted(path.glob("*.safetensors"))
    assert files, path
    out = {}
    for f in files:
        if f.name != "optimizer.safetensors":
            out.update({f"{f.stem}.{k}": v for k, v in load_file(str(f)).items()})
    return out


def _max_weight_diff(a: Path, b: Path) -> float:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    return max(float((wa[k].double() - wb[k].double()).abs().max()) for k in wa if wa[k].is_floating_point())


def test_ldm_two_processes_follow_the_one_process_curve(runs):
    one, two = _curve(runs / "ldm1-at-6", "total"), _curve(runs / "ldm2", "total")
    two = {k: v for k, v in two.items() if k <= STEPS}
    assert sorted(one) == list(range(1, STEPS + 1))
    _close(one, two, 1e-4)
    # the curve moves by far more than the tolerance, so matching it is not trivial
    assert max(one.values()) - min(one.values()) > 0.05 * max(one.values())
    # the EMA (what `best` holds) and the raw weights after the run, from rank 0's files
    assert _max_weight_diff(runs / "ldm1" / "last_ema", runs / "ldm2" / "last_ema") < 1e-4
    assert _max_weight_diff(runs / "ldm1" / "last", runs / "ldm2" / "last") < 1e-4
    # both ranks ended with the same weights and the same EMA (no per-rank drift)
    assert _replica_spreads(runs / "ldm2") == [0.0, 0.0]


def test_ldm_distributed_resume_continues_like_one_process(runs):
    log = (runs / "ldm2" / "train.log").read_text()
    assert "resumed at step 6" in log
    assert json.loads((runs / "ldm2" / "last" / "config.json").read_text())["meta"]["step"] == RESUMED
    one = {k: v for k, v in _curve(runs / "ldm1", "total").items() if k > STEPS}
    two = {k: v for k, v in _curve(runs / "ldm2", "total").items() if k > STEPS}
    assert sorted(two) == list(range(STEPS + 1, RESUMED + 1))
    _close(one, two, 1e-4)
    # rank 0 alone writes the log: each step is logged once
    steps = re.findall(r" step (\d+) lr ", log)
    assert len(steps) == len(set(steps)) == RESUMED


def test_vae_curve_and_latent_statistics_over_all_ranks(runs):
    import torch

    from ninb.models.vae import MotionVAE

    _close(_curve(runs / "vae1", "loss"), _curve(runs / "vae2", "loss"), 1e-4)
    a, b = MotionVAE.from_pretrained(runs / "vae1" / "best"), MotionVAE.from_pretrained(runs / "vae2" / "best")
    # rank 1 encodes every second window: the statistics are those of all windows only if
    # the ranks' sums are added up
    torch.testing.assert_close(b.latent_mean, a.latent_mean, rtol=5e-4, atol=5e-5)
    torch.testing.assert_close(b.latent_std, a.latent_std, rtol=5e-4, atol=5e-5)
    assert float(a.latent_std.min()) > 1e-4  # real statistics, not the floor
    assert _replica_spreads(runs / "vae2") == [0.0]


def test_evaluator_two_processes_train_as_one(runs):
    one = json.loads((runs / "ev1" / "metrics.json").read_text())
    two = json.loads((runs / "ev2" / "metrics.json").read_text())
    assert two["processes"] == 2 and one["processes"] == 1
    assert one["steps"] == two["steps"] and one["epochs"] == two["epochs"] == 2
    _close({h["epoch"]: h["loss"] for h in one["history"]}, {h["epoch"]: h["loss"] for h in two["history"]}, 1e-4)
    assert _replica_spreads(runs / "ev2") == [0.0]


def _worker(jobs: Path) -> int:
    """What each torchrun process runs: the CLI commands of ``jobs`` in order."""
    from ninb.cli import main

    for argv in json.loads(jobs.read_text()):
        rc = main(argv)
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(_worker(Path(sys.argv[1])))
