"""Keyframes as JSON (schema ``ninb-keyframes`` version 1), without third-party validators.

The schema is shipped as ``ninb/schema/keyframes-v1.json`` (see :func:`schema`); this module
checks documents by hand so that the core install needs no validation library, and every
error is a :class:`~ninb.errors.KeyframeError` whose message starts with the JSON path of the
bad field, e.g. ``$.keys[2].rotations.Hips: expected 4 numbers (x, y, z, w), got 3``.

A document::

    {"format": "ninb-keyframes", "version": 1, "fps": 30,
     "units": {"length": "m", "rotation": "quaternion"},
     "skeleton": {"joints": ["Hips", ...], "parents": [-1, 0, ...], "offsets": [[0, 0, 0], ...]},
     "keys": [{"frame": 0, "root_position": [0, 0.9, 0], "rotations": {"Hips": [0, 0, 0, 1], ...}},
              {"frame": 40, "joints": ["Hips", "LeftFoot"], "rotations": {...}}]}
"""

from __future__ import annotations

import json
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

from .errors import KeyframeError

if TYPE_CHECKING:  # pragma: no cover
    from .keyframes import Keyframes
    from .motion import Skeleton

__all__ = ["FORMAT", "VERSION", "LENGTH_UNITS", "schema", "keyframes_from_json", "keyframes_to_dict",
           "keyframes_to_json", "parse_document"]

FORMAT = "ninb-keyframes"
VERSION = 1
LENGTH_UNITS: Dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ROTATIONS = ("quaternion", "euler")
_TOP = {"format", "version", "fps", "units", "file_scale", "skeleton", "keys"}
_KEY = {"frame", "root_position", "rotations", "joints"}
_SKEL = {"joints", "parents", "offsets", "channels", "end_sites"}
_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
MAX_FRAME = 2**31 - 1


def schema() -> Dict[str, Any]:
    """The JSON Schema (draft-07) of version 1, as shipped in the package."""
    text = resources.files("ninb").joinpath("schema/keyframes-v1.json").read_text(encoding="utf-8")
    return json.loads(text)


def _key(path: str, name: str) -> str:
    return f"{path}.{name}" if _IDENT.match(name) else f"{path}[{json.dumps(name)}]"


def _fail(path: str, msg: str) -> KeyframeError:
    return KeyframeError(f"{path}: {msg}")


def _kind(v: Any) -> str:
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


def _obj(v: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(v, dict):
        raise _fail(path, f"expected an object, got {_kind(v)}")
    return v


def _list(v: Any, path: str, n: Optional[int] = None, min_n: int = 0) -> list:
    if not isinstance(v, list):
        raise _fail(path, f"expected a list, got {_kind(v)}")
    if n is not None and len(v) != n:
        raise _fail(path, f"expected {n} items, got {len(v)}")
    if len(v) < min_n:
        raise _fail(path, f"expected at least {min_n} item{'s' if min_n > 1 else ''}, got {len(v)}")
    return v


def _num(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(path, f"expected a number, got {_kind(v)}")
    f = float(v) if not isinstance(v, int) or abs(v) < 2**1023 else math.inf
    if not math.isfinite(f):
        raise _fail(path, f"expected a finite number, got {v!r}")
    return f


def _int(v: Any, path: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
        raise _fail(path, f"expected an integer, got {_kind(v)}")
    i = int(v)
    if not lo <= i <= hi:
        raise _fail(path, f"expected an integer in [{lo}, {hi}], got {i}")
    return i


def _vec(v: Any, path: str, n: int, what: str) -> List[float]:
    items = _list(v, path)
    if len(items) != n:
        raise _fail(path, f"expected {n} numbers ({what}), got {len(items)}")
    return [_num(x, f"{path}[{i}]") for i, x in enumerate(items)]


def _str(v: Any, path: str) -> str:
    if not isinstance(v, str) or not v:
        raise _fail(path, f"expected a non-empty string, got {_kind(v)}")
    return v


def _unknown(d: Mapping[str, Any], allowed: set, path: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise _fail(_key(path, str(extra[0])), f"unknown field (allowed: {', '.join(sorted(allowed))})")


def _reject_constant(name: str) -> Any:
    raise KeyframeError(f"$: {name} is not a JSON number")


def parse_document(source: Union[str, bytes, os.PathLike, Mapping[str, Any]]) -> Mapping[str, Any]:
    """A document from JSON text, a file path, or an already-parsed dict.

    A ``str`` is JSON text when it starts with ``{`` (after whitespace) and a path otherwise.
    """
    if isinstance(source, Mapping):
        return source
    if isinstance(source, (bytes, bytearray)):
        text = bytes(source).decode("utf-8", errors="strict")
    elif isinstance(source, str) and source.lstrip().startswith("{"):
        text = source
    elif isinstance(source, (str, os.PathLike)):
        p = Path(source)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise KeyframeError(f"{p}: cannot read keyframes file ({e.strerror or e})") from None
    else:
        raise KeyframeError(f"$: expected JSON text, a path or a dict, got {type(source).__name__}")
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise KeyframeError(f"$: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except RecursionError:
        raise KeyframeError("$: JSON nested too deeply") from None


def _euler_axes(channels: Sequence[str]) -> str:
    return "".join(c[0].upper() for c in channels if c.endswith("rotation"))


def _skeleton(doc: Mapping[str, Any], skeleton: "Optional[Skeleton]", unit: float, path: str) -> "Skeleton":
    from .motion import Skeleton

    sp = f"{path}.skeleton"
    sk = _obj(doc.get("skeleton"), sp) if "skeleton" in doc else None
    if sk is None:
        raise _fail(sp, "required field missing")
    _unknown(sk, _SKEL, sp)
    if "joints" not in sk:
        raise _fail(f"{sp}.joints", "required field missing")
    names = [_str(n, f"{sp}.joints[{i}]") for i, n in enumerate(_list(sk["joints"], f"{sp}.joints", min_n=1))]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise _fail(f"{sp}.joints", f"joint {dup!r} is listed twice")
    j = len(names)
    parents = None
    if "parents" in sk:
        parents = [_int(p, f"{sp}.parents[{i}]", -1, j - 1) for i, p in enumerate(_list(sk["parents"], f"{sp}.parents", n=j))]
        for i, p in enumerate(parents):
            if (i == 0) != (p == -1) or p >= i:
                raise _fail(f"{sp}.parents[{i}]", f"joint {names[i]!r} has parent {p}; expected a single root at index 0 and parents[j] < j")
    if skeleton is not None:
        if names != list(skeleton.names):
            missing = [n for n in skeleton.names if n not in names]
            extra = [n for n in names if n not in skeleton.names]
            detail = (f"missing {missing[:5]}" if missing else "") + (f" unknown {extra[:5]}" if extra else "")
            raise _fail(f"{sp}.joints", f"expected the {skeleton.n_joints} joints of the skeleton in its order "
                        f"({', '.join(skeleton.names[:4])}, ...); {detail.strip() or 'order differs'}")
        if parents is not None and parents != [int(p) for p in skeleton.parents]:
            raise _fail(f"{sp}.parents", "do not match the skeleton's parents")
        return skeleton
    if parents is None:
        raise _fail(f"{sp}.parents", "required when no skeleton is given to load the keys onto")
    if "offsets" not in sk:
        raise _fail(f"{sp}.offsets", "required when no skeleton is given to load the keys onto")
    offsets = [_vec(o, f"{sp}.offsets[{i}]", 3, "x, y, z") for i, o in enumerate(_list(sk["offsets"], f"{sp}.offsets", n=j))]
    channels: List[List[str]] = []
    if "channels" in sk:
        for i, ch in enumerate(_list(sk["channels"], f"{sp}.channels", n=j)):
            cp = f"{sp}.channels[{i}]"
            ch = _list(ch, cp)
            for c, name in enumerate(ch):
                if name not in _CHANNELS:
                    raise _fail(f"{cp}[{c}]", f"expected one of {', '.join(sorted(_CHANNELS))}, got {_kind(name)}")
            if len(set(ch)) != len(ch):
                raise _fail(cp, "a channel is listed twice")
            channels.append(list(ch))
    end_sites: List[Optional[np.ndarray]] = []
    if "end_sites" in sk:
        for i, e in enumerate(_list(sk["end_sites"], f"{sp}.end_sites", n=j)):
            end_sites.append(None if e is None else np.array(_vec(e, f"{sp}.end_sites[{i}]", 3, "x, y, z")) * unit)
    off = np.array(offsets, dtype=np.float64) * unit
    return Skeleton(names, np.array(parents), off, end_sites, channels)


def keyframes_from_json(source: Union[str, bytes, os.PathLike, Mapping[str, Any]],
                        skeleton: "Optional[Skeleton]" = None, path: str = "$") -> "Keyframes":
    """Parse and validate a version-1 document into :class:`~ninb.keyframes.Keyframes`.

    Args:
        source: JSON text, a file path, or a parsed dict.
        skeleton: load the keys onto this skeleton (its joint names must match the document's);
            without it the document must carry ``parents`` and ``offsets``.
        path: JSON path of the document inside a larger one (error messages start with it).
    Raises:
        KeyframeError: naming the JSON path of the first bad field.
    """
    from .keyframes import Keyframes
    from .rotations import euler_to_quat

    doc = _obj(parse_document(source), path)
    _unknown(doc, _TOP, path)
    for field in ("format", "version", "fps", "keys"):
        if field not in doc:
            raise _fail(f"{path}.{field}", "required field missing")
    if doc["format"] != FORMAT:
        raise _fail(f"{path}.format", f"expected {FORMAT!r}, got {_kind(doc['format'])}")
    if isinstance(doc["version"], bool) or doc["version"] != VERSION:
        raise _fail(f"{path}.version", f"this build reads version {VERSION}, got {_kind(doc['version'])}")
    fps = _num(doc["fps"], f"{path}.fps")
    if not 0 < fps <= 1000:
        raise _fail(f"{path}.fps", f"expected a frame rate in (0, 1000], got {fps:g}")
    units = _obj(doc.get("units", {}), f"{path}.units")
    _unknown(units, {"length", "rotation"}, f"{path}.units")
    lu = units.get("length", "m")
    if lu not in LENGTH_UNITS:
        raise _fail(f"{path}.units.length", f"expected one of {', '.join(LENGTH_UNITS)}, got {_kind(lu)}")
    rot_kind = units.get("rotation", "quaternion")
    if rot_kind not in ROTATIONS:
        raise _fail(f"{path}.units.rotation", f"expected one of {', '.join(ROTATIONS)}, got {_kind(rot_kind)}")
    unit = LENGTH_UNITS[lu]
    scale = _num(doc.get("file_scale", 1.0), f"{path}.file_scale")
    if scale <= 0:
        raise _fail(f"{path}.file_scale", f"expected a positive number, got {scale:g}")
    sk = _skeleton(doc, skeleton, unit, path)
    index = {n: i for i, n in enumerate(sk.names)}
    axes = [_euler_axes(ch) for ch in sk.channels]

    keys = _list(doc["keys"], f"{path}.keys", min_n=1)
    k, nj = len(keys), sk.n_joints
    frames = np.zeros(k, dtype=np.int64)
    rot = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (k, nj, 1))
    root = np.zeros((k, 3))
    jmask = np.ones((k, nj), dtype=bool)
    rmask = np.ones(k, dtype=bool)
    partial = False
    for i, key in enumerate(keys):
        kp = f"{path}.keys[{i}]"
        key = _obj(key, kp)
        _unknown(key, _KEY, kp)
        for field in ("frame", "rotations"):
            if field not in key:
                raise _fail(f"{kp}.{field}", "required field missing")
        frames[i] = _int(key["frame"], f"{kp}.frame", 0, MAX_FRAME)
        if i and frames[i] <= frames[i - 1]:
            raise _fail(f"{kp}.frame", f"keys must be in increasing frame order; frame {frames[i]} follows {frames[i - 1]}")
        wanted = set(sk.names)
        if "joints" in key:
            jp = f"{kp}.joints"
            names = [_str(n, f"{jp}[{c}]") for c, n in enumerate(_list(key["joints"], jp, min_n=1))]
            for c, n in enumerate(names):
                if n not in index:
                    raise _fail(f"{jp}[{c}]", f"joint {n!r} is not in the skeleton")
            if len(set(names)) != len(names):
                raise _fail(jp, "a joint is listed twice")
            wanted = set(names)
            jmask[i] = [n in wanted for n in sk.names]
            partial = True
        if "root_position" in key:
            root[i] = np.array(_vec(key["root_position"], f"{kp}.root_position", 3, "x, y, z")) * unit
        elif "joints" in key:
            rmask[i] = False
        else:
            raise _fail(f"{kp}.root_position", "required field missing (only keys with a `joints` mask may leave it out)")
        rp = f"{kp}.rotations"
        rots = _obj(key["rotations"], rp)
        for name in rots:
            if name not in index:
                raise _fail(_key(rp, name), "joint is not in the skeleton")
            if name not in wanted:
                raise _fail(_key(rp, name), "joint is not in this key's `joints` mask")
        for name in sk.names:
            if name not in wanted:
                continue
            np_ = _key(rp, name)
            if name not in rots:
                raise _fail(np_, "required: a rotation for every joint the key constrains")
            j = index[name]
            if rot_kind == "quaternion":
                q = np.array(_vec(rots[name], np_, 4, "quaternion x, y, z, w"))
                n = float(np.linalg.norm(q))
                if n < 1e-6:
                    raise _fail(np_, "a zero quaternion is not a rotation")
                rot[i, j] = q
            else:
                ax = axes[j]
                if len(ax) != 3 or len(set(ax)) != 3:
                    raise _fail(np_, f"joint {name!r} has rotation channels {ax or 'none'}; Euler keys need three distinct axes (use quaternions)")
                ang = _vec(rots[name], np_, 3, f"degrees about {', '.join(ax)} in channel order")
                rot[i, j] = euler_to_quat(np.array([ang]), ax)[0]
    if partial:
        constrained = jmask.any(axis=1) | rmask
        if not constrained.all():  # pragma: no cover  (a mask lists at least one joint)
            raise _fail(f"{path}.keys[{int(np.argmin(constrained))}]", "constrains nothing")
    return Keyframes(sk, frames, rot, root, fps, scale,
                     joint_mask=jmask if partial else None, root_mask=rmask if partial else None)


def keyframes_to_dict(keys: "Keyframes", rotation: str = "quaternion", length_unit: str = "m") -> Dict[str, Any]:
    """The version-1 document of ``keys`` (plain dicts, lists and floats)."""
    if rotation not in ROTATIONS:
        raise KeyframeError(f"rotation: expected one of {', '.join(ROTATIONS)}, got {rotation!r}")
    if length_unit not in LENGTH_UNITS:
        raise KeyframeError(f"length_unit: expected one of {', '.join(LENGTH_UNITS)}, got {length_unit!r}")
    from .rotations import quat_to_euler

    unit = LENGTH_UNITS[length_unit]
    to_unit = (lambda a: a) if unit == 1.0 else (lambda a: a / unit)
    sk = keys.skeleton
    axes = [_euler_axes(ch) for ch in sk.channels]
    if rotation == "euler":
        bad = [n for n, a in zip(sk.names, axes) if len(a) != 3 or len(set(a)) != 3]
        if bad:
            raise KeyframeError(f"rotation: joint {bad[0]!r} has no three distinct rotation channels; write quaternions")
    skel = {
        "joints": list(sk.names),
        "parents": [int(p) for p in sk.parents],
        "offsets": to_unit(np.asarray(sk.offsets, dtype=np.float64)).tolist(),
        "channels": [list(c) for c in sk.channels],
        "end_sites": [None if e is None else to_unit(np.asarray(e, dtype=np.float64)).tolist() for e in sk.end_sites],
    }
    jm, rm = keys.joint_mask, keys.root_mask
    # whole arrays converted at once (a motion answer keys every frame): one tolist, not one per joint
    if rotation == "quaternion":
        values = keys.local_rot.tolist()
    else:
        ang = np.stack([quat_to_euler(np.ascontiguousarray(keys.local_rot[:, j]), axes[j]) for j in range(sk.n_joints)], 1)
        values = ang.tolist()
    roots = to_unit(keys.root_pos).tolist()
    frames = keys.frames.tolist()
    names = list(sk.names)
    out_keys = []
    for i in range(len(keys)):
        entry: Dict[str, Any] = {"frame": int(frames[i])}
        if rm is None or rm[i]:
            entry["root_position"] = roots[i]
        if jm is None:
            entry["rotations"] = dict(zip(names, values[i]))
        else:
            entry["joints"] = [n for n, on in zip(names, jm[i]) if on]
            entry["rotations"] = {n: v for n, v, on in zip(names, values[i], jm[i]) if on}
        out_keys.append(entry)
    return {"format": FORMAT, "version": VERSION, "fps": float(keys.fps),
            "units": {"length": length_unit, "rotation": rotation}, "file_scale": float(keys.scale),
            "skeleton": skel, "keys": out_keys}


def keyframes_to_json(keys: "Keyframes", rotation: str = "quaternion", length_unit: str = "m",
                      indent: Optional[int] = None) -> str:
    """:func:`keyframes_to_dict` as JSON text (floats written exactly: ``repr`` round-trips)."""
    return json.dumps(keyframes_to_dict(keys, rotation, length_unit), indent=indent, allow_nan=False)
