"""CLI commands of the evaluation layer (registered by ``ninb.cli``):

* ``ninb eval --model NAME_OR_DIR --data DIR [--split test] [--protocol quick|paper] --out results.json
  [--settings ...] [--methods ...] [--evaluator NAME_OR_DIR] [--no-resume]``
* ``ninb report results.json [--out FILE]``
* ``ninb train evaluator --data DIR --out DIR [--minutes M] [--seed S]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _cmd_eval(a: argparse.Namespace) -> int:
    import torch

    from ..models.evaluator import Evaluator
    from ..pipeline import InBetweener
    from .protocol import run_protocol
    from .report import render_report

    torch.set_num_threads(max(1, a.threads))
    t0 = time.time()
    pipe = InBetweener.from_pretrained(a.model)
    evaluator = Evaluator.from_pretrained(a.evaluator or a.model)
    overrides = {"n_windows": a.windows, "repeats": a.repeats, "steps": a.steps, "batch_size": a.batch,
                 "mm_conditions": a.mm_conditions, "mm_repeats": a.mm_repeats, "cfg": a.cfg, "seed": a.seed}
    log = None if a.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    doc = run_protocol(pipe, evaluator, a.data, split=a.split, protocol=a.protocol, settings=a.settings,
                       methods=a.methods, out_path=a.out, resume=not a.no_resume, progress=not a.quiet,
                       params={k: v for k, v in overrides.items() if v is not None}, model_name=str(a.model),
                       evaluator_name=str(a.evaluator or a.model), log=log)
    print(render_report(doc))
    print(f"wrote {a.out} in {(time.time() - t0) / 60:.1f} min", file=sys.stderr)
    return 0


def _cmd_report(a: argparse.Namespace) -> int:
    from .report import load_results, render_report

    text = render_report(load_results(a.results), digits=a.digits)
    if a.out:
        Path(a.out).write_text(text)
    else:
        print(text, end="")
    return 0


def _cmd_train_evaluator(a: argparse.Namespace) -> int:
    from .train_evaluator import EvaluatorTrainConfig, train_evaluator

    cfg = EvaluatorTrainConfig(minutes=a.minutes, max_epochs=a.max_epochs, batch=a.batch, lr=a.lr, seed=a.seed,
                               threads=a.threads)
    m = train_evaluator(a.data, a.out, cfg, progress=not a.quiet)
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
    from .settings import METHODS, SETTING_NAMES

    e = sub.add_parser("eval", help="run the evaluation protocol (settings x methods) and write results.json")
    e.add_argument("--model", default="bandai-small", help="shipped model name or checkpoint folder")
    e.add_argument("--data", required=True, help="prepared dataset folder (`ninb data prepare`, --all-test for new sets)")
    e.add_argument("--split", default="test", choices=("train", "val", "test"))
    e.add_argument("--protocol", default="quick", choices=("quick", "paper"))
    e.add_argument("--out", default="results.json", help="results file (partial results are saved and resumed)")
    e.add_argument("--settings", nargs="+", choices=SETTING_NAMES, default=None, help="default: all")
    e.add_argument("--methods", nargs="+", choices=METHODS, default=None, help="default: all")
    e.add_argument("--evaluator", default=None, help="evaluator name or folder (default: the model's)")
    e.add_argument("--no-resume", action="store_true", help="start over instead of resuming --out")
    e.add_argument("--windows", type=int, default=None, help="override: number of windows")
    e.add_argument("--repeats", type=int, default=None, help="override: repeats")
    e.add_argument("--steps", type=int, default=None, help="override: sampling steps")
    e.add_argument("--batch", type=int, default=None, help="override: sampling batch size")
    e.add_argument("--mm-conditions", type=int, default=None, help="override: multimodality conditions")
    e.add_argument("--mm-repeats", type=int, default=None, help="override: samples per multimodality condition")
    e.add_argument("--cfg", type=float, default=None, help="override: classifier-free guidance scale")
    e.add_argument("--seed", type=int, default=None, help="override: protocol seed")
    e.add_argument("--threads", type=int, default=2)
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
    t.add_argument("--batch", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train_evaluator)
