"""One policy for every config dataclass of ninb (private).

Configs arrive from user code, from ``model.json`` and checkpoint ``config.json`` files and
from the CLI, so they are checked where they are made, once, the same way:

* ``from_dict`` rejects unknown keys with :class:`~ninb.errors.NinbValueError` naming them
  (a misspelt option must never be dropped silently); a class's ``RETIRED`` keys are accepted
  with the one value that means what the class always does, and dropped;
* ``__post_init__`` checks every field against its annotation (``int``, ``float``, ``bool``,
  ``str``, ``Optional[...]``, ``List[...]``, ``Dict[str, ...]``) and the bounds or choices
  declared with :func:`option`: bools are not ints, strings are not numbers, NaN and inf are
  rejected, and each message names the field. Values are normalised (numpy scalars become
  Python ones, ints given for floats become floats).

A config is a ``@dataclass`` that inherits :class:`StrictConfig`; a subclass with its own
``__post_init__`` calls ``super().__post_init__()`` first, then checks what ties fields together.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, ClassVar, Dict, Mapping, Optional, Sequence, Tuple, Type, TypeVar

from ._checks import SEED_MAX, check_bool, check_choice, check_float, check_int
from .errors import NinbValueError

__all__ = ["StrictConfig", "option", "SEED_MAX"]

C = TypeVar("C", bound="StrictConfig")

_SPEC = "ninb_spec"


def option(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
           lo: Optional[float] = None, hi: Optional[float] = None, lo_open: bool = False,
           choices: Optional[Sequence[str]] = None, doc: str = "") -> Any:
    """A dataclass field with bounds (``lo <= v <= hi``, ``lo < v`` with ``lo_open``) or
    string ``choices``; for lists and dicts the bounds apply to each element or value."""
    spec = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": tuple(choices) if choices else None, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata={_SPEC: spec})
    return dataclasses.field(default=default, metadata={_SPEC: spec})


_HINTS: Dict[type, Dict[str, Any]] = {}


def _hints(cls: type) -> Dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _check(value: Any, tp: Any, name: str, spec: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union or origin is types.UnionType:
        inner = [a for a in args if a is not type(None)]
        if value is None and len(inner) < len(args):
            return None
        if len(inner) == 1:
            return _check(value, inner[0], name, spec)
        raise NinbValueError(f"{name}: unsupported annotation {tp!r}")  # pragma: no cover (config authoring error)
    lo, hi, lo_open, choices = spec.get("lo"), spec.get("hi"), spec.get("lo_open", False), spec.get("choices")
    if tp is bool:
        return check_bool(value, name)
    if tp is int:
        return check_int(value, name, None if lo is None else int(lo) + (1 if lo_open else 0),
                         None if hi is None else int(hi))
    if tp is float:
        return check_float(value, name, lo, hi, lo_open=lo_open)
    if tp is str:
        if choices:
            return check_choice(value, name, choices)
        if not isinstance(value, str):
            raise NinbValueError(f"{name}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple and args and args[-1] is not Ellipsis:
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise NinbValueError(f"{name}: expected {len(args)} values, got {type(value).__name__} {value!r}")
        return tuple(_check(v, a, f"{name}[{i}]", spec) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (list, typing.List, tuple, Sequence) or tp in (list, tuple):
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise NinbValueError(f"{name}: expected a list, got {type(value).__name__} {value!r}")
        elem = args[0] if args else Any
        return [_check(v, elem, f"{name}[{i}]", spec) for i, v in enumerate(value)]
    if origin in (dict, typing.Dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise NinbValueError(f"{name}: expected a mapping, got {type(value).__name__} {value!r}")
        kt, vt = args if args else (Any, Any)
        out = {}
        for k, v in value.items():
            k = _check(k, kt, f"{name} key", {})
            out[k] = _check(v, vt, f"{name}[{k!r}]", spec)
        return out
    return value  # Any or a type this policy leaves to the class


class StrictConfig:
    """Mixin of the config dataclasses: strict ``from_dict``, checked fields, ``to_dict``."""

    #: keys that files written by older builds may hold, each with the only value accepted
    #: (the behaviour the class has without the key); ``from_dict`` drops them
    RETIRED: ClassVar[Mapping[str, Any]] = {}

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if not f.init:
                continue
            spec = f.metadata.get(_SPEC, {})
            value = _check(getattr(self, f.name), hints.get(f.name, Any), f.name, spec)
            object.__setattr__(self, f.name, value)  # also works on frozen configs

    def __setattr__(self, name: str, value: Any) -> None:
        # a field assigned after construction gets the same check (``cfg.geo_scale = -5`` raises);
        # a subclass's cross-field checks run in __post_init__ only, so prefer ``replace``
        if name in self.__dict__:  # set before: a re-assignment, not the dataclass __init__ (checked after it)
            f = {f.name: f for f in dataclasses.fields(self)}.get(name)  # type: ignore[arg-type]
            if f is not None and f.init:
                value = _check(value, _hints(type(self)).get(name, Any), name, f.metadata.get(_SPEC, {}))
        super().__setattr__(name, value)

    @classmethod
    def field_names(cls) -> Tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)  # type: ignore[arg-type]

    @classmethod
    def check_keys(cls, keys: Any) -> None:
        """Raises :class:`NinbValueError` naming the keys that are not fields of ``cls``."""
        names = cls.field_names()
        unknown = sorted(str(k) for k in keys if k not in names)
        if unknown:
            raise NinbValueError(
                f"{cls.__name__}: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                f"(known: {', '.join(names)})"
            )

    @classmethod
    def from_dict(cls: Type[C], d: Mapping[str, Any]) -> C:
        """The config with the fields of ``d`` (others at their defaults); unknown keys raise."""
        if not isinstance(d, Mapping):
            raise NinbValueError(f"{cls.__name__}: expected a mapping of options, got {type(d).__name__}")
        d = dict(d)
        for k, v in cls.RETIRED.items():
            if k in d:
                if d[k] != v or isinstance(d[k], bool) != isinstance(v, bool):
                    raise NinbValueError(f"{k}: not an option of {cls.__name__}; accepted only as {v!r}, got {d[k]!r}")
                del d[k]
        cls.check_keys(d)
        try:
            return cls(**d)  # type: ignore[call-arg]
        except TypeError as e:  # a required field missing
            raise NinbValueError(f"{cls.__name__}: {e}") from None

    def to_dict(self) -> Dict[str, Any]:
        """The fields as a JSON-serialisable dict (the inverse of :meth:`from_dict`)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self) if f.init}  # type: ignore[arg-type]

    def replace(self: C, **changes: Any) -> C:
        """A copy with ``changes`` (checked like :meth:`from_dict`)."""
        type(self).check_keys(changes)
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v
