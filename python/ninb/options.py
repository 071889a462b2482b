"""The options of an in-betweening call, declared once.

:class:`SampleOptions` (how the motions are drawn) and :class:`OutputOptions` (what comes back)
hold each option's type, default, bounds and help. ``InBetweener.inbetween`` checks its keyword
arguments with them, ``ninb inbetween`` and ``ninb demo`` build their flags from them
(:func:`add_flags`) and ``ninb serve`` its request model (:func:`specs`, read by
:mod:`ninb.serve.schemas`), so a value is refused in the same words wherever it is given. The
guidance options are the fields of :class:`~ninb.guidance.GuidanceConfig`, listed beside each
method that reads them (:func:`ninb.guidance.registry.method_options`).
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, NamedTuple, Optional, Sequence, Tuple, Type

from ._checks import CFG_RANGE, MAX_ROWS, SEED_MAX
from ._config import _SPEC, StrictConfig, _check, _hints, option
from .errors import NinbValueError
from .guidance.registry import METHODS

__all__ = ["SampleOptions", "OutputOptions", "OptionSpec", "specs", "check_value", "add_flags"]

#: the largest ``steps`` any surface accepts; a model's own schedule length bounds it further
MAX_STEPS = 100_000


@dataclass(frozen=True)
class SampleOptions(StrictConfig):
    """How the motions are drawn."""

    method: str = option("img", choices=METHODS, doc="in-betweening method")
    steps: Optional[int] = option(None, lo=1, hi=MAX_STEPS,
                                  doc="sampling steps (default: the model's default sampler, model.json 'sampler'; 100: "
                                      "the sampler its guidance was tuned at; docs/sampling.md)")
    cfg: Optional[float] = option(None, lo=CFG_RANGE[0], hi=CFG_RANGE[1],
                                  doc="classifier-free guidance scale (default: the model's for the method, "
                                      "model.json 'cfg')")
    seed: Optional[int] = option(None, lo=0, hi=SEED_MAX, doc="same seed, same motions; an integer in [0, 2**64)")


@dataclass(frozen=True)
class OutputOptions(StrictConfig):
    """What comes back."""

    n_samples: int = option(1, lo=1, hi=MAX_ROWS, doc="motions to sample per keyframe set")
    exact: bool = option(False, doc="post-process: hit the keyframes exactly, the correction blended in time "
                                    "with the keyframe weights")
    cleanup: Optional[str] = option(None, choices=("feet",), doc="post-process: remove foot sliding (contacts "
                                                                  "pinned by two-bone IK)")


class OptionSpec(NamedTuple):
    """One option of an options class, as :func:`specs` reads it."""

    name: str
    type: type  # bool, int, float or str
    optional: bool
    default: Any
    lo: Optional[float]
    hi: Optional[float]
    choices: Optional[Tuple[str, ...]]
    doc: str


def specs(cls: Type[StrictConfig], names: Optional[Sequence[str]] = None) -> Iterator[OptionSpec]:
    """The options of ``cls`` (all, or ``names`` in that order)."""
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in names or list(fields):
        f, tp = fields[name], hints[name]
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = typing.get_origin(tp) is typing.Union and len(inner) < len(typing.get_args(tp))
        s = f.metadata.get(_SPEC, {})
        yield OptionSpec(name, inner[0] if optional else tp, optional, f.default, s.get("lo"), s.get("hi"),
                         s.get("choices"), s.get("doc", ""))


def check_value(cls: Type[StrictConfig], name: str, value: Any, label: Optional[str] = None) -> Any:
    """``value`` checked as ``cls``'s option ``name`` (a :class:`NinbValueError` naming ``label``,
    default ``name``)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)  # type: ignore[arg-type]
    return _check(value, _hints(cls)[name], label or name, f.metadata.get(_SPEC, {}))


def _flag_type(cls: Type[StrictConfig], s: OptionSpec):
    parse = {int: int, float: float, str: str}[s.type]

    def typed(text: str) -> Any:
        try:
            value = parse(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if s.type is int else 'a number'}, "
                                             f"got {text!r}") from None
        try:
            return check_value(cls, s.name, value)
        except NinbValueError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[-1]) from None

    typed.__name__ = {int: "integer", float: "number", str: "choice"}[s.type]
    return typed


def add_flags(parser: argparse.ArgumentParser, cls: Type[StrictConfig], names: Optional[Sequence[str]] = None,
              flags: Mapping[str, str] = {}, defaults: Mapping[str, Any] = {}, helps: Mapping[str, str] = {}) -> None:
    """One flag per option of ``cls`` (``--name-with-dashes``, or ``flags[name]``), its type,
    bounds, choices and help from the class; ``defaults`` and ``helps`` override the class's."""
    for s in specs(cls, names):
        flag = flags.get(s.name, "--" + s.name.replace("_", "-"))
        default = defaults.get(s.name, s.default)
        text = helps.get(s.name, s.doc)
        if s.type is bool:
            parser.add_argument(flag, dest=s.name, action="store_true", help=text)
        elif s.choices:  # checked by the schema's rule, the choices listed in the help
            parser.add_argument(flag, dest=s.name, type=_flag_type(cls, s), default=default,
                                metavar="{" + ",".join(s.choices) + "}", help=text)
        else:
            parser.add_argument(flag, dest=s.name, type=_flag_type(cls, s), default=default,
                                metavar=flag.lstrip("-").replace("-", "_").upper(), help=text)
