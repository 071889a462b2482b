"""``ninb train ldm``: the keyframe-conditioned latent diffusion denoiser (paper §4.2).

The VAE is frozen. Targets are the VAE's posterior means of the training windows,
z-scored with the latent statistics stored in the VAE checkpoint. Per step:

- t ~ U{0..999} on the DDPM schedule (linear betas 1e-4 -> 0.02, 1000 steps);
- keyframes per sample: with probability ``p_bernoulli`` independent Bernoulli
  draws per frame with p ~ U[0.005, 0.2] (at least one keyframe), otherwise a
  start/end pattern of K ~ U{1..10} consecutive frames split between the start
  and the end; the whole condition is dropped with probability 0.1 (CFG);
- loss = λ_z ||z0 - DM(z_t, t)||^2 + λ_geo (10 L_pos + L_trans + L_rot + L_ori), the
  geometric terms computed on D(ẑ0) at up to ``geo_frames`` random keyframes (L1 for positions and
  translation in metres, geodesic radians for rotations); dropped samples get no
  geometric term. λ_z = 1, λ_geo = 0.1 by default.

An EMA of the weights (β = 0.999) is what gets saved.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Optional

import torch
from tqdm import tqdm

from .._config import SEED_MAX, StrictConfig, option
from .._training import Timer, load_optimizer, lr_at, make_logger, save_optimizer
from ..data.windows import WindowDataset
from ..diffusion import NoiseSchedule
from ..errors import CheckpointError
from ..guidance.conditioning import batch_from_features, key_feature_dim, keyframe_loss, raw_key_features
from ..models.dit import DIT_PRESETS, dit_from_preset, load_dit, save_dit
from ..ops.geometry import quat_to_matrix
from ..models.vae import MotionVAE

__all__ = ["LDMTrainConfig", "train_ldm", "sample_training_masks"]


@dataclass
class LDMTrainConfig(StrictConfig):
    """Options of ``ninb train ldm`` (checked on construction; the CLI's defaults are these)."""

    preset: str = option("small", choices=tuple(DIT_PRESETS))
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(3e-4, lo=0.0, lo_open=True)
    weight_decay: float = option(0.0, lo=0.0)
    minutes: float = option(45.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    p_drop: float = option(0.1, lo=0.0, hi=1.0)
    p_bernoulli: float = option(0.6, lo=0.0, hi=1.0)
    lambda_z: float = option(1.0, lo=0.0)
    lambda_geo: float = option(0.1, lo=0.0)
    geo_frames: int = option(8, lo=1, hi=100_000)
    ema: float = option(0.999, lo=0.0, hi=1.0)
    eval_every: int = option(500, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)


def sample_training_masks(b: int, t: int, cfg: LDMTrainConfig, gen: torch.Generator) -> torch.Tensor:
    """Keyframe masks (B, T) bool as described in the module docstring."""
    mask = torch.zeros(b, t, dtype=torch.bool)
    use_bern = torch.rand(b, generator=gen) < cfg.p_bernoulli
    p = 0.005 + 0.195 * torch.rand(b, 1, generator=gen)
    bern = torch.rand(b, t, generator=gen) < p
    k = torch.randint(1, 11, (b,), generator=gen)
    ar = torch.arange(t)[None, :]
    first = (k + 1) // 2
    last = k // 2
    se = (ar < first[:, None]) | (ar >= t - last[:, None])
    mask = torch.where(use_bern[:, None], bern, se)
    empty = ~mask.any(1)
    if bool(empty.any()):
        idx = torch.randint(0, t, (int(empty.sum()),), generator=gen)
        mask[torch.nonzero(empty).flatten(), idx] = True
    return mask


@torch.no_grad()
def _precompute(vae: MotionVAE, ds: WindowDataset, batch: int = 256):
    zs, feats = [], []
    for i in range(0, len(ds), batch):
        q, r = ds.batch(torch.arange(i, min(i + batch, len(ds))))
        mats = quat_to_matrix(q)
        f = vae.features(mats, r)
        feats.append(raw_key_features(f).float())
        lx, gx = vae.normalized_inputs(f)
        mu, _ = vae.net.encode(lx, gx)
        zs.append(vae.normalize_latent(mu))
    return torch.cat(zs), torch.cat(feats)


def _losses(dit, vae, schedule, z0, raw, cfg: LDMTrainConfig, gen) -> Dict[str, torch.Tensor]:
    b, t_len = raw.shape[:2]
    mask = sample_training_masks(b, t_len, cfg, gen)
    drop = torch.rand(b, generator=gen) < cfg.p_drop
    kb = batch_from_features(raw, mask, vae)
    t = torch.randint(0, schedule.num_steps, (b,), generator=gen)
    noise = torch.randn(z0.shape, generator=gen)
    z_t = schedule.q_sample(z0, t, noise)
    pred = dit(z_t, t, kb.feats, mask, drop_cond=drop)
    l_z = ((pred - z0) ** 2).mean()
    # the geometric loss decodes at most `geo_frames` random keyframes per sample (unbiased, cheaper)
    score = torch.where(mask, torch.rand(b, t_len, generator=gen), torch.full((b, t_len), -1.0))
    top = score.topk(min(cfg.geo_frames, t_len), dim=1)
    loss_mask = torch.zeros_like(mask).scatter_(1, top.indices, top.values >= 0)
    geo = keyframe_loss(vae, vae.denormalize_latent(pred), batch_from_features(raw, loss_mask, vae))
    keep = (~drop).float()
    l_geo = (geo * keep).sum() / keep.sum().clamp_min(1.0)
    return {"z": l_z, "geo": l_geo, "total": cfg.lambda_z * l_z + cfg.lambda_geo * l_geo}


def train_ldm(data_dir, vae_dir, out_dir, cfg: LDMTrainConfig, resume: bool = False, progress: bool = True) -> Dict[str, float]:
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    log = make_logger(out, "ldm")
    vae = MotionVAE.from_pretrained(vae_dir)
    for p in vae.parameters():
        p.requires_grad_(False)
    vae.eval()
    train, val = WindowDataset(data_dir, "train"), WindowDataset(data_dir, "val")
    if not train.skeleton.same_as(vae.skeleton):
        raise CheckpointError(f"--vae: its skeleton does not match the dataset's ({data_dir})")
    torch.manual_seed(cfg.seed)
    schedule = NoiseSchedule()
    dit = dit_from_preset(cfg.preset, vae.latent_dim, key_feature_dim(vae.skeleton.n_joints))
    ema = copy.deepcopy(dit).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(dit.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resume and (out / "last" / "config.json").is_file():
        m, _, _ = load_dit(out / "last")
        dit.load_state_dict(m.state_dict())
        e, _, _ = load_dit(out / "last_ema")
        ema.load_state_dict(e.state_dict())
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}")
    (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1))
    t0 = time.time()
    z_train, f_train = _precompute(vae, train)
    z_val, f_val = _precompute(vae, val)
    n_params = sum(p.numel() for p in dit.parameters())
    log.info(f"DiT params {n_params}; latents {tuple(z_train.shape)}; precompute {time.time() - t0:.0f}s")
    budget = cfg.minutes * 60
    timer = Timer(offset)
    last_ckpt = time.time()
    bar = tqdm(total=int(budget), disable=not progress, unit="s", desc="train ldm", initial=int(offset))

    def evaluate(model) -> float:
        g = torch.Generator().manual_seed(1)
        tot, n = 0.0, 0
        with torch.no_grad():
            for i in range(0, len(z_val), 128):
                l = _losses(model, vae, schedule, z_val[i : i + 128], f_val[i : i + 128], cfg, g)
                tot += float(l["total"]) * len(z_val[i : i + 128])
                n += len(z_val[i : i + 128])
        return tot / max(n, 1)

    def save_last() -> None:
        save_dit(dit, out / "last", schedule, {"step": step})
        save_dit(ema, out / "last_ema", schedule, {"step": step})
        save_optimizer(opt, out / "last" / "optimizer.safetensors", {"step": step, "elapsed": timer.elapsed, "best": best})

    dit.train()
    while True:
        frac = timer.elapsed / budget
        if frac >= 1.0 or (cfg.max_steps is not None and step >= cfg.max_steps):
            break
        for gp in opt.param_groups:
            gp["lr"] = lr_at(frac, cfg.lr)
        idx = torch.randint(0, len(z_train), (cfg.batch,), generator=gen)
        l = _losses(dit, vae, schedule, z_train[idx], f_train[idx], cfg, gen)
        opt.zero_grad(set_to_none=True)
        l["total"].backward()
        torch.nn.utils.clip_grad_norm_(dit.parameters(), 1.0)
        opt.step()
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), dit.parameters()):
                pe.lerp_(pm, 1.0 - cfg.ema)
        step += 1
        if step % 50 == 0:
            log.info(f"step {step} " + " ".join(f"{k} {float(v):.5f}" for k, v in l.items()))
            bar.n = int(timer.elapsed)
            bar.set_postfix(loss=f"{float(l['total']):.4f}")
            bar.refresh()
        if step % cfg.eval_every == 0:
            v = evaluate(ema)
            log.info(f"val step {step}: {v:.5f}")
            if v < best:
                best = v
                save_dit(ema, out / "best", schedule, {"step": step, "val": v})
        if time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            save_last()
            last_ckpt = time.time()
    bar.close()
    v = evaluate(ema)
    if v < best or not (out / "best" / "config.json").is_file():
        best = v
        save_dit(ema, out / "best", schedule, {"step": step, "val": v})
    save_last()
    log.info(f"done: step {step}, {timer.elapsed:.0f}s, best val {best:.5f}, params {n_params}")
    return {"val": best, "steps": step, "seconds": timer.elapsed, "params": n_params}
