"""``ninb train vae``: NeMF-style training of the motion INR VAE (checkpoint format 2).

Each step draws keyframe masks as the sampler meets them (:func:`ninb.data.placing.draw_key_masks`)
and places every window at its first keyframe (:func:`ninb.data.placing.place_globals`, the
convention of ``inbetween``), so the VAE represents any first-key frame, the free lead-in before
it, windows far from the origin and any facing. Root-relative features do not depend on the
placement and are computed once (:func:`precompute`); the root channels are re-placed per step.

The decoder is evaluated on a contiguous crop of ``crop`` frames per window (the whole window
when ``crop`` >= the window), so velocity and acceleration terms apply. Loss per window, every
term averaged over real frames only (padded tails, ``valid``, weigh nothing):

- geodesic error of root-relative global joint rotations (w_rot) and of the root orientation
  (w_ori); L1 of root-relative joint positions in metres (w_pos = 10, NeMF) and of the root
  translation (w_trans); BCE of foot contacts (w_contact);
- L1 of the per-frame first and second differences of the joint positions (w_vel, w_acc, in
  metres per frame and per frame squared) and of the root translation (w_root_vel, w_root_acc):
  the decoded motion must move like the data, so the decoder adds no wobble of its own;
- the L1 gap between the decoded and the real mean jerk per joint over each span of
  ``detail_span`` frames (w_detail, off by default): detail asked for in amount, not in phase;
- a KL term whose weight ramps linearly from 0 over the first ``kl_warmup`` of training.

Validation decodes whole windows at a fixed draw of placements; the best-on-validation
checkpoint is kept in ``OUT/best``, the latest (with optimizer state) in ``OUT/last``. At the
end the latent statistics (mean / std of the encoder means, placed as in training) are
computed from the kept weights and stored in ``OUT/best`` for the diffusion model.

Several processes (``torchrun``, :mod:`ninb.distributed`) split each step's global batch of
``batch x processes`` windows; the windows' features are cached on the CPU and each step's
batch moves to ``device``. The latent statistics are sums over every rank's share of the
windows. Each loss term is a mean over the rank's real frames, so the ranks' average equals the
whole batch's mean when every rank decodes as many real frames (every crop inside the real
frames: windows of at least ``crop`` frames), else up to the padded frames' share.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, List, Optional

import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..device import DeviceArg
from ..distributed import LossModule, Ranks, session
from ..errors import CheckpointError, NinbError
from .._training import Timer, config_difference, draw_windows, load_optimizer, lr_at, make_logger, progress_fraction, save_optimizer
from .._config import SEED_MAX, StrictConfig, option
from ..data.windows import WindowDataset
from ..models.vae import VAE_PRESETS, MotionVAE, architecture_of
from ..ops.fk import positions_from_global
from ..ops.geometry import geodesic_angle, sixd_to_matrix
from .vae_data import (_placement_frames, _take, latent_statistics, place_batch,  # noqa: F401
                       placed_global_stats, precompute, window_cache)

__all__ = ["VAETrainConfig", "train_vae", "vae_losses", "evaluate_vae", "precompute", "window_cache", "place_batch",
           "latent_statistics", "placed_global_stats"]


@dataclass
class VAETrainConfig(StrictConfig):
    """Options of ``ninb train vae`` (checked on construction; the CLI's defaults are these)."""

    preset: str = option("small", choices=tuple(VAE_PRESETS))
    # the decoder's time-encoding bands (top frequency 2^(n-1) rad per unit of t); None: the
    # preset's, or with ``init`` init's. More bands than init's start at zero weight (the same
    # decoded motion), so a decoder-only run can learn detail above init's top frequency
    bandwidth: Optional[int] = option(None, lo=1, hi=64)
    batch: int = option(32, lo=1, hi=1_000_000)
    lr: float = option(1e-3, lo=0.0, lo_open=True)
    weight_decay: float = option(1e-4, lo=0.0)
    minutes: float = option(60.0, lo=0.0)
    max_steps: Optional[int] = option(None, lo=0)
    crop: int = option(64, lo=3, hi=100_000)
    w_rot: float = option(1.0, lo=0.0)
    w_ori: float = option(1.0, lo=0.0)
    w_pos: float = option(10.0, lo=0.0)
    w_trans: float = option(1.0, lo=0.0)
    w_contact: float = option(0.1, lo=0.0)
    w_vel: float = option(10.0, lo=0.0)
    w_acc: float = option(10.0, lo=0.0)
    # weight of the detail term: per joint and span of frames, the L1 gap between the mean jerk of
    # the decoded and of the real positions (m/frame^3). The velocity and acceleration terms score
    # errors, whose least-L1 answer to detail the latent does not pin down is none at all; this
    # term asks for as much detail as the real motion has, in whatever phase
    w_detail: float = option(0.0, lo=0.0)
    # frames of jerk each detail span averages: the amount is matched per span, so the detail
    # lands where the motion has it (a span of the whole window lets it pile up at the edges)
    detail_span: int = option(9, lo=1, hi=100_000)
    w_root_vel: float = option(1.0, lo=0.0)
    w_root_acc: float = option(1.0, lo=0.0)
    kl_weight: float = option(1e-5, lo=0.0)
    kl_warmup: float = option(0.2, lo=0.0, hi=1.0)
    # VQ-VAE presets: weight of the commitment loss (MMM's 0.02; the codebook follows by EMA)
    w_commit: float = option(0.02, lo=0.0)
    # with ``init``: train the decoder only. The encoder, its input statistics and the latent
    # statistics stay those of ``init``, so the latents a DiT was trained on keep their meaning
    decoder_only: bool = False
    placement: str = option("first_key", choices=("first_key", "frame0"))
    p_bernoulli: float = option(0.6, lo=0.0, hi=1.0)
    p_late: float = option(0.35, lo=0.0, hi=1.0)
    max_lead: int = option(96, lo=1, hi=100_000)
    eval_every: int = option(200, lo=1)
    val_windows: int = option(512, lo=1)
    checkpoint_minutes: float = option(3.0, lo=0.0, lo_open=True)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    threads: int = option(2, lo=1, hi=4096)
    log_every: int = option(50, lo=1)
    # one drawing weight per source of the prepared data (its manifest's order); None: every
    # window alike. A small source (dataset-1's 111 clips beside dataset-2's 2,613) is otherwise
    # 6 % of the draws
    source_weights: Optional[List[float]] = option(None, lo=0.0, lo_open=True)


def _crops(valid: torch.Tensor, t: int, crop: int, gen: torch.Generator) -> torch.Tensor:
    """(B, N) contiguous frame indices: a crop of ``crop`` frames starting in the real frames
    where it fits (whole window for crop >= t)."""
    n = min(crop, t)
    room = (valid.long().clamp(n, t) - n + 1).float()
    start = (torch.rand(valid.shape[0], generator=gen) * room).long()
    return start[:, None] + torch.arange(n)[None, :]


def _masked_mean(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Mean of x (B, N, ...) over the frames where m (B, N) is 1 (and all trailing dims)."""
    w = m.reshape(*m.shape, *([1] * (x.dim() - 2))).expand_as(x)
    return (x * w).sum() / w.sum().clamp_min(1.0)


def vae_losses(model: MotionVAE, f: Dict[str, torch.Tensor], cfg: VAETrainConfig,
               frames: Optional[torch.Tensor], generator: torch.Generator, sample: bool = True,
               noise: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """All loss terms for a batch of placed windows (:func:`place_batch`); ``frames`` (B, N) are
    the decoded times, contiguous and increasing (differences are taken along N), or None for
    all frames. Frames at or past a window's ``valid`` count contribute nothing. With
    ``sample``, the latent is drawn with ``noise`` (B, D) standard normal (default: drawn from
    ``generator``)."""
    if architecture_of(model.config) == "vq":  # a point latent: the commitment loss instead of the KL
        z, commit, _ = model.net.quantize(model.net.encode_continuous(f["lx"], f["gx"]))
        mu, logvar = z, None
    else:
        mu, logvar = model.net.encode(f["lx"], f["gx"])
        commit = mu.new_zeros(())
        if sample:
            eps = torch.randn(mu.shape, generator=generator) if noise is None else noise
            z = mu + eps.to(mu.device) * (0.5 * logvar).exp()
        else:
            z = mu
    b, t = f["lx"].shape[:2]
    if frames is None:
        frames = torch.arange(t, device=mu.device).expand(b, -1)
    frames = frames.to(mu.device)
    out = model.net.decode(z, frames.float())
    m = (frames < f["valid"][:, None]).float()

    def gather(x: torch.Tensor) -> torch.Tensor:
        idx = frames.reshape(b, -1, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
        return torch.gather(x, 1, idx)

    g_glob = sixd_to_matrix(gather(f["rot6"]))
    g_root = sixd_to_matrix(gather(f["root_orient"]))
    g_pos, g_trans, g_con = gather(f["pos"]), gather(f["root_pos"]), gather(f["contacts"])
    p_glob = sixd_to_matrix(out["rot6"])
    p_root = sixd_to_matrix(out["root_orient"])
    p_pos = positions_from_global(out["rot6"], model.offsets, model.parents)
    p_trans = out["root_pos"]
    m1 = m[:, 1:] * m[:, :-1]
    m2 = m1[:, 1:] * m1[:, :-1]

    def d1(x: torch.Tensor) -> torch.Tensor:
        return x[:, 1:] - x[:, :-1]

    def d2(x: torch.Tensor) -> torch.Tensor:
        return x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]

    m3 = m2[:, 1:] * m2[:, :-1]
    span = min(cfg.detail_span, max(m3.shape[1], 1))

    def span_jerk(x: torch.Tensor) -> torch.Tensor:
        """(B, N, J, 3) -> (B, S, J): the mean jerk of each span of ``span`` jerk frames."""
        j = (x[:, 3:] - 3 * x[:, 2:-1] + 3 * x[:, 1:-2] - x[:, :-3]).abs().sum(-1) * m3.unsqueeze(-1)
        return j.unfold(1, span, 1).mean(-1)

    def detail() -> torch.Tensor:
        if m3.shape[1] < span:
            return p_pos.new_zeros(())
        whole = (m3.unfold(1, span, 1).amin(-1) > 0).float()  # spans inside the real frames
        return _masked_mean((span_jerk(p_pos) - span_jerk(g_pos)).abs(), whole)

    kl = mu.new_zeros(()) if logvar is None else 0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(-1).mean()
    return {
        "rot": _masked_mean(geodesic_angle(p_glob[:, :, 1:], g_glob[:, :, 1:]), m),
        "ori": _masked_mean(geodesic_angle(p_root, g_root), m),
        "pos": _masked_mean((p_pos - g_pos).abs(), m),
        "trans": _masked_mean((p_trans - g_trans).abs(), m),
        "contact": _masked_mean(F.binary_cross_entropy_with_logits(out["contacts"], g_con, reduction="none"), m),
        "vel": _masked_mean((d1(p_pos) - d1(g_pos)).abs(), m1),
        "acc": _masked_mean((d2(p_pos) - d2(g_pos)).abs(), m2),
        "detail": detail(),
        "root_vel": _masked_mean((d1(p_trans) - d1(g_trans)).abs(), m1),
        "root_acc": _masked_mean((d2(p_trans) - d2(g_trans)).abs(), m2),
        "kl": kl,
        "commit": commit,
        # metric-style errors for logs: mean L2 in metres over real frames
        "pos_l2": _masked_mean((p_pos - g_pos).norm(dim=-1), m).detach(),
        "trans_l2": _masked_mean((p_trans - g_trans).norm(dim=-1), m).detach(),
    }


def _total(l: Dict[str, torch.Tensor], cfg: VAETrainConfig, kl_w: float) -> torch.Tensor:
    return (cfg.w_rot * l["rot"] + cfg.w_ori * l["ori"] + cfg.w_pos * l["pos"] + cfg.w_trans * l["trans"]
            + cfg.w_contact * l["contact"] + cfg.w_vel * l["vel"] + cfg.w_acc * l["acc"]
            + cfg.w_detail * l["detail"] + cfg.w_root_vel * l["root_vel"] + cfg.w_root_acc * l["root_acc"] + kl_w * l["kl"]
            + cfg.w_commit * l["commit"])


@torch.no_grad()
def evaluate_vae(model: MotionVAE, cache: Dict[str, torch.Tensor], cfg: VAETrainConfig, limit: Optional[int] = None) -> Dict[str, float]:
    """Deterministic validation on precomputed windows: a fixed draw of placements, encoder
    means, all frames decoded, padded frames masked."""
    model.eval()
    total = cache["lx"].shape[0]
    n = total if limit is None else min(limit, total)
    g = torch.Generator().manual_seed(0)
    idx = torch.randperm(total, generator=g)[:n]
    sums: Dict[str, float] = {}
    for i in range(0, n, 128):
        sel = idx[i : i + 128]
        f = _take(cache, sel)
        f = place_batch(model, f, _placement_frames(f, cfg, g))
        l = vae_losses(model, f, cfg, None, g, sample=False)
        l["total"] = _total(l, cfg, 0.0)
        for k, v in l.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(sel)
    model.train()
    return {k: v / n for k, v in sums.items()}


def train_vae(data_dir, out_dir, cfg: VAETrainConfig, resume: bool = False, progress: bool = True,
              device: DeviceArg = "auto", init=None) -> Dict[str, float]:
    """Train the VAE; returns the best validation metrics (on every rank of a distributed run).

    ``init``: a VAE checkpoint (a run's ``best`` or a model folder's ``vae``) whose weights and
    statistics start the run, with a fresh optimiser and schedule; its architecture must be the
    preset's. With ``cfg.decoder_only`` only the decoder is trained and the encoder, the input
    and latent statistics stay ``init``'s: the latents keep their meaning, so a DiT trained on
    ``init``'s latents samples for the new decoder unchanged.
    ``device``: see :func:`ninb.device.resolve_device`; under torchrun, each process joins the
    process group (:func:`ninb.distributed.session`) and takes ``cfg.batch`` windows of each step."""
    if cfg.decoder_only and init is None:
        raise NinbError("--decoder-only needs --init: it trains the decoder of a kept VAE")
    if VAE_PRESETS[cfg.preset].get("architecture", "inr") != "inr" and (cfg.bandwidth is not None or cfg.decoder_only):
        raise NinbError(f"--preset {cfg.preset}: --bandwidth and --decoder-only apply to the INR presets only")
    with session(device) as ranks:
        return _train_vae(data_dir, out_dir, cfg, resume, progress, ranks, init)


def _initial_vae(init, cfg: VAETrainConfig, train: WindowDataset) -> MotionVAE:
    """The ``init`` checkpoint, checked against the preset and the dataset (CheckpointError naming ``--init``)."""
    try:
        model = MotionVAE.from_pretrained(init)
    except NinbError as e:
        raise CheckpointError(f"--init: {e}") from None
    if architecture_of(model.config) != "inr":
        diff = config_difference(model.config.to_dict(), _preset_vae(cfg, train).config.to_dict())
        if diff:
            raise CheckpointError(f"--init: {init} is a different VAE: {diff}")
        return model
    bands = model.config.bandwidth if cfg.bandwidth is None else cfg.bandwidth
    if bands < model.config.bandwidth:
        raise CheckpointError(f"--bandwidth: {bands} is fewer bands than --init's {model.config.bandwidth}; "
                              "a decoder can be given more bands, not fewer")
    want = _preset_vae(cfg, train, bands).config.to_dict()
    diff = config_difference({**model.config.to_dict(), "bandwidth": bands}, want)
    if diff:
        raise CheckpointError(f"--init: {init} is a different VAE: {diff}")
    if not train.skeleton.same_as(model.skeleton):
        raise CheckpointError(f"--init: {init} has another skeleton than the dataset's")
    return model


def _preset_vae(cfg: VAETrainConfig, train: WindowDataset, bandwidth: Optional[int] = None) -> MotionVAE:
    """A fresh VAE of the preset, the dataset's skeleton and statistics, and ``bandwidth`` bands
    (default: ``cfg.bandwidth``, else the preset's)."""
    bands = cfg.bandwidth if bandwidth is None else bandwidth
    extra = {} if bands is None else {"bandwidth": bands}
    return MotionVAE.from_preset(cfg.preset, train.skeleton, train.stats, placement=cfg.placement, **extra)


def encoder_parameters(model: MotionVAE) -> list:
    """The parameters :meth:`MotionVAENet.encode` reads (frozen by ``decoder_only``)."""
    return list(model.net.local_encoder.parameters()) + list(model.net.global_encoder.parameters())


def _train_vae(data_dir, out_dir, cfg: VAETrainConfig, resume: bool, progress: bool, ranks: Ranks,
               init=None) -> Dict[str, float]:
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not resume:
        raise CheckpointError(f"--out: {out} is not empty; pass --resume to continue that run or choose another folder")
    train = WindowDataset(data_dir, "train")
    val = WindowDataset(data_dir, "val")
    weights = None if cfg.source_weights is None else train.window_weights(cfg.source_weights)
    for ds in (train, val):
        if len(ds) == 0:  # checked before anything is written to --out
            raise NinbError(f"--data: the {ds.split} split of {data_dir} has no windows; prepare it with a "
                            "non-zero fraction for that split (or more clips)")
    resuming = resume and (out / "last" / "config.json").is_file()
    start = _initial_vae(init, cfg, train) if init is not None and not resuming else None  # before writing --out
    ranks.barrier()  # every rank has checked --out before rank 0 writes into it
    log = make_logger(out, "vae", write=ranks.main)
    torch.manual_seed(cfg.seed)
    file_scale = float(train.manifest.get("file_scale", 1.0))
    last: Optional[MotionVAE] = MotionVAE.from_pretrained(out / "last") if resuming else None
    # the bands of the run being resumed, else the asked ones, else init's, else the preset's
    bands = (getattr(last.config, "bandwidth", None) if last is not None else cfg.bandwidth if cfg.bandwidth is not None
             else getattr(start.config, "bandwidth", None) if start is not None else None)
    model = _preset_vae(cfg, train, bands)
    if start is not None:  # weights and every statistic buffer
        state = start.state_dict()
        if getattr(start.config, "bandwidth", None) != getattr(model.config, "bandwidth", None):
            state = model.net.widened_state(state, start.config.bandwidth)
        model.load_state_dict(state)
        log.info(f"started from {init}" + (" (decoder only)" if cfg.decoder_only else ""))
    model.file_scale = file_scale
    model.to(ranks.device)
    if cfg.decoder_only:
        for p in encoder_parameters(model):
            p.requires_grad_(False)
    opt = torch.optim.AdamW([p for p in model.net.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    step, offset, best = 0, 0.0, float("inf")
    gen = torch.Generator().manual_seed(cfg.seed)
    if last is not None:
        model.net.load_state_dict(last.net.state_dict())
        # every statistic its weights were trained with (a decoder-only run keeps its latent ones)
        for k in ("local_mean", "local_std", "global_mean", "global_std", "latent_mean", "latent_std"):
            getattr(model, k).copy_(getattr(last, k))
        meta = load_optimizer(opt, out / "last" / "optimizer.safetensors")
        step, offset, best = meta["step"], meta["elapsed"], meta["best"]
        gen.manual_seed(cfg.seed + step)
        log.info(f"resumed at step {step}, {offset:.0f}s elapsed, best {best:.4f}")
    if ranks.main:
        (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1))
    params = model.net.parameter_count()
    log.info(f"params {params}; train windows {len(train)}, val windows {len(val)}; "
             f"{ranks.world} process(es) x batch {cfg.batch} on {ranks.device}")
    t_pre = time.time()
    train_cache, val_cache = precompute(model, train), precompute(model, val)
    if start is None and not (resume and step > 0):  # kept weights keep the statistics they were trained with
        for k, v in placed_global_stats(model, train_cache, cfg, cfg.seed).items():
            getattr(model, k).copy_(v)
    log.info(f"precomputed features in {time.time() - t_pre:.0f}s")
    budget = cfg.minutes * 60.0
    timer = Timer(offset)
    last_ckpt = time.time()
    model.train()
    loss_of = ranks.wrap(LossModule(model, vae_losses))
    bar = tqdm(total=int(budget), disable=not (progress and ranks.main), unit="s", desc="train vae", initial=int(offset))
    best_metrics: Dict[str, float] = {}
    rows, n_rows = ranks.rows(cfg.batch), cfg.batch * ranks.world

    def save_last() -> None:
        model.save(out / "last", meta={"step": step})
        save_optimizer(opt, out / "last" / "optimizer.safetensors", {"step": step, "elapsed": timer.elapsed, "best": best})

    while True:
        frac = ranks.agree(progress_fraction(step, cfg.max_steps, timer.elapsed, budget))
        if frac >= 1.0 or (cfg.max_steps is not None and step >= cfg.max_steps):
            break
        lr = lr_at(min(frac, 1.0), cfg.lr)
        for gp in opt.param_groups:
            gp["lr"] = lr
        # the global batch's windows and random draws, in the order one process draws them
        idx = draw_windows(n_rows, len(train), gen, weights)
        batch = _take(train_cache, idx)
        first = _placement_frames(batch, cfg, gen)
        frames = _crops(batch["valid"], batch["lx"].shape[1], cfg.crop, gen)
        eps = torch.randn((n_rows, model.latent_dim), generator=gen)
        mine = place_batch(model, _take(batch, rows), first[rows])
        l = loss_of(mine, cfg, frames[rows], gen, True, eps[rows])
        kl_w = cfg.kl_weight * min(1.0, frac / max(cfg.kl_warmup, 1e-9))
        loss = _total(l, cfg, kl_w)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
        opt.step()
        step += 1
        if step % cfg.log_every == 0 or (progress and step % 20 == 0):
            names = list(l)
            vals = ranks.mean(torch.stack([loss.detach()] + [l[k].detach() for k in names]).double()).tolist()
            if step % cfg.log_every == 0:
                log.info(f"step {step} loss {vals[0]:.7g} lr {lr:.4g} " + " ".join(f"{k} {v:.5g}" for k, v in zip(names, vals[1:])))
            if progress and ranks.main and step % 20 == 0:
                bar.n = int(timer.elapsed)
                bar.set_postfix(loss=f"{vals[0]:.4f}", pos_cm=f"{100 * vals[1 + names.index('pos_l2')]:.2f}")
                bar.refresh()
        if ranks.main and step % cfg.eval_every == 0:
            m = evaluate_vae(model, val_cache, cfg, cfg.val_windows)
            log.info(f"val step {step}: " + " ".join(f"{k} {v:.5f}" for k, v in m.items()))
            if m["total"] < best:
                best, best_metrics = m["total"], m
                model.save(out / "best", meta={"step": step, "val": m})
        if ranks.main and time.time() - last_ckpt > cfg.checkpoint_minutes * 60:
            save_last()
            last_ckpt = time.time()
    bar.close()
    if ranks.main:
        m = evaluate_vae(model, val_cache, cfg, cfg.val_windows)
        if m["total"] < best or not (out / "best" / "config.json").is_file():
            best, best_metrics = m["total"], m
            model.save(out / "best", meta={"step": step, "val": m})
        save_last()
    ranks.barrier()  # OUT/best is written
    best_metrics = ranks.share(best_metrics)
    log.info(f"replicas: {ranks.world} process(es), weights differ by at most {ranks.spread(model.net.parameters()):.3g}")
    # latent statistics for the diffusion model, from the kept (best) weights
    final = MotionVAE.from_pretrained(out / "best").to(ranks.device)
    final.file_scale = file_scale
    if not cfg.decoder_only:  # a frozen encoder keeps its latent statistics (and the DiT's z-scores)
        latent_statistics(final, train_cache, cfg, cfg.seed, ranks)
    if ranks.main:
        final.save(out / "best", meta={"step": step, "val": best_metrics, "params": params,
                                       "train_seconds": timer.elapsed, "train_config": asdict(cfg),
                                       "processes": ranks.world})
    log.info(f"done: step {step}, {timer.elapsed:.0f}s, best val {best_metrics}")
    ranks.barrier()
    return best_metrics
