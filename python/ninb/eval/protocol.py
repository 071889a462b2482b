"""The evaluation protocol behind the paper's Tables 1-2: settings x methods x repeats.

For every keyframe setting (:mod:`ninb.eval.settings`) and method, and for each of R repeats:

1. take the evaluated windows of the split (canonical 128-frame windows of a prepared cache);
2. draw the setting's keyframe mask for the repeat (seeded; the same masks for every method);
3. hand the keyframes (non-key frames blanked: identity rotations, zero root) to
   ``pipe.sample_windows(key_rot, key_root, key_mask, method, steps=..., cfg=..., seed=...)``
   in batches (the same seeds for every method);
4. score the outputs: evaluator embedding and logits, and global joint positions by FK with the
   data's skeleton, then

   ============================ ============================================================
   ``fid``                      Fréchet distance of the outputs' embeddings to the embeddings
                                of *all* windows of the split (the reference, computed once)
   ``diversity``                300 random pairs of the outputs
   ``multimodality``            per condition (window + keyframes), ``mm_repeats`` outputs with
                                different noise, 10 pairs each; ``mm_conditions`` conditions
   ``accuracy_top1/top3``       evaluator content accuracy against the window's content label
                                (matched by name; windows whose label the evaluator does not
                                know are left out, and with none known the metric is omitted)
   ``keyframe_error``           metres, mean over keyframes of the mean joint error
   ``foot_skating_paper``       :func:`ninb.metrics.foot_skating_ratio` presets ``paper`` and
   ``foot_skating_condmdi``     ``condmdi`` on the distal foot joints (toes; :func:`skating_joints`),
                                mean over windows
   ``peak_jerk``, ``auj``       FlowMDM, m/frame^3 at 30 fps; AUJ's reference is the split's
                                average per-frame jerk over real frames (``config.reference_jerk``)
   ``mpjpe``                    metres, to the ground-truth window
   ============================ ============================================================

5. report each metric as mean and ``1.96 std / sqrt(R)`` over the repeats.

Method ``real`` scores the ground-truth windows themselves (no keyframe error, MPJPE or
multimodality: they do not apply); ``slerp`` is deterministic, so its multimodality is omitted.

Protocols (parameters are also written to ``config.params`` of the results):

========== ======================================================================================
``paper``  all windows of the split, 10 repeats, 1000 sampling steps, cfg 1.2, multimodality on
           100 conditions x 10 samples; every method with the pipeline's own guidance settings
           (latent-opt 600 Adam steps, DNO 300 steps through a 10-step ODE)
``quick``  16 windows (a fixed seeded subset of the split), 2 repeats, 20 sampling steps, cfg 1.2,
           multimodality on 4 conditions x 2 samples: 48 generated windows per (setting, method),
           1,920 for all 5 settings x 8 generative methods; the optimisation baselines are cut
           down (latent-opt ``lo_steps=50``; DNO ``dno_steps=5``, ``dno_ode_steps=4``) so that
           the whole table fits a 30-minute CPU budget (docs/evaluation.md).
========== ======================================================================================

The work is split into tasks (:func:`protocol_tasks`): per (setting, method, repeat) one per
batch of windows and one for the multimodality samples. Their inputs depend only on the
parameters and the task's key, so an engine (:mod:`ninb.eval.engines`: this process, or Ray
workers) may run them in any order and place. A finished task's per-window records go to
``OUT.d/<task>.npz`` (listed in ``config.pending_tasks``); once every task of a (setting, method)
is done its entry is computed from them, written to ``out_path`` (JSON, atomically) and the
task files are removed; ``config.timings`` holds the sum of its tasks' seconds. With ``resume``
the finished entries and tasks of an existing file made with the same parameters are kept and
skipped. The file's shape is fixed:
``{"settings": {SETTING: {METHOD: {METRIC: {"mean": x, "ci95": y}}}}, "config": {...}}``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

from ..errors import NinbError, NinbValueError
from .._config import SEED_MAX, StrictConfig, option
from ..data.windows import WindowDataset
from ..motion import same_fps
from .scores import accuracy_topk, diversity, fid, gaussian_stats, mean_ci, multimodality
from .engines import LocalEngine
from .report import resume_results
from .settings import METHODS, default_methods, METRICS, SETTING_NAMES, get_setting
from .tasks import Task

__all__ = ["skating_joints", "METHODS", "METRICS", "ProtocolParams", "PROTOCOLS", "PROTOCOL_METHOD_KWARGS", "protocol_params", "run_protocol",
           "window_positions", "reference_jerk"]

DETERMINISTIC = {"real", "slerp"}
NOT_FOR_REAL = {"keyframe_error", "mpjpe", "multimodality"}


@dataclass(frozen=True)
class ProtocolParams(StrictConfig):
    """The sizes of one evaluation protocol (checked on construction)."""

    name: str
    n_windows: Optional[int] = option(lo=1)  # None: every window of the split
    repeats: int = option(lo=1, hi=100_000)
    steps: int = option(lo=1, hi=100_000)
    cfg: float = option(1.2, lo=0.0)
    mm_conditions: int = option(8, lo=0)
    mm_repeats: int = option(4, lo=0)
    mm_pairs: int = option(10, lo=0)
    diversity_pairs: int = option(300, lo=0)
    batch_size: int = option(64, lo=1, hi=1_000_000)
    seed: int = option(0, lo=0, hi=SEED_MAX)


PROTOCOLS: Dict[str, ProtocolParams] = {
    "paper": ProtocolParams("paper", None, 10, 1000, mm_conditions=100, mm_repeats=10),
    "quick": ProtocolParams("quick", 16, 2, 20, mm_conditions=4, mm_repeats=2),
}

#: Keyword arguments of ``sample_windows`` per method that a protocol applies unless the caller
#: overrides them (the quick protocol's cut-down optimisation baselines).
PROTOCOL_METHOD_KWARGS: Dict[str, Dict[str, dict]] = {
    "paper": {},
    "quick": {"latent-opt": {"lo_steps": 50}, "dno": {"dno_steps": 5, "dno_ode_steps": 4}},
}


def protocol_params(protocol: str, overrides: Optional[dict] = None) -> ProtocolParams:
    if protocol not in PROTOCOLS:
        raise NinbValueError(f"--protocol: expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    p = PROTOCOLS[protocol]
    if overrides:
        unknown = set(overrides) - set(ProtocolParams.__dataclass_fields__)
        if unknown:
            raise NinbValueError(f"protocol overrides: unknown parameter(s) {sorted(unknown)}")
        p = replace(p, **{k: v for k, v in overrides.items() if v is not None})
    if p.repeats < 1 or p.steps < 1 or p.batch_size < 1:
        raise NinbValueError(f"protocol {p.name}: repeats, steps and batch_size must be >= 1 ({p})")
    if p.mm_conditions > 0 and p.mm_repeats < 2:
        raise NinbValueError(f"protocol {p.name}: multimodality needs mm_repeats >= 2")
    return p


def window_positions(local_rot, root_pos, offsets, parents, batch: int = 2048) -> np.ndarray:
    """Global joint positions (N, T, J, 3) float32 metres by (native) FK, in chunks."""
    from ..kinematics import forward_kinematics

    lr = local_rot.detach().cpu().numpy() if torch.is_tensor(local_rot) else np.asarray(local_rot)
    rp = root_pos.detach().cpu().numpy() if torch.is_tensor(root_pos) else np.asarray(root_pos)
    off = offsets.detach().cpu().numpy() if torch.is_tensor(offsets) else np.asarray(offsets)
    out = [forward_kinematics(lr[i:i + batch].astype(np.float32), rp[i:i + batch].astype(np.float32),
                              off.astype(np.float64), parents)[0] for i in range(0, lr.shape[0], batch)]
    return np.concatenate(out) if out else np.zeros((0,) + lr.shape[1:3] + (3,), np.float32)


def reference_jerk(ds: WindowDataset, offsets: torch.Tensor, batch: int = 512) -> float:
    """The split's average per-frame jerk (m/frame^3), over frames whose 4-frame stencil is real."""
    from ..metrics import jerk

    total, count = 0.0, 0
    for i in range(0, len(ds), batch):
        pos = window_positions(ds.local_rot[i:i + batch], ds.root_pos[i:i + batch], offsets, ds.skeleton.parents)
        j = np.asarray(jerk(pos), dtype=np.float64)  # (b, T-3)
        valid = ds.valid[i:i + batch].numpy()
        m = np.arange(j.shape[1])[None, :] + 3 < valid[:, None]
        total += float(j[m].sum())
        count += int(m.sum())
    if count == 0:
        raise NinbError(f"split {ds.split}: no window has 4 real frames; cannot compute the reference jerk")
    return total / count


def skating_joints(parents, feet: Sequence[int]) -> List[int]:
    """The distal joints of the foot set (toes when feet and toes are listed): one per foot, the
    joints nearest the ground, as HumanML3D's feet 10/11 are. ``mode="both"`` needs every listed
    joint in contact, which an ankle 12 cm above the floor never is."""
    feet = [int(f) for f in feet]
    par = [int(p) for p in np.asarray(parents)]
    leaves = [f for f in feet if not any(par[g] == f for g in feet)]
    return leaves or feet


def _label_map(data_labels: Sequence[str], model_labels: Sequence[str], values: np.ndarray) -> np.ndarray:
    """Data label indices -> the evaluator's indices by name (-1 where the evaluator lacks the label)."""
    lut = np.array([list(model_labels).index(n) if n in model_labels else -1 for n in data_labels] or [-1])
    return lut[np.asarray(values, dtype=np.int64)]


def _accuracy(logits: np.ndarray, labels: np.ndarray, k: int) -> Optional[float]:
    known = labels >= 0
    return accuracy_topk(logits[known], labels[known], k) if known.any() else None


def _atomic_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def _fingerprint(params: ProtocolParams, split: str, idx: np.ndarray, n_split: int, kwargs: dict) -> str:
    h = hashlib.sha256(json.dumps({"params": asdict(params), "split": split, "n": n_split, "kwargs": kwargs},
                                  sort_keys=True).encode())
    h.update(np.ascontiguousarray(idx, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def _sample(pipe, gt_rot: torch.Tensor, gt_root: torch.Tensor, mask: np.ndarray, method: str, p: ProtocolParams,
            seed: int, kwargs: dict):
    """Blank the non-key frames, call ``pipe.sample_windows`` in batches, return (rot, root) tensors."""
    m = torch.from_numpy(mask)
    ident = torch.zeros_like(gt_rot)
    ident[..., 3] = 1.0
    key_rot = torch.where(m[:, :, None, None], gt_rot, ident)
    key_root = torch.where(m[:, :, None], gt_root, torch.zeros_like(gt_root))
    rots, roots = [], []
    for c, i in enumerate(range(0, gt_rot.shape[0], p.batch_size)):
        sl = slice(i, i + p.batch_size)
        r, t = pipe.sample_windows(key_rot[sl], key_root[sl], m[sl], method, steps=p.steps, cfg=p.cfg,
                                   seed=seed + c, **kwargs)
        r, t = torch.as_tensor(r).detach().cpu().float(), torch.as_tensor(t).detach().cpu().float()
        if r.shape != gt_rot[sl].shape or t.shape != gt_root[sl].shape:
            raise NinbError(f"method {method}: sample_windows returned {tuple(r.shape)}, {tuple(t.shape)}; "
                            f"expected {tuple(gt_rot[sl].shape)}, {tuple(gt_root[sl].shape)}")
        rots.append(r)
        roots.append(t)
    return torch.cat(rots), torch.cat(roots)


def _score(evaluator, rot, root, offsets, parents, batch: int = 512):
    s = evaluator.score(rot, root, batch=batch)
    return s, window_positions(rot, root, offsets, parents)


def protocol_tasks(cells: Sequence[tuple], n: int, p: ProtocolParams) -> List[Task]:
    """The tasks of the (setting, method) ``cells`` of a ``quick``/``paper`` run, in the order the
    local engine runs them: per repeat, one task per batch of ``batch_size`` windows (``w<c>``,
    sampled with seed ``sample_seed + c`` as one ``sample_windows`` call) and, for the generative
    methods, one for the multimodality samples (``mm``). The variant is always ``paper`` (this
    protocol has no refinement rows)."""
    chunks = -(-n // p.batch_size)
    out: List[Task] = []
    for s, m in cells:
        for r in range(p.repeats):
            out += [Task(s, m, "paper", r, f"w{c}") for c in range(chunks)]
            if m not in DETERMINISTIC and min(p.mm_conditions, n) > 0:
                out.append(Task(s, m, "paper", r, "mm"))
    return out


def _seeds(p: ProtocolParams, setting: str, repeat: int):
    """(mask seed, sample seed) of a (setting, repeat): the same for every method."""
    s_index = SETTING_NAMES.index(setting)
    return p.seed + 100_003 * repeat + 1_009 * s_index, p.seed + 10_007 * repeat + 101 * s_index + 1


@dataclass
class ProtocolTaskSpec:
    """What a worker needs besides the models to run tasks of a ``quick``/``paper`` run (picklable:
    :mod:`ninb.eval.engines` ships it to Ray workers)."""

    p: ProtocolParams
    method_kwargs: Dict[str, dict]
    gt_rot: np.ndarray  # (n, T, J, 4) float32, the evaluated windows
    gt_root: np.ndarray  # (n, T, 3) float32
    offsets: np.ndarray  # (J, 3) float32
    parents: np.ndarray
    feet: List[int]
    fps: float

    def build(self, pipe, evaluator) -> "_ProtocolRunner":
        return _ProtocolRunner(self, pipe, evaluator)


class _ProtocolRunner:
    """Runs one task: sample its windows (or the multimodality tiles), score them, and return the
    per-window records the cell's table is aggregated from (:func:`_cell_entry`)."""

    def __init__(self, spec: ProtocolTaskSpec, pipe, evaluator) -> None:
        self.spec, self.pipe, self.evaluator = spec, pipe, evaluator
        self.gt_rot, self.gt_root = torch.from_numpy(spec.gt_rot), torch.from_numpy(spec.gt_root)
        self.offsets = torch.from_numpy(spec.offsets)
        self.gt_pos = window_positions(self.gt_rot, self.gt_root, self.offsets, spec.parents)
        self._masks: Dict[tuple, np.ndarray] = {}

    def mask(self, setting: str, repeat: int) -> np.ndarray:
        if (setting, repeat) not in self._masks:
            n, frames = self.gt_rot.shape[:2]
            self._masks[setting, repeat] = get_setting(setting).mask(n, frames, seed=_seeds(self.spec.p, setting, repeat)[0])
        return self._masks[setting, repeat]

    def __call__(self, task: Task) -> Dict[str, np.ndarray]:
        from .. import metrics as M

        sp, p, m = self.spec, self.spec.p, task.method
        mask = self.mask(task.setting, task.repeat)
        sample_seed = _seeds(p, task.setting, task.repeat)[1]
        kw = dict(sp.method_kwargs.get(m, {}))
        if task.part == "mm":
            # the first n_mm windows with this repeat's keyframes, mm_repeats noise draws each
            n_mm = min(p.mm_conditions, self.gt_rot.shape[0])
            tile = torch.arange(n_mm).repeat(p.mm_repeats)  # (reps * n_mm,), repeat-major
            mrot, mroot = _sample(self.pipe, self.gt_rot[tile], self.gt_root[tile], mask[tile.numpy()], m, p,
                                  sample_seed + 500_000, kw)
            return {"embedding": self.evaluator.score(mrot, mroot)["embedding"]}
        c = int(task.part[1:])
        sl = slice(c * p.batch_size, (c + 1) * p.batch_size)
        if m == "real":
            rot, root = self.gt_rot[sl], self.gt_root[sl]
        else:
            rot, root = _sample(self.pipe, self.gt_rot[sl], self.gt_root[sl], mask[sl], m, p, sample_seed + c, kw)
        sc, pos = _score(self.evaluator, rot, root, self.offsets, sp.parents)
        rec = {"embedding": sc["embedding"], "content_logits": sc["content_logits"],
               "skate_paper": M.foot_skating_ratio(pos, sp.feet, sp.fps, preset="paper"),
               "skate_condmdi": M.foot_skating_ratio(pos, sp.feet, sp.fps, preset="condmdi"), "jerk": M.jerk(pos)}
        if m != "real":
            rec["keyframe_error"] = M.keyframe_error(pos, self.gt_pos[sl], mask[sl])
            rec["mpjpe"] = M.mpjpe(pos, self.gt_pos[sl])
        return rec


def _cell_entry(method: str, recs: Dict[str, Dict[str, np.ndarray]], p: ProtocolParams, n: int, ref_stats,
                labels: np.ndarray, ref_jerk: float) -> Dict[str, dict]:
    """A (setting, method) cell's metrics from its tasks' records (keyed ``r<repeat>/<part>``):
    per repeat the window records are joined and scored as one set, then mean and ci95 over the
    repeats. Peak jerk and AUJ are :func:`ninb.metrics.peak_jerk` / :func:`~ninb.metrics.auj` on
    the joined per-window jerk."""
    vals: Dict[str, List[float]] = {k: [] for k in METRICS}
    chunks = -(-n // p.batch_size)
    n_mm = min(p.mm_conditions, n)
    for r in range(p.repeats):
        parts = [recs[f"r{r}/w{c}"] for c in range(chunks)]
        cat = {k: np.concatenate([x[k] for x in parts]) for k in parts[0]}
        emb = cat["embedding"]
        vals["fid"].append(fid(emb, ref_stats))
        vals["diversity"].append(diversity(emb, p.diversity_pairs, seed=p.seed + r))
        if (labels >= 0).any():
            vals["accuracy_top1"].append(_accuracy(cat["content_logits"], labels, 1))
            vals["accuracy_top3"].append(_accuracy(cat["content_logits"], labels, 3))
        vals["foot_skating_paper"].append(float(np.mean(cat["skate_paper"])))
        vals["foot_skating_condmdi"].append(float(np.mean(cat["skate_condmdi"])))
        curve = cat["jerk"].mean(axis=0)
        vals["peak_jerk"].append(float(curve.max()))
        vals["auj"].append(float(np.abs(curve.astype(np.float64) - np.float64(ref_jerk)).sum()))
        if method != "real":
            vals["keyframe_error"].append(float(np.mean(cat["keyframe_error"])))
            vals["mpjpe"].append(float(np.mean(cat["mpjpe"])))
        if method not in DETERMINISTIC and n_mm > 0:
            e = recs[f"r{r}/mm"]["embedding"].reshape(p.mm_repeats, n_mm, -1).transpose(1, 0, 2)
            vals["multimodality"].append(multimodality(e, p.mm_pairs, seed=p.seed + r))
    return {k: mean_ci(v) for k, v in vals.items() if v}


def _ordered(table: Dict[str, Dict[str, dict]], settings: Sequence[str], methods: Sequence[str]) -> Dict[str, Dict[str, dict]]:
    """The results table with settings and methods in the requested order (then any others, as
    they were), whatever order an engine finished the cells in."""
    def order(keys, want):
        return sorted(keys, key=lambda k: (want.index(k) if k in want else len(want), list(keys).index(k)))

    return {s: {m: table[s][m] for m in order(table[s], list(methods))} for s in order(table, list(settings))}


def _check_data(pipe, ds: WindowDataset, data_dir, strict_normalisation: bool) -> None:
    sk = getattr(pipe, "skeleton", None)
    if sk is not None and (list(sk.names) != list(ds.skeleton.names)
                           or list(np.asarray(sk.parents)) != list(np.asarray(ds.skeleton.parents))):
        raise NinbError(f"--data: {data_dir} has skeleton {ds.skeleton.names[:4]}... ({ds.skeleton.n_joints} joints), "
                        f"the model {list(sk.names)[:4]}... ({len(sk.names)} joints); one skeleton per model")
    fps = float(getattr(pipe, "fps", 30.0))
    if not same_fps(fps, 30.0):
        raise NinbError(f"model runs at {fps} fps; the protocol's windows are 30 fps")
    if not strict_normalisation:
        vae = getattr(pipe, "vae", None)
        if vae is None:
            raise NinbError("data_override_normalisation_from_model=False needs pipe.vae to compare statistics")
        for k in ("local_mean", "local_std", "global_mean", "global_std"):
            a = np.asarray(getattr(vae, k).detach().cpu() if torch.is_tensor(getattr(vae, k)) else getattr(vae, k))
            if k not in ds.stats or a.shape != ds.stats[k].shape or not np.allclose(a, ds.stats[k], rtol=1e-4, atol=1e-5):
                raise NinbError(f"--data: {data_dir}/stats.safetensors {k} differs from the model's; the data was "
                                "not prepared from the model's training pool")


def run_protocol(
    pipe,
    evaluator,
    data_dir: os.PathLike,
    split: str = "test",
    protocol: str = "quick",
    settings: Optional[Sequence[str]] = None,
    methods: Optional[Sequence[str]] = None,
    out_path: os.PathLike = "results.json",
    resume: bool = True,
    progress: bool = True,
    data_override_normalisation_from_model: bool = True,
    params: Optional[dict] = None,
    method_kwargs: Optional[Dict[str, dict]] = None,
    model_name: Optional[str] = None,
    evaluator_name: Optional[str] = None,
    log: Optional[Callable[[str], None]] = None,
    engine=None,
) -> dict:
    """Run the protocol and return the results document (also written to ``out_path``).

    ``pipe`` has ``sample_windows`` (see module docstring), ``skeleton`` and ``fps``; ``evaluator``
    is a :class:`ninb.models.evaluator.Evaluator`. Normalisation always comes from the models (the
    evaluator's and the pipeline's own statistics); the data's ``stats.safetensors`` is not used.
    With ``data_override_normalisation_from_model=False`` the data's statistics must in addition
    equal the model's VAE statistics (a check that the data comes from the model's training pool).
    ``params`` overrides fields of the protocol's :class:`ProtocolParams`; ``method_kwargs`` maps a
    method to extra keyword arguments of ``sample_windows``. ``engine`` runs the tasks
    (:mod:`ninb.eval.engines`; default: this process, with ``pipe`` and ``evaluator``).
    """
    t_all = time.time()
    p = protocol_params(protocol, params)
    settings = list(settings or SETTING_NAMES)
    methods = list(methods or default_methods(pipe))
    for s in settings:
        get_setting(s)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise NinbValueError(f"--methods: unknown {bad} (known: {', '.join(METHODS)})")
    base_kwargs = PROTOCOL_METHOD_KWARGS.get(p.name, {})
    method_kwargs = {m: {**base_kwargs.get(m, {}), **(method_kwargs or {}).get(m, {})}
                     for m in set(base_kwargs) | set(method_kwargs or {})}
    say = log or (lambda msg: None)

    ds = WindowDataset(data_dir, split)
    if len(ds) < 2:
        raise NinbError(f"--data: split {split} of {data_dir} has {len(ds)} windows; the protocol needs at least 2")
    _check_data(pipe, ds, data_dir, data_override_normalisation_from_model)
    frames = int(ds.local_rot.shape[1])
    parents = ds.skeleton.parents
    offsets = torch.tensor(ds.skeleton.offsets, dtype=torch.float32)
    feet = skating_joints(parents, ds.manifest.get("feet") or ds.skeleton.foot_joints())
    fps = 30.0

    n = len(ds) if p.n_windows is None else min(p.n_windows, len(ds))
    idx = np.sort(np.random.default_rng(p.seed).permutation(len(ds))[:n])
    fingerprint = _fingerprint(p, split, idx, len(ds), method_kwargs)
    out_path = Path(out_path)

    doc = resume_results(out_path, {"fingerprint": fingerprint},
                         "results of other protocol parameters or data") if resume else None
    if doc is not None:
        say(f"resuming {out_path}: {sum(len(v) for v in doc.get('settings', {}).values())} entries done")

    man = ds.manifest
    all_content = _label_map(man.get("content_labels", []), evaluator.content_labels, ds.content.numpy())
    all_style = _label_map(man.get("style_labels", []), evaluator.style_labels, ds.style.numpy())
    if doc is None:
        t0 = time.time()
        ref = evaluator.score(ds.local_rot, ds.root_pos)
        ref_jerk = reference_jerk(ds, offsets)
        doc = {"settings": {}, "config": {
            "protocol": p.name, "params": asdict(p), "split": split, "data": str(data_dir),
            "model": model_name, "evaluator": evaluator_name, "embedding_size": int(ref["embedding"].shape[1]),
            "windows_in_split": len(ds), "windows_evaluated": n, "window_indices": idx.tolist(),
            "frames": frames, "fps": fps, "skating_joints": [ds.skeleton.names[f] for f in feet], "reference_jerk": ref_jerk,
            "reference_jerk_units": "m/frame^3 (per-frame third difference at 30 fps)",
            "fid_reference": f"evaluator embeddings of all {len(ds)} windows of the {split} split",
            "real_split_accuracy": {
                "content_top1": _accuracy(ref["content_logits"], all_content, 1),
                "content_top3": _accuracy(ref["content_logits"], all_content, 3),
                "style_top1": _accuracy(ref["style_logits"], all_style, 1)},
            "normalisation": "from the models (evaluator and pipeline statistics); data stats unused",
            "method_kwargs": method_kwargs, "fingerprint": fingerprint, "timings": {}, "host": platform.node(),
            "torch_threads": torch.get_num_threads(), "reference_seconds": round(time.time() - t0, 2),
        }}
        ref_stats = gaussian_stats(ref["embedding"])
    else:
        ref_stats = None
    cfgd = doc["config"]
    cfgd["settings_requested"], cfgd["methods_requested"] = settings, methods
    ref_jerk = float(cfgd["reference_jerk"])
    _atomic_json(out_path, doc)

    todo = [(s, m) for s in settings for m in methods if m not in doc["settings"].get(s, {})]
    if todo and ref_stats is None:
        ref_stats = gaussian_stats(evaluator.score(ds.local_rot, ds.root_pos)["embedding"])

    labels = all_content[idx]  # by name in the evaluator's vocabulary; -1 = unknown to it
    spec = ProtocolTaskSpec(p, method_kwargs, ds.local_rot[torch.from_numpy(idx)].float().numpy(),
                            ds.root_pos[torch.from_numpy(idx)].float().numpy(), offsets.numpy(), np.asarray(parents),
                            list(feet), fps)
    # finished tasks of unfinished cells: config.pending_tasks (id -> seconds, file in OUT.d/); a
    # cell's task files are removed once its entry is in the table
    store = Path(f"{out_path}.d")
    pending: Dict[str, dict] = cfgd.setdefault("pending_tasks", {})
    cells = {cell: protocol_tasks([cell], n, p) for cell in todo}
    left = {cell: {t.id for t in ts if not (t.id in pending and (store / pending[t.id]["file"]).is_file())}
            for cell, ts in cells.items()}
    runs = [t for cell in todo for t in cells[cell] if t.id in left[cell]]
    engine = engine if engine is not None else LocalEngine(pipe, evaluator)
    cfgd["engine"] = engine.name

    def finish(cell) -> None:
        s, m = cell
        recs = {}
        for t in cells[cell]:
            with np.load(store / pending[t.id]["file"]) as z:
                recs[f"r{t.repeat}/{t.part}"] = {k: z[k] for k in z.files}
        entry = _cell_entry(m, recs, p, n, ref_stats, labels, ref_jerk)
        doc["settings"].setdefault(s, {})[m] = entry
        doc["settings"] = _ordered(doc["settings"], settings, methods)
        cfgd["timings"].setdefault(s, {})[m] = round(sum(pending[t.id]["seconds"] for t in cells[cell]), 2)
        files = [store / pending.pop(t.id)["file"] for t in cells[cell]]
        _atomic_json(out_path, doc)
        for f in files:
            f.unlink(missing_ok=True)
        say(f"{s} {m}: " + ", ".join(f"{k} {v['mean']:.4g}" for k, v in entry.items()))

    from tqdm import tqdm

    bar = tqdm(total=len(runs), desc="eval", unit="task", disable=not progress)

    def on_result(task: Task, rec: Dict[str, np.ndarray], info: dict) -> None:
        f = store / (task.id.replace("/", "__") + ".npz")
        store.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f".{f.name}.tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **rec)
        os.replace(tmp, f)
        pending[task.id] = {**info, "file": f.name}
        _atomic_json(out_path, doc)
        bar.set_postfix_str(task.id)
        bar.update(1)
        cell = (task.setting, task.method)
        left[cell].discard(task.id)
        if not left[cell]:
            finish(cell)

    try:
        for cell in todo:  # cells whose every task had finished before (a run stopped just before its table)
            if not left[cell]:
                finish(cell)
        engine.run(spec, runs, on_result, workdir=store)
    finally:
        bar.close()
    if not pending:
        cfgd.pop("pending_tasks", None)
        if store.is_dir() and not any(store.iterdir()):
            store.rmdir()
    cfgd["last_run_seconds"] = round(time.time() - t_all, 2)
    _atomic_json(out_path, doc)
    return doc
