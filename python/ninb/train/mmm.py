"""``ninb train mmm``: the masked code transformer of the MMM baseline over a trained VQ-VAE.

    ninb train vae --data D --preset vq-small --out runs/vq
    ninb train mmm --data D --vq runs/vq/best --out runs/mmm
    ninb package --mmm runs/mmm/best --out MODEL

Each step draws keyframe masks as the other trainers do and places every window at its first key
(the convention of ``inbetween``), encodes it to codes with the frozen VQ-VAE, masks a fraction
``cos(pi/2 u)`` (u uniform, MaskGIT's schedule) of each window's code positions and trains the
transformer to predict the masked codes (cross-entropy over the masked positions). Validation is the
same loss at a fixed draw; ``OUT/best`` keeps the best, ``OUT/last`` the latest with its optimizer.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Optional

import torch
import torch.nn.functional as F

from .._config import SEED_MAX, StrictConfig, option
from .._training import load_optimizer, make_logger, run_single_process, save_optimizer
from ..data.windows import WindowDataset
from ..errors import CheckpointError, NinbError
from ..models.mmm import MMM, MMM_PRESETS, load_mmm, save_mmm
from ..models.vae import MotionVAE, architecture_of
from .vae_data import _placement_frames, _take, place_batch, precompute

__all__ = ["MMMTrainConfig", "train_mmm", "mmm_loss"]


@dataclass
class MMMTrainConfig(StrictConfig):
    """Options of ``ninb train mmm`` (the CLI's defaults are these)."""

    preset: str = option("small", choices=tuple(MMM_PRESETS))
    batch: int = option(64, lo=1, hi=1_000_000)
    lr: float = option(2e-4, lo=0.0, lo_open=True)
    weight_decay: float = option(0.01, lo=0.0)
    minutes: float = option(60.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    # keyframe masks for the placement, as ``ninb train vae`` draws them
    placement: str = option("first_key", choices=("first_key",))
    p_bernoulli: float = option(0.6, lo=0.0, hi=1.0)
    p_late: float = option(0.35, lo=0.0, hi=1.0)
    max_lead: int = option(96, lo=1, hi=100_000)
    eval_every: int = option(200, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    log_every: int = option(50, lo=1)


@torch.no_grad()
def _codes(vq: MotionVAE, f: Dict[str, torch.Tensor]) -> torch.Tensor:
    return vq.net.codes(f["lx"], f["gx"])


def mmm_loss(model: MMM, codes: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Cross-entropy of the masked positions, a ``cos(pi/2 u)`` fraction of each row masked (at least one)."""
    b, p = codes.shape
    ratio = torch.cos(math.pi / 2 * torch.rand(b, generator=gen))
    n = (ratio * p).ceil().clamp(1, p).long()
    rank = torch.rand(b, p, generator=gen).argsort(1).argsort(1)
    masked = rank < n[:, None]
    inp = torch.where(masked, torch.full_like(codes, model.transformer.mask_id), codes)
    logits = model.transformer(inp)
    return F.cross_entropy(logits[masked], codes[masked])


def train_mmm(data_dir, vq_dir, out_dir, cfg: MMMTrainConfig, resume: bool = False,
              progress: bool = True) -> Dict[str, float]:
    """Train the masked transformer over ``vq_dir``'s codes; returns the best validation loss, steps,
    seconds and parameter count."""
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    try:
        vq = MotionVAE.from_pretrained(vq_dir)
    except NinbError as e:
        raise CheckpointError(f"--vq: {e}") from None
    if architecture_of(vq.config) != "vq":
        raise CheckpointError(f"--vq: {vq_dir} is a {architecture_of(vq.config)} VAE; train a VQ-VAE "
                              "(ninb train vae --preset vq-small)")
    train, val = WindowDataset(data_dir, "train"), WindowDataset(data_dir, "val")
    if not train.skeleton.same_as(vq.skeleton):
        raise CheckpointError(f"--vq: {vq_dir} has another skeleton than the dataset's")
    log = make_logger(out, "mmm")
    torch.manual_seed(cfg.seed)
    resuming = resume and (out / "last" / "config.json").is_file()
    model = load_mmm(out / "last") if resuming else MMM.from_preset(cfg.preset, vq)
    for p in model.vq.parameters():
        p.requires_grad_(False)
    model.vq.eval()
    opt = torch.optim.AdamW(model.transformer.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resuming:
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}")
    (out / "train_config.json").write_text(json.dumps({"vq": str(vq_dir), **asdict(cfg)}, indent=1))
    c_train, c_val = precompute(model.vq, train), precompute(model.vq, val)
    g_val = torch.Generator().manual_seed(1)
    val_codes = _codes(model.vq, place_batch(model.vq, c_val, _placement_frames(c_val, cfg, g_val)))
    n_params = sum(p.numel() for p in model.transformer.parameters())
    log.info(f"mmm params {n_params}; windows {len(train)} train, {len(val)} val; batch {cfg.batch}")

    def evaluate() -> float:
        g = torch.Generator().manual_seed(2)
        model.transformer.eval()
        with torch.no_grad():
            v = sum(float(mmm_loss(model, val_codes[i:i + 256], g)) * len(val_codes[i:i + 256])
                    for i in range(0, len(val_codes), 256)) / max(len(val_codes), 1)
        model.transformer.train()
        return v

    def checkpoint(name: str, at: int, extra: Optional[dict]) -> None:
        save_mmm(model, out / name, meta={"step": at, "data": str(data_dir), "train_config": asdict(cfg)})
        if extra is not None:
            save_optimizer(opt, out / name / "optimizer.safetensors", extra)

    def loss_of() -> Dict[str, torch.Tensor]:
        idx = torch.randint(0, len(train), (cfg.batch,), generator=gen)
        f = _take(c_train, idx)
        codes = _codes(model.vq, place_batch(model.vq, f, _placement_frames(f, cfg, gen)))
        return {"total": mmm_loss(model, codes, gen)}

    model.transformer.train()
    res = run_single_process(opt, cfg, model.transformer.parameters(), loss_of, evaluate, checkpoint, log,
                             "train mmm", progress, step, offset, best)
    return {**res, "params": n_params}
