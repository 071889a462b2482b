"""``InBetweener``: VAE + DiT + sampler + guidance, from a shipped model or a folder.

A model folder holds ``vae/`` (a MotionVAE checkpoint), ``dit/`` (the denoiser), and ``model.json``
(defaults for guidance, each method's CFG scale, the default sampler and its student, the demo keys).
Keyframes are placed on the model's canonical window (the first keyframe at the origin facing +Z),
sampled there, and mapped back, so any placement in the world works.

Every public call checks its arguments once, here (:mod:`ninb._checks`, the keyframes'
skeleton, units and frame grid against the model), then samples in chunks of batch rows
that fit :attr:`InBetweener.memory_budget`, each row with its own generator seeded from
``(seed, set, sample)``, under the thread policy of :mod:`ninb.threads`.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from . import threads as _threads
from ._checks import SEED_MAX, check_bool, check_choice, check_int
from ._model_checks import check_keyframes, model_length
from .chaining import MAX_LENGTH
from .device import DeviceArg, resolve_device
from .errors import KeyframeError, NinbValueError
from .guidance.conditioning import KeyframeBatch, reads_channel_masks
from .guidance.config import MAX_INNER_STEPS, MAX_ITERATIONS, GuidanceArg, guidance_overrides
from .guidance.keys import canonical_keys
from .guidance.methods import METHODS, GuidanceConfig, run_method
from .guidance.registry import FRAME_METHODS
from .guidance.postprocess import cleanup_feet, exact_hits
from .rig.adapter import RigOption, adapt_keysets, reference_pose
from .keyframes import Keyframes
from .model_card import DEFAULT_CFG, check_cfg_defaults, load_frame_model, load_model, load_student
from .models.vae import MotionVAE
from .options import OutputOptions, SampleOptions
from .motion import Motion, inverse_transform, same_fps
from .refinement import refine_motions
from .sampling import REFERENCE_STEPS, SamplerDefaults, check_sampler, denoiser_for
from .scheduler import (DEFAULT_MEMORY_BUDGET, MAX_ROWS, ROW_BLOCK, chunk_rows, generator_device, row_generators,
                        sample_chained, sample_rows)

__all__ = ["InBetweener", "MAX_ROWS", "MAX_LENGTH", "MAX_ITERATIONS", "MAX_INNER_STEPS", "DEFAULT_MEMORY_BUDGET",
           "DEFAULT_CFG", "ROW_BLOCK", "row_generators"]

#: the methods whose ``steps`` is their count of optimisation iterations, and the guidance
#: option that overrides it
_ITERATION_OPTIONS = {"dno": "dno_steps", "latent-opt": "lo_steps"}


@dataclass(frozen=True)
class _Options:
    method: str
    steps: int
    cfg: float
    seed: int
    progress: bool
    gcfg: GuidanceConfig
    threads: Union[int, str]
    batch_invariant: bool = False


class InBetweener:
    """Keyframe in-betweening with one trained model.

    Example::

        pipe = ninb.InBetweener.from_pretrained("bandai-small")
        keys = ninb.Keyframes.from_motion(motion, frames=[0, 40, 80, 127])
        samples = pipe.inbetween(keys, length=128, n_samples=4, method="img", seed=0)

    Attributes:
        threads: intra-op threads while sampling (``None``: ``NINB_THREADS``, else the
            policy of :mod:`ninb.threads`); a call's ``threads=`` wins.
        memory_budget: bytes of working memory one call may use; larger requests are
            sampled in chunks of rows (results do not depend on the chunking).
        device: the :class:`torch.device` the models sample on (``device=`` of
            :meth:`from_pretrained`; constructed directly, the VAE's unless given). Keyframes
            and results stay on the caller's device; on the CPU the native kernels run, elsewhere
            their torch equivalents (:mod:`ninb.device`).
    """

    def __init__(self, vae: MotionVAE, dit, schedule, guidance: Optional[GuidanceConfig] = None,
                 card: Optional[dict] = None, directory: Optional[Path] = None,
                 threads: Union[None, int, str] = None, memory_budget: int = DEFAULT_MEMORY_BUDGET,
                 device: DeviceArg = None) -> None:
        # default: where the VAE's weights are
        self.device = resolve_device(device) if device is not None else vae.offsets.device
        self.vae = vae.eval().to(self.device)
        self.dit = dit.eval().to(self.device) if dit is not None else None
        self.schedule = schedule
        self.guidance = guidance or GuidanceConfig()
        self.card = card or {}
        self.directory = directory
        where = str(Path(directory) / "model.json") if directory is not None else "card"
        self.cfg_defaults = check_cfg_defaults(self.card.get("cfg", {}), where)
        self.sampler = (check_sampler(self.card["sampler"], where, self.schedule.num_steps, self.guidance)
                        if "sampler" in self.card else SamplerDefaults())
        self.student = load_student(directory, self.sampler, where, self.dit)  # ninb.sampling: when it samples
        _threads.resolve(threads)  # reject a bad value now, not at the first call
        self.threads = threads
        self.memory_budget = check_int(memory_budget, "memory_budget", 1 << 20)
        for p in self.vae.parameters():
            p.requires_grad_(False)
        for p in self.dit.parameters() if self.dit is not None else ():
            p.requires_grad_(False)
        if self.student is not None:
            self.student.dit.to(self.device)
        self._frame_models: dict = {}
        self._frame_lock = threading.Lock()

    def has_frame_model(self, kind: str) -> bool:
        """Whether the model folder holds a ``kind`` ("condmdi", "tst", "mmm") checkpoint."""
        return kind in self._frame_models or (self.directory is not None
                                              and (Path(self.directory) / kind / "config.json").is_file())

    def frame_model(self, kind: str):
        """The motion-space baseline ``kind`` ("condmdi", "tst", "mmm") of this model folder, loaded
        on first use from ``<folder>/<kind>/`` (a :class:`~ninb.errors.CheckpointError` naming
        the folder when it has none, or the skeleton differs)."""
        with self._frame_lock:
            if kind not in self._frame_models:
                model = load_frame_model(self.directory, kind, self.skeleton.n_joints, self.window, self.skeleton)
                self._frame_models[kind] = model.to(self.device)
            return self._frame_models[kind]

    def default_cfg(self, method: str) -> float:
        """The classifier-free guidance scale ``method`` samples with when a call passes
        ``cfg=None`` (the default): the model card's ``cfg[method]``, chosen on validation
        (EVAL.md), else :data:`DEFAULT_CFG`."""
        check_choice(method, "method", METHODS)
        return self.cfg_defaults.get(method, DEFAULT_CFG)

    @property
    def default_steps(self) -> int:
        """The sampling steps of a call that passes ``steps=None`` (the default): the model card's
        ``sampler.steps`` (:mod:`ninb.sampling`), else 100."""
        return self.sampler.steps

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
    def from_pretrained(cls, name_or_dir: Union[str, os.PathLike], threads: Union[None, int, str] = None,
                        device: DeviceArg = "cpu") -> "InBetweener":
        """Load ``"bandai-small"`` (shipped) or a model folder (``vae/``, ``dit/``, ``model.json``).

        ``device``: where the model samples (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"`` or
        ``"auto"``; checked before anything loads, :func:`ninb.device.resolve_device`). Inputs and
        outputs stay where the caller has them; the same seed gives the same samples on the same
        kind of device (CPU and CUDA random streams differ)."""
        resolve_device(device)
        m = load_model(name_or_dir)
        pipe = cls(m.vae, m.dit, m.schedule, m.guidance, m.card, m.directory, threads=threads, device=device)
        for kind in FRAME_METHODS:  # checked now (checksums, finite weights, fit), not at first use
            if pipe.has_frame_model(kind):
                pipe.frame_model(kind)
        return pipe

    # --- the one validation layer -----------------------------------------------------
    def _options(self, method, steps, cfg, seed, progress, threads, guidance: GuidanceArg,
                 batch_invariant: bool = False) -> _Options:
        o = SampleOptions(method=method, steps=steps, cfg=cfg, seed=seed)  # the schema's bounds (ninb.options)
        method_kwargs = guidance_overrides(guidance)
        method, seed = o.method, o.seed
        batch_invariant = check_bool(batch_invariant, "batch_invariant")
        steps = o.steps
        if steps is None:  # the default sampler is a DDIM one; the optimisers keep their iteration count
            steps = REFERENCE_STEPS if method in _ITERATION_OPTIONS else self.sampler.steps
        steps = check_int(steps, "steps", 1, self.schedule.num_steps)
        cfg = self.default_cfg(method) if o.cfg is None else o.cfg
        progress = check_bool(progress, "progress")
        setting = _threads.resolve(threads, self.threads)
        unknown = set(method_kwargs) - {f.name for f in dataclasses.fields(GuidanceConfig)}
        if unknown:
            raise NinbValueError(f"guidance: unknown guidance options: {', '.join(sorted(unknown))} "
                                 f"(see ninb.guidance.GuidanceConfig)")
        # bounds that depend on the model (GuidanceConfig checks the others)
        for name, hi in (("dno_ode_steps", self.schedule.num_steps), ("window", self.window)):
            if name in method_kwargs:
                check_int(method_kwargs[name], f"guidance.{name}", 0 if name == "window" else 1, hi)
        # the card's guidance, its default sampler's settings at that sampler's steps, the call's options
        given = {**self.guidance.to_dict(), **self.sampler.overrides(steps), **method_kwargs}
        iterations = _ITERATION_OPTIONS.get(method)
        if iterations is not None and iterations not in method_kwargs and iterations not in self.card.get("guidance", {}):
            given[iterations] = steps  # `steps` bounds the work of every method, the optimisers' too
        gcfg = GuidanceConfig.from_dict(given)
        if seed is None:
            seed = secrets.randbits(63)  # fresh per call; the global torch RNG stays untouched
        return _Options(method, steps, cfg, seed, progress, gcfg, setting, batch_invariant)

    def _check_keyframes(self, keyframes: Keyframes, length: int, snap_keys: bool, name: str) -> np.ndarray:
        """Checks one keyframe set against the model; returns its frames on the model's grid."""
        return check_keyframes(keyframes, length, snap_keys, name, self.skeleton, self.fps, MAX_LENGTH)

    # --- batch form on canonical windows -------------------------------------------
    def sample_windows(self, key_rot: torch.Tensor, key_root: torch.Tensor, key_mask: torch.Tensor,
                       method: str = "img", steps: Optional[int] = None, cfg: Optional[float] = None, seed: Optional[int] = None,
                       progress: bool = False, threads: Union[None, int, str] = None,
                       batch_invariant: bool = False, guidance: GuidanceArg = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Sample B in-betweens on canonical windows.

        Args:
            key_rot: (B, T, J, 4) keyframe local rotations (values at non-keyframes ignored).
            key_root: (B, T, 3) keyframe root positions.
            key_mask: (B, T) bool, True at (full-body) keyframes (at least one per row); or for
                partial keys the constraint tensor (B, T, 4J + 4) of
                :func:`ninb.guidance.conditioning.pack_partial`.
            method: one of :data:`ninb.guidance.METHODS`.
            steps: DDIM steps (``None``: the model's default sampler, :attr:`default_steps`; at
                that count the card's ``sampler.guidance`` applies too, :mod:`ninb.sampling`).
            cfg: classifier-free guidance scale (``None``: the model's for the method, :meth:`default_cfg`).
            seed: row k draws from a generator seeded from ``(seed, 0, k)`` (same seed, same
                rows; ``None``: a fresh random seed).
            threads: intra-op threads (see :mod:`ninb.threads`).
            batch_invariant: sample in blocks of :data:`ROW_BLOCK` rows, so that row k's
                bits do not depend on B (docs/reproducibility.md; slower for large B).
            guidance: the method's options, overriding the model card's: a mapping of
                :class:`~ninb.guidance.GuidanceConfig` fields or a ``GuidanceConfig``.
        Returns:
            (local rotations (B, T, J, 4), root positions (B, T, 3)).
        """
        opts = self._options(method, steps, cfg, seed, progress, threads, guidance, batch_invariant)
        for x, nm in ((key_rot, "key_rot"), (key_root, "key_root"), (key_mask, "key_mask")):
            if not isinstance(x, torch.Tensor):
                raise KeyframeError(f"{nm}: expected a torch.Tensor, got {type(x).__name__}")
        if key_mask.dim() not in (2, 3):
            raise KeyframeError(f"key_mask: expected shape (B, T) or a (B, T, C) constraint tensor, got {tuple(key_mask.shape)}")
        b, t = (int(s) for s in key_mask.shape[:2])
        if not 1 <= b <= MAX_ROWS:
            raise NinbValueError(f"key_mask: expected 1 to {MAX_ROWS} rows, got {b}")
        if t > self.window:
            raise KeyframeError(f"length: at most {self.window} frames for this model, got {t}")
        rows = [(opts.seed, 0, k) for k in range(b)]
        return self._sample_rows(key_rot, key_root, key_mask, t, rows, opts)

    def _sample_rows(self, key_rot, key_root, key_mask, t: int, rows: Sequence[Tuple[int, int, int]],
                     opts: _Options) -> Tuple[torch.Tensor, torch.Tensor]:
        """Rows (seed, set, sample) of canonical keys of ``t`` frames (:func:`ninb.scheduler.sample_rows`)."""
        chunk = chunk_rows(self.memory_budget, opts.method, opts.gcfg.dno_ode_steps)
        return sample_rows(lambda kr, kt, km, gens, o: self._sample_chunk(kr, kt, km, t, gens, o),
                           key_rot, key_root, key_mask, rows, opts, chunk)

    def _sample_chunk(self, key_rot, key_root, key_mask, t, gens, opts: _Options):
        home, dev = key_rot.device, self.device  # results go back where the keyframes came from
        key_rot, key_root = key_rot.to(dev, torch.float32), key_root.to(dev, torch.float32)
        key_mask = key_mask.to(dev, torch.bool if key_mask.dim() == 2 else torch.float32)  # 3-D: pack_partial's
        gen_dev = generator_device(dev)
        gens = [g if g.device == gen_dev else torch.Generator(device=gen_dev).manual_seed(g.initial_seed())
                for g in gens]
        if t < self.window and key_rot.dim() == 4 and key_root.dim() == 3:
            # the model always works on its full window; the free tail holds no keyframes
            pad = self.window - t
            key_rot = torch.cat([key_rot, key_rot[:, -1:].expand(-1, pad, -1, -1)], 1)
            key_root = torch.cat([key_root, key_root[:, -1:].expand(-1, pad, -1)], 1)
            key_mask = torch.cat([key_mask, key_mask.new_zeros((key_mask.shape[0], pad) + tuple(key_mask.shape[2:]))], 1)
        # a DiT trained with partial keys (channel-masked tokens) sees them; v1's sees the full-body keys only
        tokens = "zero" if reads_channel_masks(self.dit, self.skeleton.n_joints) else None
        kb = KeyframeBatch.build(self.vae, key_rot, key_root, key_mask, partial_tokens=tokens)
        dit, cfg = denoiser_for(self.dit, self.student, opts.method, opts.steps, opts.cfg)
        q, r = run_method(opts.method, self.vae, dit, self.schedule, kb, steps=opts.steps, cfg_scale=cfg,
                          frame_models=self.frame_model, generator=gens, gcfg=opts.gcfg, progress=opts.progress)
        return q[:, :t].to(home), r[:, :t].to(home)

    # --- Motion in, Motion out -------------------------------------------------------
    def _canonical_batch(self, keysets: Sequence[Keyframes], grids: Sequence[np.ndarray]):
        """Keyframe sets on the canonical window (:func:`ninb.guidance.keys.canonical_keys`) and
        each set's transform back into its world."""
        rot, root, mask, placing = canonical_keys(keysets, grids, self.skeleton.n_joints, self.window)
        return rot, root, mask, [inverse_transform(*p) for p in placing]

    def _chained(self, keysets: Sequence[Keyframes], grids: Sequence[np.ndarray], model_len: int, n_samples: int,
                 rows: Sequence[Tuple[int, int, int]], opts: _Options) -> Tuple[torch.Tensor, torch.Tensor]:
        """Rows longer than the window (:func:`ninb.scheduler.sample_chained`)."""
        def sample_keys(keys: Sequence[Keyframes], window_rows, run_opts) -> List[Tuple[np.ndarray, np.ndarray]]:
            rot, root, mask, transforms = self._canonical_batch(keys, [k.frames for k in keys])
            q, r = self._sample_rows(rot, root, mask, self.window, window_rows, run_opts)
            out = [Motion(k.skeleton, q[i].double().numpy(), r[i].double().numpy(), self.fps).transformed(*transforms[i])
                   for i, k in enumerate(keys)]
            return [(m.local_rot, m.root_pos) for m in out]

        on_grid = [dataclasses.replace(k, frames=g, fps=self.fps) for k, g in zip(keysets, grids)]
        return sample_chained(sample_keys, on_grid, model_len, self.window, n_samples, rows, opts)

    def _reference_pose(self) -> np.ndarray:
        """The model's typical pose (mean 6D rotations of its features), for keys on other rigs."""
        if getattr(self, "_reference", None) is None:
            feats = self.vae.local_mean.detach().cpu().double().numpy().reshape(self.skeleton.n_joints, 15)
            self._reference = reference_pose(feats[:, 6:12], self.skeleton.parents)
        return self._reference

    def inbetween_batch(self, keysets: Sequence[Keyframes], length: int = 128, n_samples: int = 1,
                        method: str = "img", steps: Optional[int] = None, cfg: Optional[float] = None, seed: Optional[int] = None,
                        progress: bool = False, threads: Union[None, int, str] = None, snap_keys: bool = False,
                        batch_invariant: Optional[bool] = None, seeds: Optional[Sequence[int]] = None,
                        exact: bool = False, cleanup: Optional[str] = None, rig: RigOption = "auto",
                        guidance: GuidanceArg = None) -> List[List[Motion]]:
        """Many keyframe sets at once -> per set, ``n_samples`` Motions.

        Sample ``s`` of set ``i`` draws from a generator seeded from ``(seed, i, s)``, so it
        does not depend on ``n_samples``, the other sets or the chunking; ``seeds`` (one per
        set, instead of ``seed``) seeds set ``i`` from ``(seeds[i], 0, s)``, the streams it
        would get alone with ``seed=seeds[i]``. ``batch_invariant=True`` (the default on the CPU)
        also makes the bits independent of the batch: rows are sampled in blocks of :data:`ROW_BLOCK`,
        side by side on the free cores (docs/reproducibility.md); ``False`` (the default on a GPU,
        where small blocks waste the device) samples large chunks, which is faster for hundreds of
        rows (evaluation) but rounds differently for other batch sizes. Keys at a frame rate
        other than the model's must fall on its frames (``snap_keys=True`` moves them to the
        nearest one instead of raising). Post-processes, on any method's output: ``exact=True``
        sets the keyed joints exactly (blended in time with the keyframe weights), then
        ``cleanup="feet"`` pins foot contacts by two-bone IK (``ninb.guidance.postprocess``).
        ``cfg=None`` samples at the model's scale for the method (:meth:`default_cfg`); ``steps=None``
        with the model's default sampler (:attr:`default_steps` DDIM steps and, at that count, the
        card's ``sampler.guidance``; :mod:`ninb.sampling`); ``steps=100`` is the sampler the card's
        ``guidance`` was chosen at.
        Keys on another humanoid rig are retargeted onto the model's skeleton and the outputs back
        onto theirs (``rig``: ``"auto"`` detects the joint map, or a preset name, a
        :class:`ninb.JointMap`, a map file; ``None`` takes the model's skeleton only; docs/rigs.md).
        """
        if batch_invariant is None:
            batch_invariant = self.device.type == "cpu"
        out_opts = OutputOptions(n_samples=n_samples, exact=exact, cleanup=cleanup)
        n_samples, exact, cleanup = out_opts.n_samples, out_opts.exact, out_opts.cleanup
        opts = self._options(method, steps, cfg, seed, progress, threads, guidance, batch_invariant)
        length = check_int(length, "length", 1, error=KeyframeError)
        snap_keys = check_bool(snap_keys, "snap_keys")
        if isinstance(keysets, Keyframes) or not isinstance(keysets, Sequence):
            raise KeyframeError(f"keysets: expected a list of ninb.Keyframes, got {type(keysets).__name__}")
        if not keysets:
            raise KeyframeError("keysets: expected at least one set of keyframes")
        keysets, rigs = adapt_keysets(keysets, self.skeleton, rig, self._reference_pose())
        if len(keysets) * n_samples > MAX_ROWS:
            raise NinbValueError(f"n_samples: {len(keysets)} sets x {n_samples} samples is more than {MAX_ROWS} "
                                 f"in-betweens per call; call again with another seed for more")
        grids = [self._check_keyframes(k, length, snap_keys, "keyframes" if len(keysets) == 1 else f"keysets[{i}]")
                 for i, k in enumerate(keysets)]
        model_len = max(model_length(length, 1.0 if same_fps(k.fps, self.fps) else self.fps / k.fps) for k in keysets)
        if len(keysets) * n_samples * model_len > MAX_ROWS * self.window:
            raise NinbValueError(f"n_samples: {len(keysets)} sets x {n_samples} samples x {model_len} frames is more "
                                 f"than {MAX_ROWS * self.window:,} output frames per call; ask for fewer samples")
        if seeds is None:
            rows = [(opts.seed, i, s) for i in range(len(keysets)) for s in range(n_samples)]
        else:
            if seed is not None:
                raise NinbValueError("seeds: pass either seed or seeds (one per keyframe set), not both")
            if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence) or len(seeds) != len(keysets):
                raise NinbValueError(f"seeds: expected a list of {len(keysets)} seeds (one per keyframe set), got {seeds!r}")
            sd = [check_int(x, f"seeds[{i}]", 0, SEED_MAX) for i, x in enumerate(seeds)]
            rows = [(sd[i], 0, s) for i in range(len(keysets)) for s in range(n_samples)]
        if model_len > self.window:  # chained windows, already in each set's world frame
            q, r = self._chained(keysets, grids, model_len, n_samples, rows, opts)
            transforms = [(0.0, np.zeros(3))] * len(keysets)
        else:
            rot, root, mask, transforms = self._canonical_batch(keysets, grids)
            rep = lambda x: x.repeat_interleave(n_samples, 0)[:, :model_len]  # noqa: E731
            q, r = self._sample_rows(rep(rot), rep(root), rep(mask), model_len, rows, opts)
        out: List[List[Motion]] = []
        for i, keys in enumerate(keysets):
            ms = []
            for s in range(n_samples):
                k = i * n_samples + s
                m = Motion(keys.skeleton, q[k].double().numpy(), r[k].double().numpy(), self.fps, keys.scale, "m")
                m = m.transformed(*transforms[i])
                if not same_fps(keys.fps, self.fps):
                    m = m.resample(keys.fps)
                else:
                    m.fps = float(keys.fps)  # the input's own (printed) rate, not the model's
                m = m.slice(0, min(length, m.n_frames))
                m.name = f"inbetween_{i:03d}_{s:02d}"
                ms.append(m)
            if rigs[i] is not None:  # back onto the keys' own rig, whose keys the post-processes meet
                ms, keys = rigs[i].back(ms), rigs[i].keys
            if exact:
                ms = exact_hits(ms, keys)
            if cleanup == "feet":
                ms = cleanup_feet(ms, keyframes=keys)
            out.append(ms)
        return out

    def inbetween(self, keyframes: Keyframes, length: int = 128, n_samples: int = 1, method: str = "img",
                  steps: Optional[int] = None, cfg: Optional[float] = None, seed: Optional[int] = None, progress: bool = False,
                  threads: Union[None, int, str] = None, snap_keys: bool = False,
                  batch_invariant: Optional[bool] = None,
                  exact: bool = False, cleanup: Optional[str] = None, rig: RigOption = "auto",
                  guidance: GuidanceArg = None) -> List[Motion]:
        """Sample ``n_samples`` motions of ``length`` frames through ``keyframes``.

        Outputs carry the keyframes' skeleton and fps; the same seed gives the same motions.
        Sample ``k`` is bit-identical for any ``n_samples`` (``batch_invariant``, on by default;
        docs/reproducibility.md). ``exact`` and
        ``cleanup`` are the post-processes of :meth:`inbetween_batch`; ``rig`` takes keys on
        another humanoid rig (:meth:`inbetween_batch`).
        """
        if not isinstance(keyframes, Keyframes):
            raise KeyframeError(f"keyframes: expected ninb.Keyframes, got {type(keyframes).__name__}")
        return self.inbetween_batch([keyframes], length, n_samples, method, steps, cfg, seed, progress, threads,
                                    snap_keys, batch_invariant, exact=exact, cleanup=cleanup, rig=rig,
                                    guidance=guidance)[0]

    # --- keyframe refinement as a post-process ------------------------------------------
    def refine_batch(self, keysets: Sequence[Keyframes], samples: Sequence[Sequence[Motion]], steps: int = 100,
                     threads: Union[None, int, str] = None, guidance: GuidanceArg = None) -> List[List[Motion]]:
        """Keyframe refinement of any motions, as a post-process: per keyframe set, its motions
        refined towards its keys.

        Each motion is placed as :meth:`inbetween_batch` places its set (canonical at the first
        key), encoded by the VAE, given ``steps`` keyframe-fitting steps on its latent
        (:func:`ninb.guidance.refine.refine_latent`, the guidance settings of the model and
        ``guidance``) and decoded back into the set's world frame. It applies to the output
        of any method (or to real motion) alike, so comparisons can give every method the same
        refinement; the VAE round trip is part of it. Motions must be at the model's frame rate,
        at most one window long, on the model's skeleton. 100 steps by default: from a re-encoded
        latent, 40 occasionally overshot before converging (docs/evaluation.md).
        """
        opts = self._options("img", 1, DEFAULT_CFG, 0, False, threads, guidance)
        steps = check_int(steps, "steps", 0, MAX_ITERATIONS)
        return refine_motions(self, keysets, samples, steps, opts)

    def export_onnx(self, out_dir: Union[str, os.PathLike], steps: Optional[int] = None, cfg: Optional[float] = None,
                    opset: int = 17, overwrite: bool = False) -> Path:
        """Write this model as ONNX for runtimes without Python (``rust/ninb-runtime``, docs/runtime.md):
        the CFG denoiser step, the decoder and ``manifest.json`` (:func:`ninb.export.export_onnx`).
        ``steps`` defaults to the model's default sampler's, ``cfg`` to its scale for method
        ``none``; ``opset`` 17 or 15 (Unity). Returns the manifest's path."""
        from .export import export_onnx

        return export_onnx(self, out_dir, steps=steps, cfg=cfg, opset=opset, overwrite=overwrite)

    def refine(self, keyframes: Keyframes, motions: Sequence[Motion], steps: int = 100,
               threads: Union[None, int, str] = None, guidance: GuidanceArg = None) -> List[Motion]:
        """:meth:`refine_batch` for one keyframe set: ``motions`` refined towards ``keyframes``."""
        if not isinstance(keyframes, Keyframes):
            raise KeyframeError(f"keyframes: expected ninb.Keyframes, got {type(keyframes).__name__}")
        return self.refine_batch([keyframes], [motions], steps, threads, guidance)[0]
