"""``ninb train ldm``: the keyframe-conditioned latent diffusion denoiser (paper §4.2).

The VAE is frozen. Targets are the VAE's posterior means of the training windows,
z-scored with the latent statistics stored in the VAE checkpoint. Per step:

- t ~ U{0..999} on the DDPM schedule (linear betas 1e-4 -> 0.02, 1000 steps);
- keyframes per sample drawn as the sampler meets them (:func:`ninb.data.placing.draw_key_masks`):
  with probability ``p_bernoulli`` independent Bernoulli draws per frame with p ~ U[0.005, 0.2],
  otherwise a start/end pattern of K ~ U{1..``max_startend_keys``} (default 10) keys split between the start and the end; with
  probability ``p_late`` the first 1 to ``max_lead`` frames are left free (a late first key); keys
  only on real frames; the whole condition is dropped with probability 0.1 (CFG);
- each window is placed at its first keyframe (:func:`ninb.data.placing.place_globals`, the
  convention ``inbetween`` uses), and z0 is the VAE's posterior mean of the placed window: the
  local latent does not depend on the placement and is computed once, the global one per step
  (the global encoder is small). Dropped conditions keep the placement of their drawn keys, as
  the unconditional branch of CFG sees the same placement as the conditional one;
- loss = λ_z ||z0 - DM(z_t, t)||^2 + λ_geo (10 L_pos + L_trans + L_rot + L_ori), the
  geometric terms computed on D(ẑ0) at up to ``geo_frames`` random keyframes (L1 for positions and
  translation in metres, geodesic radians for rotations); dropped samples get no
  geometric term. λ_z = 1, λ_geo = 0.1 by default.

An EMA of the weights (β = 0.999) is what gets saved.

Several processes (``torchrun``, :mod:`ninb.distributed`) split each step's global batch of
``batch x processes`` windows: every rank draws the whole batch's windows, masks, timesteps
and noise and keeps its rows, the geometric term is normalised by the global count of kept
conditions, and the DDP-averaged gradients equal those of one process with the whole batch.
The EMA follows the synchronised weights, so it is the same on every rank. The latents are
cached on the CPU; each step's batch moves to ``device``.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import torch
from tqdm import tqdm

from .._config import SEED_MAX, StrictConfig, option
from .._training import Timer, config_difference, draw_windows, load_optimizer, make_logger, next_lr, save_optimizer
from ..device import DeviceArg
from ..distributed import Ranks, session
from ..data.placing import draw_key_masks, first_key_frames, place_globals, placed_global_features
from ..data.windows import WindowDataset
from ..diffusion import NoiseSchedule
from ..errors import CheckpointError, NinbError
from ..guidance.conditioning import (batch_from_features, key_feature_dim, key_features_from_raw, keyframe_loss,
                                     root_position_channels)
from ..models.dit import DIT_PRESETS, dit_from_preset, load_dit, save_dit
from ..ops.geometry import quat_to_matrix, sixd_to_matrix
from ..models.vae import MotionVAE, architecture_of

__all__ = ["LDMTrainConfig", "train_ldm", "ldm_losses", "sample_training_masks", "precompute_latents", "placed_batch", "optimizer_step"]


@dataclass
class LDMTrainConfig(StrictConfig):
    """Options of ``ninb train ldm`` (checked on construction; the CLI's defaults are these)."""

    preset: str = option("small", choices=tuple(DIT_PRESETS))
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(3e-4, lo=0.0, lo_open=True)
    weight_decay: float = option(0.0, lo=0.0)
    minutes: float = option(60.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    p_drop: float = option(0.1, lo=0.0, hi=1.0)
    p_bernoulli: float = option(0.6, lo=0.0, hi=1.0)
    p_late: float = option(0.35, lo=0.0, hi=1.0)
    max_lead: int = option(96, lo=1, hi=100_000)
    # the start/end masks hold K ~ U{1..max_startend_keys} keys: a smaller maximum trains more
    # often on the weak conditions (one or two keys) that leave the content to the model
    max_startend_keys: int = option(10, lo=1, hi=100_000)
    placement: str = option("first_key", choices=("first_key", "frame0"))
    lambda_z: float = option(1.0, lo=0.0)
    lambda_geo: float = option(0.1, lo=0.0)
    geo_frames: int = option(8, lo=1, hi=100_000)
    # partial keys: tokens carry a channel mask beside the features (the DiT's key input
    # is 2F wide); a share of the rows is keyed on the root position only, at its drawn keys or on
    # every real frame (a dense root path); those rows get the latent loss only
    key_masks: bool = True
    p_partial: float = option(0.25, lo=0.0, hi=1.0)
    p_dense_path: float = option(0.5, lo=0.0, hi=1.0)
    ema: float = option(0.999, lo=0.0, hi=1.0)
    eval_every: int = option(500, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    log_every: int = option(50, lo=1)
    # one drawing weight per source of the prepared data (its manifest's order); None: every
    # window alike. A small source (dataset-1's 111 clips beside dataset-2's 2,613) is otherwise
    # 6 % of the draws
    source_weights: Optional[List[float]] = option(None, lo=0.0, lo_open=True)


def optimizer_step(dit, ema, opt, loss, ema_decay: float) -> None:
    """One DiT update: backward, clip the gradient norm at 1, step, then move the EMA copy."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(dit.parameters(), 1.0)
    opt.step()
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), dit.parameters()):
            pe.lerp_(pm, 1.0 - ema_decay)

def sample_training_masks(b: int, t: int, cfg: LDMTrainConfig, gen: torch.Generator,
                          valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Keyframe masks (B, T) bool as described in the module docstring."""
    return draw_key_masks(b, t, gen, cfg.p_bernoulli, cfg.p_late, cfg.max_lead, valid, cfg.max_startend_keys)


@torch.no_grad()
def precompute_latents(vae: MotionVAE, ds: WindowDataset, batch: int = 256) -> Dict[str, torch.Tensor]:
    """Per window what does not depend on the placement: the local latent means ``mu_l``, the
    root-relative key features ``pos`` (T, 3J) and ``rot6`` (T, 6J), and the root channels,
    hip positions and ``valid`` counts to place the window per step (:func:`placed_batch`)."""
    hips = list(vae.skeleton.hip_pair())
    dev = vae.offsets.device
    inr = architecture_of(vae.config) == "inr"
    parts: Dict[str, list] = {k: [] for k in ("mu_l", "pos", "rot6", "root_orient", "root_pos", "hips", "valid")}
    for i in range(0, len(ds), batch):
        sel = torch.arange(i, min(i + batch, len(ds)))
        q, r = ds.batch(sel)
        q, r = q.to(dev), r.to(dev)
        f = vae.features(quat_to_matrix(q), r)
        lx, _ = vae.normalized_inputs(f)
        b, t = q.shape[:2]
        # the INR's local latent does not depend on the placement; other encoders read both at once
        parts["mu_l"].append(vae.net.local_encoder(lx)[0] if inr else lx.float())
        parts["pos"].append(f["pos"].reshape(b, t, -1).float())
        parts["rot6"].append(f["rot6"].reshape(b, t, -1).float())
        parts["root_orient"].append(f["root_orient"].float())
        parts["root_pos"].append(f["root_pos"].float())
        parts["hips"].append(f["pos"][:, :, hips].float())
        parts["valid"].append(ds.valid[sel].long())
    return {k: torch.cat(v).cpu() for k, v in parts.items()}


def placed_batch(vae: MotionVAE, c: Dict[str, torch.Tensor], frames: torch.Tensor):
    """Windows of :func:`precompute_latents` (CPU) placed at ``frames`` (B,) -> (normalised z0
    (B, D), raw key features (B, T, 9J+9) as :func:`ninb.guidance.conditioning.raw_key_features`),
    on the VAE's device (the placement itself runs on the CPU)."""
    mats, pos = place_globals(sixd_to_matrix(c["root_orient"]), c["root_pos"], c["hips"], frames)
    g = placed_global_features(mats, pos, vae.fps)
    dev = vae.global_mean.device
    g, pos = g.to(dev), pos.to(dev)
    gx = ((g - vae.global_mean) / vae.global_std).float()
    with torch.no_grad():
        if architecture_of(vae.config) == "inr":
            z = torch.cat([c["mu_l"].to(dev), vae.net.global_encoder(gx)[0]], -1)
        else:  # ``mu_l`` holds the normalised local features (precompute_latents)
            z = vae.net.encode(c["mu_l"].to(dev), gx)[0]
    z0 = vae.normalize_latent(z)
    raw = torch.cat([c["pos"].to(dev), c["rot6"].to(dev), g[..., :6], pos], dim=-1)
    return z0, raw


def _take(c: Dict[str, torch.Tensor], idx: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {k: v[idx] for k, v in c.items()}


def partial_training_tokens(feats: torch.Tensor, raw: torch.Tensor, mask: torch.Tensor, part: torch.Tensor,
                            dense: torch.Tensor, valid: torch.Tensor, vae) -> Tuple[torch.Tensor, torch.Tensor]:
    """Channel-masked token inputs (B, T, 2F) and their frame mask (B, T) of one step: full-body
    keys at ``mask`` for most rows; for ``part`` rows only the root position channels, at the
    drawn keys or (``dense``) on every real frame, as ``inbetween`` builds a root path."""
    j = vae.skeleton.n_joints
    b, t, f = feats.shape
    real = torch.arange(t, device=mask.device)[None, :] < valid[:, None]
    frames = torch.where((part & dense)[:, None], real, mask)
    keep = torch.zeros(b, t, f, dtype=torch.bool, device=feats.device)
    keep[~part] = mask[~part][..., None].expand(-1, -1, f)
    root = torch.zeros(f, dtype=torch.bool, device=feats.device)
    root[root_position_channels(j)] = True
    keep[part] = frames[part][..., None] & root
    z = key_features_from_raw(vae, raw)
    return torch.cat([z * keep, keep.to(z.dtype)], dim=-1), frames


def ldm_losses(dit, vae, schedule, c: Dict[str, torch.Tensor], cfg: LDMTrainConfig, gen,
            ranks: Optional[Ranks] = None) -> Dict[str, torch.Tensor]:
    """The loss terms ``z``, ``geo`` and ``total`` of one training step: this rank's rows of the
    global batch ``c`` (windows of :func:`precompute_latents`, on the CPU), on the VAE's device.
    Every random draw is made for the whole batch, in one fixed order, and the terms are scaled
    so that their mean over the ranks is the loss of the whole batch."""
    ranks = ranks or Ranks()
    b, t_len = c["pos"].shape[:2]
    mask = sample_training_masks(b, t_len, cfg, gen, c["valid"])
    frames = first_key_frames(mask) if cfg.placement == "first_key" else torch.zeros(b, dtype=torch.long)
    drop = torch.rand(b, generator=gen) < cfg.p_drop
    t = torch.randint(0, schedule.num_steps, (b,), generator=gen)
    noise = torch.randn((b, vae.latent_dim), generator=gen)
    score = torch.where(mask, torch.rand(b, t_len, generator=gen), torch.full((b, t_len), -1.0))
    # drawn after the draws above, so that a run without key masks draws exactly what it did before
    part = torch.rand(b, generator=gen) < cfg.p_partial if cfg.key_masks else torch.zeros(b, dtype=torch.bool)
    dense = (torch.rand(b, generator=gen) < cfg.p_dense_path) if cfg.key_masks else torch.zeros(b, dtype=torch.bool)
    n_keep = float(((~drop) & ~part).sum().clamp_min(1))
    rows = ranks.rows(b // ranks.world)
    dev = vae.global_mean.device
    mine = {k: v[rows] for k, v in c.items()}
    mask, drop, t, noise, score, part, dense = (x[rows].to(dev) for x in (mask, drop, t, noise, score, part, dense))
    z0, raw = placed_batch(vae, mine, frames[rows])
    kb = batch_from_features(raw, mask, vae)
    z_t = schedule.q_sample(z0, t, noise)
    if cfg.key_masks:
        feats, tok_mask = partial_training_tokens(kb.feats, raw, mask, part, dense, mine["valid"].to(dev), vae)
        pred = dit(z_t, t, feats, tok_mask, drop_cond=drop)
    else:
        pred = dit(z_t, t, kb.feats, mask, drop_cond=drop)
    l_z = ((pred - z0) ** 2).mean()
    # the geometric loss decodes at most `geo_frames` random keyframes per sample (unbiased, cheaper)
    top = score.topk(min(cfg.geo_frames, t_len), dim=1)
    loss_mask = torch.zeros_like(mask).scatter_(1, top.indices, top.values >= 0)
    geo = keyframe_loss(vae, vae.denormalize_latent(pred), batch_from_features(raw, loss_mask, vae))
    keep = ((~drop) & ~part).float()
    # the mean over the kept conditions of the whole batch, once the ranks' terms are averaged
    l_geo = (geo * keep).sum() / (n_keep / ranks.world)
    return {"z": l_z, "geo": l_geo, "total": cfg.lambda_z * l_z + cfg.lambda_geo * l_geo}


def train_ldm(data_dir, vae_dir, out_dir, cfg: LDMTrainConfig, resume: bool = False, progress: bool = True,
              device: DeviceArg = "auto", init=None) -> Dict[str, float]:
    """Train the denoiser on the frozen VAE ``vae_dir``; returns the best validation loss, the
    steps, seconds and parameter count (on every rank of a distributed run).

    ``init``: a DiT checkpoint (a run's ``best``, or a model folder's ``dit``) whose weights start
    the denoiser and its EMA, with a fresh optimiser and learning-rate schedule: training goes on
    from a kept model when its run folder is gone. Its shape must be the preset's for this VAE.
    ``device``: see :func:`ninb.device.resolve_device`; under torchrun, each process joins the
    process group (:func:`ninb.distributed.session`) and takes ``cfg.batch`` windows of each step."""
    with session(device) as ranks:
        return _train_ldm(data_dir, vae_dir, out_dir, cfg, resume, progress, ranks, init)


def _initial_weights(dit, init) -> None:
    """Load ``init``'s weights into ``dit`` (CheckpointError naming ``--init`` when they do not fit)."""
    try:
        src, _, _ = load_dit(init)
    except NinbError as e:
        raise CheckpointError(f"--init: {e}") from None
    diff = config_difference(src.config.to_dict(), dit.config.to_dict())
    if diff:
        raise CheckpointError(f"--init: {init} is a different DiT: {diff}")
    dit.load_state_dict(src.state_dict())


def _train_ldm(data_dir, vae_dir, out_dir, cfg: LDMTrainConfig, resume: bool, progress: bool,
               ranks: Ranks, init=None) -> Dict[str, float]:
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    vae = MotionVAE.from_pretrained(vae_dir)
    train, val = WindowDataset(data_dir, "train"), WindowDataset(data_dir, "val")
    weights = None if cfg.source_weights is None else train.window_weights(cfg.source_weights)
    if not train.skeleton.same_as(vae.skeleton):
        raise CheckpointError(f"--vae: its skeleton does not match the dataset's ({data_dir})")
    torch.manual_seed(cfg.seed)
    key_dim = key_feature_dim(vae.skeleton.n_joints) * (2 if cfg.key_masks else 1)  # + channel masks
    dit = dit_from_preset(cfg.preset, vae.latent_dim, key_dim).to(ranks.device)
    resuming = resume and (out / "last" / "config.json").is_file()
    if init is not None and not resuming:
        _initial_weights(dit, init)  # before anything is written into --out
    ranks.barrier()  # every rank has checked --out before rank 0 writes into it
    log = make_logger(out, "ldm", write=ranks.main)
    for p in vae.parameters():
        p.requires_grad_(False)
    vae.eval().to(ranks.device)
    if vae.config.placement != cfg.placement:
        log.info(f"warning: the VAE was trained at {vae.config.placement} placement, the DiT is trained at "
                 f"{cfg.placement}; its latents of such windows are out of the VAE's training distribution")
    schedule = NoiseSchedule()
    ema = copy.deepcopy(dit).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(dit.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resuming:
        m, _, _ = load_dit(out / "last")
        dit.load_state_dict(m.state_dict())
        e, _, _ = load_dit(out / "last_ema")
        ema.load_state_dict(e.state_dict())
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}")
    elif init is not None:
        log.info(f"started from the weights of {init}")
    if ranks.main:
        (out / "train_config.json").write_text(json.dumps({**asdict(cfg), "init": None if init is None else str(init)},
                                                          indent=1))
    t0 = time.time()
    c_train, c_val = precompute_latents(vae, train), precompute_latents(vae, val)
    n_train, n_val = len(c_train["valid"]), len(c_val["valid"])
    n_params = sum(p.numel() for p in dit.parameters())
    log.info(f"DiT params {n_params}; windows {n_train} train, {n_val} val; precompute {time.time() - t0:.0f}s; "
             f"{ranks.world} process(es) x batch {cfg.batch} on {ranks.device}")
    budget = cfg.minutes * 60
    timer = Timer(offset)
    last_ckpt = time.time()
    bar = tqdm(total=int(budget), disable=not (progress and ranks.main), unit="s", desc="train ldm", initial=int(offset))
    model = ranks.wrap(dit)

    def evaluate(net) -> float:
        g = torch.Generator().manual_seed(1)
        tot, n = 0.0, 0
        with torch.no_grad():
            for i in range(0, n_val, 128):
                sel = torch.arange(i, min(i + 128, n_val))
                l = ldm_losses(net, vae, schedule, _take(c_val, sel), cfg, g)
                tot += float(l["total"]) * len(sel)
                n += len(sel)
        return tot / max(n, 1)

    def save_last() -> None:
        save_dit(dit, out / "last", schedule, {"step": step})
        save_dit(ema, out / "last_ema", schedule, {"step": step})
        save_optimizer(opt, out / "last" / "optimizer.safetensors", {"step": step, "elapsed": timer.elapsed, "best": best})

    dit.train()
    while True:
        lr = next_lr(opt, cfg.lr, step, cfg.max_steps, timer.elapsed, budget, ranks.agree)
        if lr is None:
            break
        idx = draw_windows(cfg.batch * ranks.world, n_train, gen, weights)
        l = ldm_losses(model, vae, schedule, _take(c_train, idx), cfg, gen, ranks)
        optimizer_step(dit, ema, opt, l["total"], cfg.ema)
        step += 1
        if step % cfg.log_every == 0 or (progress and step % 50 == 0):
            names = list(l)
            vals = ranks.mean(torch.stack([l[k].detach() for k in names]).double()).tolist()
            if step % cfg.log_every == 0:
                log.info(f"step {step} lr {lr:.4g} " + " ".join(f"{k} {v:.7g}" for k, v in zip(names, vals)))
            if progress and ranks.main and step % 50 == 0:
                bar.n = int(timer.elapsed)
                bar.set_postfix(loss=f"{vals[names.index('total')]:.4f}")
                bar.refresh()
        if ranks.main and step % cfg.eval_every == 0:
            v = evaluate(ema)
            log.info(f"val step {step}: {v:.5f}")
            if v < best:
                best = v
                save_dit(ema, out / "best", schedule, {"step": step, "val": v})
        if ranks.main and time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            save_last()
            last_ckpt = time.time()
    bar.close()
    if ranks.main:
        v = evaluate(ema)
        if v < best or not (out / "best" / "config.json").is_file():
            best = v
            save_dit(ema, out / "best", schedule, {"step": step, "val": v})
        save_last()
    best = ranks.share(best)
    spread = ranks.spread(dit.parameters()), ranks.spread(ema.parameters())
    log.info(f"replicas: {ranks.world} process(es), weights differ by at most {spread[0]:.3g}, ema by {spread[1]:.3g}")
    log.info(f"done: step {step}, {timer.elapsed:.0f}s, best val {best:.5f}, params {n_params}")
    ranks.barrier()
    return {"val": best, "steps": step, "seconds": timer.elapsed, "params": n_params}
