"""``ninb train distill``: a few-step student of a model's DiT, with its guidance scale built in.

The student is a copy of the teacher DiT trained by progressive distillation (Salimans & Ho 2022)
of the teacher's classifier-free-guided predictions (Meng et al. 2023): one DDIM step of the
student from timestep t to the next timestep t'' of its ``steps``-step grid
(:meth:`~ninb.diffusion.NoiseSchedule.respace`) lands where ``teacher_steps`` K (default 2) DDIM steps
of the teacher land, evenly spaced between t and t'' (for K = 2: t -> (t + t'') / 2 -> t''), each with
CFG at ``cfg``. The student's target is the ẑ0 that makes its one step do that:

    x̃ = (z_t'' - σ_t''/σ_t · z_t) / (α_t'' - σ_t''/σ_t · α_t),   α = √ᾱ, σ = √(1 - ᾱ);

on the grid's last step (t -> the end) it is the teacher's guided ẑ0 itself. So a call samples
with 1/K of the teacher's steps and one DiT pass per step instead of two (the conditional and the
unconditional one), and the samples follow those of the teacher's sampler with K times the steps.

z_t is a training window's z-scored VAE latent noised to t (t drawn uniformly from the grid), and
the keyframe conditions are drawn as ``ninb train ldm`` draws them (masks, late first keys,
partial root keys and dense root paths, placement at the first key), never dropped: the student
always runs conditioned. An EMA of the weights is what gets saved, with the teacher's
fingerprint, the grid's step count and the scale in ``meta.student`` so that a model folder can
check that the student belongs to its DiT (:func:`ninb.model_card.load_student`).
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Optional

import torch
from tqdm import tqdm

from .._config import SEED_MAX, StrictConfig, option
from .._training import Timer, draw_windows, load_optimizer, make_logger, next_lr, save_optimizer
from ..data.placing import draw_key_masks, first_key_frames
from ..data.windows import WindowDataset
from ..device import DeviceArg
from ..distributed import Ranks, session
from ..errors import CheckpointError
from ..guidance.conditioning import batch_from_features, reads_channel_masks
from ..model_card import DEFAULT_CFG, dit_fingerprint, load_model
from ..models.dit import load_dit, save_dit
from .ldm import _take, optimizer_step, partial_training_tokens, placed_batch, precompute_latents

__all__ = ["DistillConfig", "train_distill", "distill_loss", "student_targets"]


@dataclass
class DistillConfig(StrictConfig):
    """Options of ``ninb train distill`` (checked on construction; the CLI's defaults are these)."""

    steps: int = option(8, lo=1, hi=500)
    # teacher DDIM steps each student step is fitted to (2: progressive distillation's halving)
    teacher_steps: int = option(2, lo=2, hi=64)
    cfg: float = option(DEFAULT_CFG, lo=0.0, hi=100.0)
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(5e-5, lo=0.0, lo_open=True)
    minutes: float = option(60.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    # the shipped DiT's last stage's draws (docs/training.md), so the student learns where the teacher did
    p_bernoulli: float = option(0.35, lo=0.0, hi=1.0)
    p_late: float = option(0.35, lo=0.0, hi=1.0)
    max_lead: int = option(96, lo=1, hi=100_000)
    max_startend_keys: int = option(8, lo=1, hi=100_000)
    p_partial: float = option(0.25, lo=0.0, hi=1.0)
    p_dense_path: float = option(0.5, lo=0.0, hi=1.0)
    ema: float = option(0.998, lo=0.0, hi=1.0)
    eval_every: int = option(250, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    log_every: int = option(50, lo=1)
    source_weights: Optional[List[float]] = option(None, lo=0.0, lo_open=True)


def _ddim(schedule, z: torch.Tensor, x0: torch.Tensor, t: torch.Tensor, t_next: torch.Tensor) -> torch.Tensor:
    """Per-row deterministic DDIM steps from ``t`` to ``t_next`` (-1: the end) given ẑ0 ``x0``."""
    ab, ab_next = _alpha_bar(schedule, t, z), _alpha_bar(schedule, t_next, z)
    eps = (z - ab.sqrt() * x0) / (1 - ab).sqrt()
    return ab_next.sqrt() * x0 + (1 - ab_next).sqrt() * eps


def _alpha_bar(schedule, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    table = schedule.alphas_cumprod.to(device=like.device, dtype=torch.float64)
    ab = torch.where(t >= 0, table[t.clamp_min(0).to(like.device)], torch.ones((), dtype=torch.float64))
    return ab.to(like.dtype)[:, None]


@torch.no_grad()
def student_targets(teacher, schedule, z_t: torch.Tensor, t: torch.Tensor, t_next: torch.Tensor,
                    feats: torch.Tensor, mask: torch.Tensor, scale: float, k: int = 2) -> torch.Tensor:
    """The ẑ0 whose one DDIM step ``t -> t_next`` lands where ``k`` guided teacher steps land, at
    timesteps ``floor((t (k - i) + t_next i) / k)`` (see the module docstring); rows whose ``t_next`` is
    -1 get the teacher's guided ẑ0 at ``t``."""
    end = t_next.clamp_min(0)
    x_a = teacher.forward_cfg(z_t, t, feats, mask, scale)
    z, x, cur = z_t, x_a, t
    for i in range(1, k + 1):
        nxt = torch.div(t * (k - i) + end * i, k, rounding_mode="floor") if i < k else t_next
        z = _ddim(schedule, z, x, cur, nxt)
        if i < k:
            cur = nxt
            x = teacher.forward_cfg(z, cur, feats, mask, scale)
    ab_t, ab_e = _alpha_bar(schedule, t, z_t), _alpha_bar(schedule, t_next, z_t)
    ratio = (1 - ab_e).sqrt() / (1 - ab_t).sqrt()
    x_tilde = (z - ratio * z_t) / (ab_e.sqrt() - ratio * ab_t.sqrt())
    return torch.where((t_next < 0)[:, None], x_a, x_tilde)


def distill_loss(student, teacher, vae, schedule, grid: torch.Tensor, c: Dict[str, torch.Tensor],
                 cfg: DistillConfig, gen: torch.Generator, ranks: Optional[Ranks] = None) -> torch.Tensor:
    """The mean squared gap between the student's ẑ0 and its target on this rank's rows of the
    global batch ``c`` (windows of :func:`~ninb.train.ldm.precompute_latents`); every random draw is
    made for the whole batch, in one fixed order."""
    ranks = ranks or Ranks()
    b, t_len = c["pos"].shape[:2]
    mask = draw_key_masks(b, t_len, gen, cfg.p_bernoulli, cfg.p_late, cfg.max_lead, c["valid"], cfg.max_startend_keys)
    frames = first_key_frames(mask)
    j = torch.randint(0, len(grid), (b,), generator=gen)
    nxt = torch.cat([grid, torch.tensor([-1])])
    t, t_next = grid[j], nxt[j + 1]
    noise = torch.randn((b, vae.latent_dim), generator=gen)
    part = torch.rand(b, generator=gen) < cfg.p_partial
    dense = torch.rand(b, generator=gen) < cfg.p_dense_path
    rows = ranks.rows(b // ranks.world)
    dev = vae.global_mean.device
    mine = {k: v[rows] for k, v in c.items()}
    mask, t, t_next, noise, part, dense = (x[rows].to(dev) for x in (mask, t, t_next, noise, part, dense))
    z0, raw = placed_batch(vae, mine, frames[rows])
    kb = batch_from_features(raw, mask, vae)
    if reads_channel_masks(teacher, vae.skeleton.n_joints):
        feats, tok_mask = partial_training_tokens(kb.feats, raw, mask, part, dense, mine["valid"].to(dev), vae)
    else:  # a DiT trained on full-body keys only
        feats, tok_mask = kb.feats, mask
    z_t = schedule.q_sample(z0, t, noise)
    target = student_targets(teacher, schedule, z_t, t, t_next, feats, tok_mask, cfg.cfg, cfg.teacher_steps)
    return ((student(z_t, t, feats, tok_mask) - target) ** 2).mean()


def train_distill(data_dir, model, out_dir, cfg: DistillConfig, resume: bool = False, progress: bool = True,
                  device: DeviceArg = "auto", init=None) -> Dict[str, float]:
    """Distil the DiT of the model folder ``model`` (``"bandai-small"`` or a folder) into a
    ``cfg.steps``-step student in ``out_dir`` (``best/`` is the one to ship); returns the best
    validation loss, the steps and the seconds. Under torchrun each process takes ``cfg.batch``
    windows of each step, as ``ninb train ldm``. ``init``: a student (a run's ``best``) whose weights
    start this one instead of the teacher's, e.g. to fit it to more teacher steps."""
    with session(device) as ranks:
        return _train(data_dir, model, Path(out_dir), cfg, resume, progress, ranks, init)


def _train(data_dir, model, out: Path, cfg: DistillConfig, resume: bool, progress: bool, ranks: Ranks,
           init=None) -> Dict[str, float]:
    torch.set_num_threads(cfg.threads)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    folder = load_model(model)
    vae, teacher, schedule = folder.vae, folder.dit, folder.schedule
    train, val = WindowDataset(data_dir, "train"), WindowDataset(data_dir, "val")
    if not train.skeleton.same_as(vae.skeleton):
        raise CheckpointError(f"--model: its skeleton does not match the dataset's ({data_dir})")
    weights = None if cfg.source_weights is None else train.window_weights(cfg.source_weights)
    grid = torch.tensor(schedule.respace(cfg.steps), dtype=torch.long)
    for net in (vae, teacher):
        net.eval().to(ranks.device)
        for p in net.parameters():
            p.requires_grad_(False)
    student = copy.deepcopy(teacher)
    if init is not None:
        start = load_dit(init)[0]
        if start.config.to_dict() != teacher.config.to_dict():
            raise CheckpointError(f"--init: {init} is not a DiT of the teacher's shape")
        student.load_state_dict(start.state_dict())
    for p in student.parameters():
        p.requires_grad_(True)
    ema = copy.deepcopy(student).eval()
    meta = {"student": {"teacher": dit_fingerprint(folder.directory), "steps": cfg.steps, "cfg": cfg.cfg,
                        "teacher_steps": cfg.teacher_steps}}
    ranks.barrier()
    log = make_logger(out, "distill", write=ranks.main)
    opt = torch.optim.AdamW(student.parameters(), lr=cfg.lr, weight_decay=0.0)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resume and (out / "last" / "config.json").is_file():
        student.load_state_dict(load_dit(out / "last")[0].state_dict())
        ema.load_state_dict(load_dit(out / "last_ema")[0].state_dict())
        state = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = state["step"], state["elapsed"], state["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}")
    if ranks.main:
        (out / "train_config.json").write_text(json.dumps({**asdict(cfg), "model": str(model)}, indent=1))
    c_train, c_val = precompute_latents(vae, train), precompute_latents(vae, val)
    n_train, n_val = len(c_train["valid"]), len(c_val["valid"])
    log.info(f"student of {model}: {cfg.steps} steps {grid.tolist()}, cfg {cfg.cfg}; windows {n_train} train, "
             f"{n_val} val; {ranks.world} process(es) x batch {cfg.batch} on {ranks.device}")
    timer, last_ckpt = Timer(offset), time.time()
    budget = cfg.minutes * 60
    bar = tqdm(total=int(budget), disable=not (progress and ranks.main), unit="s", desc="train distill", initial=int(offset))
    wrapped = ranks.wrap(student)

    def evaluate(net) -> float:
        g = torch.Generator().manual_seed(1)
        tot = 0.0
        with torch.no_grad():
            for i in range(0, n_val, 128):
                sel = torch.arange(i, min(i + 128, n_val))
                tot += float(distill_loss(net, teacher, vae, schedule, grid, _take(c_val, sel), cfg, g)) * len(sel)
        return tot / max(n_val, 1)

    def save(net, where: str, extra: dict) -> None:
        save_dit(net, out / where, schedule, {**meta, **extra})

    def save_last() -> None:
        save(student, "last", {"step": step})
        save(ema, "last_ema", {"step": step})
        save_optimizer(opt, out / "last" / "optimizer.safetensors", {"step": step, "elapsed": timer.elapsed, "best": best})

    if ranks.main and step == 0:
        log.info(f"val step 0 ({'--init' if init is not None else 'the teacher'}'s weights): {evaluate(ema):.6f}")
    student.train()
    while True:
        lr = next_lr(opt, cfg.lr, step, cfg.max_steps, timer.elapsed, budget, ranks.agree)
        if lr is None:
            break
        idx = draw_windows(cfg.batch * ranks.world, n_train, gen, weights)
        loss = distill_loss(wrapped, teacher, vae, schedule, grid, _take(c_train, idx), cfg, gen, ranks)
        optimizer_step(student, ema, opt, loss, cfg.ema)
        step += 1
        if step % cfg.log_every == 0:
            log.info(f"step {step} lr {lr:.4g} loss {float(ranks.mean(loss.detach().double())):.7g}")
            if progress and ranks.main:
                bar.n = int(timer.elapsed)
                bar.set_postfix(loss=f"{float(loss):.5f}")
                bar.refresh()
        if ranks.main and step % cfg.eval_every == 0:
            v = evaluate(ema)
            log.info(f"val step {step}: {v:.6f}")
            if v < best:
                best = v
                save(ema, "best", {"step": step, "val": v})
        if ranks.main and time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            save_last()
            last_ckpt = time.time()
    bar.close()
    if ranks.main:
        v = evaluate(ema)
        if v < best or not (out / "best" / "config.json").is_file():
            best = v
            save(ema, "best", {"step": step, "val": v})
        save_last()
    best = ranks.share(best)
    log.info(f"done: step {step}, {timer.elapsed:.0f}s, best val {best:.6f}")
    ranks.barrier()
    return {"val": best, "steps": step, "seconds": timer.elapsed}
