"""Training of the motion-space baselines (:mod:`ninb.models.frames`): ``condmdi`` and ``tst``.

Both train on the windows of a prepared dataset (``ninb data prepare``), in the placement
``inbetween`` uses: each step draws keyframe masks as the v2 DiT does
(:func:`ninb.data.placing.draw_key_masks`: Bernoulli keys, start/end blocks, late first keys)
and re-places every window at its first key (:func:`~ninb.data.placing.place_globals`). Losses
count real frames only (padded tails are masked).

* ``condmdi``: x0-prediction MSE at a uniformly drawn timestep of the model's noise schedule,
  the keys' values and mask as inputs (CondMDI's random-mask training).
* ``tst``: L1 of both stages' frames against the ground truth, plus L1 of stage 2's global joint
  positions (metres, weight ``pos_weight``), from the SLERP/linear interpolation through the keys.

A run writes ``OUT/best`` (lowest validation loss), ``OUT/last`` (+ optimizer state) every
``checkpoint_minutes``, ``train.log`` and ``train_config.json``; ``resume=True`` continues it.
The shipped folder takes ``OUT/best`` as ``<model>/condmdi`` or ``<model>/tst``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Optional

import torch

from .._config import SEED_MAX, StrictConfig, option
from .._training import load_optimizer, make_logger, run_single_process, save_optimizer
from ..data.placing import draw_key_masks, first_key_frames, place_globals
from ..data.windows import WindowDataset
from ..diffusion import NoiseSchedule
from ..errors import CheckpointError
from ..guidance.conditioning import slerp_reference_torch
from ..models.frames import (FRAME_KINDS, frame_features, from_frame_features, frame_model_from_preset,
                             load_frame_model, save_frame_model)
from ..ops.fk import fk_matrices
from ..ops.geometry import matrix_to_quat, quat_to_matrix

__all__ = ["FrameTrainConfig", "train_frame_model", "placed_frames", "frame_losses"]


@dataclass(frozen=True)
class FrameTrainConfig(StrictConfig):
    """Options of ``ninb train condmdi`` / ``ninb train tst``."""

    preset: str = option("small", choices=("tiny", "small", "paper"))
    minutes: float = option(60.0, lo=0.0, lo_open=True)
    max_steps: Optional[int] = option(None, lo=1)
    batch: int = option(64, lo=1, hi=65536)
    lr: float = option(3e-4, lo=0.0, lo_open=True)
    weight_decay: float = option(0.01, lo=0.0)
    pos_weight: float = option(1.0, lo=0.0)
    p_bernoulli: float = option(0.6, lo=0.0, hi=1.0)
    p_late: float = option(0.35, lo=0.0, hi=1.0)
    max_lead: int = option(96, lo=1)
    eval_every: int = option(500, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    log_every: int = option(50, lo=1)


def _windows(ds: WindowDataset) -> Dict[str, torch.Tensor]:
    """The dataset's windows as float32 tensors, with each frame's hip pair in the root frame."""
    sk = ds.skeleton
    q, r = ds.local_rot.float(), ds.root_pos.float()
    pos, glob = fk_matrices(quat_to_matrix(q), r, torch.as_tensor(sk.offsets, dtype=torch.float32), sk.parents)
    hips = list(sk.hip_pair())
    rel = pos[:, :, hips] - r[:, :, None, :]
    hip_rel = (glob[:, :, :1].transpose(-1, -2) @ rel.unsqueeze(-1)).squeeze(-1)
    return {"rot": q, "root": r, "hip_rel": hip_rel, "valid": ds.valid.long()}


def placed_frames(c: Dict[str, torch.Tensor], mask: torch.Tensor):
    """Windows of :func:`_windows` placed at each mask's first key -> (local rotations (B, T, J, 4)
    with the placed root, placed root positions (B, T, 3))."""
    root_mats = quat_to_matrix(c["rot"][:, :, 0])
    mats, pos = place_globals(root_mats, c["root"], c["hip_rel"], first_key_frames(mask))
    rot = c["rot"].clone()
    rot[:, :, 0] = matrix_to_quat(mats)
    return rot, pos


def _take(c: Dict[str, torch.Tensor], idx: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {k: v[idx] for k, v in c.items()}


def frame_losses(model, c: Dict[str, torch.Tensor], cfg: FrameTrainConfig, gen: torch.Generator,
                 schedule: Optional[NoiseSchedule], skeleton) -> Dict[str, torch.Tensor]:
    """The loss terms of one step on windows ``c`` (``total`` and the parts)."""
    b, t = c["rot"].shape[:2]
    mask = draw_key_masks(b, t, gen, cfg.p_bernoulli, cfg.p_late, cfg.max_lead, c["valid"])
    rot, pos = placed_frames(c, mask)
    x0 = model.normalize(frame_features(rot, pos))
    vm = (torch.arange(t)[None, :] < c["valid"][:, None]).float()[..., None]
    n = vm.sum() * x0.shape[-1]
    if model.kind == "condmdi":
        assert schedule is not None
        steps = torch.randint(0, schedule.num_steps, (b,), generator=gen)
        noise = torch.randn(x0.shape, generator=gen)
        ab = schedule.alphas_cumprod[steps].float()[:, None, None]
        x_t = ab.sqrt() * x0 + (1 - ab).sqrt() * noise
        pred = model(x_t, steps, x0, mask)
        mse = ((pred - x0) ** 2 * vm).sum() / n
        return {"total": mse, "mse": mse.detach()}
    ref_r, ref_p = slerp_reference_torch(rot.double(), pos.double(), mask)
    m = mask[..., None]
    interp = model.normalize(frame_features(torch.where(m[..., None], rot, ref_r.float()), torch.where(m, pos, ref_p.float())))
    s1, s2 = model(interp, x0, mask)
    l1 = ((s1 - x0).abs() * vm).sum() / n
    l2 = ((s2 - x0).abs() * vm).sum() / n
    q2, r2 = from_frame_features(model.denormalize(s2), skeleton.n_joints)
    off = torch.as_tensor(skeleton.offsets, dtype=torch.float32)
    p2, _ = fk_matrices(quat_to_matrix(q2), r2, off, skeleton.parents)
    pg, _ = fk_matrices(quat_to_matrix(rot), pos, off, skeleton.parents)
    lp = ((p2 - pg).norm(dim=-1).mean(-1) * vm[..., 0]).sum() / vm.sum()
    total = l1 + l2 + cfg.pos_weight * lp
    return {"total": total, "stage1": l1.detach(), "stage2": l2.detach(), "pos_m": lp.detach()}


def _feature_stats(c: Dict[str, torch.Tensor], cfg: FrameTrainConfig, n: int = 4096):
    """Per-channel mean and std of placed frame features over (up to) ``n`` training windows."""
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    idx = torch.randperm(len(c["valid"]), generator=gen)[:n]
    s = _take(c, idx)
    mask = draw_key_masks(len(idx), s["rot"].shape[1], gen, cfg.p_bernoulli, cfg.p_late, cfg.max_lead, s["valid"])
    x = frame_features(*placed_frames(s, mask))
    vm = torch.arange(x.shape[1])[None, :] < s["valid"][:, None]
    v = x[vm]
    return v.mean(0), v.std(0).clamp_min(1e-2)


def train_frame_model(kind: str, data_dir, out_dir, cfg: FrameTrainConfig, resume: bool = False,
                      progress: bool = True) -> Dict[str, float]:
    """Train a ``kind`` ("condmdi" or "tst") model; returns the best validation loss, steps,
    seconds and parameter count."""
    if kind not in FRAME_KINDS:
        raise CheckpointError(f"unknown frame model {kind!r} (known: {', '.join(FRAME_KINDS)})")
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    log = make_logger(out, kind)
    train, val = WindowDataset(data_dir, "train"), WindowDataset(data_dir, "val")
    sk = train.skeleton
    torch.manual_seed(cfg.seed)
    c_train, c_val = _windows(train), _windows(val)
    model = frame_model_from_preset(kind, cfg.preset, sk.n_joints, int(c_train["rot"].shape[1]))
    schedule = NoiseSchedule() if kind == "condmdi" else None
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if resume and (out / "last" / "config.json").is_file():
        m, _ = load_frame_model(out / "last", kind)
        model.load_state_dict(m.state_dict())
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}")
    else:
        mean, std = _feature_stats(c_train, cfg)
        model.feat_mean.copy_(mean)
        model.feat_std.copy_(std)
    (out / "train_config.json").write_text(json.dumps({"kind": kind, **asdict(cfg)}, indent=1))
    n_train, n_val = len(c_train["valid"]), len(c_val["valid"])
    n_params = sum(p.numel() for p in model.parameters())
    log.info(f"{kind} params {n_params}; windows {n_train} train, {n_val} val; batch {cfg.batch}")
    meta_doc = {"skeleton": sk.to_dict(), "data": str(data_dir), "train_config": asdict(cfg)}
    sched_doc = schedule.to_dict() if schedule is not None else None

    def evaluate() -> float:
        g = torch.Generator().manual_seed(1)
        tot, n = 0.0, 0
        model.eval()
        with torch.no_grad():
            for i in range(0, n_val, 128):
                sel = torch.arange(i, min(i + 128, n_val))
                tot += float(frame_losses(model, _take(c_val, sel), cfg, g, schedule, sk)["total"]) * len(sel)
                n += len(sel)
        model.train()
        return tot / max(n, 1)

    def checkpoint(name: str, at: int, extra: Optional[dict]) -> None:
        save_frame_model(model, out / name, meta={**meta_doc, "step": at}, schedule=sched_doc)
        if extra is not None:
            save_optimizer(opt, out / name / "optimizer.safetensors", extra)

    def loss_of() -> Dict[str, torch.Tensor]:
        idx = torch.randint(0, n_train, (cfg.batch,), generator=gen)
        return frame_losses(model, _take(c_train, idx), cfg, gen, schedule, sk)

    model.train()
    res = run_single_process(opt, cfg, model.parameters(), loss_of, evaluate, checkpoint, log, f"train {kind}",
                             progress, step, offset, best)
    return {**res, "params": n_params}
