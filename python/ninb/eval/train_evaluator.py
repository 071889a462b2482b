"""Training of the motion evaluator (``ninb train evaluator``).

Trains on the train split of a prepared cache (mirrored copies included, their content label
mirrored by ``prepare``), with two augmentations on the normalised features: a random time shift
of up to ``max_shift`` frames (edge frames repeated) and Gaussian noise (``noise`` std). Windows are
canonical, so there is no yaw augmentation. Loss: cross-entropy on content plus on style (label
smoothing 0.05). AdamW with warm-up + cosine decay over the wall-clock budget. After every epoch it
scores the validation split and keeps the checkpoint with the best mean of content and style top-1
accuracy in ``OUT/best``; at the end it reports validation and test accuracy of that checkpoint in
``OUT/metrics.json``.

Several processes (``torchrun``, :mod:`ninb.distributed`) split each step's global batch of
``batch x processes`` windows of the epoch's permutation (and its augmentation draws), so they
train as one process with the whole batch would; dropout masks come from each rank's own
stream. Rank 0 validates and writes the files. Features are computed on the CPU (native FK) and
move to ``device`` for the network.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import NinbError
from .._config import SEED_MAX, StrictConfig, option
from .._training import Timer, lr_at, make_logger
from ..device import DeviceArg
from ..distributed import LossModule, Ranks, session
from ..data.windows import WindowDataset
from ..models.evaluator import Evaluator, EvaluatorConfig
from .scores import accuracy_topk

__all__ = ["EvaluatorTrainConfig", "train_evaluator", "evaluate_accuracy", "augment"]


@dataclass
class EvaluatorTrainConfig(StrictConfig):
    """Options of ``ninb train evaluator`` (checked on construction; the CLI's defaults are these)."""

    minutes: float = option(8.0, lo=0.0)
    max_epochs: Optional[int] = option(None, lo=0)
    max_steps: Optional[int] = option(None, lo=0)
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(2e-3, lo=0.0, lo_open=True)
    weight_decay: float = option(1e-2, lo=0.0)
    noise: float = option(0.05, lo=0.0)
    max_shift: int = option(8, lo=0, hi=100_000)
    label_smoothing: float = option(0.05, lo=0.0, hi=0.99)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    stats_windows: int = option(4000, lo=1)
    widths: Optional[List[int]] = option(None, lo=1, hi=1_000_000)
    embed_dim: int = option(256, lo=1, hi=1_000_000)
    dropout: float = option(0.2, lo=0.0, hi=0.99)


def augment(x: torch.Tensor, gen: torch.Generator, noise: float, max_shift: int,
            rows: Optional[slice] = None, total: Optional[int] = None) -> torch.Tensor:
    """Random time shift (edge-replicated) per window plus Gaussian noise, on (B, T, C) features.

    ``x`` may be the ``rows`` of a global batch of ``total`` windows (a distributed step): the
    draws are then made for the whole batch, and ``x`` gets its rows' share of them."""
    b, t, c = x.shape
    n = b if total is None else total
    sel = slice(None) if rows is None else rows
    if max_shift > 0:
        shift = torch.randint(-max_shift, max_shift + 1, (n,), generator=gen)[sel]
        idx = (torch.arange(t).unsqueeze(0) - shift.unsqueeze(1)).clamp(0, t - 1).to(x.device)
        x = torch.gather(x, 1, idx.unsqueeze(-1).expand_as(x))
    if noise > 0:
        x = x + noise * torch.randn((n, t, c), generator=gen)[sel].to(x.device)
    return x


def _logits(model: Evaluator, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    _, lc, ls = model.forward_features(x)
    return lc, ls


def _features(model: Evaluator, local_rot: torch.Tensor, root_pos: torch.Tensor) -> torch.Tensor:
    """:meth:`Evaluator.features` with the raw features (native FK) computed on the CPU and
    normalised on the model's device."""
    return (model.raw_features(local_rot, root_pos).to(model.feature_mean.device) - model.feature_mean) / model.feature_std


def _on_cpu(model: Evaluator) -> Evaluator:
    """The model itself on the CPU, else a CPU copy (scoring uses the native FK on host arrays)."""
    return model if model.feature_mean.device.type == "cpu" else copy.deepcopy(model).cpu()


def evaluate_accuracy(model: Evaluator, ds: WindowDataset, batch: int = 512) -> Dict[str, float]:
    """Content top-1/top-3 and style top-1 accuracy of ``model`` on a split."""
    if len(ds) == 0:
        return {"content_top1": float("nan"), "content_top3": float("nan"), "style_top1": float("nan"), "windows": 0}
    s = model.score(ds.local_rot, ds.root_pos, batch=batch)
    return {
        "content_top1": accuracy_topk(s["content_logits"], ds.content.numpy(), 1),
        "content_top3": accuracy_topk(s["content_logits"], ds.content.numpy(), 3),
        "style_top1": accuracy_topk(s["style_logits"], ds.style.numpy(), 1),
        "windows": len(ds),
    }


def train_evaluator(data_dir, out_dir, cfg: EvaluatorTrainConfig, progress: bool = True,
                    device: DeviceArg = "auto") -> dict:
    """Train, keep the best-on-val checkpoint in ``out/best`` and return its metrics (on every
    rank of a distributed run; ``device``: see :func:`ninb.device.resolve_device`)."""
    with session(device) as ranks:
        return _train_evaluator(data_dir, out_dir, cfg, progress, ranks)


def _train_evaluator(data_dir, out_dir, cfg: EvaluatorTrainConfig, progress: bool, ranks: Ranks) -> dict:
    t_start = time.time()
    out = Path(out_dir)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(max(1, cfg.threads))
    try:
        train = WindowDataset(data_dir, "train")
        val = WindowDataset(data_dir, "val")
        if len(train) == 0:
            raise NinbError(f"--data: {data_dir} has no training windows")
        n_rows = cfg.batch * ranks.world
        if ranks.distributed and len(train) < n_rows:
            raise NinbError(f"--batch: {cfg.batch} windows x {ranks.world} processes is more than the {len(train)} "
                            f"training windows of {data_dir}; use a smaller --batch")
        ranks.barrier()  # every rank has checked its input before rank 0 writes
        log = make_logger(out, "evaluator", write=ranks.main)
        man = train.manifest
        ecfg = EvaluatorConfig(n_joints=train.skeleton.n_joints, n_content=len(man["content_labels"]),
                               n_style=len(man["style_labels"]), embed_dim=cfg.embed_dim, dropout=cfg.dropout,
                               window=int(train.local_rot.shape[1]))
        if cfg.widths:
            ecfg.widths = list(cfg.widths)
        model = Evaluator(ecfg, train.skeleton, content_labels=man["content_labels"], style_labels=man["style_labels"],
                          feet=man.get("feet"))
        gen = torch.Generator().manual_seed(cfg.seed)
        sidx = torch.randperm(len(train), generator=gen)[: cfg.stats_windows]
        model.fit_normalisation(train.local_rot[sidx], train.root_pos[sidx])
        model.to(ranks.device)
        if ranks.rank:  # dropout masks: each rank its own stream (rank 0 keeps one process's)
            torch.manual_seed(cfg.seed + ranks.rank)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        logits_of = ranks.wrap(LossModule(model, _logits))
        budget = cfg.minutes * 60.0
        timer = Timer()
        steps_per_epoch = max(1, len(train) // n_rows)
        total_steps = cfg.max_steps or (cfg.max_epochs * steps_per_epoch if cfg.max_epochs else None)
        best, best_score, step, epoch = None, -1.0, 0, 0
        history = []
        rows = ranks.rows(cfg.batch)
        log.info(f"train {len(train)} windows, val {len(val)}; {sum(p.numel() for p in model.parameters())} parameters; "
                 f"{ranks.world} process(es) x batch {cfg.batch} on {ranks.device}")
        done = False
        while not done:
            model.train()
            perm = torch.randperm(len(train), generator=gen)
            losses = []
            for i in range(steps_per_epoch):
                elapsed = ranks.agree(timer.elapsed)
                frac = step / total_steps if total_steps else elapsed / budget
                if frac >= 1.0 or (total_steps is None and elapsed >= budget):
                    done = True
                    break
                for g in opt.param_groups:
                    g["lr"] = lr_at(frac, cfg.lr)
                idx = perm[i * n_rows:(i + 1) * n_rows]
                mine = idx[rows] if ranks.distributed else idx
                with torch.no_grad():
                    x = augment(_features(model, train.local_rot[mine], train.root_pos[mine]), gen, cfg.noise,
                                cfg.max_shift, rows, len(idx))
                lc, ls = logits_of(x)
                loss = (F.cross_entropy(lc, train.content[mine].to(lc.device), label_smoothing=cfg.label_smoothing)
                        + F.cross_entropy(ls, train.style[mine].to(ls.device), label_smoothing=cfg.label_smoothing))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(loss.detach())
                step += 1
            if not losses:
                break
            epoch += 1
            epoch_loss = float(ranks.mean(torch.stack(losses).double().mean()))
            acc, score = None, None
            if ranks.main:
                scorer = _on_cpu(model)
                acc = evaluate_accuracy(scorer, val) if len(val) else evaluate_accuracy(scorer, train)
                model.train()
                score = 0.5 * (acc["content_top1"] + acc["style_top1"])
                history.append({"epoch": epoch, "step": step, "loss": epoch_loss, "val": acc,
                                "seconds": round(timer.elapsed, 1)})
                msg = (f"epoch {epoch} step {step} loss {epoch_loss:.3f} val content {acc['content_top1']:.3f}"
                       f"/{acc['content_top3']:.3f} style {acc['style_top1']:.3f} ({timer.elapsed:.0f}s)")
                log.info(msg)
                if progress:
                    print(msg, flush=True)
                if score > best_score:
                    best_score = score
                    best = {"epoch": epoch, "step": step}
                    model.save(out / "best", meta={"epoch": epoch, "step": step, "val": acc, "data": str(data_dir)})
            if cfg.max_epochs and epoch >= cfg.max_epochs:
                done = True
        train_seconds = timer.elapsed
        log.info(f"replicas: {ranks.world} process(es), weights differ by at most {ranks.spread(model.parameters()):.3g}")
        ranks.barrier()  # OUT/best is written
        metrics = None
        if ranks.main:
            best_model = Evaluator.from_pretrained(out / "best")
            metrics = {"train_seconds": round(train_seconds, 1), "epochs": epoch, "steps": step, "best": best,
                       "val": evaluate_accuracy(best_model, val), "train_config": asdict(cfg),
                       "parameters": sum(p.numel() for p in best_model.parameters()),
                       "embedding_size": best_model.embed_dim, "processes": ranks.world}
            try:
                test = WindowDataset(data_dir, "test")
                metrics["test"] = evaluate_accuracy(best_model, test)
            except NinbError:
                metrics["test"] = None
            metrics["history"] = history
            metrics["total_seconds"] = round(time.time() - t_start, 1)
            (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
            log.info(f"done: {json.dumps({k: metrics[k] for k in ('val', 'test', 'train_seconds')})}")
        return ranks.share(metrics)
    finally:
        torch.set_num_threads(prev_threads)
