"""Outputs longer than the model's window: overlapping windows whose overlaps agree.

A request of L model frames (L > W, the model's window) is cut into windows that each
contribute a stretch of at most W frames; consecutive stretches share a **seam zone** of
:data:`OVERLAP` frames.

* **Layout** (:func:`plan_windows`): left to right, each seam zone is centred on the latest
  keyframe it can reach, so both windows beside a seam are guided to the same key there.
  When the next key is farther than a window, a short window around the last key is followed
  by a full one across the gap that ends with its seam on the next key.
* **Order** (:func:`schedule_passes`): windows are sampled in passes, two neighbours never in
  the same pass. The first pass samples every other window that holds keys (short windows
  first); each later pass samples windows beside finished ones, with the finished neighbours'
  poses on the seam zones (:data:`CONTEXT` of its frames) as extra full-body keyframes. So
  the second window of every seam is constrained to agree with the first there. With keys
  every 60-150 frames that is two or three passes whatever L is: each pass is one batch of
  windows (of every row and set, or of one row with ``batch_rows=False``), the number of
  windows grows linearly with L.
* **Stitch** (:func:`chain`): each seam zone cross-fades from the left window to the right
  one with a smootherstep (rotations by normalised lerp on one hemisphere, roots linearly),
  so what disagreement is left is spread over the zone instead of jumping.

Each window is sampled by a callable the caller supplies (the pipeline's own single-window
path: placed at its first key, sampled, mapped back), so the windows are canonicalised and
seeded as short requests are. A window's keys: the request's keys anywhere in its W frames
(beyond its stretch too, as look-ahead) and its finished neighbours' seam-zone poses; a
request's full-body key on a seam frame replaces the neighbour's pose there, a partial one
moves that pose's root to its root target.

A stretch of more than a window with **no keyframe** gets free motion: its windows are
sampled one pass after another, each continuing from its finished neighbour with nothing
else constraining it (the model's prior decides where the character goes; where the chains
from two sides meet, one window joins them). Nothing is raised for it. Requests longer than
:data:`MAX_LENGTH` model frames are refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .errors import KeyframeError, NinbValueError
from .keyframes import Keyframes

__all__ = ["MAX_LENGTH", "OVERLAP", "CONTEXT", "WindowJob", "WindowSampler", "plan_windows", "schedule_passes", "chain"]

#: most frames (at the model's fps) one request may ask for: 4,096 frames is 2 min 16 s at
#: 30 fps, 37 windows of ``bandai-small``.
MAX_LENGTH = 4096
#: frames each seam zone shares between two windows (keyed in the later one, cross-faded).
OVERLAP = 16
#: seam-zone frames (evenly spread: 0, 5, 10, 15) given to the later window as keys; with all
#: 16 the request's own keys weigh less in its guidance loss (benches/bench_long.py --part quality).
CONTEXT = 4


@dataclass(frozen=True)
class WindowJob:
    """One window to sample: ``keys`` on the window's own frames (0 = the window's first
    frame, at the model's fps, in the request's world frame); ``row`` and ``window`` name it
    (for seeding: row ``row``'s window ``window``)."""

    row: int
    window: int
    keys: Keyframes


#: samples a batch of windows; returns per job the window's W frames (local rotations
#: (W, J, 4), root positions (W, 3)) in the same world frame as its keys.
WindowSampler = Callable[[Sequence[WindowJob]], Sequence[Tuple[np.ndarray, np.ndarray]]]


def plan_windows(key_frames: np.ndarray, length: int, window: int, overlap: int = OVERLAP) -> List[Tuple[int, int]]:
    """The stretch ``(start, stop)`` each window contributes, in model frames.

    Windows start at their stretch's first frame and sample ``window`` frames; consecutive
    stretches share a seam zone of ``overlap`` frames (``stop[i] - start[i+1] == overlap``),
    and every stretch holds ``2 overlap + 1`` to ``window`` frames. Left to right, the next
    seam is centred on the latest key it can reach; when the next key is out of reach, the
    seam goes as early as the stretch after it needs to end with a seam on that key (a short
    window around the last key, then a full one across the gap), or as late as possible when
    no key follows.
    """
    if overlap < 1 or window < 2 * overlap + 1:
        raise NinbValueError(f"overlap: expected 1 to {(window - 1) // 2} frames for a {window}-frame window, "
                             f"got {overlap}")
    if length <= window:
        return [(0, length)]
    keys = np.unique(np.asarray(key_frames, dtype=np.int64))
    half = overlap // 2
    out = []
    start = 0
    while start + window < length:
        # a seam centred on frame c is the zone [c - half, c - half + overlap)
        lo, hi = start + overlap + 1 + half, start + window - overlap + half
        reach = keys[(keys >= lo) & (keys <= hi)]
        beyond = keys[keys > hi]
        if len(reach):
            centre = int(reach[-1])
        elif len(beyond):
            centre = min(hi, max(lo, int(beyond[0]) + overlap - window))
        else:
            centre = hi
        out.append((start, centre - half + overlap))
        start = centre - half
    out.append((start, length))
    return out


def schedule_passes(has_keys: Sequence[bool], short: Optional[Sequence[bool]] = None) -> List[List[int]]:
    """Windows per pass (greedy): a window may go once it holds keys or a neighbour is
    finished, never in the same pass as a neighbour, and never so that a ``short`` window
    (too few frames to join two independently sampled neighbours) is left with both
    neighbours finished before it; short windows go first."""
    n = len(has_keys)
    short = [False] * n if short is None else list(short)
    done = [False] * n
    passes: List[List[int]] = []
    while not all(done):
        pick: List[int] = []
        for i in sorted(range(n), key=lambda i: (not short[i], i)):
            near = [m for m in (i - 1, i + 1) if 0 <= m < n]
            if done[i] or any(m in pick for m in near):
                continue
            if not (has_keys[i] or any(done[m] for m in near)):
                continue
            # i would be the second neighbour of a short window still to go
            if any(short[m] and not done[m] and 0 <= 2 * m - i < n and (done[2 * m - i] or 2 * m - i in pick)
                   for m in near):
                continue
            pick.append(i)
        if not pick:
            raise KeyframeError("keyframes: no window of the request holds a keyframe")
        for i in pick:
            done[i] = True
        passes.append(sorted(pick))
    return passes


@dataclass
class _Plan:
    stretches: List[Tuple[int, int]]
    passes: List[List[int]]


def _plan(keys: Keyframes, length: int, window: int, overlap: int) -> _Plan:
    stretches = plan_windows(keys.frames, length, window, overlap)
    f = keys.frames
    has = [bool(((f >= s) & (f < e)).any()) for s, e in stretches]
    return _Plan(stretches, schedule_passes(has, [e - s < window // 2 for s, e in stretches]))


def _window_keys(keys: Keyframes, plan: _Plan, w: int, done: Dict[int, Tuple[np.ndarray, np.ndarray]],
                 length: int, window: int, overlap: int, context: int) -> Keyframes:
    """Window ``w``'s keys on its own frames: the finished neighbours' poses on the seam zones
    (full-body keys), and the request's keys in its span. A request's full-body key on a seam
    frame replaces the neighbour's pose; a partial one moves the pose's root to its root target."""
    start, stop = plan.stretches[w]
    end = min(start + window, length)
    n_j = keys.skeleton.n_joints
    ctx_rot: Dict[int, np.ndarray] = {}
    ctx_root: Dict[int, np.ndarray] = {}
    keyed = np.unique(np.round(np.linspace(0, overlap - 1, context)).astype(np.int64))
    for n, lo in ((w - 1, start), (w + 1, stop - overlap)):
        if n in done:
            q, p = done[n]
            for f in (lo + keyed).tolist():
                ctx_rot[f], ctx_root[f] = q[f - plan.stretches[n][0]], p[f - plan.stretches[n][0]].copy()
    full, axes = keys.full_keys, keys.root_axes()
    user = []
    for k in np.flatnonzero((keys.frames >= start) & (keys.frames < end)).tolist():
        f = int(keys.frames[k])
        if f in ctx_rot and not full[k]:
            ctx_root[f][axes[k]] = keys.root_pos[k][axes[k]]
        else:
            ctx_rot.pop(f, None)
            ctx_root.pop(f, None)
            user.append(k)
    ctx = sorted(ctx_rot)
    c_rot = np.array([ctx_rot[f] for f in ctx]).reshape(len(ctx), n_j, 4)
    c_root = np.array([ctx_root[f] for f in ctx]).reshape(len(ctx), 3)
    frames = np.array(ctx + keys.frames[user].tolist(), dtype=np.int64)
    order = np.argsort(frames, kind="stable")
    cat = lambda a, b: np.concatenate([a, b])[order]  # noqa: E731
    local, rot, root = frames[order] - start, cat(c_rot, keys.local_rot[user]), cat(c_root, keys.root_pos[user])
    if full[user].all():
        return Keyframes(keys.skeleton, local, rot, root, keys.fps, keys.scale)
    # a mixed set: the context keys' position and facing targets are their poses' own
    c = len(ctx)
    ck = Keyframes(keys.skeleton, np.arange(c), c_rot, c_root, keys.fps, keys.scale,
                   joint_mask=np.ones((c, n_j), dtype=bool)) if c else None
    assert keys.joint_mask is not None and keys.root_mask is not None and keys.ground_only is not None
    assert keys.positions is not None and keys.facing is not None  # filled in for partial sets
    return Keyframes(keys.skeleton, local, rot, root, keys.fps, keys.scale,
                     joint_mask=cat(np.ones((c, n_j), dtype=bool), keys.joint_mask[user]),
                     root_mask=cat(np.ones(c, dtype=bool), keys.root_mask[user]),
                     ground_only=cat(np.zeros(c, dtype=bool), keys.ground_only[user]),
                     positions=cat(ck.positions if ck else np.zeros((0, n_j, 3)), keys.positions[user]),
                     facing=cat(ck.facing if ck else np.zeros(0), keys.facing[user]))


def _fade(overlap: int) -> np.ndarray:
    """(overlap,) weights of the right window across a seam zone, strictly inside (0, 1)."""
    x = np.arange(1, overlap + 1) / (overlap + 1)
    return x * x * x * (x * (6 * x - 15) + 10)


def _blend(qa: np.ndarray, pa: np.ndarray, qb: np.ndarray, pb: np.ndarray, a: np.ndarray):
    qb = np.where((qa * qb).sum(-1, keepdims=True) < 0, -qb, qb)
    q = (1 - a)[:, None, None] * qa + a[:, None, None] * qb
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q, (1 - a)[:, None] * pa + a[:, None] * pb


def chain(row_keys: Sequence[Keyframes], length: int, window: int, sample: WindowSampler,
          overlap: int = OVERLAP, context: Optional[int] = None,
          batch_rows: bool = True) -> Tuple[np.ndarray, np.ndarray]:
    """``length``-frame motions through each row's keys, from windows of ``window`` frames.

    Args:
        row_keys: per output row, its keys at the model's fps and frame grid (rows of one
            keyframe set may share the object; they are planned once).
        length: output frames (model fps), at most :data:`MAX_LENGTH`.
        window: frames the sampler samples per window (the model's window).
        sample: samples a pass's windows (:data:`WindowSampler`).
        overlap: frames of each seam zone.
        context: how many of them (evenly spread) become keys of the later window
            (``None``: :data:`CONTEXT`).
        batch_rows: one ``sample`` call per pass for all rows; ``False``: one per pass and
            row, so that a row's batches, and so its results, depend on its own keys alone.
    Returns:
        (local rotations (R, length, J, 4), root positions (R, length, 3)), float64, in the
        keys' world frame.
    """
    if not 1 <= length <= MAX_LENGTH:
        raise KeyframeError(f"length: expected 1 to {MAX_LENGTH} frames, got {length}")
    context = CONTEXT if context is None else context
    if not 1 <= context <= overlap:
        raise NinbValueError(f"context: expected 1 to {overlap} (the overlap) frames, got {context}")
    plans: Dict[int, _Plan] = {}
    for keys in row_keys:
        if id(keys) not in plans:
            plans[id(keys)] = _plan(keys, length, window, overlap)
    done: List[Dict[int, Tuple[np.ndarray, np.ndarray]]] = [{} for _ in row_keys]
    for p in range(max(len(pl.passes) for pl in plans.values())):
        jobs = [WindowJob(r, w, _window_keys(keys, plans[id(keys)], w, done[r], length, window, overlap, context))
                for r, keys in enumerate(row_keys) if p < len(plans[id(keys)].passes)
                for w in plans[id(keys)].passes[p]]
        jobs.sort(key=lambda j: (j.window, j.row))  # rows of one window side by side
        calls = [jobs] if batch_rows else [[j for j in jobs if j.row == r] for r in dict.fromkeys(j.row for j in jobs)]
        for call in calls:
            results = sample(call)
            if len(results) != len(call):
                raise NinbValueError(f"sample: returned {len(results)} windows for {len(call)} jobs")
            for job, (wq, wr) in zip(call, results):
                done[job.row][job.window] = (np.asarray(wq, dtype=np.float64), np.asarray(wr, dtype=np.float64))
    n_j = row_keys[0].skeleton.n_joints
    rot = np.empty((len(row_keys), length, n_j, 4))
    root = np.empty((len(row_keys), length, 3))
    fade = _fade(overlap)
    for r, keys in enumerate(row_keys):
        stretches = plans[id(keys)].stretches
        for w, (start, stop) in enumerate(stretches):
            qa, pa = done[r][w]
            lo = start if w == 0 else start + overlap
            hi = stop if w == len(stretches) - 1 else stop - overlap
            rot[r, lo:hi], root[r, lo:hi] = qa[lo - start:hi - start], pa[lo - start:hi - start]
            if w < len(stretches) - 1:
                qb, pb = done[r][w + 1]
                zone = slice(hi - start, stop - start)
                rot[r, hi:stop], root[r, hi:stop] = _blend(qa[zone], pa[zone], qb[:overlap], pb[:overlap], fade)
    return rot, root

