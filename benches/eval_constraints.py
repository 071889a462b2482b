"""Partial keys, root paths and waypoints on real test clips, through the public API.

    PYTHONPATH=python nice -n 10 .venv/bin/python benches/eval_constraints.py [--windows 24]
        [--fid-windows 24] [--waypoint-windows N] [--steps 100] [--seed 0] [--threads 1]
        [--data ../shared/data] [--sections partial,path,waypoints,feet] [--tokens drop|zero]
        [--path-methods img[,none]] [--waypoint-methods img[,none]] [--feet-methods img,slerp]
        [--partial-methods img,none,dps] [--reference]
        [--out runs/eval_constraints.json]

Windows: 128-frame windows (start every 64 frames, as the evaluation split) of the dataset-2
clips that ``ninb data prepare``'s deterministic split (seed 0) puts in **test** (never seen in
training by ``bandai-small``), a seeded subset; the clips are streamed from
``dataset-2.tar.xz`` once and cached under ``cache/eval_constraints/``. Keys are posed the
user's way: world-space keys of the real window (``ninb.Keyframes.from_motion`` with
``joints=`` / ``ninb.Keyframes.root_path``), sampled by ``InBetweener.inbetween_batch`` (one
sample per window, seeds ``seed + window index``, 100 DDIM steps, fp32, the shipped guidance;
``batch_invariant=False`` as the evaluation protocol: one sampler run for all windows).

Sections (each prints its own table):

* ``partial``: Random K=5 frames (the protocol's mask, seed 0), keys on Hips (position and
  facing) and both feet only. Constrained-joint error (:func:`ninb.metrics.keyframe_error` with
  ``joint_mask``: mean L2 over Hips, Foot_L, Foot_R at the keys), jerk, FID and KID, for each of
  ``--partial-methods`` without refinement and with the same 200-step refinement
  (``refine_batch``), then for ``img`` with the model's defaults, with and without ``exact=True``;
  full-body keys on the same frames for reference.
* ``path``: the window's dense root path (128 frames, x, y, z) as the only condition: mean root
  error along the path for ``img`` (and ``none``); plausibility as FID / KID of the evaluator
  (``bandai-small``'s, against its training-split reference) of ``--fid-windows`` windows,
  beside unconstrained IMG's (``img`` with full-body Random K=5 keys, the usual task, on the
  same windows and seeds) and the real-vs-real floor (the real windows themselves). Windows are
  placed at frame 0 (as the reference) before they are embedded.
* ``waypoints``: ground x/z of the root at Random K=5 frames (``root_path`` with (K, 2)
  positions): horizontal error at the waypoints for ``img``.
* ``feet``: full-body Random K=5 keys, each of ``--feet-methods`` run twice through
  ``inbetween_batch`` (same seeds), without and with ``cleanup="feet"``: foot-skating ratio
  (:func:`ninb.contacts.skating_ratio`, both presets, the evaluator's calibrated thresholds as in
  the standard protocol) beside the real windows', keyframe error and mean jerk before and after.

``--tokens`` selects what v1's DiT sees of partial keys (``ninb.guidance.conditioning.PARTIAL_TOKENS``,
the ablation behind its default: ``drop`` = only full-body keys become tokens, ``zero`` = every
constrained frame, unconstrained features zeroed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tarfile
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
FEET = ("Hips", "Foot_L", "Foot_R")
#: guidance overrides of the constrained runs (``--set``; the unconstrained baseline keeps the shipped ones)
GUIDE: Dict[str, object] = {}


# --- data ---------------------------------------------------------------------------------------
def test_clips(data: Path, cache: Path) -> List[Path]:
    """The dataset-2 clips of the prepare split's test part (seed 0), cached as BVH files."""
    from ninb.data.prepare import PrepareConfig, _split_clips, parse_labels

    done = cache / "test_clips.json"
    if done.is_file():
        return [cache / n for n in json.loads(done.read_text())]
    tar = data / "bandai" / "dataset-2.tar.xz"
    with tarfile.open(tar, "r|*") as tf:
        names = sorted(Path(m.name).name for m in tf if m.isfile() and m.name.lower().endswith(".bvh"))
    split = _split_clips(names, [parse_labels(n)[0] for n in names], PrepareConfig())
    want = {n for n, s in zip(names, split) if s == "test"}
    cache.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tar, "r|*") as tf:
        for m in tf:
            n = Path(m.name).name
            if m.isfile() and n in want:
                f = tf.extractfile(m)
                assert f is not None
                (cache / n).write_bytes(f.read())
    done.write_text(json.dumps(sorted(want)))
    return [cache / n for n in sorted(want)]


def windows(paths: List[Path], n: int, seed: int):
    """A seeded subset of ``n`` 128-frame windows (world placement of their clip)."""
    from ninb.data.prepare import window_starts
    from ninb.io.bvh import load_bvh

    motions = {}
    cands: List[Tuple[Path, int]] = []
    for p in paths:
        m = load_bvh(p, scale=0.01)
        if m.n_frames >= 128:
            motions[p] = m
            cands += [(p, s) for s in window_starts(m.n_frames, 128, 64)]
    pick = np.sort(np.random.default_rng(seed).choice(len(cands), min(n, len(cands)), replace=False))
    out = [motions[cands[i][0]].slice(cands[i][1], cands[i][1] + 128) for i in pick]
    for i, w in zip(pick, out):
        w.name = f"{cands[i][0].stem}@{cands[i][1]}"
    return out, len(cands), len(motions)


# --- scoring ------------------------------------------------------------------------------------
def positions(ms) -> np.ndarray:
    return np.stack([m.global_positions() for m in ms])


def embed(evaluator, ms) -> np.ndarray:
    placed = [m.canonicalize(ground=False, frame=0) for m in ms]
    q = torch.tensor(np.stack([m.local_rot for m in placed]), dtype=torch.float32)
    r = torch.tensor(np.stack([m.root_pos for m in placed]), dtype=torch.float32)
    return evaluator.score(q, r)["embedding"].astype(np.float64)


#: the evaluator's embeddings of the last section's sets, by name (for the paired comparison)
EMBEDDINGS: Dict[str, np.ndarray] = {}


def plausibility(evaluator, ref, ms, name: Optional[str] = None) -> Dict[str, float]:
    from ninb.eval.scores import fid, kid

    e = embed(evaluator, ms)
    if name:
        EMBEDDINGS[name] = e
    k, ks = kid(e, ref.kid_sample, n_subsets=100, subset_size=len(e), seed=0)
    return {"fid": fid(e, (ref.mean, ref.cov)), "kid": k, "kid_std": ks, "n": len(e)}


def mean_jerk(ms) -> float:
    from ninb.metrics import jerk

    return float(np.asarray(jerk(positions(ms))).mean())


def row(name: str, **cols) -> None:
    print(f"| {name} | " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in cols.values()) + " |",
          flush=True)


# --- sections -----------------------------------------------------------------------------------
def section_partial(pipe, ws, masks, seeds, steps, reference: bool, evaluator, ref, methods) -> dict:
    """Each method without any refinement (IMG's final fitting steps off), then the same samples
    after the same :data:`~ninb.guidance.refine.PARTIAL_REFINE_STEPS`-step refinement
    (``refine_batch``: like for like), then ``img`` as a user calls it (the model card's sampler and
    guidance, which refine partial keys by default) with and without ``exact=True``."""
    import ninb
    from ninb.guidance.postprocess import exact_hits
    from ninb.guidance.refine import PARTIAL_REFINE_STEPS
    from ninb.metrics import keyframe_error

    sk = pipe.skeleton
    idx = [sk.index(n) for n in FEET]
    gt = positions(ws)
    jm = np.zeros(gt.shape[:3], dtype=bool)
    jm[:, :, idx] = True
    keysets = [ninb.Keyframes.from_motion(w, np.flatnonzero(mk), joints=list(FEET)) for w, mk in zip(ws, masks)]
    res: Dict[str, dict] = {}

    def score(name: str, outs, dt: float, title: str) -> None:
        e = keyframe_error(positions(outs), gt, masks, joint_mask=jm)
        pl = plausibility(evaluator, ref, outs)
        res[name] = {"error_m": float(e.mean()), "max_m": float(e.max()), "median_m": float(np.median(e)),
                     "per_window_m": e.tolist(), "jerk": mean_jerk(outs), **pl, "seconds": dt}
        row(title, err=100 * e.mean(), mx=100 * e.max(), j=res[name]["jerk"], fid=pl["fid"], kid=pl["kid"], s=round(dt))

    print("\n| Hips + feet keys, Random K=5 | constrained-joint error (cm) | per-window max (cm) | mean jerk | FID | KID | s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    off = dict(GUIDE, denoiser_precision="fp32", final_inner_steps=None, refine_steps=0)
    for method in methods:
        t0 = time.time()
        outs = pipe.inbetween_batch(keysets, 128, 1, method, steps, seeds=seeds, batch_invariant=False, guidance=off)
        score(method, [o[0] for o in outs], time.time() - t0, f"`{method}`, no refinement")
        t0 = time.time()
        refined = pipe.refine_batch(keysets, outs, steps=PARTIAL_REFINE_STEPS)
        score(f"{method}+refine", [o[0] for o in refined], time.time() - t0,
              f"`{method}` +{PARTIAL_REFINE_STEPS} refinement steps")
    t0 = time.time()
    outs = [o[0] for o in pipe.inbetween_batch(keysets, 128, 1, "img", seeds=seeds, batch_invariant=False)]
    score("img (default)", outs, time.time() - t0, "`img`, the model's defaults")
    t0 = time.time()
    ex = [exact_hits(o, k) for o, k in zip(outs, keysets)]
    dt = time.time() - t0
    e2 = keyframe_error(positions(ex), gt, masks, joint_mask=jm)
    res["img (default)+exact"] = {"error_m": float(e2.mean()), "max_m": float(e2.max()), "jerk": mean_jerk(ex),
                                  "jerk_increase": mean_jerk(ex) / res["img (default)"]["jerk"] - 1.0, "seconds": dt}
    row("`img`, the model's defaults, `exact=True`", err=100 * e2.mean(), mx=100 * e2.max(),
        j=res["img (default)+exact"]["jerk"], fid="–", kid="–", s=round(dt, 1))
    if reference:
        full = [ninb.Keyframes.from_motion(w, np.flatnonzero(mk)) for w, mk in zip(ws, masks)]
        t0 = time.time()
        outs = [o[0] for o in pipe.inbetween_batch(full, 128, 1, "img", steps, seeds=seeds, batch_invariant=False, guidance=off)]
        e = keyframe_error(positions(outs), gt, masks, joint_mask=jm)
        res["img_full_body_keys"] = {"error_m": float(e.mean()), "max_m": float(e.max()), "jerk": mean_jerk(outs),
                                     "seconds": time.time() - t0}
        row("`img`, full-body keys, no refinement (reference)", err=100 * e.mean(), mx=100 * e.max(),
            j=res["img_full_body_keys"]["jerk"], fid="–", kid="–", s=round(time.time() - t0))
    print(f"(real windows' mean jerk {mean_jerk(ws):.4g}; `exact=True` jerk change "
          f"{100 * res['img (default)+exact']['jerk_increase']:+.1f} %)")
    return res


def section_path(pipe, ws, masks, seeds, steps, evaluator, ref, methods) -> dict:
    import ninb

    sk = pipe.skeleton
    gt_root = np.stack([w.root_pos for w in ws])
    keysets = [ninb.Keyframes.root_path(sk, w.root_pos, fps=w.fps) for w in ws]
    res: Dict[str, dict] = {}
    print("\n| dense root path only | mean root error (cm) | per-window max (cm) | FID | KID | s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    real = plausibility(evaluator, ref, ws, "real")
    res["real"] = real
    row("real windows (floor)", err="–", mx="–", fid=real["fid"], kid=real["kid"], s="–")
    for method in methods:
        t0 = time.time()
        outs = [o[0] for o in pipe.inbetween_batch(keysets, 128, 1, method, steps, seeds=seeds, batch_invariant=False, guidance=dict(GUIDE, denoiser_precision="fp32"))]
        dt = time.time() - t0
        err = np.linalg.norm(np.stack([o.root_pos for o in outs]) - gt_root, axis=-1).mean(1)
        pl = plausibility(evaluator, ref, outs, f"path_{method}")
        res[method] = {"root_error_m": float(err.mean()), "max_m": float(err.max()), **pl, "seconds": dt}
        row(f"`{method}` on the path", err=100 * err.mean(), mx=100 * err.max(), fid=pl["fid"], kid=pl["kid"],
            s=round(dt))
    full = [ninb.Keyframes.from_motion(w, np.flatnonzero(mk)) for w, mk in zip(ws, masks)]
    t0 = time.time()
    outs = [o[0] for o in pipe.inbetween_batch(full, 128, 1, "img", steps, seeds=seeds, batch_invariant=False, guidance=dict(denoiser_precision="fp32"))]
    err = np.linalg.norm(np.stack([o.root_pos for o in outs]) - gt_root, axis=-1).mean(1)
    pl = plausibility(evaluator, ref, outs, "unconstrained")
    res["img_unconstrained"] = {"root_error_m": float(err.mean()), **pl, "seconds": time.time() - t0}
    row("`img`, full-body Random K=5 keys, no path", err=100 * err.mean(), mx=100 * err.max(), fid=pl["fid"],
        kid=pl["kid"], s=round(time.time() - t0))
    print(f"(FID ratio path/unconstrained {res['img']['fid'] / pl['fid']:.2f}, KID ratio "
          f"{res['img']['kid'] / pl['kid'] if pl['kid'] > 0 else float('nan'):.2f}; {len(ws)} windows each; KID std over 100 subsets: "
          f"real {real['kid_std']:.3g}, path {res['img']['kid_std']:.3g}, unconstrained {pl['kid_std']:.3g}; "
          f"KID is the unbiased MMD² as in the standard protocol, not scaled)")
    # window-paired: the path's sample and the unconstrained one share windows and seeds, so their
    # KID/FID difference has a range over paired random halves (ninb.eval.paired), and the real
    # windows against the unconstrained sample say how far the floor is
    from ninb.eval.paired import paired_difference

    for a_name, b_name in (("unconstrained", "path_img"), ("real", "unconstrained"), ("real", "path_img")):
        d = paired_difference(EMBEDDINGS[a_name], EMBEDDINGS[b_name], ref, draws=200, seed=0)
        res[f"paired_{b_name}_vs_{a_name}"] = d
        print(f"(paired, {b_name} - {a_name}, KID vs the whole reference sample: {d['kid_b']:.3g} - {d['kid_a']:.3g} = "
              f"{d['kid_diff']:+.3g} [{d['kid_diff_lo']:+.3g}, {d['kid_diff_hi']:+.3g}] over 200 paired halves; "
              f"ratio {d['kid_b'] / d['kid_a'] if d['kid_a'] > 0 else float('nan'):.2f}; FID {d['fid_diff']:+.1f} "
              f"[{d['fid_diff_lo']:+.1f}, {d['fid_diff_hi']:+.1f}])")
    return res


def section_waypoints(pipe, ws, masks, seeds, steps, methods, evaluator, ref) -> dict:
    import ninb

    sk = pipe.skeleton
    keysets, gts = [], []
    for w, mk in zip(ws, masks):
        f = np.flatnonzero(mk)
        keysets.append(ninb.Keyframes.root_path(sk, w.root_pos[f][:, [0, 2]], fps=w.fps, frames=f))
        gts.append(w.root_pos[f][:, [0, 2]])
    res: Dict[str, dict] = {}
    print("\n| ground waypoints, Random K=5 | horizontal error at the waypoints (cm) | per-window max (cm) | FID | s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for method in methods:
        t0 = time.time()
        outs = [o[0] for o in pipe.inbetween_batch(keysets, 128, 1, method, steps, seeds=seeds, batch_invariant=False, guidance=dict(GUIDE, denoiser_precision="fp32"))]
        dt = time.time() - t0
        err = np.array([np.linalg.norm(o.root_pos[k.frames][:, [0, 2]] - g, axis=-1).mean()
                        for o, k, g in zip(outs, keysets, gts)])
        pl = plausibility(evaluator, ref, outs)
        res[method] = {"error_m": float(err.mean()), "max_m": float(err.max()), **pl, "seconds": dt}
        row(f"`{method}`", err=100 * err.mean(), mx=100 * err.max(), fid=pl["fid"], s=round(dt))
    return res


def section_feet(pipe, ws, masks, seeds, steps, methods, ref) -> dict:
    import ninb
    from ninb.contacts import skating_ratio
    from ninb.metrics import keyframe_error

    gt = positions(ws)
    keysets = [ninb.Keyframes.from_motion(w, np.flatnonzero(mk)) for w, mk in zip(ws, masks)]

    def skate(ms) -> Dict[str, float]:
        return {pre: float(skating_ratio(ms, ref.calibration, preset=pre).mean()) for pre in ("paper", "condmdi")}

    real = skate(ws)
    res: Dict[str, dict] = {"real": {"skate": real, "jerk": mean_jerk(ws)}}
    print("\n| full-body keys, Random K=5 | skating (paper) | skating (condmdi) | keyframe error (cm) | mean jerk | s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    row("real windows", sp=real["paper"], sc=real["condmdi"], err="–", j=res["real"]["jerk"], s="–")
    for method in methods:
        for clean in (None, "feet"):
            t0 = time.time()
            outs = [o[0] for o in pipe.inbetween_batch(keysets, 128, 1, method, steps, seeds=seeds,
                                                       batch_invariant=False, cleanup=clean, guidance=dict(denoiser_precision="fp32"))]
            dt = time.time() - t0
            sk = skate(outs)
            e = keyframe_error(positions(outs), gt, masks)
            name = method + ("+cleanup" if clean else "")
            res[name] = {"skate": sk, "skate_gap_to_real": {k: sk[k] - real[k] for k in sk},
                         "key_error_m": float(e.mean()), "jerk": mean_jerk(outs), "seconds": dt}
            row(f"`{method}`" + (', `cleanup="feet"`' if clean else ""), sp=sk["paper"], sc=sk["condmdi"],
                err=100 * e.mean(), j=res[name]["jerk"], s=round(dt))
    print(f"({len(ws)} windows; calibration: rest heights {np.round(ref.calibration.rest_height, 4).tolist()} m, "
          f"margin {ref.calibration.margin} m)")
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=os.environ.get("NINB_DATA", str(ROOT.parent / "shared" / "data")))
    p.add_argument("--model", default="bandai-small")
    p.add_argument("--windows", type=int, default=24, help="windows of the partial-key and waypoint sections")
    p.add_argument("--fid-windows", type=int, default=24, help="windows of the root-path section (FID/KID)")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--sections", default="partial,path,waypoints,feet")
    p.add_argument("--waypoint-windows", type=int, default=None, help="windows of the waypoint section (default --windows)")
    p.add_argument("--path-methods", default="img", help="methods on the root path (comma-separated; img is needed "
                   "for the FID ratio)")
    p.add_argument("--waypoint-methods", default="img")
    p.add_argument("--feet-methods", default="img,slerp", help="methods of the feet section (comma-separated)")
    p.add_argument("--partial-methods", default="img,none,dps", help="methods of the partial section (comma-separated)")
    p.add_argument("--reference", action="store_true", help="partial section: also img with full-body keys")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a GuidanceConfig override for the constrained runs, e.g. geo_scale=0.8")
    p.add_argument("--tokens", choices=("drop", "zero"), default=None, help="ablation: the DiT's view of partial keys")
    p.add_argument("--out", default=str(ROOT / "runs" / "eval_constraints.json"))
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    import ninb
    from ninb.eval.reference import load_reference
    from ninb.eval.settings import get_setting
    from ninb.guidance import conditioning
    from ninb.models.evaluator import Evaluator
    from ninb.models.hub import resolve_model_dir

    if a.tokens:
        conditioning.PARTIAL_TOKENS = a.tokens
    for item in a.set:
        name, _, value = item.partition("=")
        GUIDE[name] = json.loads(value)
    t_all = time.time()
    clips = test_clips(Path(a.data), ROOT / "cache" / "eval_constraints")
    pipe = ninb.InBetweener.from_pretrained(a.model, threads=a.threads)
    sections = a.sections.split(",")
    n_max = max(a.windows if set(sections) & {"partial", "waypoints", "feet"} else 0, a.fid_windows if "path" in sections else 0)
    ws_all, n_cands, n_clips = windows(clips, n_max, a.seed)
    masks_all = get_setting("random5").mask(len(ws_all), 128, seed=0)
    seeds_all = [a.seed + i for i in range(len(ws_all))]
    # what the DiT sees of partial keys: a DiT trained with channel masks (v2) reads every
    # constrained frame as a masked token, whatever PARTIAL_TOKENS says (the pipeline's rule)
    tokens = ("zero (channel-masked tokens: the DiT reads masks)"
              if conditioning.reads_channel_masks(pipe.dit, pipe.skeleton.n_joints) else conditioning.PARTIAL_TOKENS)
    print(f"{a.model}: {len(clips)} test clips of dataset-2 ({n_clips} of >= 128 frames, {n_cands} windows); "
          f"{len(ws_all)} windows drawn (seed {a.seed}); {a.steps} steps, fp32, seeds {a.seed}+window; "
          f"DiT view of partial keys: {tokens}", flush=True)
    print(f"guidance overrides of the constrained runs: {GUIDE or 'none'}")
    out: Dict[str, object] = {"model": a.model, "steps": a.steps, "seed": a.seed, "tokens": tokens,
                              "guidance_overrides": dict(GUIDE),
                              "windows": [w.name for w in ws_all], "command": " ".join(sys.argv)}
    n = min(a.windows, len(ws_all))
    ev_dir = resolve_model_dir(a.model) / "evaluator"
    evaluator, ref = Evaluator.from_pretrained(ev_dir), load_reference(ev_dir)
    if "partial" in sections:
        out["partial"] = section_partial(pipe, ws_all[:n], masks_all[:n], seeds_all[:n], a.steps, a.reference,
                                         evaluator, ref, a.partial_methods.split(","))
        real = plausibility(evaluator, ref, ws_all[:n])
        print(f"(real windows' FID {real['fid']:.4g}, the floor at {n} windows)")
    if "path" in sections:
        m = min(a.fid_windows, len(ws_all))
        out["path"] = section_path(pipe, ws_all[:m], masks_all[:m], seeds_all[:m], a.steps, evaluator, ref,
                                   a.path_methods.split(","))
    if "waypoints" in sections:
        nw = min(a.waypoint_windows or n, len(ws_all))
        out["waypoints"] = section_waypoints(pipe, ws_all[:nw], masks_all[:nw], seeds_all[:nw], a.steps,
                                             a.waypoint_methods.split(","), evaluator, ref)
        real = plausibility(evaluator, ref, ws_all[:nw])
        print(f"(real windows' FID {real['fid']:.4g}, the floor at {nw} windows)")
    if "feet" in sections:
        out["feet"] = section_feet(pipe, ws_all[:n], masks_all[:n], seeds_all[:n], a.steps, a.feet_methods.split(","), ref)
    out["seconds"] = time.time() - t_all
    print(f"\ntotal {out['seconds']:.0f} s")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
