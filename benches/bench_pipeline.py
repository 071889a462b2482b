"""Speed of the VAE decoder and of in-betweening, with a time profile.

    PYTHONPATH=python .venv/bin/python benches/bench_pipeline.py [--model bandai-small] [--threads N]

Measures, in one run on this machine:
- decoding 256 windows x 128 frames with the shipped INR decoder vs the same
  weights evaluated the naive way (concatenating [h, PE(t), z] per time point, as
  NeMF's decoder does);
- one 128-frame in-between (1 sample, ``img``, 100 steps), 32 samples with ``img``,
  32 samples with ``none``; the IMG-over-none overhead at equal steps;
- how sampling time splits between the denoiser, the decoder, the encoder and the
  rest of the guidance step.
"""

from __future__ import annotations

import argparse
import json
import sys
import os
import statistics
import time
from contextlib import contextmanager

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_report import emit  # noqa: E402


def _median_time(fn, repeat: int = 3) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def naive_decode(net, z: torch.Tensor, frames: torch.Tensor):
    """The same decoder evaluated as written in NeMF: concatenate inputs per point.

    Uses each layer's own activation (``relu`` in v1, ``silu`` in v2), so the result must match
    the shipped decoder to float rounding; the benchmark reports the largest difference.
    """
    from ninb.models.vae import time_encoding

    cfg = net.cfg
    b, n = z.shape[0], frames.shape[0]
    pe = time_encoding(frames, cfg.window, cfg.bandwidth).unsqueeze(0).expand(b, -1, -1)
    zl = z[:, None, : cfg.z_local].expand(-1, n, -1)
    za = z[:, None, :].expand(-1, n, -1)
    h = None
    for layer in net.local_layers:
        parts = [pe, zl] if h is None else [h, pe, zl]
        w = torch.cat(([layer.w_h.weight] if h is not None else []) + [layer.w_t.weight, layer.w_z.weight], 1)
        bias = (layer.w_h.bias if h is not None else 0) + (layer.w_z.bias if layer.w_z.bias is not None else 0)
        h = layer.act(layer.norm(torch.cat(parts, -1) @ w.T + bias))
    local = net.local_head(h)
    g = h
    for layer in net.global_layers:
        w = torch.cat([layer.w_h.weight, layer.w_t.weight, layer.w_z.weight], 1)
        g = layer.act(layer.norm(torch.cat([g, pe, za], -1) @ w.T + layer.w_h.bias))
    return local, net.global_head(g)


class Profile:
    """Wall time spent inside the denoiser, the decoder and the encoder."""

    def __init__(self, pipe) -> None:
        self.t = {"denoiser": 0.0, "decoder": 0.0, "encoder": 0.0}
        self.pipe = pipe

    @contextmanager
    def active(self):
        from ninb.models.dit import DiT

        vae = self.pipe.vae
        # class level: sampling runs a cached bfloat16 copy of the DiT, not the instance itself
        orig_dit = (DiT.forward, DiT.forward_prepared)
        orig_vae = (vae.net.decode, vae.net.encode)

        def wrap(fn, key):
            def inner(*a, **k):
                t = time.perf_counter()
                try:
                    return fn(*a, **k)
                finally:
                    self.t[key] += time.perf_counter() - t
            return inner

        DiT.forward = wrap(orig_dit[0], "denoiser")
        DiT.forward_prepared = wrap(orig_dit[1], "denoiser")
        vae.net.decode = wrap(orig_vae[0], "decoder")
        vae.net.encode = wrap(orig_vae[1], "encoder")
        try:
            yield self
        finally:
            DiT.forward, DiT.forward_prepared = orig_dit
            del vae.net.decode, vae.net.encode


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--threads", type=int, default=None,
                    help="intra-op threads for every call (default: ninb's policy, see docs/reproducibility.md)")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--json", default=None, help="also write the numbers here")
    a = ap.parse_args()
    if a.threads is not None:
        torch.set_num_threads(a.threads)  # the decoder timings below run outside the pipeline
    from ninb.demo import demo_keyframes
    from ninb.pipeline import InBetweener

    pipe = InBetweener.from_pretrained(a.model)
    vae = pipe.vae
    res = {"threads": a.threads, "model": a.model}
    with torch.inference_mode():
        z = torch.randn(256, vae.latent_dim)
        frames = torch.arange(128, dtype=torch.float32)
        res["decode_256_s"] = _median_time(lambda: vae.net.decode(z, frames))
        res["decode_256_naive_s"] = _median_time(lambda: naive_decode(vae.net, z, frames))
        ref = vae.net.decode(z[:4], frames)
        loc, glo = naive_decode(vae.net, z[:4], frames)
        res["naive_max_abs_diff"] = max(
            float((ref["rot6"][:, :, 1:].reshape(4, 128, -1) - loc).abs().max()),
            float((torch.cat([ref["root_orient"], ref["root_pos"], ref["contacts"]], -1) - glo).abs().max()))
    if res["naive_max_abs_diff"] > 1e-3:  # the naive timing is only a baseline if it computes the same function
        raise SystemExit(f"naive decoder differs from the shipped one by {res['naive_max_abs_diff']:.3g}; "
                         "naive_decode no longer mirrors MotionVAENet.decode")
    keys = demo_keyframes(pipe)
    length = int(keys.frames.max()) + 1

    def run(method, n):
        return lambda: pipe.inbetween(keys, length=length, n_samples=n, method=method, steps=a.steps, seed=0,
                                      threads=a.threads)

    res["img_1_s"] = _median_time(run("img", 1))
    res["img_32_s"] = _median_time(run("img", 32), repeat=1)
    res["none_32_s"] = _median_time(run("none", 32), repeat=1)
    res["none_1_s"] = _median_time(run("none", 1))
    res["img_over_none_32"] = res["img_32_s"] / res["none_32_s"]
    res["img_over_none_1"] = res["img_1_s"] / res["none_1_s"]
    for method, n in (("img", 32), ("none", 32)):
        prof = Profile(pipe)
        t = time.perf_counter()
        with prof.active():
            run(method, n)()
        total = time.perf_counter() - t
        res[f"profile_{method}_32"] = {**{k: round(v, 3) for k, v in prof.t.items()}, "total": round(total, 3),
                                      "other": round(total - sum(prof.t.values()), 3)}
    emit(res, a.json)


if __name__ == "__main__":
    main()
