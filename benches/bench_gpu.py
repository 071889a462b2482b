"""The GPU path in one prepared script: IMG sampling, the DiT step and a training step's throughput.

    PYTHONPATH=python .venv/bin/python benches/bench_gpu.py [--device cuda] [--model bandai-small] \\
        [--steps 100] [--samples 1 32] [--repeat 3] [--train-steps 20] [--train-batch 64] [--json out.json]

On one device (default: ``cuda`` if torch sees a GPU, else ``cpu``), with the paper's Table 8
setting (K = 5 keyframes on a 128-frame window, 100 sampling steps):

- in-betweening wall time, end to end (``InBetweener.inbetween``), without IMG (``none``, CFG only)
  and with ``img``, for each ``--samples`` count (default 1 and 32); ``batch_invariant=False``, so
  the samples of a call share one sampler run (the fast path; the default blocks of 2 rows are for
  bit-reproducibility on CPUs);
- the DiT step: one classifier-free-guided denoiser call on 32 rows (a batch of 64), median;
- a training step of the denoiser (``ninb train ldm``'s loss, backward, clipping, AdamW and EMA)
  at ``--train-batch`` windows on the model's own architecture, in ms per step and windows/s;
  its windows are the model's decodings of random latents (no dataset needed).

The keyframes are 5 poses (frames 0, 32, 64, 96, 127) of one in-between of the model's demo
keyframes, so the script needs nothing but the model. Prints one JSON summary (GPU timings are
taken after ``torch.cuda.synchronize``). For a quick check on a CPU:
``--device cpu --samples 1 4 --steps 10 --repeat 1 --train-steps 3``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import os
import platform
import statistics
import time
from typing import Callable, Dict, List

import ninb  # noqa: F401  (first: it sets the OpenMP wait policy before torch loads, see ninb.threads)
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402

PAPER_TABLE8_S = {"gpu": "RTX 4090", "batch": 32, "keyframes": 5, "none_32_s": 6.96, "img100_32_s": 18.63,
                  "img300_32_s": 36.73, "img1000_32_s": 97.61}
KEY_FRAMES = (0, 32, 64, 96, 127)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], object], device: torch.device, repeat: int, warmup: int = 1) -> List[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeat):
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        out.append(time.perf_counter() - t)
    return out


def _summary(ts: List[float]) -> Dict[str, float]:
    return {"median": round(statistics.median(ts), 4), "min": round(min(ts), 4), "max": round(max(ts), 4),
            "runs": len(ts)}


class _Windows:
    """Decoded windows in the form ``precompute_latents`` reads (``len``, ``batch``, ``valid``)."""

    def __init__(self, rot: torch.Tensor, root: torch.Tensor) -> None:
        self.rot, self.root = rot, root
        self.valid = torch.full((rot.shape[0],), rot.shape[1], dtype=torch.long)

    def __len__(self) -> int:
        return self.rot.shape[0]

    def batch(self, sel: torch.Tensor):
        return self.rot[sel], self.root[sel]


def _keys(pipe, steps: int):
    """K = 5 keyframes: poses of one in-between of the model's demo keyframes."""
    from ninb.demo import demo_keyframes
    from ninb.keyframes import Keyframes

    (m,) = pipe.inbetween(demo_keyframes(pipe), length=pipe.window, n_samples=1, method="img", steps=steps, seed=1,
                          batch_invariant=False)
    return Keyframes.from_motion(m, list(KEY_FRAMES))


def bench_sampling(pipe, keys, counts, steps: int, repeat: int, threads, device) -> Dict[str, dict]:
    res = {}
    for method in ("none", "img"):
        for n in counts:
            def run(n=n, method=method):
                return pipe.inbetween(keys, length=pipe.window, n_samples=n, method=method, steps=steps, seed=0,
                                      threads=threads, batch_invariant=False)
            res[f"{method}_{n}_s"] = _summary(_timed(run, device, repeat))
    return res


def bench_dit_step(pipe, keys, rows: int, device, calls: int = 20) -> Dict[str, float]:
    from ninb.guidance.conditioning import KeyframeBatch
    from ninb.guidance.steps import make_denoiser

    c = keys.as_motion().canonicalize(ground=False)  # the keyframe poses on the canonical window
    rot = torch.zeros(rows, pipe.window, pipe.skeleton.n_joints, 4)
    rot[..., 3] = 1.0
    root = torch.zeros(rows, pipe.window, 3)
    mask = torch.zeros(rows, pipe.window, dtype=torch.bool)
    for i, f in enumerate(keys.frames):
        rot[:, int(f)] = torch.as_tensor(c.local_rot[i], dtype=torch.float32)
        root[:, int(f)] = torch.as_tensor(c.root_pos[i], dtype=torch.float32)
        mask[:, int(f)] = True
    kb = KeyframeBatch.build(pipe.vae, rot.to(device), root.to(device), mask.to(device))
    denoise = make_denoiser(pipe.dit, kb.feats, kb.mask, 1.2, pipe.guidance)
    z = torch.randn(rows, pipe.vae.latent_dim, device=device)
    t = torch.full((rows,), 500, device=device)
    with torch.no_grad():
        ts = _timed(lambda: [denoise(z, t) for _ in range(calls)], device, 3)
    return {"rows": rows, "cfg_batch": 2 * rows, "ms_per_call": round(1000 * statistics.median(ts) / calls, 3),
            "precision": pipe.guidance.denoiser_precision}


def bench_training(pipe, device, batch: int, steps: int, windows: int = 256) -> Dict[str, float]:
    """Steps of the denoiser's training loop (ldm_losses, backward, clip, AdamW, EMA)."""
    from ninb.diffusion import NoiseSchedule
    from ninb.guidance import key_feature_dim
    from ninb.models.dit import DiT
    from ninb.train.ldm import LDMTrainConfig, ldm_losses, optimizer_step, precompute_latents

    vae = copy.deepcopy(pipe.vae)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        z = vae.denormalize_latent(torch.randn(windows, vae.latent_dim, generator=g).to(device))
        q, r = vae.decode_arrays(z)
    cache = precompute_latents(vae, _Windows(q.cpu(), r.cpu()))
    dit = DiT(copy.deepcopy(pipe.dit.config)).to(device)
    assert dit.config.key_feat_dim in (key_feature_dim(vae.skeleton.n_joints), 2 * key_feature_dim(vae.skeleton.n_joints))
    ema = copy.deepcopy(dit).eval().requires_grad_(False)
    opt = torch.optim.AdamW(dit.parameters(), lr=3e-4)
    cfg = LDMTrainConfig(batch=batch)
    schedule = NoiseSchedule()
    dit.train()

    def step():
        idx = torch.randint(0, windows, (batch,), generator=g)
        l = ldm_losses(dit, vae, schedule, {k: v[idx] for k, v in cache.items()}, cfg, g)
        optimizer_step(dit, ema, opt, l["total"], cfg.ema)

    ts = _timed(lambda: [step() for _ in range(steps)], device, 1, warmup=0 if steps < 2 else 1)
    per = ts[0] / steps
    return {"batch": batch, "steps": steps, "ms_per_step": round(1000 * per, 2),
            "windows_per_s": round(batch / per, 1), "dit_params": sum(p.numel() for p in dit.parameters())}


def main() -> None:
    from ninb.device import resolve_device
    from ninb.pipeline import InBetweener

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default: cuda if available)")
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--train-steps", type=int, default=20)
    ap.add_argument("--train-batch", type=int, default=64)
    ap.add_argument("--threads", type=int, default=None, help="CPU intra-op threads (default: ninb's policy)")
    ap.add_argument("--json", default=None, help="also write the summary here")
    a = ap.parse_args()
    device = resolve_device(a.device, "--device")
    if a.threads is not None:
        torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    pipe = InBetweener.from_pretrained(a.model, device=device)
    res = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu",
        "torch": torch.__version__, "model": a.model, "steps": a.steps, "keyframes": len(KEY_FRAMES),
        "threads": a.threads if a.threads is not None else torch.get_num_threads(),
        "load_s": round(time.perf_counter() - t0, 3),
    }
    keys = _keys(pipe, a.steps)
    res["sampling"] = bench_sampling(pipe, keys, a.samples, a.steps, a.repeat, a.threads, device)
    res["dit_step"] = bench_dit_step(pipe, keys, max(a.samples), device)
    res["train_step"] = bench_training(pipe, device, a.train_batch, a.train_steps)
    img32 = res["sampling"].get("img_32_s")
    if img32 is not None and a.steps == 100:
        res["target_img_32_le_2s"] = {"measured_s": img32["median"], "met": img32["median"] <= 2.0,
                                      "applies": device.type == "cuda"}
    res["paper_table8"] = PAPER_TABLE8_S
    emit(res, a.json)


if __name__ == "__main__":
    main()
