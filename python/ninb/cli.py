"""The ``ninb`` command line: demo, inbetween, data, train, eval, report, bench."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional

from .errors import NinbError

__all__ = ["main", "default_data_dir"]


def default_data_dir() -> Path:
    """``$NINB_DATA`` or ``../shared/data`` (relative to the working directory)."""
    return Path(os.environ.get("NINB_DATA", "../shared/data"))


def _cmd_data_prepare(a: argparse.Namespace) -> int:
    from .data.prepare import PrepareConfig, prepare_dataset

    src = Path(a.src) if a.src else default_data_dir() / "bandai" / "dataset-2.tar.xz"
    cfg = PrepareConfig(stride=a.stride, eval_stride=a.eval_stride, min_frames=a.min_frames, mirror=not a.no_mirror,
                        seed=a.seed, scale=a.scale, all_test=a.all_test)
    man = prepare_dataset(src, a.out, cfg, progress=not a.quiet)
    c = man["counts"]
    print(f"prepared {a.out} in {man['seconds']:.1f}s")
    for s in ("train", "val", "test"):
        print(f"  {s:5s}: {c[s]['clips']:5d} clips, {c[s]['windows']:6d} windows")
    print(f"  dropped (shorter than {cfg.min_frames} frames): {c['dropped_clips']} clips")
    return 0


def _cmd_train_vae(a: argparse.Namespace) -> int:
    from .train.vae import VAETrainConfig, train_vae

    cfg = VAETrainConfig(preset=a.preset, minutes=a.minutes, max_steps=a.max_steps, batch=a.batch, lr=a.lr,
                         seed=a.seed, threads=a.threads)
    m = train_vae(a.data, a.out, cfg, resume=a.resume, progress=not a.quiet)
    print(f"best validation: position {100 * m['pos_l2']:.2f} cm, rotation {m['rot'] * 57.2958:.2f} deg, "
          f"translation {100 * m['trans_l2']:.2f} cm; checkpoint {Path(a.out) / 'best'}")
    return 0


def _cmd_train_ldm(a: argparse.Namespace) -> int:
    from .train.ldm import LDMTrainConfig, train_ldm

    cfg = LDMTrainConfig(preset=a.preset, minutes=a.minutes, max_steps=a.max_steps, batch=a.batch, lr=a.lr,
                         seed=a.seed, threads=a.threads)
    train_ldm(a.data, a.vae, a.out, cfg, resume=a.resume, progress=not a.quiet)
    return 0


def _parse_frames(text: str) -> List[int]:
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise NinbError(f"--frames: expected comma-separated integers such as 0,40,80,127, got {text!r}") from None


def _free_dir(base: Path) -> Path:
    """``base`` if it does not exist yet, else ``base-1``, ``base-2``, ... (never reuse a folder)."""
    if not base.exists():
        return base
    k = 1
    while Path(f"{base}-{k}").exists():
        k += 1
    return Path(f"{base}-{k}")


def _write_samples(samples, out: Path, overwrite: bool, stem: str = "sample") -> List[Path]:
    from .io.bvh import save_bvh

    paths = []
    for i, m in enumerate(samples):
        p = out / f"{stem}_{i:02d}.bvh"
        save_bvh(m, p, overwrite=overwrite)
        paths.append(p)
    return paths


def _cmd_inbetween(a: argparse.Namespace) -> int:
    import numpy as np

    from .io.bvh import load_bvh
    from .keyframes import Keyframes
    from .pipeline import InBetweener

    src = Path(a.input)
    pipe = InBetweener.from_pretrained(a.model)
    scale = a.scale if a.scale is not None else pipe.vae.file_scale
    motion = load_bvh(src, scale=scale)
    frames = _parse_frames(a.frames)
    keys = Keyframes.from_motion(motion, frames)
    length = a.length if a.length is not None else int(max(frames)) + 1
    out = Path(a.out)
    stem = src.stem + "_" + a.method
    targets = [out / f"{stem}_{i:02d}.bvh" for i in range(a.samples)]
    if a.preview:
        targets.append(out / f"{stem}_preview.gif")
    existing = [str(p) for p in targets if p.exists()]
    if existing and not a.overwrite:  # before sampling, and before writing anything
        raise NinbError(f"{', '.join(existing)}: exists; pass --overwrite to replace")
    samples = pipe.inbetween(keys, length=length, n_samples=a.samples, method=a.method, steps=a.steps,
                             cfg=a.cfg, seed=a.seed, progress=not a.quiet)
    out.mkdir(parents=True, exist_ok=True)
    paths = _write_samples(samples, out, a.overwrite, stem=stem)
    if a.preview:
        from .viz import render_gif

        paths.append(render_gif(samples, targets[-1], key_frames=frames, overwrite=a.overwrite))
    for p in paths:
        print(p)
    return 0


def _cmd_demo(a: argparse.Namespace) -> int:
    from .demo import run_demo

    out = _free_dir(Path(a.out)) if a.out else _free_dir(Path("ninb-demo"))
    paths = run_demo(a.model, out, n_samples=a.samples, method=a.method, steps=a.steps, seed=a.seed,
                     progress=not a.quiet)
    print(f"ninb demo: wrote {len(paths)} files into {out.resolve()}")
    for p in paths:
        print(f"  {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ninb", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    from .guidance.methods import METHODS

    demo = sub.add_parser("demo", help="run the shipped model end to end on its built-in keyframes")
    demo.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    demo.add_argument("--out", default=None, help="output folder (default: ./ninb-demo, never overwritten)")
    demo.add_argument("--samples", type=int, default=4)
    demo.add_argument("--method", default="img", choices=METHODS)
    demo.add_argument("--steps", type=int, default=100)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--quiet", action="store_true")
    demo.set_defaults(fn=_cmd_demo)

    ib = sub.add_parser("inbetween", help="sample in-betweens through keyframes taken from a BVH file")
    ib.add_argument("input", help="BVH file of the model's skeleton")
    ib.add_argument("--frames", required=True, help="keyframe indices, e.g. 0,40,80,127")
    ib.add_argument("--samples", type=int, default=4)
    ib.add_argument("--method", default="img", choices=METHODS)
    ib.add_argument("--out", required=True, help="output folder")
    ib.add_argument("--model", default="bandai-small")
    ib.add_argument("--length", type=int, default=None, help="output frames (default: last keyframe + 1)")
    ib.add_argument("--steps", type=int, default=100)
    ib.add_argument("--cfg", type=float, default=1.2)
    ib.add_argument("--seed", type=int, default=None)
    ib.add_argument("--scale", type=float, default=None, help="file units to metres (default: the model's data scale)")
    ib.add_argument("--preview", action="store_true", help="also write a stick-figure GIF")
    ib.add_argument("--overwrite", action="store_true", help="replace existing output files")
    ib.add_argument("--quiet", action="store_true")
    ib.set_defaults(fn=_cmd_inbetween)

    data = sub.add_parser("data", help="dataset tools").add_subparsers(dest="data_command", required=True)
    prep = data.add_parser("prepare", help="window, split and normalise BVH clips into a training cache")
    prep.add_argument("src", nargs="?", help="folder, .tar.xz or .bvh (default: $NINB_DATA/bandai/dataset-2.tar.xz)")
    prep.add_argument("--out", required=True, help="output folder (must not hold a dataset already)")
    prep.add_argument("--stride", type=int, default=32, help="window stride on the training split (frames)")
    prep.add_argument("--eval-stride", type=int, default=64, help="window stride on val/test (frames)")
    prep.add_argument("--min-frames", type=int, default=64, help="shorter clips are dropped; shorter than a window are padded")
    prep.add_argument("--no-mirror", action="store_true", help="do not add mirrored copies of training clips")
    prep.add_argument("--seed", type=int, default=0, help="split seed")
    prep.add_argument("--scale", type=float, default=None, help="length scale to metres (default: detect centimetres)")
    prep.add_argument("--all-test", action="store_true", help="put every clip in the test split (evaluation sets)")
    prep.add_argument("--quiet", action="store_true")
    prep.set_defaults(fn=_cmd_data_prepare)

    train = sub.add_parser("train", help="training").add_subparsers(dest="train_command", required=True)
    tv = train.add_parser("vae", help="train the motion INR VAE")
    tl = train.add_parser("ldm", help="train the latent diffusion denoiser")
    for t, presets in ((tv, ("small", "paper", "tiny")), (tl, ("small", "paper", "tiny"))):
        t.add_argument("--data", required=True, help="prepared dataset folder")
        t.add_argument("--out", required=True, help="run folder (checkpoints, train.log)")
        t.add_argument("--preset", default="small", choices=presets)
        t.add_argument("--minutes", type=float, default=60.0, help="wall-clock budget")
        t.add_argument("--max-steps", type=int, default=None)
        t.add_argument("--batch", type=int, default=64)
        t.add_argument("--lr", type=float, default=1e-3)
        t.add_argument("--seed", type=int, default=0)
        t.add_argument("--threads", type=int, default=2)
        t.add_argument("--resume", action="store_true", help="continue from OUT/last")
        t.add_argument("--quiet", action="store_true")
    tl.add_argument("--vae", required=True, help="VAE checkpoint folder or shipped model name")
    tv.set_defaults(fn=_cmd_train_vae)
    tl.set_defaults(fn=_cmd_train_ldm)

    from .eval import commands as eval_commands  # `eval`, `report`, `train evaluator`

    eval_commands.register(sub, train)
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except NinbError as e:
        print(f"ninb: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ninb: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
