"""Pieces shared by the training loops of ``ninb.train`` and of the evaluator (``ninb.eval``), kept
below both so that neither imports the other: logging, optimizer state on disk, the learning-rate
schedule, the training progress and the wall-clock budget."""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from .errors import CheckpointError

__all__ = ["make_logger", "save_optimizer", "load_optimizer", "lr_at", "progress_fraction", "next_lr", "Timer",
           "config_difference", "draw_windows", "run_single_process"]


def make_logger(out_dir: Path, name: str, write: bool = True) -> logging.Logger:
    """The run's logger, writing ``out_dir/train.log``; with ``write=False`` (every rank of a
    distributed run but 0) one that drops its messages and creates nothing."""
    if not write:
        quiet = logging.getLogger(f"ninb.train.{name}.{out_dir}.replica")
        quiet.propagate = False
        quiet.setLevel(logging.CRITICAL)
        return quiet
    out_dir.mkdir(parents=True, exist_ok=True)
    log = logging.getLogger(f"ninb.train.{name}.{out_dir}")
    log.setLevel(logging.INFO)
    if not log.handlers:
        fh = logging.FileHandler(out_dir / "train.log")
        fh.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        log.addHandler(fh)
    return log


def save_optimizer(opt: torch.optim.Optimizer, path: Path, extra: dict) -> None:
    sd = opt.state_dict()
    tensors: Dict[str, torch.Tensor] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"{pid}.{k}"] = v.detach().cpu() if torch.is_tensor(v) else torch.tensor(v)
    tmp = path.with_suffix(".tmp")
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)
    meta = {"param_groups": sd["param_groups"], **extra}
    jtmp = path.with_suffix(".json.tmp")
    jtmp.write_text(json.dumps(meta))
    os.replace(jtmp, path.with_suffix(".json"))


def load_optimizer(opt: torch.optim.Optimizer, path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: no optimizer state to resume from")
    meta = json.loads(path.with_suffix(".json").read_text())
    tensors = load_file(str(path))
    state: Dict[int, Dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        pid, k = key.split(".", 1)
        state.setdefault(int(pid), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    return meta


def draw_windows(n_rows: int, n_windows: int, gen: torch.Generator,
                 weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Indices of ``n_rows`` training windows for one step, drawn with replacement: uniformly
    (``weights`` None: the draws of every run before per-source weights existed), else in
    proportion to ``weights`` (N,)."""
    if weights is None:
        return torch.randint(0, n_windows, (n_rows,), generator=gen)
    return torch.multinomial(weights, n_rows, replacement=True, generator=gen)


def lr_at(frac: float, base: float, warmup: float = 0.02, floor: float = 0.02) -> float:
    """Linear warm-up then cosine decay to ``floor * base`` over training progress ``frac``."""
    if frac < warmup:
        return base * max(frac / warmup, 0.01)
    f = min(1.0, (frac - warmup) / max(1e-9, 1 - warmup))
    return base * (floor + (1 - floor) * 0.5 * (1 + np.cos(np.pi * f)))


def progress_fraction(step: int, max_steps: Optional[int], elapsed: float, budget: float) -> float:
    """How far training is, 0 to 1 (and past 1 when over): the nearer of the two limits, the
    wall-clock budget (seconds) and, when given, ``max_steps``. With a step limit well inside
    the budget, the schedule is a function of the step alone, so a run's learning rates do not
    depend on how fast the machine is (nor on the number of processes)."""
    frac = elapsed / budget if budget > 0 else 1.0
    if max_steps:
        frac = max(frac, step / max_steps)
    return frac


def next_lr(opt: torch.optim.Optimizer, base_lr: float, step: int, max_steps: Optional[int], elapsed: float,
            budget: float, agree: Optional[Callable[[float], float]] = None) -> Optional[float]:
    """The learning rate of the next step (:func:`lr_at` of :func:`progress_fraction`), set on every
    group of ``opt``; None when the budget or the step limit is spent. ``agree`` makes the ranks of a
    distributed run take one decision (``Ranks.agree``)."""
    frac = progress_fraction(step, max_steps, elapsed, budget)
    if agree is not None:
        frac = agree(frac)
    if frac >= 1.0 or (max_steps is not None and step >= max_steps):
        return None
    lr = lr_at(frac, base_lr)
    for gp in opt.param_groups:
        gp["lr"] = lr
    return lr


class Timer:
    """Wall-clock budget that survives a resume (``offset`` = seconds already spent)."""

    def __init__(self, offset: float = 0.0) -> None:
        self.t0 = time.time() - offset

    @property
    def elapsed(self) -> float:
        return time.time() - self.t0


def config_difference(theirs: dict, mine: dict) -> str:
    """``"key theirs (here mine), ..."`` for every key where two model configs differ ("" if none):
    what an ``--init`` checkpoint's error names."""
    return ", ".join(f"{k} {theirs.get(k)} (here {mine.get(k)})" for k in sorted(set(mine) | set(theirs))
                     if mine.get(k) != theirs.get(k))


def run_single_process(opt: torch.optim.Optimizer, cfg, params, loss_of: Callable[[], Dict[str, torch.Tensor]],
                       evaluate: Callable[[], float], checkpoint: Callable[[str, int, Optional[dict]], None],
                       log: logging.Logger, desc: str, progress: bool, step: int = 0, offset: float = 0.0,
                       best: float = float("inf")) -> Dict[str, float]:
    """The loop of a single-process trainer (the motion-space baselines, MMM): until ``cfg``'s budget
    (``minutes``, ``max_steps``) is spent, a step of ``loss_of()["total"]`` (``params``' gradient norm
    clipped at 1); every ``cfg.eval_every`` steps ``evaluate()``, with ``checkpoint("best", step, None)``
    on a new best; every ``cfg.checkpoint_minutes`` ``checkpoint("last", step, state)``, the state a
    resume reads. Starts at ``step`` with ``offset`` seconds spent (a resume) and ends with a last
    evaluation and both checkpoints. Returns the best validation loss, steps and seconds."""
    params = list(params)  # clipped at every step: not a one-pass iterator
    budget = cfg.minutes * 60
    timer = Timer(offset)
    last_ckpt = time.time()
    bar = tqdm(total=int(budget), disable=not progress, unit="s", desc=desc, initial=int(offset))
    while next_lr(opt, cfg.lr, step, cfg.max_steps, timer.elapsed, budget) is not None:
        terms = loss_of()
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        step += 1
        if step % cfg.log_every == 0:
            log.info(f"step {step} " + " ".join(f"{k} {float(v.detach()):.4f}" for k, v in terms.items()))
        if step % cfg.eval_every == 0:
            v = evaluate()
            log.info(f"step {step} val {v:.4f}")
            if v < best:
                best = v
                checkpoint("best", step, None)
        if time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            checkpoint("last", step, {"step": step, "elapsed": timer.elapsed, "best": best})
            last_ckpt = time.time()
        bar.n = min(int(timer.elapsed), int(budget))
        bar.refresh()
    bar.close()
    v = evaluate()
    if v < best or best == float("inf"):
        best = min(best, v)
        checkpoint("best", step, None)
    checkpoint("last", step, {"step": step, "elapsed": timer.elapsed, "best": best})
    log.info(f"done: step {step}, best val {best:.4f}, {timer.elapsed:.0f} s")
    return {"val_loss": best, "steps": step, "seconds": timer.elapsed}
