"""``ninb data prepare``: BVH clips -> a windowed, split, normalised training cache.

Output folder:

- ``train.safetensors``, ``val.safetensors``, ``test.safetensors``: per window
  ``local_rot`` (N, 128, J, 4) xyzw, ``root_pos`` (N, 128, 3) metres,
  ``content``, ``style``, ``clip``, ``start``, ``valid`` (real frames), ``mirrored``,
  ``source`` (index into the manifest's ``sources``);
- ``stats.safetensors``: mean / std of the encoder features over the training split;
- ``manifest.json``: format version, parameters, the sources (path, kind, SHA-256 of archives),
  skeleton, label vocabularies, per clip its file name, source, SHA-256, split, frames and
  labels, counts per split.

Several sources (folders, ``.tar.xz`` archives, ``.bvh`` files) make one dataset; clip names
must be unique across them. Labels come from the file names
(``dataset-N_{content}_{style}_{id}``); when label lists are found (``--labels DIR``, else a
``cfg`` folder beside a source, holding ``dataset-N_content_label.txt`` and
``dataset-N_style_label.txt``), the vocabularies are the union of the lists of every dataset
present (prefix stripped: dataset-1's ``walk`` and dataset-2's ``walk`` are one label) and every
clip's labels must be in its dataset's lists.

Windows are stored in the placement of :func:`ninb.motion.placement_transform` at frame 0
(root at the origin in x/z, facing +Z; heights kept); the trainers re-place each window at the
first keyframe frame they draw, as ``inbetween`` does.
Clips shorter than a window but at least ``min_frames`` long are padded to the window
by holding their last pose (``valid`` records the real length; the trainers mask the padded
frames out of every loss); shorter ones are dropped and counted. Splits are by clip (source
file), stratified by content, seeded and recorded per clip in the manifest.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from safetensors.numpy import save_file
from tqdm import tqdm

from .._config import SEED_MAX, StrictConfig, option
from ..checkpoint import sha256_file as sha256_path
from ..errors import KeyframeError, NinbError, NinbValueError
from ..io.bvh import motion_from_raw
from ..motion import Motion, Skeleton, same_fps
from ..rig import JointMap
from ..rig.body import with_body
from ..rig.units import infer_units
from .representation import compute_features, global_features, local_features

__all__ = ["PrepareConfig", "prepare_dataset", "parse_labels", "window_starts", "load_label_lists", "FORMAT_VERSION"]

FORMAT_VERSION = 2
# dataset-N_{content}_{style}_{id}: labels hold letters and hyphens (``not-confident``), no underscores
_LABEL_RE = re.compile(r"^(dataset-\d+)_([A-Za-z][A-Za-z-]*)_([A-Za-z][A-Za-z-]*)_(\d+)$")
_LIST_RE = re.compile(r"^(dataset-\d+)_(content|style)_label\.txt$")
#: label lists per dataset: {"dataset-1": {"content": [...], "style": [...]}}
LabelLists = Dict[str, Dict[str, List[str]]]


@dataclass
class PrepareConfig(StrictConfig):
    """Options of ``ninb data prepare`` (checked on construction)."""

    window: int = option(128, lo=1, hi=100_000)
    fps: float = option(30.0, lo=0.0, lo_open=True, hi=10_000.0)
    stride: int = option(32, lo=1, hi=1_000_000)
    eval_stride: int = option(64, lo=1, hi=1_000_000)
    min_frames: int = option(64, lo=1)
    mirror: bool = True
    split: Tuple[float, float, float] = option((0.8, 0.1, 0.1), lo=0.0, hi=1.0)
    seed: int = option(0, lo=0, hi=SEED_MAX)
    scale: Optional[float] = option(None, lo=0.0, lo_open=True)  # None: inferred from the rig's height
    all_test: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if abs(sum(self.split) - 1.0) > 1e-6:
            raise NinbValueError(f"split: the train/val/test fractions must sum to 1, got {list(self.split)}")


def parse_labels(name: str) -> Tuple[str, str]:
    """``dataset-2_walk-turn-left_normal_001`` -> (``walk-turn-left``, ``normal``);
    (``unknown``, ``unknown``) for other names."""
    m = _LABEL_RE.match(Path(name).stem)
    if not m:
        return "unknown", "unknown"
    return m.group(2), m.group(3)


def _dataset_of(name: str) -> Optional[str]:
    m = _LABEL_RE.match(Path(name).stem)
    return m.group(1) if m else None


def load_label_lists(folder: os.PathLike) -> LabelLists:
    """Read every ``dataset-N_{content,style}_label.txt`` in ``folder`` (one ``dataset-N_label``
    per line) into {dataset: {"content": [...], "style": [...]}} with the prefix stripped."""
    d = Path(folder)
    if not d.is_dir():
        raise NinbError(f"--labels: {d} is not a folder")
    out: LabelLists = {}
    for p in sorted(d.iterdir()):
        m = _LIST_RE.match(p.name)
        if not m:
            continue
        ds, kind = m.group(1), m.group(2)
        labels = []
        for k, line in enumerate(p.read_text().splitlines(), 1):
            line = line.strip()
            if not line:
                continue
            if not line.startswith(ds + "_") or len(line) == len(ds) + 1:
                raise NinbError(f"{p}:{k}: expected '{ds}_<label>', got {line!r}")
            labels.append(line[len(ds) + 1 :])
        out.setdefault(ds, {"content": [], "style": []})[kind] = labels
    if not out:
        raise NinbError(f"--labels: {d} holds no dataset-N_content_label.txt / dataset-N_style_label.txt files")
    return out


def _find_label_lists(sources: Sequence[Path]) -> Optional[LabelLists]:
    """The ``cfg`` folders beside the sources (or inside a source folder), merged."""
    merged: LabelLists = {}
    for src in sources:
        for cand in ((src / "cfg") if src.is_dir() else None, src.parent / "cfg"):
            if cand is not None and cand.is_dir() and any(_LIST_RE.match(p.name) for p in cand.iterdir()):
                for ds, lists in load_label_lists(cand).items():
                    merged.setdefault(ds, lists)
                break
    return merged or None


def _vocabularies(names: Sequence[str], labels: Sequence[Tuple[str, str]],
                  lists: Optional[LabelLists]) -> Tuple[List[str], List[str]]:
    """Sorted content and style vocabularies: the union of the lists of the datasets present
    (each clip's labels checked against its dataset's lists), else the labels seen."""
    if lists is None:
        return sorted({c for c, _ in labels}), sorted({s for _, s in labels})
    contents, styles = set(), set()
    for name, (c, s) in zip(names, labels):
        ds = _dataset_of(name)
        if ds is None or ds not in lists:
            raise NinbError(f"{name}: not a dataset-N_content_style_id name of a dataset with label lists "
                            f"(lists for: {', '.join(sorted(lists))})")
        for kind, value in (("content", c), ("style", s)):
            if value not in lists[ds][kind]:
                raise NinbError(f"{name}: {kind} {value!r} is not in {ds}_{kind}_label.txt")
        contents.update(lists[ds]["content"])
        styles.update(lists[ds]["style"])
    return sorted(contents), sorted(styles)


def _mirror_label(label: str, vocab: Sequence[str]) -> str:
    swapped = re.sub(r"left|right", lambda m: "right" if m.group(0) == "left" else "left", label)
    return swapped if swapped in vocab else label


def window_starts(n_frames: int, window: int, stride: int) -> List[int]:
    """Window start frames covering a clip; the last window ends at the clip's end."""
    if n_frames < window:
        return [0]
    starts = list(range(0, n_frames - window + 1, stride))
    if starts[-1] != n_frames - window:
        starts.append(n_frames - window)
    return starts


def _iter_sources(src: Path) -> List[Tuple[str, bytes]]:
    from ..io.raw import iter_tar_xz

    if src.is_dir():
        files = sorted(p for p in src.rglob("*") if p.suffix.lower() == ".bvh")
        return [(p.name, p.read_bytes()) for p in files]
    if src.name.endswith(".tar.xz") or src.name.endswith(".txz"):
        return list(iter_tar_xz(str(src)))
    if src.suffix.lower() == ".bvh":
        return [(src.name, src.read_bytes())]
    raise NinbError(f"SRC: expected a folder, a .tar.xz or a .bvh file, got {src}")


def _split_clips(names: List[str], contents: List[str], cfg: PrepareConfig) -> List[str]:
    """train / val / test per clip, stratified by dataset (the ``dataset-N`` name prefix) and
    content: within each content of a dataset, a seeded permutation of the sorted names.

    Each dataset draws from its own generator seeded with ``cfg.seed``, so its split does not
    depend on which other sources are prepared with it: dataset-2's split alone and beside
    dataset-1 is the same (and the same as format 1's, so a v1 model's training clips stay out
    of the test split)."""
    if cfg.all_test:
        return ["test"] * len(names)
    out = [""] * len(names)
    datasets = [_dataset_of(n) or "" for n in names]
    for d in sorted(set(datasets)):
        rng = np.random.default_rng(cfg.seed)
        for c in sorted({contents[i] for i in range(len(names)) if datasets[i] == d}):
            idx = sorted((i for i in range(len(names)) if datasets[i] == d and contents[i] == c), key=lambda i: names[i])
            idx = [idx[k] for k in rng.permutation(len(idx))]
            n_val = int(round(cfg.split[1] * len(idx)))
            n_test = int(round(cfg.split[2] * len(idx)))
            for k, i in enumerate(idx):
                out[i] = "test" if k < n_test else "val" if k < n_test + n_val else "train"
    return out


def _window_arrays(m: Motion, starts: Sequence[int], window: int) -> Tuple[np.ndarray, np.ndarray, List[int]]:
    rots, roots, valid = [], [], []
    for s in starts:
        n = min(window, m.n_frames - s)
        w = m.slice(s, s + n)
        if n < window:  # hold the last pose
            pad = window - n
            w = w.with_arrays(
                np.concatenate([w.local_rot, np.repeat(w.local_rot[-1:], pad, 0)]),
                np.concatenate([w.root_pos, np.repeat(w.root_pos[-1:], pad, 0)]),
            )
        w = w.canonicalize(ground=False)
        rots.append(w.local_rot.astype(np.float32))
        roots.append(w.root_pos.astype(np.float32))
        valid.append(n)
    return np.stack(rots), np.stack(roots), valid


def _rig_units(raw, name: str) -> Optional[dict]:
    """The unit of a humanoid rig's file inferred from its height (:func:`ninb.rig.units.infer_units`),
    or ``None`` for a skeleton the roles do not describe."""
    sk = motion_from_raw(raw, scale=1.0, name=name).skeleton
    try:
        idx = JointMap.detect(sk).indices(sk)
    except KeyframeError:
        return None
    try:
        unit, per, height = infer_units(sk, idx)
    except KeyframeError as e:
        raise NinbError(f"{name}: {e}; give the unit with --scale") from None
    return {"unit": unit, "metres_per_unit": per, "height_m": round(height, 4), "inferred": True}


def _joint_map(skeleton: Skeleton) -> Optional[JointMap]:
    try:
        return JointMap.detect(skeleton)
    except KeyframeError:
        return None


def feature_stats(
    local_rot: np.ndarray, root_pos: np.ndarray, skeleton: Skeleton, fps: float, batch: int = 256
) -> Dict[str, np.ndarray]:
    """Mean / std (std 0 -> 1) of the encoder's local and global feature channels."""
    from ..ops.geometry import quat_to_matrix

    offsets = torch.tensor(skeleton.offsets, dtype=torch.float64)
    feet = skeleton.foot_joints()
    sums = None
    n = 0
    for i in range(0, len(local_rot), batch):
        q = torch.from_numpy(local_rot[i : i + batch]).double()
        r = torch.from_numpy(root_pos[i : i + batch]).double()
        f = compute_features(quat_to_matrix(q), r, offsets, skeleton.parents, feet, fps)
        lf = local_features(f).reshape(-1, local_features(f).shape[-1])
        gf = global_features(f).reshape(-1, 12)
        parts = [lf.sum(0), (lf**2).sum(0), gf.sum(0), (gf**2).sum(0)]
        sums = parts if sums is None else [a + b for a, b in zip(sums, parts)]
        n += lf.shape[0]
    if sums is None:
        raise NinbError("no training windows: cannot compute normalisation statistics")
    out = {}
    for key, (s, s2) in {"local": sums[:2], "global": sums[2:]}.items():
        mean = s / n
        std = (s2 / n - mean**2).clamp_min(0).sqrt()
        std = torch.where(std < 1e-6, torch.ones_like(std), std)
        out[f"{key}_mean"] = mean.float().numpy()
        out[f"{key}_std"] = std.float().numpy()
    return out


def prepare_dataset(src: Union[os.PathLike, str, Sequence[Union[os.PathLike, str]]], out: os.PathLike,
                    cfg: PrepareConfig, progress: bool = True, labels: Optional[os.PathLike] = None) -> dict:
    """Build the cache from one source or several; returns the manifest.

    ``labels`` is a folder of label lists (default: a ``cfg`` folder beside a source, if any).
    Refuses to write into a folder that holds a manifest already (nothing on disk is
    overwritten unasked)."""
    from ..io.raw import read_raw_many_bytes

    t0 = time.time()
    sources = [Path(src)] if isinstance(src, (str, os.PathLike)) else [Path(s) for s in src]
    out = Path(out)
    if not sources:
        raise NinbError("SRC: expected at least one source")
    for s in sources:
        if not s.exists():
            raise NinbError(f"SRC: {s} does not exist")
    if len({s.resolve() for s in sources}) != len(sources):
        raise NinbError(f"SRC: a source is given twice ({', '.join(map(str, sources))})")
    if (out / "manifest.json").exists():
        raise NinbError(f"--out: {out} already holds a prepared dataset; choose another folder or delete it")
    items: List[Tuple[str, bytes]] = []
    source_of: List[int] = []
    sources_meta = []
    for si, sp in enumerate(sources):
        got = _iter_sources(sp)
        if not got:
            raise NinbError(f"SRC: no .bvh files found in {sp}")
        items += got
        source_of += [si] * len(got)
        sources_meta.append({"path": str(sp), "kind": "folder" if sp.is_dir() else "file", "clips": len(got),
                             "sha256": None if sp.is_dir() else sha256_path(sp)})
    names = [Path(n).name for n, _ in items]
    seen: Dict[str, int] = {}
    for n, si in zip(names, source_of):
        if n in seen:
            raise NinbError(f"SRC: clip {n} is in {sources[seen[n]]} and in {sources[si]}; clip names must be unique")
        seen[n] = si
    hashes = [hashlib.sha256(b).hexdigest() for _, b in items]
    raws = read_raw_many_bytes(items)
    del items

    lists = load_label_lists(labels) if labels is not None else _find_label_lists(sources)
    clip_labels = [parse_labels(n) for n in names]
    contents = [c for c, _ in clip_labels]
    styles = [s for _, s in clip_labels]
    content_vocab, style_vocab = _vocabularies(names, clip_labels, lists)
    splits = _split_clips(names, contents, cfg)

    buckets: Dict[str, Dict[str, list]] = {s: {k: [] for k in ("local_rot", "root_pos", "content", "style", "clip", "start", "valid", "mirrored", "source")} for s in ("train", "val", "test")}
    clips_meta, dropped = [], 0
    motions: List[Motion] = []
    units = _rig_units(raws[0], names[0]) if cfg.scale is None and raws else None
    for i, raw in enumerate(raws):
        scale = cfg.scale
        if scale is None and units is not None:
            scale = units["metres_per_unit"]
        elif scale is None:  # not a humanoid the roles describe: centimetre files have bones tens of units long
            scale = 0.01 if np.median(np.linalg.norm(np.asarray(raw.offsets), axis=1)) > 2.0 else 1.0
        m = motion_from_raw(raw, scale=scale, name=names[i])
        if not same_fps(m.fps, cfg.fps):
            m = m.resample(cfg.fps)
        if motions and m.skeleton.names != motions[0].skeleton.names:
            raise NinbError(f"{names[i]}: its skeleton differs from the first file's; one dataset holds one skeleton")
        motions.append(m)
    del raws
    # One skeleton for the whole dataset: the mean bone offsets of the statistics split
    # (the actors differ slightly); each clip keeps its rotations and has its root
    # trajectory scaled by the ratio of total bone lengths, so feet stay planted.
    ref_split = "test" if cfg.all_test else "train"
    ref = [m for m, s in zip(motions, splits) if s == ref_split] or motions
    skeleton = copy.deepcopy(motions[0].skeleton)
    skeleton.offsets = np.mean([m.skeleton.offsets for m in ref], axis=0)
    canon_len = np.linalg.norm(skeleton.offsets, axis=1).sum()
    # a humanoid's facing, feet and sides from its roles (the names alone miss some rigs)
    joint_map = _joint_map(skeleton)
    if joint_map is not None:
        try:
            skeleton = with_body(skeleton, joint_map, mirror=cfg.mirror)
        except KeyframeError as e:
            raise NinbError(f"{names[0]}: {e}") from None
    # one set of mirror frames for the skeleton, so every mirrored clip agrees
    longest = max(ref, key=lambda m: m.n_frames)
    mirror_k = Motion(skeleton, longest.local_rot, longest.root_pos, longest.fps).mirror_frames()
    it = tqdm(range(len(motions)), desc="windows", disable=not progress, unit="clip")
    for i in it:
        m = motions[i]
        ratio = canon_len / max(np.linalg.norm(m.skeleton.offsets, axis=1).sum(), 1e-9)
        m = Motion(skeleton, m.local_rot, m.root_pos * ratio, m.fps, m.scale, m.units, m.name)
        meta = {"name": names[i], "source": source_of[i], "sha256": hashes[i], "split": splits[i], "frames": m.n_frames,
                "content": contents[i], "style": styles[i], "windows": 0}
        clips_meta.append(meta)
        if m.n_frames < cfg.min_frames:
            dropped += 1
            meta["split"] = "dropped"
            continue
        stride = cfg.stride if splits[i] == "train" else cfg.eval_stride
        starts = window_starts(m.n_frames, cfg.window, stride)
        variants = [(m, False)]
        if cfg.mirror and splits[i] == "train":
            variants.append((m.mirror(mirror_k), True))
        b = buckets[splits[i]]
        for mm, mirrored in variants:
            rot, root, valid = _window_arrays(mm, starts, cfg.window)
            c = _mirror_label(contents[i], content_vocab) if mirrored else contents[i]
            b["local_rot"].append(rot)
            b["root_pos"].append(root)
            b["content"] += [content_vocab.index(c)] * len(starts)
            b["style"] += [style_vocab.index(styles[i])] * len(starts)
            b["clip"] += [i] * len(starts)
            b["start"] += list(starts)
            b["valid"] += valid
            b["mirrored"] += [int(mirrored)] * len(starts)
            b["source"] += [source_of[i]] * len(starts)
            meta["windows"] += len(starts)
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    arrays: Dict[str, Dict[str, np.ndarray]] = {}
    for split, b in buckets.items():
        j = skeleton.n_joints
        arr = {
            "local_rot": np.concatenate(b["local_rot"]) if b["local_rot"] else np.zeros((0, cfg.window, j, 4), np.float32),
            "root_pos": np.concatenate(b["root_pos"]) if b["root_pos"] else np.zeros((0, cfg.window, 3), np.float32),
        }
        for k in ("content", "style", "clip", "start", "valid", "mirrored", "source"):
            arr[k] = np.asarray(b[k], dtype=np.int64)
        arrays[split] = arr
        counts[split] = {
            "clips": sum(1 for c in clips_meta if c["split"] == split),
            "windows": int(len(arr["content"])),
        }
        save_file(arr, str(out / f"{split}.safetensors"))
    counts["dropped_clips"] = dropped
    stats_src = arrays["train"] if len(arrays["train"]["content"]) else arrays["test"]
    stats = feature_stats(stats_src["local_rot"], stats_src["root_pos"], skeleton, cfg.fps)
    save_file(stats, str(out / "stats.safetensors"))
    manifest = {
        "format_version": FORMAT_VERSION,
        "source": str(sources[0]) if len(sources) == 1 else [str(s) for s in sources],
        "sources": sources_meta,
        "label_lists": lists,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
        "skeleton": skeleton.to_dict(),
        "feet": skeleton.foot_joints(),
        "joint_map": None if joint_map is None else joint_map.to_dict(),
        "units": units,
        "file_scale": float(motions[0].scale) if motions else 1.0,
        "content_labels": content_vocab,
        "style_labels": style_vocab,
        "counts": counts,
        "statistics": {k: v.tolist() for k, v in stats.items()},
        "statistics_from": "train" if len(arrays["train"]["content"]) else "test",
        "clips": clips_meta,
        "seconds": round(time.time() - t0, 2),
    }
    with open(out / "manifest.json", "w") as f:
        json.dump(manifest, f, indent=1)
    return manifest
