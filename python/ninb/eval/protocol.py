"""The evaluation protocol (``ninb eval``): numbers that mean what they say.

Its sizes are a :class:`~ninb.eval.tasks.ProtocolParams`, one of the presets ``standard``,
``paper`` or ``quick`` (:data:`~ninb.eval.tasks.PROTOCOLS`) with any field overridden. With the
``standard`` preset:

* every window of the split (408 test windows of the Bandai cache); R = 3 repeats; 100 DDIM steps,
  each method at the model's CFG scale, fp32 denoiser;
* keyframes posed the user's way: each condition is the ground-truth window as a world-space
  :class:`ninb.Keyframes` (the window's poses at the setting's key frames) run through
  :meth:`ninb.InBetweener.inbetween_batch`, which canonicalises at the **first key** and maps the
  result back; every metric is computed on the returned world-space motion;
* keys only on a clip's real frames (``keys_on_real_frames``): a window cut from a clip shorter
  than 128 frames ends in a padded tail (the clip's last frame repeated, as ``ninb data prepare``
  stores it); its Start/End end keys are the clip's last frames, its random keys are drawn among its
  frames, and every method's output past the clip's end is padded the same way before scoring
  (:func:`pad_tails`), as the real window and the FID reference hold it there;
* every method at its published budget (DNO 300 iterations through a 10-step ODE, latent-opt
  600 Adam steps; these two on a seeded subset of ``subset_windows`` windows, stated in the
  results; DNO also on ``dno_repeats`` repeats and without multimodality), each as up to three
  rows: ``paper`` (no refinement; IMG's ``final_inner_steps`` off), ``refine`` (the same samples
  after the same ``refine_steps`` keyframe-refinement post-process,
  :meth:`ninb.InBetweener.refine_batch`: like for like, and no second sampling pass) and
  ``default`` (the method as a user calls it, the model card's sampler and guidance);
* scores against the **training split** (:mod:`ninb.eval.reference`): FID and KID of the
  evaluator embeddings; calibrated foot skating (:mod:`ninb.contacts`); jerk over valid
  (non-padded) frames only; multimodality on ``mm_conditions`` x ``mm_samples``; the
  sample-spread ratio.

Work is split into tasks (:mod:`ninb.eval.tasks`); this module runs a shard of them (through an
engine, :mod:`ninb.eval.engines`: this process or Ray workers) and writes per-window records,
:mod:`ninb.eval.merge` turns the records of all shards into the table.
A shard's output is ``OUT.json`` (parameters, fingerprint, finished tasks with their seconds)
and ``OUT.json.d/`` (one ``.npz`` of per-window records per task). Both are written after every
task, so an interrupted shard resumes where it stopped.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from .._files import atomic_write, sha256_file, write_json_atomic
from ..errors import NinbValueError
from .reference import REFERENCE_FILE, ReferenceStats, evaluator_files, load_reference
from .engines import LocalEngine
from .merge import FORMAT
from .report import resume_results
from .settings import METHODS, default_methods, get_setting
from .tasks import (STANDARD_SETTINGS, run_fingerprint, VARIANTS, ProtocolParams, Task, build_tasks, chunk_windows, method_chunk,
                    protocol_params, repeat_mask, sampling_task, sampling_tasks, shard_tasks, window_seeds)
from .windows import check_data, window_positions

__all__ = ["split_windows", "run_protocol", "build_conditions", "task_kwargs", "score_windows", "pad_tails", "FORMAT"]



def split_windows(n_split: int, n: int, p: ProtocolParams) -> np.ndarray:
    """Indices into the split of the evaluated windows: all, or a seeded subset of ``n`` (sorted);
    task window indices are positions in this list."""
    if n >= n_split:
        return np.arange(n_split)
    return np.sort(np.random.default_rng(p.seed).choice(n_split, n, replace=False))


def task_kwargs(method: str, p: ProtocolParams) -> dict:
    """``inbetween_batch`` guidance overrides of a method: published budgets, no refinement inside
    sampling (the refine rows refine these samples afterwards), fp32."""
    kw = {"final_inner_steps": None, "refine_steps": 0, "denoiser_precision": p.precision}
    if method == "dno":
        kw.update(dno_steps=p.dno_steps, dno_ode_steps=p.dno_ode_steps)
    if method == "latent-opt":
        kw["lo_steps"] = p.lo_steps
    return kw


def build_conditions(local_rot: np.ndarray, root_pos: np.ndarray, mask: np.ndarray, skeleton, fps: float = 30.0):
    """World-space keyframe sets of ground-truth windows: (B, T, J, 4), (B, T, 3), (B, T) mask ->
    one :class:`ninb.Keyframes` per window (its poses at the masked frames)."""
    from ..keyframes import Keyframes

    out = []
    for i in range(mask.shape[0]):
        f = np.flatnonzero(mask[i])
        out.append(Keyframes(skeleton, f, np.asarray(local_rot[i, f], np.float64), np.asarray(root_pos[i, f], np.float64),
                             fps))
    return out


def _sample(pipe, keysets, n_samples: int, method: str, p: ProtocolParams, seeds: List[int], frames: int,
            variant: str = "paper") -> list:
    """``n_samples`` Motions per keyframe set (``inbetween_batch``'s lists): at the protocol's steps,
    scale and budgets, or (``variant="default"``) as a user's call with the model card's defaults."""
    # sets per call: a method's chunk of samples (each set's noise comes from its own seed, so the
    # grouping does not change the samples)
    g = max(1, method_chunk(method, p) // n_samples)
    options = {} if variant == "default" else {"steps": p.steps, "cfg": p.cfg, "guidance": task_kwargs(method, p)}
    out = []
    for i in range(0, len(keysets), g):
        out += pipe.inbetween_batch(keysets[i:i + g], length=frames, n_samples=n_samples, method=method,
                                    seeds=seeds[i:i + g], batch_invariant=False, rig=None, **options)
    return out


def _refine(pipe, keysets, outs: list, p: ProtocolParams) -> list:
    """The refine rows' post-process on ``outs`` (the paper samples), in chunks."""
    g = max(1, p.chunk // max(1, len(outs[0])))
    res = []
    for i in range(0, len(keysets), g):
        res += pipe.refine_batch(keysets[i:i + g], outs[i:i + g], steps=p.refine_steps)
    return res


def _arrays(outs: list) -> Tuple[np.ndarray, np.ndarray]:
    """Motions per set -> arrays (B * n_samples, T, J, 4), (B * n_samples, T, 3), set-major."""
    q = np.stack([m.local_rot for ms in outs for m in ms]).astype(np.float32)
    r = np.stack([m.root_pos for ms in outs for m in ms]).astype(np.float32)
    return q, r


def pad_tails(rot: np.ndarray, root: np.ndarray, valid: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Windows (B, T, ...) with every frame from ``valid[b]`` on replaced by frame ``valid[b] - 1``:
    the padding ``ninb data prepare`` gives a clip shorter than the window, so that a method's
    motion past the clip's end is scored as the real window and the FID reference hold it."""
    rot, root = rot.copy(), root.copy()
    for b, v in enumerate(np.asarray(valid, dtype=np.int64)):
        if 0 < v < rot.shape[1]:
            rot[b, v:] = rot[b, v - 1]
            root[b, v:] = root[b, v - 1]
    return rot, root


#: prefix of the refine sibling's records in a paper task's result (split off by ``run_protocol``)
REFINE_PREFIX = "refine:"


def score_windows(evaluator, ref: ReferenceStats, skeleton, rot, root, gt_pos, mask, valid) -> Dict[str, np.ndarray]:
    """Per-window records of generated windows against their ground truth (positions (B, T, J, 3))."""
    from .. import metrics as M
    from ..contacts import skating_ratio

    sc = evaluator.score(torch.from_numpy(rot), torch.from_numpy(root))
    offsets = torch.tensor(skeleton.offsets, dtype=torch.float32)
    pos = window_positions(rot, root, offsets, skeleton.parents).astype(np.float64)
    b, t = mask.shape
    rec = {"embedding": sc["embedding"].astype(np.float32), "content_logits": sc["content_logits"].astype(np.float32),
           "jerk": np.asarray(M.jerk(pos), np.float32), "valid": np.asarray(valid, np.int64)}
    vframe = np.arange(t)[None, :] < np.asarray(valid)[:, None]
    err = np.linalg.norm(pos - gt_pos, axis=-1).mean(-1)  # (B, T)
    rec["mpjpe"] = (err * vframe).sum(1) / vframe.sum(1)
    rec["keyframe_error"] = (err * mask).sum(1) / np.maximum(mask.sum(1), 1)
    for pre in ("paper", "condmdi"):
        rec[f"skate_{pre}"] = np.array([skating_ratio(pos[i:i + 1, :int(valid[i])], ref.calibration, preset=pre,
                                                      fps=30.0, skeleton=skeleton)[0] for i in range(b)])
    return rec


def spread_records(pos: np.ndarray, gt_pos: np.ndarray, mask: np.ndarray, valid: np.ndarray, s: int):
    """Per condition: mean pairwise joint distance between its ``s`` samples and mean distance of
    the samples to the ground truth, over valid non-keyframe frames (global positions).
    ``pos`` (C * s, T, J, 3) set-major, ``gt_pos`` (C, T, J, 3)."""
    c, t = mask.shape
    p = pos.reshape(c, s, t, -1, 3)
    free = (~mask) & (np.arange(t)[None, :] < valid[:, None])  # (C, T)
    w = free / np.maximum(free.sum(1, keepdims=True), 1)
    pair, to_gt = np.zeros(c), np.zeros(c)
    iu = np.triu_indices(s, 1)
    for k in range(c):
        d = np.linalg.norm(p[k][:, None] - p[k][None, :], axis=-1).mean(-1)  # (s, s, T)
        pair[k] = (d[iu] * w[k]).sum(-1).mean()
        to_gt[k] = (np.linalg.norm(p[k] - gt_pos[k][None], axis=-1).mean(-1) * w[k]).sum(-1).mean()
    return pair, to_gt


def _save_npz(path: Path, rec: Dict[str, np.ndarray]) -> None:
    with open(path, "wb") as f:  # a file object: np.savez would add ".npz" to a temporary name
        np.savez(f, **rec)


def task_file(out_path: Path, task: Task) -> Path:
    return Path(f"{out_path}.d") / (task.id.replace("/", "__") + ".npz")


@dataclass
class ProtocolTaskSpec:
    """What a worker needs besides the models to run protocol tasks (picklable:
    :mod:`ninb.eval.engines` ships it to Ray workers)."""

    p: ProtocolParams
    n: int
    skeleton: object
    ref: ReferenceStats
    gt_rot: np.ndarray  # (n, T, J, 4) the evaluated windows
    gt_root: np.ndarray  # (n, T, 3)
    valid: np.ndarray  # (n,)
    refine: bool = True  # also score the refine sibling of each paper task

    def build(self, pipe, evaluator) -> "_ProtocolRunner":
        return _ProtocolRunner(self, pipe, evaluator)


class _ProtocolRunner:
    """Runs one task: its windows' conditions through ``inbetween_batch``, scored against the
    ground truth; returns the task's per-window records (what ``OUT.json.d/<task>.npz`` holds)."""

    def __init__(self, spec: ProtocolTaskSpec, pipe, evaluator) -> None:
        self.spec, self.pipe, self.evaluator = spec, pipe, evaluator
        sk = spec.skeleton
        self.offsets = torch.tensor(sk.offsets, dtype=torch.float32)
        self.gt_pos = window_positions(spec.gt_rot, spec.gt_root, self.offsets, sk.parents).astype(np.float64)
        self._masks: Dict[Tuple[str, int], np.ndarray] = {}

    def __call__(self, task: Task) -> Dict[str, np.ndarray]:
        """Records of a paper or default task; with ``spec.refine`` also a paper task's refine sibling's, prefixed
        :data:`REFINE_PREFIX`, scored on the same samples after the refinement."""
        sp, p, sk, n, frames = self.spec, self.spec.p, self.spec.skeleton, self.spec.n, int(self.spec.gt_rot.shape[1])
        key = (task.setting, task.repeat)
        if key not in self._masks:
            self._masks[key] = repeat_mask(get_setting(task.setting).mask, n, frames, task.setting, task.repeat, p,
                                           valid=sp.valid)
        idx = chunk_windows(task, n, p)
        mask = self._masks[key][idx]
        valid = sp.valid[idx]
        base: Dict[str, np.ndarray] = {"windows": idx.astype(np.int64), "mask": mask}
        if task.method == "real":
            q, r = sp.gt_rot[idx].astype(np.float32), sp.gt_root[idx].astype(np.float32)
            return {**base, **score_windows(self.evaluator, sp.ref, sk, q, r, self.gt_pos[idx], mask, valid)}
        keys = build_conditions(sp.gt_rot[idx], sp.gt_root[idx], mask, sk)
        mm = task.part == "mm"
        s = p.mm_samples if mm else 1
        outs = _sample(self.pipe, keys, s, task.method, p, window_seeds(idx, task.setting, task.repeat, p, mm=mm), frames,
                       task.variant)
        refine = sp.refine and task.variant == "paper"
        variants = [("", outs)] + ([(REFINE_PREFIX, _refine(self.pipe, keys, outs, p))] if refine else [])
        rec: Dict[str, np.ndarray] = {}
        for prefix, o in variants:
            q, r = _arrays(o)
            if p.keys_on_real_frames:
                q, r = pad_tails(q, r, np.repeat(valid, s))
            if mm:
                part = {"embedding": self.evaluator.score(torch.from_numpy(q), torch.from_numpy(r))["embedding"].astype(np.float32)}
                pos = window_positions(q, r, self.offsets, sk.parents).astype(np.float64)
                part["pair_dist"], part["gt_dist"] = spread_records(pos, self.gt_pos[idx], mask, valid, s)
            else:
                part = score_windows(self.evaluator, sp.ref, sk, q, r, self.gt_pos[idx], mask, valid)
            rec.update({prefix + k: v for k, v in {**base, **part}.items()})
        return rec


def run_protocol(pipe, evaluator, evaluator_dir: os.PathLike, data_dir: os.PathLike, out_path: os.PathLike,
                 protocol: str = "standard", split: str = "test", settings: Optional[Sequence[str]] = None,
                 methods: Optional[Sequence[str]] = None, variants: Sequence[str] = VARIANTS,
                 shard: Tuple[int, int] = (1, 1), params: Optional[dict] = None, resume: bool = True,
                 model_name: str = "", log: Optional[Callable[[str], None]] = None,
                 max_tasks: Optional[int] = None, engine=None) -> dict:
    """Run this shard's tasks of the protocol; returns the shard document (also at ``out_path``).

    ``protocol`` names the preset (:data:`~ninb.eval.tasks.PROTOCOLS`) and ``params`` overrides
    its fields. ``max_tasks`` stops after that many new tasks (timing runs); the shard resumes
    later. ``engine`` runs the tasks (:mod:`ninb.eval.engines`; default: this process, with
    ``pipe`` and ``evaluator``). :func:`ninb.eval.merge.merge_shards` turns the shards into the table.
    """
    from ..data.windows import WindowDataset

    say = log or (lambda msg: None)
    p = protocol_params(protocol, params)
    settings = list(settings or STANDARD_SETTINGS)
    methods = list(methods or default_methods(pipe))
    for s in settings:
        get_setting(s)
    bad = [m for m in methods if m not in METHODS] + [v for v in variants if v not in VARIANTS]
    if bad:
        raise NinbValueError(f"--methods/--variants: unknown {bad} (methods: {', '.join(METHODS)}; variants: "
                             f"{', '.join(VARIANTS)})")
    ref = load_reference(evaluator_dir)
    ds = WindowDataset(data_dir, split)
    check_data(pipe, ds, data_dir)
    n = len(ds) if p.n_windows is None else min(p.n_windows, len(ds))
    sk = ds.skeleton
    tasks = build_tasks(settings, methods, n, p, variants)
    mine = shard_tasks(sampling_tasks(tasks), shard, n, p)  # balanced by estimated cost
    wanted: Dict[str, List[Task]] = {}  # sampling task id -> the tasks recorded from it
    for t in tasks:
        wanted.setdefault(sampling_task(t).id, []).append(t)
    n_records = sum(len(wanted[t.id]) for t in mine)
    # the scale each method samples with: the protocol's cfg, else the model's for the method
    cfg_by_method = {m: (p.cfg if p.cfg is not None else pipe.default_cfg(m)) for m in methods if m != "real"}
    fp = run_fingerprint(p, split, n, sha256_file(Path(evaluator_dir) / REFERENCE_FILE), model_name, settings, methods,
                      variants, cfg_by_method)
    out_path = Path(out_path)
    doc = resume_results(out_path, {"fingerprint": fp, "shard": list(shard)},
                         "another protocol run or shard") if resume else None
    if doc is None:
        doc = {"format": FORMAT, "config": {
            "protocol": protocol, "params": asdict(p), "split": split, "data": str(data_dir), "model": model_name,
            "evaluator": str(evaluator_dir), "evaluator_files": evaluator_files(evaluator_dir), "reference": ref.meta, "windows_in_split": len(ds), "windows": n,
            "window_indices": split_windows(len(ds), n, p).tolist(),
            "settings": settings, "methods": methods, "variants": list(variants), "cfg_by_method": cfg_by_method,
            "shard": list(shard),
            "tasks_total": len(tasks), "tasks_in_shard": n_records,
            "sampling_runs_in_shard": len(mine), "fingerprint": fp, "host": platform.node(),
            "torch_threads": torch.get_num_threads()}, "tasks": {}}
    done = doc["tasks"]
    write_json_atomic(out_path, doc)

    sel = torch.from_numpy(split_windows(len(ds), n, p))
    spec = ProtocolTaskSpec(p, n, sk, ref, ds.local_rot[sel].numpy(), ds.root_pos[sel].numpy(), ds.valid[sel].numpy(),
                            refine="refine" in variants)
    todo = [t for t in mine if not all(x.id in done and task_file(out_path, x).is_file() for x in wanted[t.id])]
    if max_tasks is not None:
        todo = todo[:max_tasks]
    engine = engine if engine is not None else LocalEngine(pipe, evaluator)
    doc["config"]["engine"] = engine.name

    def on_result(task: Task, rec: Dict[str, np.ndarray], info: dict) -> None:
        parts = {"sampled": {k: v for k, v in rec.items() if not k.startswith(REFINE_PREFIX)},
                 "refine": {k[len(REFINE_PREFIX):]: v for k, v in rec.items() if k.startswith(REFINE_PREFIX)}}
        for t in wanted[task.id]:  # the sampling task and/or its refine sibling, as requested
            part = parts["refine" if t.variant == "refine" else "sampled"]
            f = task_file(out_path, t)
            atomic_write(f, lambda tmp: _save_npz(tmp, part))
            n_idx = len(part["windows"])
            done[t.id] = {"seconds": info["seconds"], "cpu_seconds": info["cpu_seconds"], "load1": info["load1"],
                          "windows": int(n_idx), "samples": int(n_idx * (p.mm_samples if t.part == "mm" else 1)),
                          "file": f.name, "sampled_by": task.id}
            if engine.name != "local":
                done[t.id]["worker"] = info["worker"]
        write_json_atomic(out_path, doc)
        say(f"{task.id}: {len(rec['windows'])} windows in {info['seconds']:.1f} s "
            f"({len(done)}/{n_records} task records of this shard)")

    t0 = time.time()
    engine.run(spec, todo, on_result, workdir=Path(f"{out_path}.d"))
    doc["config"]["last_run_seconds"] = round(time.time() - t0, 2)
    write_json_atomic(out_path, doc)
    return doc
