"""``ninb train vae``: NeMF-style training of the motion INR VAE.

Loss per window (decoded at ``time_points`` random frames per window, an INR's
advantage): geodesic error of root-relative global joint rotations (w_rot) and of
the root orientation (w_ori), L1 of root-relative joint positions in metres
(w_pos = 10, NeMF), L1 of the root translation (w_trans), BCE of foot contacts,
and a KL term whose weight ramps linearly from 0 over the first ``kl_warmup`` of
training. Validation decodes all 128 frames; the best-on-validation checkpoint
is kept in ``OUT/best``, the latest (with optimizer state) in ``OUT/last``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Optional

import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..errors import CheckpointError, NinbError
from .._training import Timer, load_optimizer, lr_at, make_logger, save_optimizer
from .._config import SEED_MAX, StrictConfig, option
from ..data.windows import WindowDataset
from ..models.vae import VAE_PRESETS, MotionVAE
from ..ops.fk import positions_from_global
from ..ops.geometry import geodesic_angle, quat_to_matrix, sixd_to_matrix

__all__ = ["VAETrainConfig", "train_vae", "vae_losses", "evaluate_vae"]


@dataclass
class VAETrainConfig(StrictConfig):
    """Options of ``ninb train vae`` (checked on construction; the CLI's defaults are these)."""

    preset: str = option("small", choices=tuple(VAE_PRESETS))
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(1e-3, lo=0.0, lo_open=True)
    weight_decay: float = option(1e-4, lo=0.0)
    minutes: float = option(60.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    time_points: int = option(32, lo=1, hi=100_000)
    w_rot: float = option(1.0, lo=0.0)
    w_ori: float = option(1.0, lo=0.0)
    w_pos: float = option(10.0, lo=0.0)
    w_trans: float = option(1.0, lo=0.0)
    w_contact: float = option(0.1, lo=0.0)
    kl_weight: float = option(1e-5, lo=0.0)
    kl_warmup: float = option(0.2, lo=0.0, hi=1.0)
    eval_every: int = option(200, lo=1)
    val_windows: int = option(512, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)


_CACHE_KEYS = ("lx", "gx", "rot6", "root_orient", "pos", "root_pos", "contacts")


@torch.no_grad()
def precompute(model: MotionVAE, ds: WindowDataset, batch: int = 256) -> Dict[str, torch.Tensor]:
    """Encoder inputs and loss targets of every window, computed once (features are
    deterministic, so recomputing them each step would only cost time)."""
    parts: Dict[str, list] = {k: [] for k in _CACHE_KEYS}
    for i in range(0, len(ds), batch):
        q, r = ds.batch(torch.arange(i, min(i + batch, len(ds))))
        f = model.features(quat_to_matrix(q), r)
        f["lx"], f["gx"] = model.normalized_inputs(f)
        for k in _CACHE_KEYS:
            parts[k].append(f[k].float())
    return {k: torch.cat(v) for k, v in parts.items()}


def vae_losses(model: MotionVAE, f: Dict[str, torch.Tensor], cfg: VAETrainConfig,
               frames: Optional[torch.Tensor], generator: torch.Generator, sample: bool = True) -> Dict[str, torch.Tensor]:
    """All loss terms for a batch of precomputed windows (see :func:`precompute`);
    ``frames`` (B, N) are the decoded times, or None for all frames."""
    mu, logvar = model.net.encode(f["lx"], f["gx"])
    z = mu + torch.randn(mu.shape, generator=generator) * (0.5 * logvar).exp() if sample else mu
    b, t = f["lx"].shape[:2]
    if frames is None:
        frames = torch.arange(t).expand(b, -1)
    out = model.net.decode(z, frames.float())

    def gather(x: torch.Tensor) -> torch.Tensor:
        idx = frames.reshape(b, -1, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
        return torch.gather(x, 1, idx)

    g_glob = sixd_to_matrix(gather(f["rot6"]))
    g_root = sixd_to_matrix(gather(f["root_orient"]))
    g_pos, g_trans, g_con = gather(f["pos"]), gather(f["root_pos"]), gather(f["contacts"])
    p_glob = sixd_to_matrix(out["rot6"])
    p_root = sixd_to_matrix(out["root_orient"])
    p_pos = positions_from_global(out["rot6"], model.offsets, model.parents)
    kl = 0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(-1).mean()
    return {
        "rot": geodesic_angle(p_glob[:, :, 1:], g_glob[:, :, 1:]).mean(),
        "ori": geodesic_angle(p_root, g_root).mean(),
        "pos": (p_pos - g_pos).abs().mean(),
        "trans": (out["root_pos"] - g_trans).abs().mean(),
        "contact": F.binary_cross_entropy_with_logits(out["contacts"], g_con),
        "kl": kl,
        # metric-style errors for logs: mean L2 in metres
        "pos_l2": (p_pos - g_pos).norm(dim=-1).mean().detach(),
        "trans_l2": (out["root_pos"] - g_trans).norm(dim=-1).mean().detach(),
    }


def _take(cache: Dict[str, torch.Tensor], idx: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {k: v[idx] for k, v in cache.items()}


def _total(l: Dict[str, torch.Tensor], cfg: VAETrainConfig, kl_w: float) -> torch.Tensor:
    return (cfg.w_rot * l["rot"] + cfg.w_ori * l["ori"] + cfg.w_pos * l["pos"] + cfg.w_trans * l["trans"]
            + cfg.w_contact * l["contact"] + kl_w * l["kl"])


@torch.no_grad()
def evaluate_vae(model: MotionVAE, cache: Dict[str, torch.Tensor], cfg: VAETrainConfig, limit: Optional[int] = None) -> Dict[str, float]:
    """Deterministic validation on precomputed windows: encode means, decode all frames."""
    model.eval()
    total = cache["lx"].shape[0]
    n = total if limit is None else min(limit, total)
    g = torch.Generator().manual_seed(0)
    idx = torch.randperm(total, generator=g)[:n]
    sums: Dict[str, float] = {}
    for i in range(0, n, 128):
        sel = idx[i : i + 128]
        l = vae_losses(model, _take(cache, sel), cfg, None, g, sample=False)
        l["total"] = _total(l, cfg, 0.0)
        for k, v in l.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(sel)
    model.train()
    return {k: v / n for k, v in sums.items()}


@torch.no_grad()
def latent_statistics(model: MotionVAE, ds: WindowDataset) -> None:
    """Per-dimension mean / std of the encoder means over ``ds``, stored in the model."""
    model.eval()
    zs = []
    for i in range(0, len(ds), 256):
        q, r = ds.batch(torch.arange(i, min(i + 256, len(ds))))
        zs.append(model.encode_arrays(q, r))
    z = torch.cat(zs)
    model.latent_mean.copy_(z.mean(0))
    model.latent_std.copy_(z.std(0).clamp_min(1e-4))


def train_vae(data_dir, out_dir, cfg: VAETrainConfig, resume: bool = False, progress: bool = True) -> Dict[str, float]:
    """Train the VAE; returns the best validation metrics."""
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    train = WindowDataset(data_dir, "train")
    val = WindowDataset(data_dir, "val")
    for ds in (train, val):
        if len(ds) == 0:  # checked before anything is written to --out
            raise NinbError(f"--data: the {ds.split} split of {data_dir} has no windows; prepare it with a "
                            "non-zero fraction for that split (or more clips)")
    log = make_logger(out, "vae")
    torch.manual_seed(cfg.seed)
    file_scale = float(train.manifest.get("file_scale", 1.0))
    model = MotionVAE.from_preset(cfg.preset, train.skeleton, train.stats)
    model.file_scale = file_scale
    opt = torch.optim.AdamW(model.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resume and (out / "last" / "config.json").is_file():
        last = MotionVAE.from_pretrained(out / "last")
        model.net.load_state_dict(last.net.state_dict())
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}, {offset:.0f}s elapsed, best {best:.4f}")
    (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1))
    params = model.net.parameter_count()
    log.info(f"params {params}; train windows {len(train)}, val windows {len(val)}")
    t_pre = time.time()
    train_cache, val_cache = precompute(model, train), precompute(model, val)
    log.info(f"precomputed features in {time.time() - t_pre:.0f}s")
    budget = cfg.minutes * 60.0
    timer = Timer(offset)
    last_ckpt = time.time()
    model.train()
    bar = tqdm(total=int(budget), disable=not progress, unit="s", desc="train vae", initial=int(offset))
    best_metrics: Dict[str, float] = {}

    def save_last() -> None:
        model.save(out / "last", meta={"step": step})
        save_optimizer(opt, out / "last" / "optimizer.safetensors", {"step": step, "elapsed": timer.elapsed, "best": best})

    while True:
        frac = timer.elapsed / budget
        if frac >= 1.0 or (cfg.max_steps is not None and step >= cfg.max_steps):
            break
        for gp in opt.param_groups:
            gp["lr"] = lr_at(frac, cfg.lr)
        idx = torch.randint(0, len(train), (cfg.batch,), generator=gen)
        batch = _take(train_cache, idx)
        t_len = batch["lx"].shape[1]
        frames = torch.argsort(torch.rand(cfg.batch, t_len, generator=gen), dim=1)[:, : cfg.time_points]
        l = vae_losses(model, batch, cfg, frames, gen)
        kl_w = cfg.kl_weight * min(1.0, frac / max(cfg.kl_warmup, 1e-9))
        loss = _total(l, cfg, kl_w)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
        opt.step()
        step += 1
        if step % 20 == 0:
            bar.n = int(timer.elapsed)
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}", pos_cm=f"{100 * float(l['pos_l2']):.2f}")
            bar.refresh()
        if step % 50 == 0:
            log.info(f"step {step} loss {float(loss):.5f} " + " ".join(f"{k} {float(v):.5f}" for k, v in l.items()))
        if step % cfg.eval_every == 0:
            m = evaluate_vae(model, val_cache, cfg, cfg.val_windows)
            log.info(f"val step {step}: " + " ".join(f"{k} {v:.5f}" for k, v in m.items()))
            if m["total"] < best:
                best, best_metrics = m["total"], m
                model.save(out / "best", meta={"step": step, "val": m})
        if time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            save_last()
            last_ckpt = time.time()
    bar.close()
    m = evaluate_vae(model, val_cache, cfg, cfg.val_windows)
    if m["total"] < best or not (out / "best" / "config.json").is_file():
        best, best_metrics = m["total"], m
        model.save(out / "best", meta={"step": step, "val": m})
    save_last()
    # latent statistics for the diffusion model, from the kept (best) weights
    final = MotionVAE.from_pretrained(out / "best")
    final.file_scale = file_scale
    latent_statistics(final, train)
    final.save(out / "best", meta={"step": step, "val": best_metrics, "params": params,
                                   "train_seconds": timer.elapsed, "train_config": asdict(cfg)})
    log.info(f"done: step {step}, {timer.elapsed:.0f}s, best val {best_metrics}")
    return best_metrics
