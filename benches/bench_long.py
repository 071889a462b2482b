"""Long in-betweens (``length`` beyond the model's window, :mod:`ninb.chaining`): cost and quality.

    nice -n 10 env PYTHONPATH=python .venv/bin/python benches/bench_long.py [--part speed|quality|both]
        [--model bandai-small] [--threads 1] [--repeats 3] [--draws 2] [--json out.json]

* ``speed``: wall time of one ``inbetween`` call (1 sample, ``img``, 100 steps, the same seed)
  for 128, 1,024 and 2,048 frames, ``--repeats`` rounds interleaved (128, 1024, 2048, 128, ...)
  after a warm-up; keys every 60-150 frames (one seeded draw per length) from the ping-pong
  loop of ``dataset-1_dance-short_normal_001`` (so a 2,048-frame request has real poses
  throughout). Wall and process CPU time (the same work on one thread, less what other
  processes on a shared machine take). Targets: 1,024 / 128 <= 9x, 2,048 / 1,024 <= 2x (medians).
* ``quality``: the three disjoint 633-frame segments of ``dataset-1_dance-short_normal_001``
  (the one Bandai clip of 600+ frames in the shared data; dataset-1, which ``bandai-small``
  never saw), ``--draws`` key draws each (spacing U{60..150} from frame 0), world-space keys
  through ``Keyframes.from_motion``. Long: one 633-frame sample per request. Single-window
  reference: for each key followed by another within 127 frames, the 128-frame window of the
  same segment starting there, with every key of the request inside it (so the same poses
  and spacings), one sample each, same settings. Reports the mean keyframe error (cm, mean
  over joints of the world-position error at each key) of both, and the jerk
  (:func:`ninb.metrics.jerk`) of the long outputs on the seam zones (the jerk samples that
  touch a zone) over the rest, with the same ratio on the real clip for reference.
  Targets: long / single keyframe error <= 1.5x, seam / within-window jerk <= 1.2x.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

DANCE = "bandai/fixtures/dataset-1_dance-short_normal_001.bvh"
SEGMENT = 633


def _data() -> Path:
    env = os.environ.get("NINB_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data"


def key_frames(length: int, rng: np.random.Generator) -> List[int]:
    """Frame 0, then steps drawn from U{60..150}, while inside ``length``."""
    out = [0]
    while True:
        nxt = out[-1] + int(rng.integers(60, 151))
        if nxt >= length:
            return out
        out.append(nxt)


def _world_pos(m) -> np.ndarray:
    return m.global_positions()


def _kf_error_cm(out, clip, frames) -> float:
    p, g = _world_pos(out)[frames], _world_pos(clip)[frames]
    return float(100 * np.linalg.norm(p - g, axis=-1).mean())


def _seam_mask(n_jerk: int, stretches, overlap: int) -> np.ndarray:
    """Jerk samples (sample t spans frames t..t+3) that touch a seam zone."""
    mask = np.zeros(n_jerk, dtype=bool)
    for start, _ in stretches[1:]:
        mask[max(0, start - 3):start + overlap] = True
    return mask


def speed(pipe, motion, threads, repeats: int, steps: int) -> Dict:
    import ninb

    loop = motion.with_arrays(np.concatenate([motion.local_rot, motion.local_rot[::-1]]),
                              np.concatenate([motion.root_pos, motion.root_pos[::-1]]))
    lengths = (128, 1024, 2048)
    keys = {n: ninb.Keyframes.from_motion(loop, key_frames(n, np.random.default_rng(n))) for n in lengths}
    run = lambda n: pipe.inbetween(keys[n], length=n, n_samples=1, method="img", steps=steps, seed=0,  # noqa: E731
                                   threads=threads)
    run(128)  # warm-up
    times: Dict[int, List[float]] = {n: [] for n in lengths}
    cpu: Dict[int, List[float]] = {n: [] for n in lengths}
    for r in range(repeats):
        for n in lengths:
            t, c = time.perf_counter(), time.process_time()
            run(n)
            times[n].append(time.perf_counter() - t)
            cpu[n].append(time.process_time() - c)
            print(f"  round {r}: {n} frames {times[n][-1]:.2f} s wall, {cpu[n][-1]:.2f} s CPU", flush=True)
    res: Dict = {"keys": {str(n): keys[n].frames.tolist() for n in lengths}}
    # wall time is what a user waits for; with one thread, the process's CPU time is the same
    # work less the time other processes on a shared machine took from it
    for name, d in (("wall", times), ("cpu", cpu)):
        med = {n: statistics.median(v) for n, v in d.items()}
        res[name] = {"s": {str(n): [round(x, 3) for x in v] for n, v in d.items()},
                     "median_s": {str(n): round(v, 3) for n, v in med.items()},
                     "ratio_1024_over_128": round(med[1024] / med[128], 3),
                     "ratio_2048_over_1024": round(med[2048] / med[1024], 3),
                     "ratio_1024_over_128_per_round": [round(a / b, 3) for a, b in zip(d[1024], d[128])],
                     "ratio_2048_over_1024_per_round": [round(a / b, 3) for a, b in zip(d[2048], d[1024])]}
    return res


def quality(pipe, motion, threads, draws: int, steps: int) -> Dict:
    import ninb
    from ninb.chaining import OVERLAP, plan_windows
    from ninb.metrics import jerk

    rows = []
    seam_j, within_j, seam_g, within_g = [], [], [], []
    long_err, single_err = [], []
    n_single = 0
    for seg in range(motion.n_frames // SEGMENT):
        clip = motion.slice(seg * SEGMENT, (seg + 1) * SEGMENT)
        for d in range(draws):
            frames = key_frames(SEGMENT, np.random.default_rng(1000 * seg + d))
            keys = ninb.Keyframes.from_motion(clip, frames)
            t = time.perf_counter()
            out = pipe.inbetween(keys, length=SEGMENT, method="img", steps=steps, seed=d, threads=threads)[0]
            t_long = time.perf_counter() - t
            e_long = _kf_error_cm(out, clip, frames)
            # the single-window reference: 128-frame windows at each key that has a next key inside
            starts = [f for f, g in zip(frames, frames[1:]) if g - f <= 127 and f + 128 <= SEGMENT]
            sets = [ninb.Keyframes.from_motion(clip.slice(s, s + 128), [f - s for f in frames if s <= f < s + 128])
                    for s in starts]
            e_single = []
            if sets:
                outs = pipe.inbetween_batch(sets, length=128, method="img", steps=steps, seed=d, threads=threads)
                e_single = [_kf_error_cm(o[0], clip.slice(s, s + 128), [f - s for f in frames if s <= f < s + 128])
                            for o, s in zip(outs, starts)]
            n_single += len(e_single)
            stretches = plan_windows(np.array(frames), SEGMENT, pipe.window, OVERLAP)
            j_out = jerk(_world_pos(out)[None])[0]
            j_gt = jerk(_world_pos(clip)[None])[0]
            mask = _seam_mask(len(j_out), stretches, OVERLAP)
            seam_j.append(j_out[mask]), within_j.append(j_out[~mask])
            seam_g.append(j_gt[mask]), within_g.append(j_gt[~mask])
            long_err.append(e_long)
            single_err += e_single
            row = {"segment": seg, "draw": d, "keys": frames, "windows": len(stretches), "long_s": round(t_long, 2),
                   "long_kf_cm": round(e_long, 2),
                   "single_kf_cm": round(float(np.mean(e_single)), 2) if e_single else None,
                   "seam_over_within_jerk": round(float(j_out[mask].mean() / j_out[~mask].mean()), 3)}
            rows.append(row)
            print("  " + json.dumps(row), flush=True)
    cat = np.concatenate
    res = {"requests": len(rows), "single_windows": n_single,
           "long_kf_cm": round(float(np.mean(long_err)), 2), "single_kf_cm": round(float(np.mean(single_err)), 2),
           "kf_ratio": round(float(np.mean(long_err) / np.mean(single_err)), 3),
           "seam_jerk": float(cat(seam_j).mean()), "within_jerk": float(cat(within_j).mean()),
           "jerk_ratio": round(float(cat(seam_j).mean() / cat(within_j).mean()), 3),
           "real_clip_jerk_ratio_same_frames": round(float(cat(seam_g).mean() / cat(within_g).mean()), 3),
           "seam_jerk_p95_over_within_p95": round(float(np.percentile(cat(seam_j), 95)
                                                       / np.percentile(cat(within_j), 95)), 3),
           "rows": rows}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("speed", "quality", "both"), default="both")
    ap.add_argument("--model", default="bandai-small")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--draws", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the numbers here")
    a = ap.parse_args()

    import ninb

    pipe = ninb.InBetweener.from_pretrained(a.model)
    motion = ninb.load_bvh(_data() / DANCE, scale=0.01)
    res: Dict = {"model": a.model, "threads": a.threads, "steps": a.steps}
    t0 = time.process_time()
    if a.part in ("speed", "both"):
        res["speed"] = speed(pipe, motion, a.threads, a.repeats, a.steps)
    if a.part in ("quality", "both"):
        res["quality"] = quality(pipe, motion, a.threads, a.draws, a.steps)
    res["cpu_s"] = round(time.process_time() - t0, 1)
    print(json.dumps({k: v for k, v in res.items() if k != "quality"} | {
        "quality": {k: v for k, v in res.get("quality", {}).items() if k != "rows"}}, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
