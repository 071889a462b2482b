"""JSON text read strictly, and the typed readers of its fields.

:func:`load_json` refuses what Python's ``json`` would let through into numbers that break later
(``NaN``, ``Infinity``, integers of thousands of digits) and names the place of a syntax error;
the ``expect_*`` readers check one field each and raise a :class:`~ninb.errors.KeyframeError`
whose message starts with the field's JSON path (``$.keys[2].frame: expected an integer ...``).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any, List, Mapping, Optional, Union

from .errors import KeyframeError

__all__ = ["MAX_INT_DIGITS", "JsonTextError", "load_json", "parse_document", "field_path", "path_error", "kind_of",
           "expect_object", "expect_list", "expect_number", "expect_int", "expect_vector", "expect_string",
           "refuse_unknown"]

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def field_path(path: str, name: str) -> str:
    return f"{path}.{name}" if _IDENT.match(name) else f"{path}[{json.dumps(name)}]"


def path_error(path: str, msg: str) -> KeyframeError:
    return KeyframeError(f"{path}: {msg}")


def kind_of(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def expect_object(v: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(v, dict):
        raise path_error(path, f"expected an object, got {kind_of(v)}")
    return v


def expect_list(v: Any, path: str, n: Optional[int] = None, min_n: int = 0) -> list:
    if not isinstance(v, list):
        raise path_error(path, f"expected a list, got {kind_of(v)}")
    if n is not None and len(v) != n:
        raise path_error(path, f"expected {n} items, got {len(v)}")
    if len(v) < min_n:
        raise path_error(path, f"expected at least {min_n} item{'s' if min_n > 1 else ''}, got {len(v)}")
    return v


def expect_number(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise path_error(path, f"expected a number, got {kind_of(v)}")
    f = float(v) if not isinstance(v, int) or abs(v) < 2**1023 else math.inf
    if not math.isfinite(f):
        raise path_error(path, f"expected a finite number, got {v!r}")
    return f


def expect_int(v: Any, path: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
        raise path_error(path, f"expected an integer, got {kind_of(v)}")
    i = int(v)
    if not lo <= i <= hi:
        raise path_error(path, f"expected an integer in [{lo}, {hi}], got {i}")
    return i


def expect_vector(v: Any, path: str, n: int, what: str) -> List[float]:
    items = expect_list(v, path)
    if len(items) != n:
        raise path_error(path, f"expected {n} numbers ({what}), got {len(items)}")
    return [expect_number(x, f"{path}[{i}]") for i, x in enumerate(items)]


def expect_string(v: Any, path: str) -> str:
    if not isinstance(v, str) or not v:
        raise path_error(path, f"expected a non-empty string, got {kind_of(v)}")
    return v


def refuse_unknown(d: Mapping[str, Any], allowed: set, path: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise path_error(field_path(path, str(extra[0])), f"unknown field (allowed: {', '.join(sorted(allowed))})")


#: the most digits a JSON integer may have (a seed of 2**64 has 20); Python refuses more than
#: 4,300 with a bare ValueError, and no field of ninb needs a tenth of that
MAX_INT_DIGITS = 40


class JsonTextError(KeyframeError):
    """JSON text that does not parse: not UTF-8, invalid JSON, a non-finite constant, an
    integer of more than :data:`MAX_INT_DIGITS` digits, or nesting too deep."""


def _reject_constant(name: str) -> Any:
    raise JsonTextError(f"$: {name} is not a JSON number")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise JsonTextError(f"$: an integer of {len(text.lstrip('-')):,} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def load_json(data: Union[str, bytes]) -> Any:
    """JSON text (``bytes`` must be UTF-8) with bounded numbers: NaN, Infinity and integers of
    more than :data:`MAX_INT_DIGITS` digits are refused. Raises :class:`JsonTextError`."""
    if isinstance(data, (bytes, bytearray)):
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as e:
            raise JsonTextError(f"$: not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start})") from None
    if not data.strip():
        raise JsonTextError("$: empty: expected a JSON document")
    try:
        return json.loads(data, parse_constant=_reject_constant, parse_int=_bounded_int)
    except json.JSONDecodeError as e:
        raise JsonTextError(f"$: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except RecursionError:
        raise JsonTextError("$: JSON nested too deeply") from None


def parse_document(source: Union[str, bytes, os.PathLike, Mapping[str, Any]]) -> Mapping[str, Any]:
    """A document from JSON text, a file path, or an already-parsed dict.

    A ``str`` is JSON text when it starts with ``{`` (after whitespace) and a path otherwise.
    """
    if isinstance(source, Mapping):
        return source
    if isinstance(source, (bytes, bytearray)):
        return load_json(bytes(source))
    if isinstance(source, str) and source.lstrip().startswith("{"):
        return load_json(source)
    if isinstance(source, str) and not source.strip():
        raise KeyframeError("$: empty string: expected JSON text (starting with '{') or the path of a keyframes file")
    if isinstance(source, (str, os.PathLike)):
        p = Path(source)
        try:
            data = p.read_bytes()
        except OSError as e:
            raise KeyframeError(f"{p}: cannot read keyframes file ({e.strerror or e})") from None
        try:
            return load_json(data)
        except JsonTextError as e:
            raise KeyframeError(f"{p}: {str(e).removeprefix('$: ')}") from None
    raise KeyframeError(f"$: expected JSON text, a path or a dict, got {type(source).__name__}")
