"""The evaluation protocol's parameters (one class, three presets) and its task units: what one
worker computes, independent of the others.

Presets (:data:`PROTOCOLS`, ``ninb eval --protocol NAME``; any field can be overridden):

============ ==========================================================================================
``standard`` every window of the split, 3 repeats, 100 DDIM steps, each method at the model's CFG scale,
             multimodality and spread on 32 conditions x 4 samples, DNO and latent-opt at their published
             budgets on a seeded subset of 64 windows
``paper``    the paper's Tables 1-2: every window, 10 repeats, 1000 steps, cfg 1.2, multimodality on
             100 conditions x 10 samples, every method on every window and repeat
``quick``    a smoke test (minutes on a CPU; its FID and multimodality are not comparable): 16 windows,
             2 repeats, 20 steps, 4 conditions x 2 samples, the optimisation baselines cut down
============ ==========================================================================================

A task is ``(setting, method, variant, repeat, part)``:

* ``variant`` ``paper`` (no refinement, as in the paper), ``refine`` (the same keyframe
  refinement post-process, :meth:`ninb.InBetweener.refine_batch` with ``refine_steps`` steps,
  applied to **the very samples of the paper task**: a refine task is computed with its paper
  sibling, :func:`sampling_task`, so the two rows differ in the post-process only) or ``default``
  (the method as a user calls it: ``inbetween_batch(keys, method=m, seeds=...)`` with the model
  card's sampler, scale and guidance, none of the protocol's ``steps``, ``cfg`` or budgets; the same
  keys and seeds as the paper task, its own samples; not for :data:`WITHOUT_OPTIONS`, whose call
  takes no sampler options);
* ``part`` ``w<k>``: the k-th chunk of ``chunk`` windows of the method's window set, or ``mm``:
  the multimodality and sample-spread conditions (the first ``mm_conditions`` windows of the
  set, ``mm_samples`` samples each).

A task's inputs are fixed by the protocol parameters and its key alone (masks and seeds are
derived from the window index, setting and repeat, never from the chunking or the shard), so
tasks can run in any order, in any process (``--shard I/N`` takes every N-th task; a Ray engine
can map the same list), and their per-window records merge into the same table
(:mod:`ninb.eval.merge`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .._checks import CFG_RANGE
from ..guidance.config import DEFAULT_CFG
from .._config import SEED_MAX, StrictConfig, option
from ..errors import NinbValueError
from .settings import SETTING_NAMES

__all__ = ["ProtocolParams", "PROTOCOLS", "protocol_params", "Task", "VARIANTS", "DEFAULT_SUFFIX", "SUBSET_METHODS", "DETERMINISTIC", "build_tasks", "method_windows",
           "window_seeds", "repeat_mask", "parse_shard", "shard_tasks", "cell_name", "chunk_windows", "method_chunk",
           "method_repeats", "run_fingerprint", "sampling_task", "sampling_tasks", "STANDARD_SETTINGS", "COST_PER_SAMPLE", "task_cost"]

VARIANTS = ("paper", "refine", "default")
#: the row-name suffix of a method's ``default`` variant (:func:`cell_name`)
DEFAULT_SUFFIX = " (default)"
#: methods allowed to run on a seeded subset of windows (their published budgets are 10-100x IMG's)
SUBSET_METHODS = ("dno", "latent-opt")
DETERMINISTIC = ("real", "slerp")
#: methods whose call takes no sampler options: their ``default`` row would repeat the paper row
WITHOUT_OPTIONS = ("real", "slerp", "tst")
#: the settings a protocol runs by default (the others with ``--settings``): one sparse random and
#: one transition setting (the paper's Tables 1 and 2); all five settings take about 2.5x as long
STANDARD_SETTINGS = ("random5", "startend2")


@dataclass(frozen=True)
class ProtocolParams(StrictConfig):
    """The sizes of an evaluation protocol (the defaults: ``standard``)."""

    n_windows: Optional[int] = option(None, lo=2, doc="windows of the split to score, a seeded subset "
                                                      "(default: every window)")
    repeats: int = option(3, lo=1, hi=1000, doc="samples per window (FID, diversity and keyframe error "
                                                "average over them)")
    steps: int = option(100, lo=1, hi=100_000, doc="sampling steps of every diffusion method")
    cfg: Optional[float] = option(None, lo=CFG_RANGE[0], hi=CFG_RANGE[1],
                                  doc="one classifier-free guidance scale for every method (default: paper 1.2; "
                                      "standard and quick: each method at the model's scale, InBetweener.default_cfg)")
    mm_conditions: int = option(32, lo=0, doc="multimodality conditions (0: not measured)")
    mm_samples: int = option(4, lo=2, hi=64, doc="samples per multimodality condition")
    subset_windows: int = option(64, lo=2, doc="windows of DNO and latent-opt, a seeded subset (their published "
                                                 "budgets cost 10-100x IMG's per sample)")
    chunk: int = option(64, lo=1, hi=4096, doc="windows per task and per sampling call")
    dno_chunk: int = option(8, lo=1, hi=4096)  # DNO's CPU cost per sample rises with the batch (3x at 64)
    refine_steps: int = option(100, lo=1, hi=100_000)  # the post-process on the paper samples
    dno_steps: int = option(300, lo=1, hi=100_000)
    dno_repeats: int = option(1, lo=1, hi=1000)  # DNO's published budget costs ~40x IMG per sample
    dno_mm_conditions: int = option(0, lo=0)  # DNO's multimodality conditions (0: not measured)
    dno_ode_steps: int = option(10, lo=1, hi=1000)
    lo_steps: int = option(600, lo=1, hi=100_000)
    precision: str = option("fp32", choices=("fp32", "bf16", "auto"))
    diversity_pairs: int = option(300, lo=2)
    kid_subsets: int = option(100, lo=1)
    kid_subset_size: int = option(1000, lo=2)
    seed: int = option(0, lo=0, hi=SEED_MAX, doc="the protocol's seed (windows, keyframe masks, noise)")
    # windows cut from clips shorter than the window end in a padded tail (the last frame repeated):
    # keys only on the clip's real frames, and every method's output past the clip's end padded the
    # same way before it is scored (what the real windows and the FID reference hold there)
    keys_on_real_frames: bool = True


PROTOCOLS: Dict[str, ProtocolParams] = {
    "standard": ProtocolParams(),
    "paper": ProtocolParams(repeats=10, steps=1000, cfg=DEFAULT_CFG, mm_conditions=100, mm_samples=10,
                            subset_windows=1_000_000, dno_repeats=1000, dno_mm_conditions=100),
    "quick": ProtocolParams(n_windows=16, repeats=2, steps=20, mm_conditions=4, mm_samples=2, subset_windows=16,
                            refine_steps=10, dno_steps=5, dno_ode_steps=4, lo_steps=50, kid_subsets=10),
}


def protocol_params(protocol: str = "standard", overrides: Optional[Mapping[str, Any]] = None) -> ProtocolParams:
    """The preset ``protocol`` with ``overrides`` (field -> value; None values are left out)."""
    if protocol not in PROTOCOLS:
        raise NinbValueError(f"--protocol: expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    changes = {k: v for k, v in (overrides or {}).items() if v is not None}
    ProtocolParams.check_keys(changes)
    return replace(PROTOCOLS[protocol], **changes)


@dataclass(frozen=True)
class Task:
    setting: str
    method: str
    variant: str
    repeat: int
    part: str  # "w<k>" or "mm"

    @property
    def id(self) -> str:
        return f"{self.setting}/{self.method}/{self.variant}/r{self.repeat}/{self.part}"

    @property
    def cell(self) -> str:
        return cell_name(self.method, self.variant)


def cell_name(method: str, variant: str) -> str:
    """The results table's row name: ``img`` (paper), ``img+refine`` or ``img (default)``."""
    if variant == "default":
        return method + DEFAULT_SUFFIX
    return method if variant == "paper" else f"{method}+refine"


def method_chunk(method: str, p: ProtocolParams) -> int:
    """Windows per task (and samples per sampler call) of a method."""
    return min(p.chunk, p.dno_chunk) if method == "dno" else p.chunk


def method_repeats(method: str, p: ProtocolParams) -> int:
    """Repeats of a method: DNO ``min(repeats, dno_repeats)``, the real windows 1, others ``repeats``."""
    if method == "real":
        return 1
    return min(p.repeats, p.dno_repeats) if method == "dno" else p.repeats


def method_mm_conditions(method: str, p: ProtocolParams) -> int:
    if method in DETERMINISTIC:
        return 0
    return min(p.mm_conditions, p.dno_mm_conditions) if method == "dno" else p.mm_conditions


def method_windows(method: str, n: int, p: ProtocolParams) -> np.ndarray:
    """Window indices (sorted) a method is scored on: all ``n``, or the seeded subset."""
    if method in SUBSET_METHODS and p.subset_windows < n:
        return np.sort(np.random.default_rng(p.seed + 77).choice(n, p.subset_windows, replace=False))
    return np.arange(n)


def repeat_mask(setting_mask, n: int, frames: int, setting: str, repeat: int, p: ProtocolParams,
                valid: Optional[np.ndarray] = None) -> np.ndarray:
    """(n, frames) keyframe mask of every window for one (setting, repeat): the same for every method.
    ``valid`` (n,) real frame counts: with ``p.keys_on_real_frames`` no key falls in a padded tail."""
    seed = p.seed + 100_003 * repeat + 1_009 * SETTING_NAMES.index(setting)
    if p.keys_on_real_frames and valid is not None:
        return setting_mask(n, frames, seed=seed, valid=valid)
    return setting_mask(n, frames, seed=seed)


def window_seeds(idx: Sequence[int], setting: str, repeat: int, p: ProtocolParams, mm: bool = False) -> List[int]:
    """One sampling seed per window (``inbetween_batch(seeds=...)``): the same for every method
    (common random numbers), independent of the chunk or shard the window is in."""
    base = p.seed + 1_000_003 * (repeat + 1) + 10_007 * SETTING_NAMES.index(setting) + (500_000_000 if mm else 0)
    return [int(base + 7 * int(i)) for i in idx]


def build_tasks(settings: Sequence[str], methods: Sequence[str], n: int, p: ProtocolParams,
                variants: Sequence[str] = VARIANTS) -> List[Task]:
    """Every task of the protocol, in a fixed order."""
    out: List[Task] = []
    for s in settings:
        for m in methods:
            for v in variants:
                if (m in WITHOUT_OPTIONS and v == "default") or (m == "real" and v != "paper"):
                    continue  # the real windows are not refined; a call without options is its paper row
                for r in range(method_repeats(m, p)):
                    k = len(method_windows(m, n, p))
                    out += [Task(s, m, v, r, f"w{c}") for c in range(-(-k // method_chunk(m, p)))]
                    if method_mm_conditions(m, p) > 0:
                        out.append(Task(s, m, v, r, "mm"))
    return out


def chunk_windows(task: Task, n: int, p: ProtocolParams) -> np.ndarray:
    """The window indices of a task."""
    w = method_windows(task.method, n, p)
    if task.part == "mm":
        return w[: min(method_mm_conditions(task.method, p), len(w))]
    c, k = int(task.part[1:]), method_chunk(task.method, p)
    return w[c * k:(c + 1) * k]


def sampling_task(task: Task) -> Task:
    """The task whose samples ``task`` is scored on: itself, or a refine task's paper sibling."""
    return task if task.variant != "refine" else Task(task.setting, task.method, "paper", task.repeat, task.part)


def sampling_tasks(tasks: Sequence[Task]) -> List[Task]:
    """The distinct sampling tasks of ``tasks`` in order (what a shard runs)."""
    seen, out = set(), []
    for t in tasks:
        s = sampling_task(t)
        if s.id not in seen:
            seen.add(s.id)
            out.append(s)
    return out


def parse_shard(text: Optional[str]) -> Tuple[int, int]:
    """``"I/N"`` (1 <= I <= N) -> (I, N); None -> (1, 1)."""
    if text is None:
        return 1, 1
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise NinbValueError(f"--shard: expected I/N such as 2/4, got {text!r}") from None
    if not 1 <= i <= n:
        raise NinbValueError(f"--shard: expected 1 <= I <= N, got {text!r}")
    return i, n


#: CPU seconds per sample (with its ``+refine`` row) measured in a full standard run
#: (docs/evaluation.md, "Run time"); only their ratios matter: they balance the shards
COST_PER_SAMPLE: Dict[str, float] = {"real": 0.003, "slerp": 0.10, "latent-opt": 0.50, "dno": 33.3, "dps": 0.78,
                                     "none": 0.41, "img": 0.93, "img-geo": 0.51, "img-slerp": 1.25,
                                     "condmdi": 2.47, "tst": 0.11}
#: a default task's cost against its paper task's (the model card's few-step sampler, no refine sibling)
DEFAULT_COST_SHARE = 0.3


def task_cost(task: Task, n: int, p: ProtocolParams) -> float:
    """Estimated CPU seconds of a task: its samples times its method's cost per sample."""
    samples = len(chunk_windows(task, n, p)) * (p.mm_samples if task.part == "mm" else 1)
    share = DEFAULT_COST_SHARE if task.variant == "default" else 1.0
    return samples * COST_PER_SAMPLE.get(task.method, 1.0) * share


def shard_tasks(tasks: Sequence[Task], shard: Tuple[int, int], n: Optional[int] = None,
                p: Optional[ProtocolParams] = None) -> List[Task]:
    """The I-th of N shards, in task order. Given the window count ``n`` and the parameters, the
    shards are balanced by estimated cost (longest tasks first, each to the least-loaded shard;
    deterministic, so every shard process computes the same partition); otherwise every N-th
    task from the I-th."""
    i, k = shard
    if n is None or p is None or k == 1:
        return list(tasks[i - 1::k])
    costs = [task_cost(t, n, p) for t in tasks]
    load, owner = [0.0] * k, [0] * len(tasks)
    for j in sorted(range(len(tasks)), key=lambda j: (-costs[j], j)):
        s = min(range(k), key=lambda s: (load[s], s))
        owner[j] = s
        load[s] += costs[j]
    return [t for j, t in enumerate(tasks) if owner[j] == i - 1]


def run_fingerprint(p: ProtocolParams, split: str, n: int, ref_sha: str, model: str, settings, methods, variants,
                    cfg_by_method: Dict[str, float]) -> str:
    """The run's fingerprint: its parameters, split, window count, reference checksum, model,
    settings, methods, variants and scales (shards of one run share it)."""
    doc = {"params": asdict(p), "split": split, "n": n, "ref": ref_sha, "model": model, "settings": list(settings),
           "methods": list(methods), "variants": list(variants), "cfg_by_method": cfg_by_method}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
