"""The ``ninb`` commands that make models: ``data prepare``, ``train vae|ldm|distill|condmdi|tst|mmm|evaluator``
and ``package`` (registered by :mod:`ninb.cli`; the training options' defaults are read from each
trainer's config dataclass)."""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any, Dict, List

from .cli_args import POS, SEED, SHARED, check_out_folder, float_in, int_in
from .device import DEVICE_HELP, device_option
from .errors import NinbError

__all__ = ["HELP", "default_data_dir", "add_data", "add_package", "register_train", "register_eval"]

#: the one-line help of each command of this module
HELP = {
    "data": 'dataset tools (prepare)',
    "train": 'training (vae, ldm, distill, condmdi, tst, mmm, evaluator)',
    "package": 'a model folder (vae/, dit/, model.json) from trained checkpoints',
    "eval": 'run the evaluation protocol (settings x methods) and write results.json',
}


def default_data_dir() -> Path:
    """``$NINB_DATA`` or ``../shared/data`` (relative to the working directory)."""
    return Path(os.environ.get("NINB_DATA", "../shared/data"))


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


def add_package(sub: Any) -> None:
    from .train.package import add_arguments

    p = sub.add_parser("package", help=HELP["package"])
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


def _cmd_train_mmm(a: argparse.Namespace) -> int:
    from .train.mmm import MMMTrainConfig, train_mmm

    check_out_folder(a.out)
    if a.device not in ("auto", "cpu"):
        raise SystemExit(f"ninb train mmm: --device {a.device}: the MMM baseline trains on the CPU")
    m = train_mmm(a.data, a.vq, a.out, _train_config(a, MMMTrainConfig), resume=a.resume, progress=not a.quiet)
    print(f"best validation loss {m['val_loss']:.4f} after {m['steps']} steps ({m['seconds'] / 60:.1f} min); "
          f"checkpoint {Path(a.out) / 'best'} (ninb package --mmm {Path(a.out) / 'best'} --out MODEL)")
    return 0


def add_data(sub: Any) -> None:
    data = sub.add_parser("data", help=HELP["data"]).add_subparsers(dest="data_command", required=True,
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


def _cmd_train_distill(a: argparse.Namespace) -> int:
    from .device import resolve_device
    from .distributed import is_main_process
    from .train.distill import DistillConfig, train_distill

    check_out_folder(a.out)
    resolve_device(a.device, "--device")
    m = train_distill(a.data, a.model, a.out, _train_config(a, DistillConfig), resume=a.resume, progress=not a.quiet,
                      device=a.device, init=a.init)
    if is_main_process():
        print(f"best validation loss {m['val']:.6f} after {m['steps']} steps; student {Path(a.out) / 'best'} "
              f"(docs/sampling.md: how a model folder ships it)")
    return 0


def _config_defaults(cls: type) -> Dict[str, Any]:
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


def _add_train_options(t: argparse.ArgumentParser, cls: type) -> None:
    """The training options, their defaults read from the config dataclass ``cls``."""
    d = _config_defaults(cls)
    t.add_argument("--data", required=True, help="prepared dataset folder")
    t.add_argument("--out", required=True, help="run folder (checkpoints, train.log)")
    if "preset" in d:
        spec = next(f for f in dataclasses.fields(cls) if f.name == "preset").metadata.get("ninb_spec", {})
        t.add_argument("--preset", default=d["preset"], choices=spec.get("choices") or ("small", "paper", "tiny"),
                       help="model size (and for the VAE its representation: mld-*, vq-* are the ablation's)")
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

    train = sub.add_parser("train", help=HELP["train"]).add_subparsers(dest="train_command", required=True)
    tv = train.add_parser("vae", help="train the motion INR VAE")
    _add_train_options(tv, VAETrainConfig)
    dv = _config_defaults(VAETrainConfig)
    tv.add_argument("--init", default=None, help="start from this VAE checkpoint's weights and statistics (a run's "
                                                  "best/ or a model folder's vae/), with a fresh optimiser and schedule")
    tv.add_argument("--decoder-only", action="store_true",
                    help="with --init: train the decoder only; the encoder and the latent statistics stay --init's, "
                         "so a DiT trained on its latents still fits")
    tv.add_argument("--bandwidth", type=int_in(1, 64), default=None,
                    help="time-encoding bands of the decoder (default: the preset's, or --init's); with --init, "
                         "added bands start at zero weight, so training starts from --init's motion")
    tv.add_argument("--crop", type=int_in(3), default=dv["crop"], help="contiguous frames decoded per window and step")
    for name, text in (("w_rot", "root-relative joint rotations (geodesic, rad)"), ("w_pos", "joint positions (L1, m)"),
                       ("w_vel", "joint velocities (L1, m/frame)"), ("w_acc", "joint accelerations (L1, m/frame^2)"),
                       ("w_detail", "gap between the decoded and the real mean jerk per joint and span of "
                                    "--detail-span frames (L1, m/frame^3)")):
        tv.add_argument("--" + name.replace("_", "-"), type=float_in(0.0), default=dv[name],
                        help=f"loss weight of the {text}")
    tv.add_argument("--detail-span", type=int_in(1), default=dv["detail_span"],
                    help="frames of jerk each detail span averages (a window's worth: one amount per window)")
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
    from .train.distill import DistillConfig

    td = train.add_parser("distill", help="distil a model's DiT into a few-step student with its CFG built in")
    _add_train_options(td, DistillConfig)
    dd = _config_defaults(DistillConfig)
    td.add_argument("--model", default="bandai-small", help="the teacher: a model folder or shipped model name")
    td.add_argument("--init", default=None, help="start from this student's weights (a run's best/) instead of the teacher's")
    td.add_argument("--steps", type=int_in(1, 500), default=dd["steps"],
                    help="DDIM steps of the student")
    td.add_argument("--teacher-steps", type=int_in(2, 64), default=dd["teacher_steps"],
                    help="the teacher's DDIM steps each student step is fitted to (2: the student of the 2S-step "
                         "sampler; more: of a sampler with more steps, at that many teacher passes per iteration)")
    td.add_argument("--cfg", type=float_in(0.0), default=dd["cfg"],
                    help="the teacher's classifier-free guidance scale the student learns")
    td.set_defaults(fn=_cmd_train_distill)
    from .train.frames import FrameTrainConfig

    for kind, text in (("condmdi", "train the CondMDI baseline (motion-space diffusion over frames)"),
                       ("tst", "train the two-stage transformer baseline (TST)")):
        tf = train.add_parser(kind, help=text)
        _add_train_options(tf, FrameTrainConfig)
        tf.set_defaults(fn=_cmd_train_frames)
    from .train.mmm import MMMTrainConfig

    tm = train.add_parser("mmm", help="train the MMM baseline's masked code transformer over a VQ-VAE")
    _add_train_options(tm, MMMTrainConfig)
    tm.add_argument("--vq", required=True, help="the VQ-VAE (a `ninb train vae --preset vq-small` run's best/)")
    tm.set_defaults(fn=_cmd_train_mmm)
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


def register_train(sub: Any) -> None:
    train = _add_train(sub)
    _add_eval_group(argparse.ArgumentParser().add_subparsers(), train)  # only `train evaluator` is kept


def register_eval(sub: Any) -> None:
    _add_eval_group(sub, argparse.ArgumentParser().add_subparsers())  # `train evaluator` is built by `train`
