"""The ``ninb`` command line: demo, inbetween, data prepare, train, eval, report.

Each command registers itself through one function in :data:`COMMANDS`; only the command
being run is built in full, so ``ninb --help`` imports neither torch nor the models.
Option values are checked by :mod:`ninb.cli_args` (types, ranges, the ``--frames`` list,
the ``--out`` folder) before any model loads; API-level checks raise :class:`ninb.NinbError`, printed
as one ``ninb: error:`` line with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable, NoReturn, Dict, List, Optional, Sequence, Tuple

from .cli_args import FRAMES_HELP, JOINTS_HELP, POS, SEED, SHARED, check_out_folder, float_in, frame_list, int_in, joint_list
from .device import DEVICE_HELP, device_option
from .errors import NinbError

__all__ = ["main", "build_parser", "default_data_dir", "frame_list", "COMMANDS", "DEFAULT_SEED"]

DEFAULT_SEED = 0  # same command, same result; pass --seed for other samples (run.json records it)


def default_data_dir() -> Path:
    """``$NINB_DATA`` or ``../shared/data`` (relative to the working directory)."""
    return Path(os.environ.get("NINB_DATA", "../shared/data"))


# --- commands ------------------------------------------------------------------------------------
def _cmd_data_prepare(a: argparse.Namespace) -> int:
    from .data.prepare import PrepareConfig, prepare_dataset

    srcs = [Path(s) for s in a.src] if a.src else [default_data_dir() / "bandai" / "dataset-2.tar.xz"]
    for src in srcs:
        if not src.exists():
            raise NinbError(f"src {src}: not found")
    check_out_folder(a.out)
    cfg = PrepareConfig(stride=a.stride, eval_stride=a.eval_stride, min_frames=a.min_frames, mirror=not a.no_mirror,
                        seed=a.seed, scale=a.scale, all_test=a.all_test)
    man = prepare_dataset(srcs, a.out, cfg, progress=not a.quiet, labels=a.labels)
    c = man["counts"]
    print(f"prepared {a.out} in {man['seconds']:.1f}s")
    for s in ("train", "val", "test"):
        print(f"  {s:5s}: {c[s]['clips']:5d} clips, {c[s]['windows']:6d} windows")
    print(f"  dropped (shorter than {cfg.min_frames} frames): {c['dropped_clips']} clips")
    return 0


def _weight_list(text: str) -> List[float]:
    """``--source-weights``: comma-separated positive numbers."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated positive numbers, got {text!r}") from None
    if not vals or any(not (v > 0 and v < float("inf")) for v in vals):
        raise argparse.ArgumentTypeError(f"expected comma-separated positive, finite numbers, got {text!r}")
    return vals


def _train_config(a: argparse.Namespace, cls: type) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in vars(a).items() if k in names})


def _cmd_train_vae(a: argparse.Namespace) -> int:
    from .device import resolve_device
    from .distributed import is_main_process
    from .train.vae import VAETrainConfig, train_vae

    check_out_folder(a.out)
    resolve_device(a.device, "--device")
    m = train_vae(a.data, a.out, _train_config(a, VAETrainConfig), resume=a.resume, progress=not a.quiet,
                  device=a.device, init=a.init)
    if is_main_process():  # under torchrun every rank returns the same metrics: one prints them
        print(f"best validation: position {100 * m['pos_l2']:.2f} cm, rotation {m['rot'] * 57.2958:.2f} deg, "
              f"translation {100 * m['trans_l2']:.2f} cm; checkpoint {Path(a.out) / 'best'}")
    return 0


def _cmd_train_ldm(a: argparse.Namespace) -> int:
    from .device import resolve_device
    from .distributed import is_main_process
    from .train.ldm import LDMTrainConfig, train_ldm

    check_out_folder(a.out)
    resolve_device(a.device, "--device")
    m = train_ldm(a.data, a.vae, a.out, _train_config(a, LDMTrainConfig), resume=a.resume, progress=not a.quiet,
                  device=a.device, init=a.init)
    if is_main_process():  # one rank writes the model folder
        from .train.package import package_model

        model = package_model(a.vae, Path(a.out) / "best", a.data, Path(a.out) / "model", overwrite=True)
        print(f"best validation loss {m['val']:.5f} after {m['steps']} steps; model folder {model} "
              f"(ninb inbetween --model {model} ...)")
    return 0


def _cmd_package(a: argparse.Namespace) -> int:
    from .train.package import run

    return run(a)


def _add_package(sub: Any) -> None:
    from .train.package import add_arguments

    p = sub.add_parser("package", help=COMMANDS["package"][0])
    add_arguments(p)
    p.set_defaults(fn=_cmd_package)


def _cmd_train_frames(a: argparse.Namespace) -> int:
    from .train.frames import FrameTrainConfig, train_frame_model

    check_out_folder(a.out)
    if a.device not in ("auto", "cpu"):
        raise SystemExit(f"ninb train {a.train_command}: --device {a.device}: the motion-space baselines train on the CPU")
    m = train_frame_model(a.train_command, a.data, a.out, _train_config(a, FrameTrainConfig), resume=a.resume,
                          progress=not a.quiet)
    print(f"best validation loss {m['val_loss']:.4f} after {m['steps']} steps ({m['seconds'] / 60:.1f} min); "
          f"checkpoint {Path(a.out) / 'best'} (copy it to the model folder as {a.train_command}/)")
    return 0


def _options(a: argparse.Namespace) -> Dict[str, Any]:
    return {k: v for k, v in sorted(vars(a).items()) if k != "fn" and not k.endswith("_command")}


def _inbetween_source(a: argparse.Namespace) -> Path:
    """The file the keys come from (INPUT with --frames, or --keys), checked before anything loads."""
    if a.keys is None:
        if a.input is None:
            raise NinbError("input: required (a BVH file to take the keyframes from), unless --keys gives them as JSON")
        if a.frames is None:
            raise NinbError("--frames: required with an input BVH (or give the keyframes as JSON with --keys)")
        src, what = Path(a.input), f"input {a.input}"
    else:
        for given, name in ((a.input, "input"), (a.frames, "--frames"), (a.joints, "--joints")):
            if given is not None:
                raise NinbError(f"{name}: not used with --keys (the keys file gives the frames and what each key "
                                "constrains); give either INPUT --frames [--joints] or --keys")
        src, what = Path(a.keys), f"--keys {a.keys}"
    if not src.is_file():
        raise NinbError(f"{what}: {'is a folder, not a file' if src.is_dir() else 'not found'}")
    return src


def _inbetween_keys(a: argparse.Namespace, src: Path, pipe: Any) -> Tuple[Any, dict]:
    """The keyframes of ``ninb inbetween`` and their ``run.json`` record: a BVH file's poses at
    --frames (only --joints' positions with it), or a keys document on the model's skeleton."""
    from .errors import KeyframeError
    from .io.bvh import load_bvh
    from .keyframes import Keyframes as keyframes
    from .outputs import input_record
    from .rig.commands import load_rig_motion, own_skeleton

    rig = None if a.rig == "none" else a.rig
    if a.keys is not None:
        try:  # a document with a skeleton of its own is on that rig; else on the model's
            keys = keyframes.from_json(src, skeleton=None if rig is not None and own_skeleton(src, pipe.skeleton)
                                       else pipe.skeleton)
        except KeyframeError as e:
            raise NinbError(f"--keys {a.keys}: {e}") from None
        return keys, {"keys": input_record(src)["input"]}
    motion, rig_record = load_rig_motion(src, a.scale, rig, pipe.skeleton)
    if rig_record.get("inferred"):
        print(f"ninb: units: {rig_record['unit']} ({rig_record['metres_per_unit']:g} m), inferred from the rig's "
              f"height ({rig_record['height_m']:.2f} m); --scale overrides", file=sys.stderr)
    keys = keyframes.from_motion(motion, a.frames)
    if a.joints is not None:
        try:
            keys = keys.constrain(a.joints)
        except KeyframeError as e:
            raise NinbError(f"--joints: {str(e).split(': ', 1)[-1]}") from None
    return keys, {**input_record(src), **({"rig": rig_record} if rig_record else {})}


def _cmd_inbetween(a: argparse.Namespace) -> int:
    from .outputs import OutputSet, deferred_interrupts, model_record

    # --out is checked, and its staging folder made, before torch and the model load
    src = _inbetween_source(a)
    with OutputSet(a.out, overwrite=a.overwrite) as s:
        with deferred_interrupts():  # Ctrl-C takes effect once torch and the model are loaded
            from .io.bvh import save_bvh
            from .keyframes import Keyframes  # noqa: F401  (imported here, under deferred interrupts, with torch)
            from .device import resolve_device
            from .pipeline import InBetweener
            from .view import write_motions_page
            from .viz import render_gif

            pipe = InBetweener.from_pretrained(a.model, device=resolve_device(a.device, "--device"))
        keys, extra = _inbetween_keys(a, src, pipe)
        length = a.length if a.length is not None else int(keys.frames[-1]) + 1
        stem = src.stem + "_" + a.method
        if a.cfg is None:
            a.cfg = pipe.default_cfg(a.method)  # recorded in run.json as sampled
        samples = pipe.inbetween(keys, length=length, n_samples=a.samples, method=a.method, steps=a.steps,
                                 cfg=a.cfg, seed=a.seed, progress=not a.quiet, exact=a.exact, cleanup=a.cleanup,
                                 rig=None if a.rig == "none" else a.rig)
        for i, m in enumerate(samples):
            s.write(f"{stem}_{i:02d}.bvh", functools.partial(save_bvh, m))
        if a.preview:
            s.write(f"{stem}_preview.gif", functools.partial(render_gif, samples, key_frames=keys.frames.tolist()))
            s.write(f"{stem}_preview.html", functools.partial(write_motions_page, samples, keys=keys, title=f"ninb: {stem}"))
        record = {"command": "inbetween", "seed": a.seed, "options": _options(a), **model_record(a.model, pipe.directory),
                  **extra, "fps": float(keys.fps), "scale": float(keys.scale), "length": length}
        paths = s.commit(record)
    for p in paths:
        print(p)
    return 0


def _free_dir(base: Path) -> Path:
    """``base`` if it does not exist yet, else ``base-1``, ``base-2``, ... (never reuse a folder)."""
    if not os.path.lexists(base):
        return base
    k = 1
    while os.path.lexists(f"{base}-{k}"):
        k += 1
    return Path(f"{base}-{k}")


def _cmd_demo(a: argparse.Namespace) -> int:
    from .outputs import deferred_interrupts

    with deferred_interrupts():  # importing the demo imports torch (see deferred_interrupts)
        from .demo import run_demo

    out = _free_dir(Path(a.out) if a.out else Path("ninb-demo"))  # run_demo checks it before loading anything
    paths = run_demo(a.model, out, n_samples=a.samples, method=a.method, steps=a.steps, seed=a.seed,
                     progress=not a.quiet, record={"options": _options(a)})
    print(f"ninb demo: wrote {len(paths)} files into {out.resolve()}")
    for p in paths:
        print(f"  {p}")
    return 0


# --- registration ----------------------------------------------------------------------------------
class _HelpFormatter(argparse.HelpFormatter):
    """Help that shows an option's default where it has a real one (not None or False)."""

    def _get_help_string(self, action: argparse.Action) -> Optional[str]:
        text = action.help or ""
        d = action.default
        if "%(default)" not in text and action.option_strings and not any(d is x for x in (None, False, argparse.SUPPRESS)):
            text += " (default: %(default)s)"
        return text


def _methods() -> Sequence[str]:
    from .guidance.registry import METHODS

    return METHODS


def _add_demo(sub: Any) -> None:
    d = sub.add_parser("demo", help=COMMANDS["demo"][0], description=COMMANDS["demo"][0])
    d.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    d.add_argument("--out", default=None, help="output folder (default: ./ninb-demo); an existing one is never "
                                               "reused: -1, -2, ... is appended")
    d.add_argument("--samples", type=POS, default=4, help="number of in-betweens")
    d.add_argument("--method", default="img", choices=_methods(), help="in-betweening method")
    d.add_argument("--steps", type=POS, default=100, help="sampling steps")
    d.add_argument("--seed", type=SEED, default=DEFAULT_SEED, help="random seed (recorded in run.json)")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(fn=_cmd_demo)


def _add_inbetween(sub: Any) -> None:
    from .rig.commands import RIG_HELP, rig_option

    h = COMMANDS["inbetween"][0]
    ib = sub.add_parser("inbetween", help=h, description=h + ". Writes STEM_METHOD_NN.bvh (STEM: INPUT's or the "
                        "--keys file's; and the preview GIF) with run.json into the folder --out, all or nothing.")
    ib.add_argument("input", nargs="?", default=None, help="BVH file of any humanoid rig (not with --keys)")
    ib.add_argument("--frames", type=frame_list, default=None, help=FRAMES_HELP + " (required with INPUT)")
    ib.add_argument("--joints", type=joint_list, default=None, help=JOINTS_HELP)
    ib.add_argument("--keys", default=None, help="keyframes as a ninb-keyframes JSON document (versions 1 and 2: "
                    "full-body keys, joint positions, root paths, waypoints, facing) instead of INPUT and --frames; "
                    "loaded onto the model's skeleton")
    ib.add_argument("--samples", type=POS, default=4, help="number of in-betweens")
    ib.add_argument("--method", default="img", choices=_methods(), help="in-betweening method")
    ib.add_argument("--out", required=True, help="output folder: a new or empty one, or an earlier output set "
                                                 "with --overwrite")
    ib.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    ib.add_argument("--length", type=POS, default=None,
                    help="output frames (default: last keyframe + 1); beyond the model's window (128 frames for "
                         "bandai-small) overlapping windows are chained, up to 4,096 frames at the model's fps")
    ib.add_argument("--steps", type=POS, default=100, help="sampling steps")
    ib.add_argument("--cfg", type=float_in(), default=None,
                    help="classifier-free guidance scale (default: the model's for the method, model.json 'cfg')")
    ib.add_argument("--seed", type=SEED, default=DEFAULT_SEED, help="random seed (recorded in run.json)")
    ib.add_argument("--scale", type=float_in(positive=True), default=None,
                    help="file units to metres, e.g. 0.01 for centimetres (default: inferred from the rig's height, "
                         "printed and recorded in run.json)")
    ib.add_argument("--rig", type=rig_option, default="auto", help=RIG_HELP + "; none: the model's skeleton only "
                    "(default: auto; keys on another rig are retargeted onto the model and the outputs back)")
    ib.add_argument("--exact", action="store_true", help="post-process: hit the keyframes exactly, the correction "
                                                          "blended in time with the keyframe weights")
    ib.add_argument("--cleanup", choices=["feet"], default=None, help="post-process: remove foot sliding "
                                                                    "(contacts pinned by two-bone IK)")
    ib.add_argument("--preview", action="store_true", help="also write a preview GIF (and MP4 where ffmpeg is installed) and a 3-D HTML page")
    ib.add_argument("--overwrite", action="store_true", help="replace an earlier output set in --out")
    ib.add_argument("--device", type=device_option, default="cpu", help=DEVICE_HELP)
    ib.add_argument("--quiet", action="store_true")
    ib.set_defaults(fn=_cmd_inbetween)


def _add_data(sub: Any) -> None:
    data = sub.add_parser("data", help=COMMANDS["data"][0]).add_subparsers(dest="data_command", required=True,
                                                                          metavar="{prepare}")
    prep = data.add_parser("prepare", help="window, split and normalise BVH clips into a training cache")
    prep.add_argument("src", nargs="*", help="folders, .tar.xz or .bvh files, one dataset "
                      "(default: $NINB_DATA/bandai/dataset-2.tar.xz)")
    prep.add_argument("--labels", default=None, help="folder of dataset-N_{content,style}_label.txt lists "
                      "(default: a cfg folder beside a source)")
    prep.add_argument("--out", required=True, help="output folder (must not hold a dataset already)")
    prep.add_argument("--stride", type=POS, default=32, help="window stride on the training split (frames)")
    prep.add_argument("--eval-stride", type=POS, default=64, help="window stride on val/test (frames)")
    prep.add_argument("--min-frames", type=POS, default=64,
                      help="shorter clips are dropped; shorter than a window are padded")
    prep.add_argument("--no-mirror", action="store_true", help="do not add mirrored copies of training clips")
    prep.add_argument("--seed", type=SEED, default=0, help="split seed")
    prep.add_argument("--scale", type=float_in(positive=True), default=None,
                      help="length scale to metres (default: detect centimetres)")
    prep.add_argument("--all-test", action="store_true", help="put every clip in the test split (evaluation sets)")
    prep.add_argument("--quiet", action="store_true")
    prep.set_defaults(fn=_cmd_data_prepare)


def _config_defaults(cls: type) -> Dict[str, Any]:
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


def _add_train_options(t: argparse.ArgumentParser, cls: type) -> None:
    """The training options, their defaults read from the config dataclass ``cls``."""
    d = _config_defaults(cls)
    t.add_argument("--data", required=True, help="prepared dataset folder")
    t.add_argument("--out", required=True, help="run folder (checkpoints, train.log)")
    t.add_argument("--preset", default=d["preset"], choices=("small", "paper", "tiny"), help="model size")
    for opt in ("minutes", "max_steps", "batch", "lr", "seed", "threads"):
        check, text = SHARED[opt]
        assert check is not None
        t.add_argument("--" + opt.replace("_", "-"), type=check, default=d[opt], help=text)
    t.add_argument("--resume", action="store_true", help="continue from OUT/last")
    t.add_argument("--device", type=device_option, default="auto",
                   help=DEVICE_HELP + "; under torchrun one GPU per local rank (nccl), or gloo on cpu")
    t.add_argument("--log-every", type=POS, default=d["log_every"], help="log the loss every this many steps")
    if "source_weights" in d:
        t.add_argument("--source-weights", type=_weight_list, default=None, metavar="W1,W2,...",
                       help="drawing weight of each source of the prepared data, in the order `ninb data prepare` was "
                            "given them (e.g. 1,4: the second source's windows drawn 4x as often); default: all alike")
    t.add_argument("--quiet", action="store_true")


def _add_train(sub: Any) -> Any:
    from .train.ldm import LDMTrainConfig
    from .train.vae import VAETrainConfig

    train = sub.add_parser("train", help=COMMANDS["train"][0]).add_subparsers(dest="train_command", required=True)
    tv = train.add_parser("vae", help="train the motion INR VAE")
    _add_train_options(tv, VAETrainConfig)
    dv = _config_defaults(VAETrainConfig)
    tv.add_argument("--init", default=None, help="start from this VAE checkpoint's weights and statistics (a run's "
                                                  "best/ or a model folder's vae/), with a fresh optimiser and schedule")
    tv.add_argument("--decoder-only", action="store_true",
                    help="with --init: train the decoder only; the encoder and the latent statistics stay --init's, "
                         "so a DiT trained on its latents still fits")
    tv.add_argument("--crop", type=int_in(3), default=dv["crop"], help="contiguous frames decoded per window and step")
    for name, text in (("w_rot", "root-relative joint rotations (geodesic, rad)"), ("w_pos", "joint positions (L1, m)"),
                       ("w_vel", "joint velocities (L1, m/frame)"), ("w_acc", "joint accelerations (L1, m/frame^2)")):
        tv.add_argument("--" + name.replace("_", "-"), type=float_in(0.0), default=dv[name],
                        help=f"loss weight of the {text}")
    tv.set_defaults(fn=_cmd_train_vae)
    tl = train.add_parser("ldm", help="train the latent diffusion denoiser")
    _add_train_options(tl, LDMTrainConfig)
    tl.add_argument("--vae", required=True, help="VAE checkpoint folder or shipped model name")
    tl.add_argument("--init", default=None, help="start from this DiT checkpoint's weights (a run's best/ or a "
                                                  "model folder's dit/), with a fresh optimiser and schedule")
    dl = _config_defaults(LDMTrainConfig)
    for name, text in (("p_bernoulli", "share of rows keyed by per-frame Bernoulli draws (the rest: start/end keys)"),
                       ("p_late", "share of rows whose first key comes late (a free lead-in)"),
                       ("p_partial", "share of rows keyed on the root position only"),
                       ("lambda_geo", "weight of the keyframe (geometric) loss on the decoded prediction, "
                                      "beside the latent loss's 1")):
        tl.add_argument("--" + name.replace("_", "-"), type=float_in(0.0), default=dl[name], help=text)
    tl.add_argument("--max-startend-keys", type=int_in(1), default=dl["max_startend_keys"],
                    help="start/end rows hold 1 to this many keys (fewer: more training on weak conditions)")
    tl.set_defaults(fn=_cmd_train_ldm)
    from .train.frames import FrameTrainConfig

    for kind, text in (("condmdi", "train the CondMDI baseline (motion-space diffusion over frames)"),
                       ("tst", "train the two-stage transformer baseline (TST)")):
        tf = train.add_parser(kind, help=text)
        _add_train_options(tf, FrameTrainConfig)
        tf.set_defaults(fn=_cmd_train_frames)
    return train


def _add_eval_group(sub: Any, train: Any) -> None:
    """``eval``, ``report`` and ``train evaluator`` (registered by ninb.eval.commands); the
    evaluator's training defaults are taken from its config dataclass."""
    from .eval import commands as eval_commands

    eval_commands.register(sub, train)
    from .eval.train_evaluator import EvaluatorTrainConfig
    ev = train.choices["evaluator"]
    d = _config_defaults(EvaluatorTrainConfig)
    ev.set_defaults(**{a.dest: d[a.dest] for a in ev._actions if a.dest in d})


def _register_train(sub: Any) -> None:
    train = _add_train(sub)
    _add_eval_group(argparse.ArgumentParser().add_subparsers(), train)  # only `train evaluator` is kept


def _register_eval(sub: Any) -> None:
    _add_eval_group(sub, argparse.ArgumentParser().add_subparsers())  # `train evaluator` is built by `train`


# name -> (one-line help, registration). A new command (e.g. `serve`) adds one entry; the
# registration adds a subparser to `sub` and may import whatever it needs.
COMMANDS: Dict[str, Tuple[str, Callable[[Any], None]]] = {
    "demo": ("run the shipped model end to end on its built-in keyframes", _add_demo),
    "inbetween": ("sample in-betweens through keyframes taken from a BVH file or a keys JSON document", _add_inbetween),
    "data": ("dataset tools (prepare)", _add_data),
    "train": ("training (vae, ldm, evaluator)", _register_train),
    "package": ("a model folder (vae/, dit/, model.json) from trained checkpoints", _add_package),
    "eval": ("run the evaluation protocol (settings x methods) and write results.json", _register_eval),
    "report": ("print Markdown tables of a results.json", _register_eval),
    "rig": ("humanoid rigs: detect a joint map, retarget between rigs", lambda sub: _register_rig(sub)),
    "serve": ("HTTP JSON service with a warm model (needs the ninb[serve] extra)", lambda sub: _register_serve(sub)),
    "view": ("a 3-D HTML page of BVH files or of a folder ninb wrote (works offline)", lambda sub: _register_view(sub)),
}


def _register_rig(sub: Any) -> None:
    from .rig.commands import add_parser

    add_parser(sub)


def _register_view(sub: Any) -> None:
    from .view_command import add_parser  # ninb.view_command: the page itself is ninb.view

    add_parser(sub)


# --- serve (python/ninb/serve/) ---------------------------------------------------------------
def _register_serve(sub: Any) -> None:
    """``ninb serve``; the module imports fastapi/uvicorn only when the command runs."""
    from .serve.server import add_parser

    add_parser(sub)
# --- end serve -----------------------------------------------------------------------------------


def _polish(p: argparse.ArgumentParser) -> None:
    """Shared option checks and help texts, and defaults shown in help, in the whole tree."""
    p.formatter_class = _HelpFormatter
    for act in p._actions:
        if isinstance(act, argparse._SubParsersAction):
            for child in set(act.choices.values()):
                _polish(child)
            continue
        shared = SHARED.get(act.dest)
        if shared is None:
            continue
        check, text = shared
        if check is not None and act.type in (int, float):
            act.type = check
        if not act.help:
            act.help = text


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line naming the option, and where the help is (no usage dump).

    A value that starts with a minus and a digit (``--frames -1,30``, ``--cfg -0.5``) is taken
    as the option's value, so its own check explains what is wrong with it (argparse's rule
    takes only plain negative numbers, and then says "expected one argument")."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-[0-9.]")

    def error(self, message: str) -> "NoReturn":  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n(`{self.prog} --help` lists the options)\n")


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that command's options are built (the others are
    listed), else every command is built in full."""
    from . import __version__

    p = _Parser(prog="ninb", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"ninb {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (text, register) in COMMANDS.items():
        if (command is None or name == command) and name not in sub.choices:
            register(sub)
    for name, (text, register) in COMMANDS.items():  # the others listed only (they build when run)
        if name not in sub.choices:
            sub.add_parser(name, help=text, add_help=False)
    sub._choices_actions.sort(key=lambda act: list(COMMANDS).index(act.dest) if act.dest in COMMANDS else 99)
    _polish(p)
    return p


def _command_of(argv: Sequence[str]) -> Optional[str]:
    for tok in argv:
        if not tok.startswith("-"):
            return tok if tok in COMMANDS else ""
    return ""


def main(argv: Optional[List[str]] = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input, 130 interrupted).

    Run as the program (``argv`` None), a Ctrl-C after the command has finished is ignored:
    Python restores the default SIGINT action while it shuts down, and the process would die
    of the signal (exit -2, no message) after its outputs were complete."""
    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    finally:
        if as_program and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _main(argv: List[str]) -> int:
    try:
        try:
            args = build_parser(_command_of(argv)).parse_args(argv)
        except SystemExit as e:  # argparse: --help, --version, or a usage error already printed
            return int(e.code or 0) if not isinstance(e.code, str) else 2
        return int(args.fn(args) or 0)
    except NinbError as e:
        print(f"ninb: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ninb: interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # a filesystem error not tied to one option: still one line, no traceback
        where = f"{e.filename}: " if e.filename else ""
        print(f"ninb: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except BaseException as e:
        # Ctrl-C while native code calls back into Python (numpy's import, say) surfaces as the
        # native layer's PanicException wrapping the KeyboardInterrupt: still an interruption
        if type(e).__name__ == "PanicException" and "KeyboardInterrupt" in str(e):
            print("ninb: interrupted", file=sys.stderr)
            return 130
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
