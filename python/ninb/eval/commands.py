"""CLI commands of the evaluation layer (registered by ``ninb.cli``):

* ``ninb eval --model NAME_OR_DIR --data DIR [--split test] [--protocol quick|paper|standard] --out shard.json
  [--settings ...] [--methods ...] [--evaluator NAME_OR_DIR] [--no-resume] [--shard I/N]
  [--engine local|ray [--address ADDR] [--workers N]]`` (``ray``: :mod:`ninb.eval.engines`); the presets
  are :data:`ninb.eval.tasks.PROTOCOLS`, every override applies to each of them
* ``ninb eval merge A.json B.json ... --out results.json`` (the shards -> table)
* ``ninb report results.json [--out FILE]``
* ``ninb train evaluator --data DIR --out DIR [--minutes M] [--seed S]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..device import DEVICE_HELP, device_option


def _cmd_merge(a: argparse.Namespace) -> int:
    from ..errors import NinbValueError
    from .merge import merge_shards
    from .report import render_report

    if not a.inputs:
        raise NinbValueError("ninb eval merge: expected shard files (A.json B.json ...)")
    if a.out == "results.json" and any(Path(x).resolve() == Path(a.out).resolve() for x in a.inputs):
        raise NinbValueError("--out: would overwrite a shard file; name another --out")
    doc = merge_shards(a.inputs, a.out, allow_partial=a.partial)
    print(render_report(doc))
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


def _ray_engine(a: argparse.Namespace, model, evaluator, threads: int, dev):
    """``--engine ray``: the engine whose workers load ``model`` and ``evaluator`` as this process
    did (None for ``--engine local``)."""
    if a.engine != "ray":
        return None
    from .engines import ModelSource, RayEngine

    log = None if a.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    # a worker sees its one reserved GPU as cuda
    models = ModelSource.of(model, evaluator, threads, threads, "cuda" if dev.type == "cuda" else dev.type)
    return RayEngine(models, address=a.address, workers=a.workers, log=log)


#: ``ninb eval`` options that set how shards are run: not options of ``ninb eval merge``
RUN_ONLY = (("model", "--model"), ("data", "--data"), ("split", "--split"), ("protocol", "--protocol"),
            ("settings", "--settings"), ("methods", "--methods"), ("evaluator", "--evaluator"),
            ("no_resume", "--no-resume"), ("shard", "--shard"), ("variants", "--variants"), ("max_tasks", "--max-tasks"),
            ("n_windows", "--windows"), ("repeats", "--repeats"), ("steps", "--steps"), ("chunk", "--batch"),
            ("mm_conditions", "--mm-conditions"), ("mm_samples", "--mm-repeats"), ("cfg", "--cfg"), ("seed", "--seed"), ("subset_windows", "--subset-windows"),
            ("threads", "--threads"), ("device", "--device"), ("engine", "--engine"), ("address", "--address"),
            ("workers", "--workers"))
#: the protocol parameters ``ninb eval`` overrides, and their flags where not ``--name-with-dashes``
#: (type, bounds and help come from :class:`~ninb.eval.tasks.ProtocolParams`)
OVERRIDES = ("n_windows", "repeats", "steps", "chunk", "mm_conditions", "mm_samples", "cfg", "seed", "subset_windows")
OVERRIDE_FLAGS = {"n_windows": "--windows", "chunk": "--batch", "mm_samples": "--mm-repeats"}


def _refuse(a: argparse.Namespace, flags, command: str) -> None:
    from ..errors import NinbValueError

    given = [flag for dest, flag in flags if getattr(a, dest) not in (None, False)]
    if given:
        raise NinbValueError(f"{', '.join(given)}: not {'an option' if len(given) == 1 else 'options'} of {command}")


def _cmd_run(a: argparse.Namespace) -> int:
    import torch

    from ..device import resolve_device
    from ..models.evaluator import Evaluator
    from ..models.hub import resolve_model_dir
    from ..pipeline import InBetweener
    from .merge import merge_shards
    from .protocol import run_protocol
    from .report import render_report
    from .tasks import VARIANTS, parse_shard, protocol_params

    model, protocol, threads = a.model or "bandai-small", a.protocol or "quick", a.threads or 2
    overrides = {name: getattr(a, name) for name in OVERRIDES if getattr(a, name) is not None}
    protocol_params(protocol, overrides)  # bad values fail before any model loads
    shard = parse_shard(a.shard)
    torch.set_num_threads(max(1, threads))
    t0 = time.time()
    dev = resolve_device(a.device or "cpu", "--device")
    pipe = InBetweener.from_pretrained(model, threads=threads, device=dev)
    ev_dir = resolve_model_dir(a.evaluator or model, "evaluator")
    evaluator = Evaluator.from_pretrained(ev_dir)
    engine = _ray_engine(a, model, ev_dir, threads, dev)
    log = None if a.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    doc = run_protocol(pipe, evaluator, ev_dir, a.data, a.out, protocol=protocol, split=a.split or "test",
                       settings=a.settings, methods=a.methods, variants=a.variants or VARIANTS, shard=shard,
                       params=overrides, resume=not a.no_resume, model_name=str(model), log=log,
                       max_tasks=a.max_tasks, engine=engine)
    done, total = len(doc["tasks"]), doc["config"]["tasks_in_shard"]
    print(f"shard {shard[0]}/{shard[1]}: {done} of {total} tasks in {a.out} ({(time.time() - t0) / 60:.1f} min)",
          file=sys.stderr)
    if shard == (1, 1) and done == total:
        res = Path(a.out).with_suffix(".results.json")
        print(render_report(merge_shards([a.out], res)))
        print(f"wrote {res}", file=sys.stderr)
    if protocol == "quick":
        print("note: quick is a smoke test; its FID and multimodality are not comparable (use --protocol standard)",
              file=sys.stderr)
    return 0


def _cmd_eval(a: argparse.Namespace) -> int:
    from ..errors import NinbValueError

    if a.action == "merge":
        _refuse(a, RUN_ONLY, "ninb eval merge (the shards hold their run's options)")
        return _cmd_merge(a)
    _refuse(a, (("partial", "--partial"),), "ninb eval (it applies to ninb eval merge)")
    if a.inputs:
        raise NinbValueError(f"ninb eval: unexpected arguments {a.inputs} (only `ninb eval merge` takes files)")
    if not a.data:
        raise NinbValueError("ninb eval: --data is required (a folder of `ninb data prepare`)")
    if a.engine == "ray":
        from .engines import import_ray

        import_ray()  # before any model loads: without Ray, say how to install it
    else:
        _refuse(a, (("address", "--address"), ("workers", "--workers")), "ninb eval --engine local (they apply to --engine ray)")
    return _cmd_run(a)


def _cmd_report(a: argparse.Namespace) -> int:
    from .report import load_results, render_report

    text = render_report(load_results(a.results), digits=a.digits)
    if a.out:
        Path(a.out).write_text(text)
    else:
        print(text, end="")
    return 0


def _device(a: argparse.Namespace):
    """``--device``, checked to exist here (a typed error naming the option, before any model loads)."""
    from ..device import resolve_device

    return resolve_device(a.device, "--device")


def _cmd_train_evaluator(a: argparse.Namespace) -> int:
    from ..distributed import is_main_process
    from .train_evaluator import EvaluatorTrainConfig, train_evaluator

    cfg = EvaluatorTrainConfig(minutes=a.minutes, max_epochs=a.max_epochs, max_steps=a.max_steps, batch=a.batch,
                               lr=a.lr, seed=a.seed, threads=a.threads, dropout=a.dropout)
    device = _device(a)
    m = train_evaluator(a.data, a.out, cfg, progress=not a.quiet, device=device)
    if not is_main_process():  # under torchrun every rank returns the same metrics: one prints them
        return 0
    for split in ("val", "test"):
        r = m.get(split)
        if r:
            print(f"{split}: content top-1 {r['content_top1']:.3f}, top-3 {r['content_top3']:.3f}, "
                  f"style {r['style_top1']:.3f} ({r['windows']} windows)")
    print(f"trained {m['epochs']} epochs / {m['steps']} steps in {m['train_seconds'] / 60:.1f} min; "
          f"best checkpoint {Path(a.out) / 'best'} ({m['embedding_size']}-D embedding)")
    return 0


def register(sub: "argparse._SubParsersAction", train: "argparse._SubParsersAction") -> None:
    """Add ``eval``, ``report`` and ``train evaluator`` to the parsers."""
    from ..options import add_flags
    from .engines import ENGINES
    from .settings import METHODS, SETTING_NAMES
    from .tasks import PROTOCOLS, VARIANTS, ProtocolParams

    e = sub.add_parser("eval", help="run the evaluation protocol (settings x methods) and write results.json")
    e.add_argument("action", nargs="?", choices=("merge",), default=None,
                   help="merge: join shard files (given after it) into --out")
    e.add_argument("inputs", nargs="*", help="shard files for `ninb eval merge`")
    e.add_argument("--shard", default=None, help="run the I-th of N shards of the protocol's tasks (I/N)")
    e.add_argument("--variants", nargs="+", choices=VARIANTS, default=None,
                   help="paper: the protocol's steps and budgets, no refinement; refine: the same samples after "
                        "the keyframe refinement; default: the method as a user calls it, with the model card's "
                        "sampler and guidance (default: all three)")
    e.add_argument("--max-tasks", type=int, default=None, help="stop after this many new tasks (the shard resumes)")
    e.add_argument("--partial", action="store_true", help="merge: allow missing tasks (their cells are left out)")
    e.add_argument("--model", default=None, help="shipped model name or model folder (default: bandai-small)")
    e.add_argument("--data", default=None, help="prepared dataset folder (`ninb data prepare`, --all-test for new sets)")
    e.add_argument("--split", default=None, choices=("train", "val", "test"), help="default: test")
    e.add_argument("--protocol", default=None, choices=tuple(PROTOCOLS),
                   help="the preset (default: quick, a smoke test: minutes, FID/MM not comparable; standard: every "
                        "window, 3 repeats, 100 steps; paper: the paper's tables, 10 repeats, 1000 steps)")
    e.add_argument("--out", default="results.json",
                   help="the shard file (resumed; a complete single shard also writes the table to OUT.results.json); "
                        "merge: the table")
    e.add_argument("--settings", nargs="+", choices=SETTING_NAMES, default=None, help="default: all")
    e.add_argument("--methods", nargs="+", choices=METHODS, default=None, help="default: all")
    e.add_argument("--evaluator", default=None, help="evaluator name or folder (default: the model's)")
    e.add_argument("--no-resume", action="store_true", help="start over instead of resuming --out")
    # the protocol's parameters, overriding the preset's (None: the preset's value)
    add_flags(e, ProtocolParams, OVERRIDES, flags=OVERRIDE_FLAGS, defaults=dict.fromkeys(OVERRIDES))
    e.add_argument("--threads", type=int, default=None, help="default: 2")
    e.add_argument("--device", type=device_option, default=None,
                   help=DEVICE_HELP + " (the sampling; scoring stays on cpu; default: cpu)")
    e.add_argument("--engine", default=None, choices=ENGINES,
                   help="local: this process; ray: the protocol's tasks on a Ray cluster, one model load per "
                        "worker, failed tasks retried (pip install 'ninb[ray]')")
    e.add_argument("--address", default=None,
                   help="ray: the cluster to join (auto: the one `ray start` runs here; default: RAY_ADDRESS, "
                        "else a new local cluster)")
    e.add_argument("--workers", type=int, default=None,
                   help="ray: number of workers (default: the cluster's CPUs / --threads)")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(fn=_cmd_eval)

    r = sub.add_parser("report", help="print Markdown tables of a results.json")
    r.add_argument("results", help="results.json written by `ninb eval`")
    r.add_argument("--out", default=None, help="write the Markdown here instead of stdout")
    r.add_argument("--digits", type=int, default=3)
    r.set_defaults(fn=_cmd_report)

    t = train.add_parser("evaluator", help="train the content/style evaluator used by `ninb eval`")
    t.add_argument("--data", required=True, help="prepared dataset folder")
    t.add_argument("--out", required=True, help="run folder (best/, metrics.json, train.log)")
    t.add_argument("--minutes", type=float, default=8.0, help="wall-clock budget")
    t.add_argument("--max-epochs", type=int, default=None)
    t.add_argument("--max-steps", type=int, default=None)
    t.add_argument("--dropout", type=float, default=0.2, help="dropout before the heads")
    t.add_argument("--batch", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--device", type=device_option, default="auto",
                   help=DEVICE_HELP + "; under torchrun one GPU per local rank (nccl), or gloo on cpu")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train_evaluator)
