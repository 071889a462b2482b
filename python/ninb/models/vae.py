"""The motion INR VAE (NeMF-style): its config, presets, :class:`MotionVAE` and save/load.

:class:`MotionVAE` binds the network (:mod:`ninb.models.vae_layers`: two convolutional
encoders and an implicit decoder D(z, t)) to its skeleton, feature statistics and latent
statistics, with Motion in and out.

Root translation is decoded directly (not by NeMF's separate global-motion
predictor): windows are placed (:func:`ninb.motion.placement_transform`: format 1 at
frame 0, format 2 at the first keyframe, any frame, with a free lead-in before it), so the
trajectory is a bounded smooth function of t that an INR fits well, keyframe
losses on translation reach z without integrating velocities, and decoding at
any t needs no cumulative sum.

Checkpoint formats (``meta.vae_format``): 1 (no field; the shipped v1 weights) is a ReLU
decoder trained at frame-0 placement; 2 adds ``activation`` and ``placement`` to the config
and is what :meth:`MotionVAE.save` writes. A newer format raises
:class:`~ninb.errors.CheckpointError` naming it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn as nn

from ..checkpoint import load_checkpoint, load_state, save_checkpoint
from ..data.representation import compute_features, global_features, local_features, local_from_global
from ..errors import CheckpointError, KeyframeError, NinbValueError
from ..motion import Motion, Skeleton, inverse_transform, same_fps
from ..ops.fk import _chain_tables, positions_from_global  # noqa: F401  (_chain_tables: cache tests clear)
from ..ops.geometry import matrix_to_quat, quat_to_matrix, sixd_to_matrix
from .hub import resolve_model_dir
from .mld_vae import MLD_PRESETS, MLDConfig, MLDVAENet
from .vae_layers import MotionVAENet, VAEConfig, time_encoding
from .vq_vae import VQ_PRESETS, VQConfig, VQVAENet

__all__ = ["VAEConfig", "VAE_PRESETS", "ARCHITECTURES", "MotionVAE", "MotionVAENet", "time_encoding", "VAE_KIND",
           "VAE_FORMAT", "architecture_of"]

VAE_KIND = "ninb.vae"
#: the checkpoint format :meth:`MotionVAE.save` writes (see the module docstring)
VAE_FORMAT = 2


VAE_PRESETS: Dict[str, dict] = {
    # NeMF sizes: z_l 1024, z_g 256, an 11-layer (8 local + 3 global) 1024-wide decoder
    "paper": dict(
        z_local=1024, z_global=256, hidden=1024, local_layers=8, global_layers=3,
        enc_local_channels=[512, 512, 1024, 1024], enc_global_channels=[128, 256, 512, 512],
    ),
    # sized to train on a 2-core CPU within the hour budget (docs/training.md has the runs)
    "small": dict(
        z_local=256, z_global=32, hidden=320, local_layers=5, global_layers=2,
        enc_local_channels=[96, 192, 256, 320], enc_global_channels=[64, 128, 128, 128],
    ),
    # for tests
    "tiny": dict(
        z_local=24, z_global=8, hidden=48, local_layers=2, global_layers=1,
        enc_local_channels=[32, 32, 32, 32], enc_global_channels=[16, 16, 16, 16],
    ),
}
VAE_PRESETS.update({k: {**v, "architecture": "mld"} for k, v in MLD_PRESETS.items()})
VAE_PRESETS.update({k: {**v, "architecture": "vq"} for k, v in VQ_PRESETS.items()})

#: the latent representations: architecture -> (config, network). ``inr`` is the paper's (and the
#: shipped model's); ``mld`` and ``vq`` are the representation ablation's (:mod:`ninb.models.mld_vae`,
#: :mod:`ninb.models.vq_vae`). An INR checkpoint's config has no ``architecture`` field.
ARCHITECTURES = {"inr": (VAEConfig, MotionVAENet), "mld": (MLDConfig, MLDVAENet), "vq": (VQConfig, VQVAENet)}


def architecture_of(config) -> str:
    """``"inr"``, ``"mld"`` or ``"vq"``: the representation a VAE config describes."""
    return getattr(config, "architecture", "inr")


def _joint_map(skeleton: Skeleton) -> Optional[dict]:
    """The humanoid joint map of the model's skeleton (``ninb.rig``), recorded with it; ``None``
    for a skeleton the roles do not describe."""
    from ..rig import JointMap

    try:
        return JointMap.detect(skeleton).to_dict()
    except KeyframeError:
        return None


class MotionVAE(nn.Module):
    """A motion VAE with its skeleton, feature statistics and latent statistics: the INR VAE, or
    one of the representation ablation's (``config``'s type picks the network, :data:`ARCHITECTURES`).

    ``encode`` takes canonical 128-frame windows and returns the posterior means;
    ``decode`` evaluates the decoder at any frame times (the INR's D(z, t) super-samples
    fractional times; the others interpolate their whole-window decode).
    """

    def __init__(
        self,
        config: Union[VAEConfig, MLDConfig, VQConfig],
        skeleton: Skeleton,
        stats: Dict[str, np.ndarray],
        fps: float = 30.0,
        latent_mean: Optional[torch.Tensor] = None,
        latent_std: Optional[torch.Tensor] = None,
        file_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if config.n_joints != skeleton.n_joints:
            raise CheckpointError(f"config: n_joints {config.n_joints} does not match the skeleton's {skeleton.n_joints}")
        self.config = config
        self.skeleton = skeleton
        self.fps = float(fps)
        self.file_scale = float(file_scale)  # source-file units -> metres, so saved BVH keep the data's units
        self.net = ARCHITECTURES[architecture_of(config)][1](config)
        self.parents: List[int] = [int(p) for p in skeleton.parents]
        self.feet: List[int] = skeleton.foot_joints()
        self.register_buffer("offsets", torch.tensor(skeleton.offsets, dtype=torch.float32))
        for k in ("local_mean", "local_std", "global_mean", "global_std"):
            self.register_buffer(k, torch.as_tensor(np.asarray(stats[k]), dtype=torch.float32).reshape(-1))
        d = config.latent_dim
        self.register_buffer("latent_mean", torch.zeros(d) if latent_mean is None else latent_mean.float())
        self.register_buffer("latent_std", torch.ones(d) if latent_std is None else latent_std.float())

    @classmethod
    def from_preset(cls, preset: str, skeleton: Skeleton, stats: Dict[str, np.ndarray], **overrides) -> "MotionVAE":
        if preset not in VAE_PRESETS:
            raise NinbValueError(f"preset: expected one of {sorted(VAE_PRESETS)}, got {preset!r}")
        fields = {**VAE_PRESETS[preset], **overrides}
        config_class = ARCHITECTURES[fields.pop("architecture", "inr")][0]
        cfg = config_class(n_joints=skeleton.n_joints, n_contacts=len(skeleton.foot_joints()), **fields)
        return cls(cfg, skeleton, stats)

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    @property
    def window(self) -> int:
        return self.config.window

    # --- features ----------------------------------------------------------------
    def features(self, local_mats: torch.Tensor, root_pos: torch.Tensor) -> Dict[str, torch.Tensor]:
        return compute_features(local_mats, root_pos, self.offsets.to(local_mats.dtype), self.parents, self.feet, self.fps)

    def normalized_inputs(self, feats: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        lx = (local_features(feats) - self.local_mean) / self.local_std
        gx = (global_features(feats) - self.global_mean) / self.global_std
        return lx.float(), gx.float()

    # --- encode ------------------------------------------------------------------
    def encode_arrays(self, local_rot: torch.Tensor, root_pos: torch.Tensor, sample: bool = False,
                      generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Canonical windows (B, 128, J, 4) xyzw + (B, 128, 3) -> latents (B, D) (means unless ``sample``)."""
        return self.encode_mats(quat_to_matrix(local_rot), root_pos, sample, generator)

    def encode_mats(self, local_mats: torch.Tensor, root_pos: torch.Tensor, sample: bool = False,
                    generator: Optional[torch.Generator] = None) -> torch.Tensor:
        lx, gx = self.normalized_inputs(self.features(local_mats, root_pos))
        mu, logvar = self.net.encode(lx, gx)
        if not sample:
            return mu
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        return mu + eps * (0.5 * logvar).exp()

    @torch.no_grad()
    def encode(self, motions: Union[Motion, Sequence[Motion]]) -> torch.Tensor:
        """Encode 128-frame windows of this skeleton (each is canonicalised first) -> (B, D) means."""
        ms = [motions] if isinstance(motions, Motion) else list(motions)
        rots, roots = [], []
        for m in ms:
            m = self._check_motion(m)
            if m.n_frames != self.window:
                raise NinbValueError(f"motions: encode takes {self.window}-frame windows, got {m.n_frames}; use reconstruct() for other lengths")
            c = m.canonicalize(ground=False)
            rots.append(c.local_rot)
            roots.append(c.root_pos)
        q = torch.tensor(np.stack(rots), dtype=torch.float32)
        r = torch.tensor(np.stack(roots), dtype=torch.float32)
        return self.encode_arrays(q, r)

    # --- decode ------------------------------------------------------------------
    def decode(self, z: torch.Tensor, times: Optional[torch.Tensor] = None, full: bool = True) -> Dict[str, torch.Tensor]:
        """D(z, t): latents (B, D) at frame times (N,) or (B, N) (default 0..127).

        Returns the network outputs plus ``glob_mats`` (B, N, J, 3, 3) root-relative global
        rotations, ``root_mats`` (B, N, 3, 3) root orientations, ``rel_pos`` (B, N, J, 3)
        root-relative positions and, unless ``full=False`` (what the keyframe losses need,
        cheaper), ``local_mats`` (B, N, J, 3, 3) parent-relative rotations (joint 0 global)
        and ``world_pos`` (B, N, J, 3).
        """
        if times is None:
            times = torch.arange(self.window, dtype=torch.float32, device=z.device)
        out = self.net.decode(z, times)
        mats = sixd_to_matrix(torch.cat([out["rot6"], out["root_orient"].unsqueeze(2)], dim=2))
        glob, root = mats[:, :, :-1], mats[:, :, -1]
        rel = positions_from_global(out["rot6"], self.offsets.to(z.dtype), self.parents, mats=glob)
        out.update(root_mats=root, glob_mats=glob, rel_pos=rel)
        if full:
            local = local_from_global(glob, root, self.parents)
            world = (root.unsqueeze(2) @ rel.unsqueeze(-1)).squeeze(-1) + out["root_pos"].unsqueeze(2)
            out.update(local_mats=local, world_pos=world)
        return out

    def decode_arrays(self, z: torch.Tensor, times: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Latents -> (local quaternions (B, N, J, 4), root positions (B, N, 3))."""
        out = self.decode(z, times)
        return matrix_to_quat(out["local_mats"]), out["root_pos"]

    @torch.no_grad()
    def decode_motions(self, z: torch.Tensor, times: Optional[torch.Tensor] = None, fps: Optional[float] = None) -> List[Motion]:
        q, r = self.decode_arrays(z, times)
        fps = fps or self.fps
        return [Motion(self.skeleton, q[i].double().numpy(), r[i].double().numpy(), fps=fps, scale=self.file_scale, units="m")
                for i in range(q.shape[0])]

    # --- whole motions -------------------------------------------------------------
    def _check_motion(self, m: Motion) -> Motion:
        if m.skeleton.names != self.skeleton.names:
            raise KeyframeError(
                f"motion skeleton ({m.n_joints} joints: {', '.join(m.skeleton.names[:4])}...) does not match "
                f"the model's ({self.skeleton.n_joints} joints: {', '.join(self.skeleton.names[:4])}...)"
            )
        if not same_fps(m.fps, self.fps):
            m = m.resample(self.fps)
        return m

    @torch.no_grad()
    def reconstruct(self, motion: Motion) -> Motion:
        """Encode and decode a motion of any length >= 128 frames through 128-frame windows.

        Windows start every 128 frames, the last one aligned to the end; each frame is
        taken from the first window covering it. The result has the input's skeleton,
        fps and placement.
        """
        src_fps = motion.fps
        m = self._check_motion(motion)
        if m.n_frames < self.window:
            raise NinbValueError(f"motion: reconstruct needs at least {self.window} frames at {self.fps:g} fps, got {m.n_frames}")
        starts = list(range(0, m.n_frames - self.window + 1, self.window))
        if starts[-1] != m.n_frames - self.window:
            starts.append(m.n_frames - self.window)
        rot = np.empty_like(m.local_rot)
        root = np.empty_like(m.root_pos)
        done = 0
        for s in starts:
            w = m.slice(s, s + self.window)
            yaw, shift = w.canonical_transform()
            c = w.transformed(yaw, shift)
            z = self.encode_arrays(torch.tensor(c.local_rot[None], dtype=torch.float32),
                                   torch.tensor(c.root_pos[None], dtype=torch.float32))
            dec = self.decode_motions(z)[0]
            back = w.with_arrays(dec.local_rot, dec.root_pos).transformed(*inverse_transform(yaw, shift))
            rot[done : s + self.window] = back.local_rot[done - s :]
            root[done : s + self.window] = back.root_pos[done - s :]
            done = s + self.window
        out = Motion(m.skeleton, rot, root, self.fps, motion.scale, motion.units, motion.name)
        if not same_fps(src_fps, self.fps):
            out = out.resample(src_fps)
        else:
            out.fps = float(src_fps)
        out.skeleton = motion.skeleton
        return out

    # --- latent normalisation ------------------------------------------------------
    def normalize_latent(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.latent_mean) / self.latent_std

    def denormalize_latent(self, zn: torch.Tensor) -> torch.Tensor:
        return zn * self.latent_std + self.latent_mean

    # --- persistence ---------------------------------------------------------------
    def save(self, directory: os.PathLike, meta: Optional[dict] = None) -> Path:
        stats = {k: getattr(self, k) for k in ("local_mean", "local_std", "global_mean", "global_std", "latent_mean", "latent_std")}
        net = {k: v for k, v in self.net.state_dict().items()}
        return save_checkpoint(
            directory, VAE_KIND, self.config.to_dict(), {"vae": net, "vae_stats": stats},
            meta={"skeleton": self.skeleton.to_dict(), "joint_map": _joint_map(self.skeleton), "fps": self.fps,
                  "file_scale": self.file_scale, **(meta or {}), "vae_format": VAE_FORMAT},
        )

    @classmethod
    def from_pretrained(cls, name_or_dir: Union[str, os.PathLike]) -> "MotionVAE":
        """Load a shipped model (``"bandai-small"``) or a checkpoint folder."""
        d = resolve_model_dir(name_or_dir, "vae")
        doc, files = load_checkpoint(d, VAE_KIND)
        try:
            cfg = _config_of(doc, d)
            sk = Skeleton.from_dict(doc["meta"]["skeleton"])
            st = files["vae_stats"]
            model = cls(cfg, sk, {k: st[k].numpy() for k in ("local_mean", "local_std", "global_mean", "global_std")},
                        fps=doc["meta"].get("fps", 30.0), file_scale=doc["meta"].get("file_scale", 1.0), latent_mean=st["latent_mean"], latent_std=st["latent_std"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{d}: config or statistics incomplete ({e!r})") from None
        load_state(model.net, files["vae"], str(d))
        model.eval()
        return model


def _config_of(doc: dict, where: Path):
    """The VAE config of a checkpoint document: an ablation architecture's, or the INR's of any format."""
    raw = doc.get("config")
    arch = raw.get("architecture", "inr") if isinstance(raw, dict) else "inr"
    if arch not in ARCHITECTURES:
        raise CheckpointError(f"{where / 'config.json'}: config.architecture: {arch!r} is not one of "
                              f"{', '.join(ARCHITECTURES)}")
    if arch != "inr":
        return ARCHITECTURES[arch][0].from_dict(raw)
    return VAEConfig.from_dict(_config_of_format(doc, where))


def _config_of_format(doc: dict, where: Path) -> dict:
    """The VAEConfig fields of a checkpoint document of any supported format."""
    raw_meta = doc.get("meta")
    meta: dict = raw_meta if isinstance(raw_meta, dict) else {}
    fmt = meta.get("vae_format", 1)
    if isinstance(fmt, bool) or not isinstance(fmt, int) or not 1 <= fmt <= VAE_FORMAT:
        raise CheckpointError(f"{where / 'config.json'}: meta.vae_format: {fmt!r} is not a VAE format this ninb "
                              f"reads (1 to {VAE_FORMAT}); a newer ninb wrote it")
    cfg = doc["config"]
    if not isinstance(cfg, dict):
        raise CheckpointError(f"{where / 'config.json'}: config: expected an object, got {type(cfg).__name__}")
    if fmt == 1:
        for key in ("activation", "placement"):
            if key in cfg:
                raise CheckpointError(f"{where / 'config.json'}: config.{key}: not a format-1 field "
                                      f"(meta.vae_format is missing or 1)")
        cfg = {**cfg, "activation": "relu", "placement": "frame0"}
    return cfg
