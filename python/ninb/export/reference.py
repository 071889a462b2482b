"""The torch samples an export must reproduce: the export's sampler (method ``none``, DDIM with
CFG, float32) run by the Python pipeline from given initial noise.

A runtime of the export, started from the same noise, should return the same motion up to
float32 rounding; :func:`reference_inbetween` is what the parity tests and the fixture script
compare it with.
"""

from __future__ import annotations

import dataclasses
from typing import Any, List, Optional

import numpy as np
import torch

from ..diffusion import DDIMSampler
from ..errors import KeyframeError, NinbValueError
from ..guidance.conditioning import KeyframeBatch, reads_channel_masks
from ..guidance.exact import exact_hits
from ..guidance.steps import make_denoiser
from ..keyframes import Keyframes
from ..motion import Motion
from ..rig.adapter import RigOption, adapt_keysets
from ..sampling import denoiser_for
from .onnx_export import METHOD, default_steps, sampler_guidance

__all__ = ["reference_inbetween"]


def reference_inbetween(pipe: Any, keyframes: Keyframes, noise: np.ndarray, length: Optional[int] = None,
                        steps: Optional[int] = None, cfg: Optional[float] = None, rig: RigOption = None,
                        exact: bool = False) -> List[Motion]:
    """One Motion per row of ``noise`` (N, D): the in-between of ``keyframes`` (full-body keys
    at the model's fps, inside one window) sampled from that initial latent.

    ``steps`` / ``cfg`` default to the export's (:func:`~ninb.export.onnx_export.default_steps`,
    the model's scale for method ``none``); the DiT runs in float32. Keys on another rig take
    its joint map ``rig`` (as :meth:`InBetweener.inbetween`'s): retargeted onto the model's
    skeleton, sampled, and the motions carried back onto the keys' rig (metres). ``exact``: the
    ``exact`` post-process on the keys' own rig.
    """
    if not isinstance(keyframes, Keyframes) or keyframes.is_partial:
        raise KeyframeError("keyframes: the export's sampler takes full-body keys (ninb.Keyframes without masks)")
    (keyframes,), (ctx,) = adapt_keysets([keyframes], pipe.skeleton, rig, pipe._reference_pose())
    out = _sample(pipe, keyframes, noise, length, steps, cfg)
    keys = keyframes
    if ctx is not None:
        out, keys = ctx.back(out), ctx.keys
    return exact_hits(out, keys) if exact else out


def _sample(pipe: Any, keyframes: Keyframes, noise: np.ndarray, length: Optional[int], steps: Optional[int],
            cfg: Optional[float]) -> List[Motion]:
    noise = np.asarray(noise, dtype=np.float32)
    if noise.ndim != 2 or noise.shape[1] != pipe.vae.latent_dim:
        raise NinbValueError(f"noise: expected shape (N, {pipe.vae.latent_dim}), got {noise.shape}")
    length = pipe.window if length is None else int(length)
    steps = default_steps(pipe) if steps is None else int(steps)
    cfg = pipe.default_cfg(METHOD) if cfg is None else float(cfg)
    grid = pipe._check_keyframes(keyframes, length, False, "keyframes")
    if length > pipe.window:
        raise KeyframeError(f"length: at most {pipe.window} frames (one window), got {length}")
    rot, root, mask, transforms = pipe._canonical_batch([keyframes], [grid])
    n = noise.shape[0]
    rep = lambda x: x.repeat_interleave(n, 0)  # noqa: E731
    tokens = "zero" if reads_channel_masks(pipe.dit, pipe.skeleton.n_joints) else None
    kb = KeyframeBatch.build(pipe.vae, rep(rot), rep(root), rep(mask), partial_tokens=tokens)
    gcfg = dataclasses.replace(sampler_guidance(pipe, steps), denoiser_precision="fp32")
    sampler = DDIMSampler(pipe.schedule, steps, eta=gcfg.eta)
    with torch.no_grad():
        dit, cfg = denoiser_for(pipe.dit, getattr(pipe, "student", None), METHOD, steps, cfg)
        denoise = make_denoiser(dit, kb.feats, kb.mask, cfg, gcfg, keep=kb.feat_keep)
        z = sampler.sample(denoise, (n, pipe.vae.latent_dim), z_T=torch.from_numpy(noise))
        q, r = pipe.vae.decode_arrays(pipe.vae.denormalize_latent(z), torch.arange(pipe.window, dtype=torch.float32))
    out = []
    for i in range(n):
        m = Motion(keyframes.skeleton, q[i].double().numpy(), r[i].double().numpy(), keyframes.fps, keyframes.scale, "m")
        out.append(m.transformed(*transforms[0]).slice(0, length))
    return out
