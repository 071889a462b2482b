"""Option types and checks of the ``ninb`` command line (argparse names the option in each message).

``frame_list`` parses ``--frames``; ``int_in``/``float_in`` build range-checked number types;
:data:`SHARED` gives options that several commands share one check and one help text;
``check_out_folder`` refuses an unusable ``--out`` before any model loads. Kept apart from
:mod:`ninb.cli` (the commands) so each module has one job; importing it costs no torch.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

from .errors import NinbError, NinbValueError

__all__ = ["CFG", "FRAMES_HELP", "JOINTS_HELP", "N_SAMPLES", "POS", "SEED", "SHARED", "check_out_folder", "float_in", "frame_list",
           "int_in", "joint_list"]

_FRAME_MAX = 10**7
FRAMES_HELP = ("keyframe indices into INPUT: increasing, comma-separated (0,40,80,127); a range a-b:s "
               "stands for a, a+s, ... up to b (0-120:40 is 0,40,80,120), a-b for every frame from a to b")


JOINTS_HELP = ("key only these joints: comma-separated names (Hips,Foot_L,Foot_R); each key then constrains their "
               "global positions, and naming the root joint (Hips) also its position and facing")


# --- option types (argparse names the option in the message) -----------------------------------
_INT = re.compile(r"[0-9]{1,9}")


def _entries(text: str, what: str, example: str, short: str) -> List[str]:
    """The stripped comma-separated entries of ``text``; an empty list or entry is an error."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected at least one {what}, e.g. {example}")
    out = []
    for k, raw in enumerate(text.split(",")):
        tok = raw.strip()
        if not tok:
            raise argparse.ArgumentTypeError(f"entry {k + 1} of {text!r} is empty (write them as {short})")
        out.append(tok)
    return out


def frame_list(text: str) -> List[int]:
    """Parse ``--frames``: comma-separated frame indices or ranges ``a-b`` / ``a-b:s``.

    Spaces around an entry are allowed; the result must be strictly increasing. Raises
    :class:`argparse.ArgumentTypeError` naming the bad entry.
    """
    out: List[int] = []
    for tok in _entries(text, "keyframe index", "0,40,80,127", "0,40,80"):
        out.extend(_frame_entry(tok))
    for a, b in zip(out, out[1:]):
        if b == a:
            raise argparse.ArgumentTypeError(f"frame {a} is duplicated in {text!r}")
        if b < a:
            raise argparse.ArgumentTypeError(f"frames must increase: {b} comes after {a} in {text!r}")
    return out


def joint_list(text: str) -> List[str]:
    """Parse ``--joints``: comma-separated joint names (checked against the skeleton later).

    Raises :class:`argparse.ArgumentTypeError` for an empty entry, a name with spaces or a
    duplicate."""
    out: List[str] = []
    for tok in _entries(text, "joint name", "Hips,Foot_L,Foot_R", "Hips,Foot_L"):
        if re.search(r"\s", tok):
            raise argparse.ArgumentTypeError(f"{tok!r} is not a joint name (separate names with commas: Hips,Foot_L)")
        if tok in out:
            raise argparse.ArgumentTypeError(f"joint {tok!r} is listed twice in {text!r}")
        out.append(tok)
    return out


def _frame_index(tok: str, whole: str) -> int:
    if tok.startswith("-") or tok.startswith("+"):
        raise argparse.ArgumentTypeError(f"{whole!r}: frame indices are whole numbers from 0 (no sign)")
    if not _INT.fullmatch(tok):
        if re.fullmatch(r"[0-9]+", tok):
            raise argparse.ArgumentTypeError(f"{whole!r}: frame {tok[:12]}... is too large")
        hint = " (separate keyframes with commas: 0,40)" if re.search(r"\s", tok) else ""
        raise argparse.ArgumentTypeError(f"{whole!r} is not a frame index or range a-b:s{hint}")
    v = int(tok)
    if v >= _FRAME_MAX:
        raise argparse.ArgumentTypeError(f"{whole!r}: frame {v} is too large (at most {_FRAME_MAX - 1})")
    return v


def _frame_entry(tok: str) -> List[int]:
    m = re.fullmatch(r"([^-:]*)-([^-:]*)(?::(.*))?", tok)
    if not m or tok.startswith("-"):
        return [_frame_index(tok, tok)]
    a, b = _frame_index(m.group(1), tok), _frame_index(m.group(2), tok)
    s = _frame_index(m.group(3), tok) if m.group(3) is not None else 1
    if s == 0:
        raise argparse.ArgumentTypeError(f"{tok!r}: the step of a range must be at least 1")
    if b <= a:
        raise argparse.ArgumentTypeError(f"{tok!r}: a range a-b needs a < b")
    return list(range(a, b + 1, s))


def int_in(lo: int, hi: Optional[int] = None) -> Callable[[str], int]:
    """An argparse type: a decimal integer in [lo, hi]."""
    def parse(text: str) -> int:
        t = text.strip()
        if not re.fullmatch(r"[+-]?[0-9]{1,18}", t):
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
        v = int(t)
        if v < lo or (hi is not None and v > hi):
            want = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"expected an integer {want}, got {text!r}")
        return v
    parse.__name__ = "integer"
    return parse


def float_in(lo: float = -math.inf, positive: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number (> 0 with ``positive``, else >= lo)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if (positive and v <= 0) or v < lo:
            raise argparse.ArgumentTypeError(f"expected a number {'> 0' if positive else f'>= {lo:g}'}, got {text!r}")
        return v
    parse.__name__ = "number"
    return parse


def _seed(text: str) -> int:
    """``--seed``: the API's rule (:func:`ninb._checks.check_seed`), an integer in [0, 2**64)."""
    from ._checks import SEED_MAX, check_seed  # numpy loads only once an option is parsed

    t = text.strip()
    if not re.fullmatch(r"[+-]?[0-9]{1,20}", t):
        raise argparse.ArgumentTypeError(f"expected an integer in [0, {SEED_MAX}], got {text!r}")
    try:
        seed = check_seed(int(t))
    except NinbValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("seed: ")) from None
    assert seed is not None
    return seed


_seed.__name__ = "integer"


def _checked(parse: Callable[[str], Any], check: str, name: str) -> Callable[[str], Any]:
    """An argparse type: ``text`` parsed by ``parse`` (an :func:`int_in` or :func:`float_in`), then
    the API's own check ``ninb._checks.<check>``, so the command line and ``InBetweener`` agree."""
    def typed(text: str) -> Any:
        from . import _checks  # numpy loads only once an option is parsed

        value = parse(text)
        try:
            return getattr(_checks, check)(value)
        except NinbValueError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[-1]) from None
    typed.__name__ = name
    return typed


POS = int_in(1)
SEED = _seed
#: ``--cfg`` and ``--samples``: the API's rules (:func:`ninb._checks.check_cfg`, ``check_n_samples``)
CFG = _checked(float_in(), "check_cfg", "number")
N_SAMPLES = _checked(int_in(-10**17), "check_n_samples", "integer")

# Shared options get the same check and help text in every command, also in the commands
# that ninb.eval.commands registers (by dest; explicit help wins).
SHARED: Dict[str, Tuple[Optional[Callable[[str], Any]], str]] = {
    "threads": (POS, "torch intra-op threads"),
    "batch": (POS, "batch size"),
    "max_steps": (POS, "stop after this many optimiser steps (default: the time budget decides)"),
    "max_epochs": (POS, "stop after this many epochs (default: the time budget decides)"),
    "minutes": (float_in(positive=True), "wall-clock training budget in minutes"),
    "lr": (float_in(positive=True), "learning rate"),
    "seed": (SEED, "random seed"),
    "quiet": (None, "no progress bars"),
    "steps": (POS, "sampling steps"),
    "windows": (POS, "override: number of windows"),
    "repeats": (POS, "override: repeats"),
    "mm_conditions": (POS, "override: multimodality conditions"),
    "mm_repeats": (POS, "override: samples per multimodality condition"),
    "cfg": (CFG, "classifier-free guidance scale"),
    "digits": (int_in(0, 12), "decimal digits in the tables"),
    "split": (None, "dataset split"),
    "protocol": (None, "evaluation protocol preset (quick: minutes, standard, paper: the paper's sizes)"),
}


def check_out_folder(path: str, what: str = "--out") -> None:
    """For commands that create their own folder: refuse a file or a path under a file early."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NinbError(f"{what} {path}: is a file, not a folder")
    q = p
    while not q.exists() and q.parent != q:
        q = q.parent
    if q.exists() and not q.is_dir():
        raise NinbError(f"{what} {path}: {q} is a file, so no folder can be created under it")
    if q.exists() and not os.access(q, os.W_OK | os.X_OK):
        raise NinbError(f"{what} {path}: cannot create files in {q} (permission denied)")
