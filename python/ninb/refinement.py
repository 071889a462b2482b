"""Keyframe refinement of any motions, as a post-process (:meth:`ninb.InBetweener.refine_batch`)."""

from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch

from . import threads as _threads
from ._model_checks import check_skeleton
from .errors import KeyframeError, NinbValueError
from .guidance.conditioning import KeyframeBatch
from .guidance.keys import canonical_keys
from .guidance.refine import refine_latent
from .keyframes import Keyframes
from .motion import Motion, inverse_transform, same_fps

__all__ = ["refine_motions"]


def refine_motions(pipe, keysets: Sequence[Keyframes], samples: Sequence[Sequence[Motion]], steps: int,
                   opts) -> List[List[Motion]]:
    """``samples[i]`` refined towards ``keysets[i]`` by ``pipe``'s VAE with ``steps`` keyframe-fitting
    steps and ``opts``' guidance settings and threads (see :meth:`ninb.InBetweener.refine_batch`)."""
    if isinstance(keysets, Keyframes) or not isinstance(keysets, Sequence) or not keysets:
        raise KeyframeError("keysets: expected a non-empty list of ninb.Keyframes")
    if isinstance(samples, (str, bytes)) or not isinstance(samples, Sequence) or len(samples) != len(keysets):
        raise NinbValueError(f"samples: expected one list of Motions per keyframe set ({len(keysets)})")
    grids, rows = [], []
    for i, (keys, ms) in enumerate(zip(keysets, samples)):
        name = "keyframes" if len(keysets) == 1 else f"keysets[{i}]"
        if isinstance(ms, Motion) or not isinstance(ms, Sequence):
            raise NinbValueError(f"samples[{i}]: expected a list of ninb.Motion, got {type(ms).__name__}")
        for k, m in enumerate(ms):
            where = f"samples[{i}][{k}]"
            if not isinstance(m, Motion):
                raise NinbValueError(f"{where}: expected ninb.Motion, got {type(m).__name__}")
            check_skeleton(m.skeleton, pipe.skeleton, where)
            if not same_fps(m.fps, pipe.fps) or not same_fps(keys.fps, pipe.fps):
                raise NinbValueError(f"{where}: refinement works at the model's {pipe.fps:g} fps "
                                     f"(motion {m.fps:g}, keys {keys.fps:g}); resample first")
            if not 1 <= m.n_frames <= pipe.window:
                raise NinbValueError(f"{where}: {m.n_frames} frames; refinement takes 1 to {pipe.window}")
            rows.append((i, m))
        grids.append(pipe._check_keyframes(keys, max([m.n_frames for m in ms], default=1), False, name))
    rot, root, mask, placing = canonical_keys(keysets, grids, pipe.skeleton.n_joints, pipe.window)
    forward, inverse = placing, [inverse_transform(*p) for p in placing]
    w, dev = pipe.window, pipe.device
    out_q, out_r = [], []
    with _threads.sampling_threads(len(rows), opts.threads, pipe.threads):
        for s in range(0, len(rows), 64):
            part = rows[s:s + 64]
            sets = torch.tensor([i for i, _ in part])
            mq = np.zeros((len(part), w, pipe.skeleton.n_joints, 4), np.float32)
            mr = np.zeros((len(part), w, 3), np.float32)
            for k, (i, m) in enumerate(part):
                c = m.transformed(*forward[i])
                t = c.n_frames
                mq[k, :t], mr[k, :t] = c.local_rot, c.root_pos
                mq[k, t:], mr[k, t:] = c.local_rot[-1], c.root_pos[-1]  # a held tail, as short requests
            kb = KeyframeBatch.build(pipe.vae, rot[sets].to(dev), root[sets].to(dev),
                                     mask[sets].to(dev, torch.float32 if mask.dim() == 3 else torch.bool))
            with torch.no_grad():
                z = pipe.vae.normalize_latent(pipe.vae.encode_arrays(torch.from_numpy(mq).to(dev),
                                                                     torch.from_numpy(mr).to(dev)))
            z = refine_latent(pipe.vae, z, kb, opts.gcfg, steps)
            with torch.no_grad():
                q, r = pipe.vae.decode_arrays(pipe.vae.denormalize_latent(z),
                                              torch.arange(w, dtype=torch.float32, device=dev))
            out_q.append(q.cpu())
            out_r.append(r.cpu())
    q, r = torch.cat(out_q).double().numpy(), torch.cat(out_r).double().numpy()
    out: List[List[Motion]] = [[] for _ in keysets]
    for k, (i, m) in enumerate(rows):
        keys = keysets[i]
        res = Motion(keys.skeleton, q[k], r[k], pipe.fps, keys.scale, m.name).transformed(*inverse[i])
        res.fps = float(keys.fps)
        out[i].append(res.slice(0, m.n_frames))
    return out
