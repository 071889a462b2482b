"""``InBetweener``: VAE + DiT + sampler + guidance, from a shipped model or a folder.

A model folder holds ``vae/`` (a MotionVAE checkpoint), ``dit/`` (the denoiser),
and ``model.json`` (defaults for guidance and the demo keyframes). Keyframes are
placed on the model's canonical window (the first keyframe at the origin facing
+Z), sampled there, and mapped back, so any placement in the world works.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .diffusion import NoiseSchedule
from .errors import CheckpointError, KeyframeError, NinbValueError
from .guidance.conditioning import KeyframeBatch
from .guidance.methods import METHODS, GuidanceConfig, run_method
from .keyframes import Keyframes
from .models.hub import resolve_model_dir
from .models.vae import MotionVAE
from .motion import Motion, inverse_transform

__all__ = ["InBetweener"]


def _model_length(length: int, scale: float) -> int:
    """Frames at the model's fps needed to cover ``length`` input frames (never fewer)."""
    return int(math.ceil((length - 1) * scale - 1e-9)) + 1


def _same_fps(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-3 * max(a, b)  # BVH frame times are printed with few digits


class InBetweener:
    """Keyframe in-betweening with one trained model.

    Example::

        pipe = ninb.InBetweener.from_pretrained("bandai-small")
        keys = ninb.Keyframes.from_motion(motion, frames=[0, 40, 80, 127])
        samples = pipe.inbetween(keys, length=128, n_samples=4, method="img", seed=0)
    """

    def __init__(self, vae: MotionVAE, dit, schedule, guidance: Optional[GuidanceConfig] = None,
                 card: Optional[dict] = None, directory: Optional[Path] = None) -> None:
        self.vae = vae.eval()
        self.dit = dit.eval() if dit is not None else None
        self.schedule = schedule
        self.guidance = guidance or GuidanceConfig()
        self.card = card or {}
        self.directory = directory
        for p in self.vae.parameters():
            p.requires_grad_(False)
        if self.dit is not None:
            for p in self.dit.parameters():
                p.requires_grad_(False)

    @property
    def skeleton(self):
        return self.vae.skeleton

    @property
    def fps(self) -> float:
        return self.vae.fps

    @property
    def window(self) -> int:
        return self.vae.window

    @classmethod
    def from_pretrained(cls, name_or_dir: Union[str, os.PathLike]) -> "InBetweener":
        """Load ``"bandai-small"`` (shipped) or a model folder (``vae/``, ``dit/``, ``model.json``)."""
        from .models.dit import load_dit

        d = resolve_model_dir(name_or_dir)
        vae = MotionVAE.from_pretrained(d / "vae" if (d / "vae").is_dir() else d)
        if not (d / "dit").is_dir():
            raise CheckpointError(f"{d}: no dit/ folder (a model folder holds vae/ and dit/)")
        dit, schedule_config, _ = load_dit(d / "dit")
        schedule = NoiseSchedule.from_dict(schedule_config)
        card = {}
        if (d / "model.json").is_file():
            try:
                card = json.loads((d / "model.json").read_text())
            except json.JSONDecodeError as e:
                raise CheckpointError(f"{d / 'model.json'}: not valid JSON ({e})") from None
        guidance = GuidanceConfig.from_dict(card.get("guidance", {}))
        return cls(vae, dit, schedule, guidance, card, d)

    # --- batch form on canonical windows -------------------------------------------
    def sample_windows(self, key_rot: torch.Tensor, key_root: torch.Tensor, key_mask: torch.Tensor,
                       method: str = "img", steps: int = 100, cfg: float = 1.2, seed: Optional[int] = None,
                       progress: bool = False, **method_kwargs) -> Tuple[torch.Tensor, torch.Tensor]:
        """Sample B in-betweens on canonical windows.

        Args:
            key_rot: (B, T, J, 4) keyframe local rotations (values at non-keyframes ignored).
            key_root: (B, T, 3) keyframe root positions.
            key_mask: (B, T) bool, True at keyframes (at least one per row).
            method: one of :data:`ninb.guidance.METHODS`.
            steps, cfg: sampler steps and classifier-free guidance scale.
            seed: seeds the sampler's generator (same seed, same result).
            method_kwargs: overrides of :class:`~ninb.guidance.GuidanceConfig` fields.
        Returns:
            (local rotations (B, T, J, 4), root positions (B, T, 3)).
        """
        if method not in METHODS:
            raise NinbValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
        if not (isinstance(steps, int) and 1 <= steps <= self.schedule.num_steps):
            raise NinbValueError(f"steps: expected an integer in [1, {self.schedule.num_steps}], got {steps!r}")
        if not np.isfinite(cfg):
            raise NinbValueError(f"cfg: expected a finite scale, got {cfg}")
        gcfg = GuidanceConfig.from_dict({**self.guidance.to_dict(), **method_kwargs})
        unknown = set(method_kwargs) - set(GuidanceConfig.__dataclass_fields__)
        if unknown:
            raise NinbValueError(f"unknown guidance options: {', '.join(sorted(unknown))}")
        if key_mask.dim() != 2:
            raise KeyframeError(f"key_mask: expected shape (B, T), got {tuple(key_mask.shape)}")
        t = int(key_mask.shape[1])
        if t > self.window:
            raise KeyframeError(f"length: at most {self.window} frames for this model, got {t}")
        # Guidance differentiates through the decoder, which inference_mode forbids: leave it
        # (a caller's inference_mode block is a common pattern in serving code) and work on
        # ordinary copies of tensors created inside it.
        with torch.inference_mode(False):
            key_rot, key_root, key_mask = (x.clone() if x.is_inference() else x for x in (key_rot, key_root, key_mask))
            return self._sample_windows(key_rot, key_root, key_mask, t, method, steps, cfg, seed, progress, gcfg)

    def _sample_windows(self, key_rot, key_root, key_mask, t, method, steps, cfg, seed, progress, gcfg):
        key_rot, key_root, key_mask = key_rot.float(), key_root.float(), key_mask.to(torch.bool)
        if t < self.window and key_rot.dim() == 4 and key_root.dim() == 3:
            # the model always works on its full window; the free tail holds no keyframes
            pad = self.window - t
            key_rot = torch.cat([key_rot, key_rot[:, -1:].expand(-1, pad, -1, -1)], 1)
            key_root = torch.cat([key_root, key_root[:, -1:].expand(-1, pad, -1)], 1)
            key_mask = torch.cat([key_mask, torch.zeros(key_mask.shape[0], pad, dtype=torch.bool)], 1)
        kb = KeyframeBatch.build(self.vae, key_rot, key_root, key_mask)
        gen = torch.Generator().manual_seed(int(seed) if seed is not None else int(torch.randint(0, 2**31 - 1, (1,))))
        q, r = run_method(method, self.vae, self.dit, self.schedule, kb, steps=steps, cfg_scale=cfg,
                          generator=gen, gcfg=gcfg, progress=progress)
        return q[:, :t], r[:, :t]

    # --- Motion in, Motion out -------------------------------------------------------
    def _check_keyframes(self, keyframes: Keyframes, length: int) -> Keyframes:
        if not isinstance(keyframes, Keyframes):
            raise KeyframeError(f"keyframes: expected ninb.Keyframes, got {type(keyframes).__name__}")
        if keyframes.skeleton.names != self.skeleton.names:
            raise KeyframeError(
                f"keyframes: skeleton of {keyframes.skeleton.n_joints} joints does not match the model's "
                f"{self.skeleton.n_joints} ({', '.join(self.skeleton.names[:5])}, ...)"
            )
        if not isinstance(length, (int, np.integer)) or length < 1:
            raise KeyframeError(f"length: expected a positive integer, got {length!r}")
        scale = 1.0 if _same_fps(keyframes.fps, self.fps) else self.fps / keyframes.fps
        model_len = _model_length(length, scale)
        if model_len > self.window:
            raise KeyframeError(
                f"length: {length} frames at {keyframes.fps:g} fps is {model_len} frames at the model's {self.fps:g} fps; "
                f"at most {self.window} are supported for now"
            )
        if keyframes.frames.max() >= length:
            raise KeyframeError(f"frames: {keyframes.frames[keyframes.frames >= length].tolist()} out of range for length {length}")
        return keyframes

    def _canonical_batch(self, keysets: Sequence[Keyframes], length: int):
        rots, roots, masks, transforms, model_lens = [], [], [], [], []
        for keys in keysets:
            scale = 1.0 if _same_fps(keys.fps, self.fps) else self.fps / keys.fps
            model_len = _model_length(length, scale)
            frames = np.round(keys.frames * scale).astype(np.int64)
            if len(np.unique(frames)) != len(frames):
                raise KeyframeError(f"frames: {keys.frames.tolist()} collide after resampling to {self.fps:g} fps")
            km = keys.as_motion()
            yaw, shift = km.canonical_transform(0)
            c = km.transformed(yaw, shift)
            rot = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (self.window, self.skeleton.n_joints, 1))
            root = np.zeros((self.window, 3))
            mask = np.zeros(self.window, dtype=bool)
            rot[frames], root[frames], mask[frames] = c.local_rot, c.root_pos, True
            rots.append(rot)
            roots.append(root)
            masks.append(mask)
            transforms.append(inverse_transform(yaw, shift))
            model_lens.append(model_len)
        return (torch.tensor(np.stack(rots), dtype=torch.float32), torch.tensor(np.stack(roots), dtype=torch.float32),
                torch.tensor(np.stack(masks)), transforms, max(model_lens))

    def inbetween_batch(self, keysets: Sequence[Keyframes], length: int = 128, n_samples: int = 1,
                        method: str = "img", steps: int = 100, cfg: float = 1.2, seed: Optional[int] = None,
                        progress: bool = False, **method_kwargs) -> List[List[Motion]]:
        """Many keyframe sets at once -> per set, ``n_samples`` Motions."""
        if not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
            raise NinbValueError(f"n_samples: expected a positive integer, got {n_samples!r}")
        keysets = [self._check_keyframes(k, length) for k in keysets]
        if not keysets:
            raise KeyframeError("keysets: expected at least one set of keyframes")
        rot, root, mask, transforms, model_len = self._canonical_batch(keysets, length)
        rep = lambda x: x.repeat_interleave(n_samples, 0)
        q, r = self.sample_windows(rep(rot)[:, :model_len], rep(root)[:, :model_len], rep(mask)[:, :model_len],
                                   method=method, steps=steps, cfg=cfg, seed=seed, progress=progress, **method_kwargs)
        out: List[List[Motion]] = []
        for i, keys in enumerate(keysets):
            ms = []
            for s in range(n_samples):
                k = i * n_samples + s
                m = Motion(keys.skeleton, q[k].double().numpy(), r[k].double().numpy(), self.fps, keys.scale, "m")
                m = m.transformed(*transforms[i])
                if not _same_fps(keys.fps, self.fps):
                    m = m.resample(keys.fps)
                else:
                    m.fps = float(keys.fps)  # the input's own (printed) rate, not the model's
                m = m.slice(0, min(length, m.n_frames))
                m.name = f"inbetween_{i:03d}_{s:02d}"
                ms.append(m)
            out.append(ms)
        return out

    def inbetween(self, keyframes: Keyframes, length: int = 128, n_samples: int = 1, method: str = "img",
                  steps: int = 100, cfg: float = 1.2, seed: Optional[int] = None, progress: bool = False,
                  **method_kwargs) -> List[Motion]:
        """Sample ``n_samples`` motions of ``length`` frames through ``keyframes``.

        Outputs carry the keyframes' skeleton and fps; the same seed gives the same motions.
        """
        return self.inbetween_batch([keyframes], length, n_samples, method, steps, cfg, seed, progress,
                                    **method_kwargs)[0]
