"""The ``ninb`` command line: demo, inbetween, data prepare, train, eval, report.

Each command registers itself through one function in :data:`COMMANDS`; only the command
being run is built in full, so ``ninb --help`` imports neither torch nor the models.
Option values are checked by :mod:`ninb.cli_args` (types, ranges, the ``--frames`` list,
the ``--out`` folder) before any model loads; API-level checks raise :class:`ninb.NinbError`, printed
as one ``ninb: error:`` line with exit status 2.
"""

from __future__ import annotations

import argparse
import functools
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable, NoReturn, Dict, List, Optional, Sequence, Tuple

from . import train_commands
from .train_commands import default_data_dir
from .cli_args import FRAMES_HELP, JOINTS_HELP, POS, SHARED, float_in, frame_list, joint_list
from .device import DEVICE_HELP, device_option
from .errors import NinbError

__all__ = ["main", "build_parser", "default_data_dir", "frame_list", "COMMANDS", "DEFAULT_SEED"]

DEFAULT_SEED = 0  # same command, same result; pass --seed for other samples (run.json records it)


# --- commands ------------------------------------------------------------------------------------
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
            raise NinbError(f"--keys {a.keys}: {str(e).removeprefix(f'{src}: ')}") from None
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
            from .viz import ffmpeg_path, render_gif, render_mp4

            pipe = InBetweener.from_pretrained(a.model, device=resolve_device(a.device, "--device"))
        keys, extra = _inbetween_keys(a, src, pipe)
        length = a.length if a.length is not None else int(keys.frames[-1]) + 1
        stem = src.stem + "_" + a.method
        if a.cfg is None:
            a.cfg = pipe.default_cfg(a.method)  # recorded in run.json as sampled
        if a.steps is None:
            a.steps = pipe.default_steps  # recorded in run.json as sampled
        samples = pipe.inbetween(keys, length=length, n_samples=a.n_samples, method=a.method, steps=a.steps,
                                 cfg=a.cfg, seed=a.seed, progress=not a.quiet, exact=a.exact, cleanup=a.cleanup,
                                 rig=None if a.rig == "none" else a.rig)
        for i, m in enumerate(samples):
            s.write(f"{stem}_{i:02d}.bvh", functools.partial(save_bvh, m))
        if a.preview:
            s.write(f"{stem}_preview.gif", functools.partial(render_gif, samples, key_frames=keys.frames.tolist()))
            if ffmpeg_path():
                s.write(f"{stem}_preview.mp4", functools.partial(render_mp4, samples, key_frames=keys.frames.tolist()))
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
    paths = run_demo(a.model, out, n_samples=a.n_samples, method=a.method, steps=a.steps, seed=a.seed,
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


def _add_demo(sub: Any) -> None:
    d = sub.add_parser("demo", help=COMMANDS["demo"][0], description=COMMANDS["demo"][0])
    d.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    d.add_argument("--out", default=None, help="output folder (default: ./ninb-demo); an existing one is never "
                                               "reused: -1, -2, ... is appended")
    _sampling_flags(d, ("n_samples",), ("method", "steps", "seed"))
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(fn=_cmd_demo)


def _sampling_flags(p: argparse.ArgumentParser, outputs: Sequence[str], samples: Optional[Sequence[str]] = None) -> None:
    """The call's options ``outputs`` and ``samples`` (default: all) as flags, from their one schema
    (:mod:`ninb.options`)."""
    from .options import OutputOptions, SampleOptions, add_flags

    add_flags(p, OutputOptions, outputs, flags={"n_samples": "--samples"}, defaults={"n_samples": 4},
              helps={"n_samples": "number of in-betweens"})
    add_flags(p, SampleOptions, samples, defaults={"seed": DEFAULT_SEED},
              helps={"seed": "random seed (recorded in run.json)"})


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
    ib.add_argument("--out", required=True, help="output folder: a new or empty one, or an earlier output set "
                                                 "with --overwrite")
    ib.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    ib.add_argument("--length", type=POS, default=None,
                    help="output frames (default: last keyframe + 1); beyond the model's window (128 frames for "
                         "bandai-small) overlapping windows are chained, up to 4,096 frames at the model's fps")
    ib.add_argument("--scale", type=float_in(positive=True), default=None,
                    help="file units to metres, e.g. 0.01 for centimetres (default: inferred from the rig's height, "
                         "printed and recorded in run.json)")
    ib.add_argument("--rig", type=rig_option, default="auto", help=RIG_HELP + "; none: the model's skeleton only "
                    "(default: auto; keys on another rig are retargeted onto the model and the outputs back)")
    _sampling_flags(ib, ("n_samples", "exact", "cleanup"))
    ib.add_argument("--preview", action="store_true", help="also write a preview GIF (and MP4 where ffmpeg is installed) and a 3-D HTML page")
    ib.add_argument("--overwrite", action="store_true", help="replace an earlier output set in --out")
    ib.add_argument("--device", type=device_option, default="cpu", help=DEVICE_HELP)
    ib.add_argument("--quiet", action="store_true")
    ib.set_defaults(fn=_cmd_inbetween)


# name -> (one-line help, registration). A new command (e.g. `serve`) adds one entry; the
# registration adds a subparser to `sub` and may import whatever it needs.
COMMANDS: Dict[str, Tuple[str, Callable[[Any], None]]] = {
    "demo": ("run the shipped model end to end on its built-in keyframes", _add_demo),
    "inbetween": ("sample in-betweens through keyframes taken from a BVH file or a keys JSON document", _add_inbetween),
    "data": (train_commands.HELP["data"], train_commands.add_data),
    "train": (train_commands.HELP["train"], train_commands.register_train),
    "package": (train_commands.HELP["package"], train_commands.add_package),
    "eval": (train_commands.HELP["eval"], train_commands.register_eval),
    "report": ("print Markdown tables of a results.json", train_commands.register_eval),
    "rig": ("humanoid rigs: detect a joint map, retarget between rigs", lambda sub: _register_rig(sub)),
    "serve": ("HTTP JSON service with a warm model (needs the ninb[serve] extra)", lambda sub: _register_serve(sub)),
    "view": ("a 3-D HTML page of BVH files or of a folder ninb wrote (works offline)", lambda sub: _register_view(sub)),
    "export": ("export a model for runtimes without Python (onnx: the graphs ninb-rt runs)", lambda sub: _add_export(sub)),
}


def _register_rig(sub: Any) -> None:
    from .rig.commands import add_parser

    add_parser(sub)


def _register_view(sub: Any) -> None:
    from .view_command import add_parser  # ninb.view_command: the page itself is ninb.view

    add_parser(sub)


def _cmd_export_onnx(a: argparse.Namespace) -> int:
    from .pipeline import InBetweener

    pipe = InBetweener.from_pretrained(a.model)
    print(pipe.export_onnx(a.out, steps=a.steps, cfg=a.cfg, opset=a.opset, overwrite=a.overwrite))
    return 0


def _add_export(sub: Any) -> None:
    ex = sub.add_parser("export", help=COMMANDS["export"][0]).add_subparsers(dest="export_command", required=True)
    h = ("write the DiT step and the VAE decoder as ONNX with a manifest (sampler, CFG scale, skeleton, "
         "normalisation, checksums) for rust/ninb-runtime (docs/runtime.md)")
    o = ex.add_parser("onnx", help=h, description=h)
    o.add_argument("--model", default="bandai-small", help="shipped model name or model folder")
    o.add_argument("--out", required=True, help="export folder (must be empty or new unless --overwrite)")
    o.add_argument("--steps", type=POS, default=None, help="DDIM steps the runtime takes by default "
                                                            "(default: the model's default sampler's)")
    o.add_argument("--cfg", type=float_in(0.0), default=None,
                   help="classifier-free guidance scale (default: the model card's for method none)")
    o.add_argument("--opset", type=int, choices=(15, 17), default=17,
                   help="ONNX opset: 17 (onnxruntime, tract, Unreal NNE) or 15 (Unity's inference engine)")
    o.add_argument("--overwrite", action="store_true", help="replace an export already in --out")
    o.set_defaults(fn=_cmd_export_onnx)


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
