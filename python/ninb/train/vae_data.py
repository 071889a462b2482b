"""The VAE's training windows: the placement-independent features of each window, cached once,
placed at their first keys per step, and the statistics the kept weights are saved with.

``cfg`` is the run's :class:`~ninb.train.vae.VAETrainConfig` (its placement and key-mask fields).
"""

from __future__ import annotations

from typing import Dict, Optional

import torch

from ..data.placing import draw_key_masks, first_key_frames, place_globals, placed_global_features
from ..data.windows import WindowDataset
from ..distributed import Ranks
from ..errors import NinbError
from ..models.vae import MotionVAE
from ..ops.geometry import quat_to_matrix, sixd_to_matrix

__all__ = ["window_cache", "precompute", "place_batch", "placed_global_stats", "latent_statistics"]


# placement-independent inputs and targets, plus what re-placing the root needs
_CACHE_KEYS = ("lx", "rot6", "pos", "contacts", "root_orient", "root_pos", "hips", "valid")


@torch.no_grad()
def window_cache(model: MotionVAE, local_rot: torch.Tensor, root_pos: torch.Tensor,
                 valid: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """What does not depend on the placement, for windows (B, T, J, 4) + (B, T, 3) of any
    placement: the normalised local encoder input, the root-relative targets, the root channels
    and the hip pair's root-relative positions (to re-place per step, :func:`place_batch`), and
    ``valid`` (B,) real frames (default: all)."""
    dev = model.offsets.device
    f = model.features(quat_to_matrix(local_rot.to(dev)), root_pos.to(dev))
    f["lx"], _ = model.normalized_inputs(f)
    f["hips"] = f["pos"][:, :, list(model.skeleton.hip_pair())]
    out = {k: f[k].float().cpu() for k in _CACHE_KEYS if k != "valid"}
    out["valid"] = (torch.full((local_rot.shape[0],), local_rot.shape[1]) if valid is None else valid).long().cpu()
    return out


@torch.no_grad()
def precompute(model: MotionVAE, ds: WindowDataset, batch: int = 256) -> Dict[str, torch.Tensor]:
    """:func:`window_cache` of every window of ``ds``."""
    parts: Dict[str, list] = {k: [] for k in _CACHE_KEYS}
    for i in range(0, len(ds), batch):
        sel = torch.arange(i, min(i + batch, len(ds)))
        q, r = ds.batch(sel)
        for k, v in window_cache(model, q, r, ds.valid[sel]).items():
            parts[k].append(v)
    return {k: torch.cat(v) for k, v in parts.items()}


def place_batch(model: MotionVAE, f: Dict[str, torch.Tensor], frames: torch.Tensor) -> Dict[str, torch.Tensor]:
    """Windows of :func:`precompute` (CPU) placed at ``frames`` (B,): adds the normalised global
    encoder input ``gx`` and the placed targets ``root_orient`` / ``root_pos``; the result is on
    the model's device (the placement itself runs on the CPU)."""
    mats, pos = place_globals(sixd_to_matrix(f["root_orient"]), f["root_pos"], f["hips"], frames)
    g = placed_global_features(mats, pos, model.fps)
    dev = model.global_mean.device
    out = {k: v.to(dev) for k, v in f.items()}
    g, pos = g.to(dev), pos.to(dev)
    out["gx"] = ((g - model.global_mean) / model.global_std).float()
    out["root_orient"], out["root_pos"] = g[..., :6], pos
    return out


def _placement_frames(f: Dict[str, torch.Tensor], cfg, gen: torch.Generator) -> torch.Tensor:
    b, t = f["lx"].shape[:2]
    if cfg.placement == "frame0":
        return torch.zeros(b, dtype=torch.long)
    return first_key_frames(draw_key_masks(b, t, gen, cfg.p_bernoulli, cfg.p_late, cfg.max_lead, f["valid"]))


def _take(cache: Dict[str, torch.Tensor], idx: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {k: v[idx] for k, v in cache.items()}


@torch.no_grad()
def placed_global_stats(model: MotionVAE, cache: Dict[str, torch.Tensor], cfg,
                        seed: int = 0) -> Dict[str, torch.Tensor]:
    """Mean / std (std 0 -> 1) of the global encoder channels over real frames of the windows
    placed as in training (one seeded draw per window): the prepared statistics describe
    frame-0 placement only."""
    g = torch.Generator().manual_seed(seed)
    s = torch.zeros(12, dtype=torch.float64)
    s2 = torch.zeros(12, dtype=torch.float64)
    n = 0.0
    for i in range(0, cache["lx"].shape[0], 256):
        f = _take(cache, torch.arange(i, min(i + 256, cache["lx"].shape[0])))
        mats, pos = place_globals(sixd_to_matrix(f["root_orient"]), f["root_pos"], f["hips"], _placement_frames(f, cfg, g))
        x = placed_global_features(mats, pos, model.fps).double()
        m = (torch.arange(x.shape[1])[None, :] < f["valid"][:, None]).double()[..., None]
        s += (x * m).sum((0, 1))
        s2 += (x * x * m).sum((0, 1))
        n += float(m.sum())
    if n == 0:
        raise NinbError("no training frames: cannot compute normalisation statistics")
    mean = s / n
    std = (s2 / n - mean**2).clamp_min(0).sqrt()
    std = torch.where(std < 1e-6, torch.ones_like(std), std)
    return {"global_mean": mean.float(), "global_std": std.float()}


@torch.no_grad()
def latent_statistics(model: MotionVAE, cache: Dict[str, torch.Tensor], cfg, seed: int = 0,
                      ranks: Optional[Ranks] = None) -> None:
    """Per-dimension mean / (unbiased) std of the encoder means over the windows of ``cache``
    (:func:`precompute`), placed as in training (one seeded draw per window), stored in the model.

    Distributed (``ranks``), every rank draws the placements of all windows and encodes every
    ``world``-th one; float64 sums over the ranks give the statistics of all windows."""
    ranks = ranks or Ranks()
    model.eval()
    g = torch.Generator().manual_seed(seed)
    n_all = cache["lx"].shape[0]
    dev = model.latent_mean.device
    d = model.latent_dim
    acc = torch.zeros(2 * d + 1, dtype=torch.float64, device=dev)  # sum, sum of squares, count
    for i in range(0, n_all, 256):
        f = _take(cache, torch.arange(i, min(i + 256, n_all)))
        frames = _placement_frames(f, cfg, g)
        mine = torch.arange(ranks.rank, frames.shape[0], ranks.world)
        if len(mine) == 0:
            continue
        f = place_batch(model, _take(f, mine), frames[mine])
        z = model.net.encode(f["lx"], f["gx"])[0].double()
        acc += torch.cat([z.sum(0), (z * z).sum(0), z.new_tensor([z.shape[0]])])
    acc = ranks.sum(acc)
    n = float(acc[-1])
    if n < 2:
        raise NinbError(f"latent statistics need at least 2 training windows, got {int(n)}")
    mean = acc[:d] / n
    var = ((acc[d : 2 * d] - n * mean**2) / (n - 1)).clamp_min(0)
    model.latent_mean.copy_(mean.float())
    model.latent_std.copy_(var.sqrt().float().clamp_min(1e-4))
