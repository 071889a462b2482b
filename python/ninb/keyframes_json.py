"""Keyframes as JSON (schema ``ninb-keyframes``, versions 2 and 1), without third-party validators.

The schema is shipped as ``ninb/schema/keyframes-v2.json`` (see :func:`schema`; it also
describes version 1, which this module still reads); documents are checked by hand so that the
core install needs no validation library, and every error is a
:class:`~ninb.errors.KeyframeError` whose message starts with the JSON path of the bad field,
e.g. ``$.keys[2].rotations.Hips: expected 4 numbers (x, y, z, w), got 3``.

A document::

    {"format": "ninb-keyframes", "version": 2, "fps": 30,
     "units": {"length": "m", "rotation": "quaternion"},
     "skeleton": {"joints": ["Hips", ...], "parents": [-1, 0, ...], "offsets": [[0, 0, 0], ...]},
     "keys": [{"frame": 0, "root_position": [0, 0.9, 0], "rotations": {"Hips": [0, 0, 0, 1], ...}},
              {"frame": 40, "root_position": [0.1, 0.9, 1.6], "facing": 10.0,
               "positions": {"Foot_L": [0.2, 0.08, 1.5], "Foot_R": [0.0, 0.1, 1.8]}},
              {"frame": 90, "root_ground": [0.3, 3.1]}]}

A key with ``rotations`` is a **full-body key** (every joint's local rotation and
``root_position``). A key without is **partial** and constrains, in the world frame, any of:
``positions`` (global positions of the named joints, the root excepted), ``root_position``
(x, y, z) or ``root_ground`` (x, z only, a waypoint on the ground), and ``facing`` (the root's
heading in degrees about +Y: 0 faces +Z, 90 faces +X). Version 1 has full-body keys only
(its ``joints`` masks of rotations are refused: no sampler honoured them);
:func:`keyframes_to_dict` writes version 1 when every key is full-body, else version 2.
"""

from __future__ import annotations

import json
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from ._checks import UNITS_TOLERANCE, check_choice, exp_text, log_bone_ratio
from .errors import KeyframeError

if TYPE_CHECKING:  # pragma: no cover
    from .keyframes import Keyframes
    from .motion import Skeleton

__all__ = ["FORMAT", "VERSION", "READ_VERSIONS", "LENGTH_UNITS", "MAX_INT_DIGITS", "JsonTextError", "schema",
           "keyframes_from_json", "keyframes_to_dict", "keyframes_to_json", "load_json", "parse_document"]

FORMAT = "ninb-keyframes"
VERSION = 2
#: versions :func:`keyframes_from_json` reads
READ_VERSIONS = (1, 2)
LENGTH_UNITS: Dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ROTATIONS = ("quaternion", "euler")
_TOP = {"format", "version", "fps", "units", "file_scale", "skeleton", "keys"}
_KEY_V1 = {"frame", "root_position", "rotations", "joints"}
_KEY_V2 = {"frame", "root_position", "rotations", "root_ground", "positions", "facing"}
_PARTIAL_FIELDS = ("positions", "root_position", "root_ground", "facing")
_SKEL = {"joints", "parents", "offsets", "channels", "end_sites"}
_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
MAX_FRAME = 2**31 - 1


def schema() -> Dict[str, Any]:
    """The JSON Schema (draft-07) of version 2 (it accepts version-1 documents too), as shipped."""
    text = resources.files("ninb").joinpath("schema/keyframes-v2.json").read_text(encoding="utf-8")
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
        from .skeleton import roots_problem

        problem = roots_problem(names, parents)
        if problem is not None:
            raise _fail(f"{sp}.parents", problem)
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
        if "offsets" in sk:
            offsets = [_vec(o, f"{sp}.offsets[{i}]", 3, "x, y, z") for i, o in enumerate(_list(sk["offsets"], f"{sp}.offsets", n=j))]
            _check_length_unit(np.array(offsets, dtype=np.float64), unit, skeleton, path)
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
                check_choice(name, f"{cp}[{c}]", sorted(_CHANNELS), error=KeyframeError)
            if len(set(ch)) != len(ch):
                raise _fail(cp, "a channel is listed twice")
            channels.append(list(ch))
    end_sites: List[Optional[np.ndarray]] = []
    if "end_sites" in sk:
        for i, e in enumerate(_list(sk["end_sites"], f"{sp}.end_sites", n=j)):
            end_sites.append(None if e is None else np.array(_vec(e, f"{sp}.end_sites[{i}]", 3, "x, y, z")) * unit)
    off = np.array(offsets, dtype=np.float64) * unit
    return Skeleton(names, np.array(parents), off, end_sites, channels)


def _check_length_unit(offsets: np.ndarray, unit: float, skeleton: "Skeleton", path: str) -> None:
    """The document's ``units.length`` against the skeleton it is loaded onto: its offsets, read
    in that unit, must have the skeleton's bone lengths (within :data:`UNITS_TOLERANCE`), as
    :func:`ninb._model_checks.check_units` asks of a :class:`Keyframes`' skeleton."""
    lr = log_bone_ratio(offsets * unit, skeleton.offsets)
    if lr is None or abs(lr) <= math.log(UNITS_TOLERANCE):
        return
    given = next(k for k, v in LENGTH_UNITS.items() if v == unit)
    if lr == -math.inf:
        raise _fail(f"{path}.skeleton.offsets", "the bones have zero length")
    fit = min(LENGTH_UNITS, key=lambda k: abs(math.log(LENGTH_UNITS[k]) - (math.log(unit) - lr)))
    if abs(math.log(LENGTH_UNITS[fit]) - (math.log(unit) - lr)) < math.log(1.25):
        hint = f"the values look like {fit!r}: set units.length to {fit!r}"
    else:
        hint = "it does not look like the same skeleton in any length unit"
    raise _fail(f"{path}.units.length", f"read in {given!r}, skeleton.offsets give bones {exp_text(lr)}x the "
                                        f"skeleton's the keys are loaded onto; {hint}")


def keyframes_from_json(source: Union[str, bytes, os.PathLike, Mapping[str, Any]],
                        skeleton: "Optional[Skeleton]" = None, path: str = "$") -> "Keyframes":
    """Parse and validate a version-2 or version-1 document into :class:`~ninb.keyframes.Keyframes`.

    Args:
        source: JSON text, a file path, or a parsed dict.
        skeleton: load the keys onto this skeleton (its joint names must match the document's);
            without it the document must carry ``parents`` and ``offsets``.
        path: JSON path of the document inside a larger one (error messages start with it).
    Raises:
        KeyframeError: naming the JSON path of the first bad field.
    """
    from .keyframes import Keyframes, heading_rotation
    from .kinematics import forward_kinematics

    doc = _obj(parse_document(source), path)
    _unknown(doc, _TOP, path)
    for field in ("format", "version", "fps", "keys"):
        if field not in doc:
            raise _fail(f"{path}.{field}", "required field missing")
    if doc["format"] != FORMAT:
        raise _fail(f"{path}.format", f"expected {FORMAT!r}, got {_kind(doc['format'])}")
    if isinstance(doc["version"], bool) or doc["version"] not in READ_VERSIONS:
        raise _fail(f"{path}.version", f"this build reads versions {', '.join(map(str, READ_VERSIONS))}, "
                                       f"got {_kind(doc['version'])}")
    version = int(doc["version"])
    fps = _num(doc["fps"], f"{path}.fps")
    if not 0 < fps <= 1000:
        raise _fail(f"{path}.fps", f"expected a frame rate in (0, 1000], got {fps:g}")
    units = _obj(doc.get("units", {}), f"{path}.units")
    _unknown(units, {"length", "rotation"}, f"{path}.units")
    lu = units.get("length", "m")
    check_choice(lu, f"{path}.units.length", tuple(LENGTH_UNITS), error=KeyframeError)
    rot_kind = units.get("rotation", "quaternion")
    check_choice(rot_kind, f"{path}.units.rotation", ROTATIONS, error=KeyframeError)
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
    ground = np.zeros(k, dtype=bool)
    given_pos: Dict[Tuple[int, int], np.ndarray] = {}
    given_facing: Dict[int, float] = {}
    partial = False
    for i, key in enumerate(keys):
        kp = f"{path}.keys[{i}]"
        key = _obj(key, kp)
        _unknown(key, _KEY_V1 if version == 1 else _KEY_V2, kp)
        if "frame" not in key:
            raise _fail(f"{kp}.frame", "required field missing")
        frames[i] = _int(key["frame"], f"{kp}.frame", 0, MAX_FRAME)
        if i and frames[i] <= frames[i - 1]:
            raise _fail(f"{kp}.frame", f"keys must be in increasing frame order; frame {frames[i]} follows {frames[i - 1]}")
        if version == 1 and "joints" in key:
            jp = f"{kp}.joints"
            names = [_str(n, f"{jp}[{c}]") for c, n in enumerate(_list(key["joints"], jp, min_n=1))]
            for c, n in enumerate(names):
                if n not in index:
                    raise _fail(f"{jp}[{c}]", f"joint {n!r} is not in the skeleton")
            raise _fail(jp, "version 1's rotation-only keys (a joint_mask of rotations) are not read by this build "
                            "(no sampler honoured them); write a version-2 partial key: `positions`, "
                            "`root_position` or `root_ground`, `facing`")
        if "rotations" not in key and version == 1:
            raise _fail(f"{kp}.rotations", "required field missing")
        if "rotations" in key:
            for field in ("positions", "root_ground", "facing"):
                if field in key:
                    raise _fail(f"{kp}.{field}", "a full-body key (with `rotations`) constrains its whole pose; "
                                                 "partial constraints go in a key without `rotations`")
            if "root_position" not in key:
                raise _fail(f"{kp}.root_position", "required field missing (a full-body key gives its root position)")
            root[i] = np.array(_vec(key["root_position"], f"{kp}.root_position", 3, "x, y, z")) * unit
            _read_rotations(key["rotations"], f"{kp}.rotations", sk, index, axes, rot_kind, rot[i])
            continue
        # a partial key (version 2)
        partial = True
        if not any(f in key for f in _PARTIAL_FIELDS):
            raise _fail(kp, "constrains nothing: give `rotations` (a full-body key) or any of "
                            "positions, root_position, root_ground, facing")
        jmask[i] = False
        if "root_position" in key and "root_ground" in key:
            raise _fail(f"{kp}.root_ground", "give root_position (x, y, z) or root_ground (x, z), not both")
        if "root_position" in key:
            root[i] = np.array(_vec(key["root_position"], f"{kp}.root_position", 3, "x, y, z")) * unit
        elif "root_ground" in key:
            x, z = _vec(key["root_ground"], f"{kp}.root_ground", 2, "x, z on the ground")
            root[i] = np.array([x, 0.0, z]) * unit
            ground[i] = True
        else:
            rmask[i] = False
        if "facing" in key:
            given_facing[i] = math.radians(_num(key["facing"], f"{kp}.facing"))
            jmask[i, 0] = True
            rot[i, 0] = heading_rotation(sk, np.array([given_facing[i]]))[0]
        if "positions" in key:
            pp = f"{kp}.positions"
            pos = _obj(key["positions"], pp)
            if not pos and not (rmask[i] or jmask[i, 0]):
                raise _fail(pp, "names no joint, and the key constrains nothing else")
            for name, v in pos.items():
                if name not in index:
                    raise _fail(_key(pp, name), "joint is not in the skeleton")
                if index[name] == 0:
                    raise _fail(_key(pp, name), "the root's position is `root_position` (or `root_ground`)")
                given_pos[(i, index[name])] = np.array(_vec(v, _key(pp, name), 3, "x, y, z")) * unit
                jmask[i, index[name]] = True
    if not partial:
        return Keyframes(sk, frames, rot, root, fps, scale)
    positions = forward_kinematics(rot, root, np.ascontiguousarray(sk.offsets), sk.parents)[0]
    for (i, j), v in given_pos.items():
        positions[i, j] = v
    facing = None
    if given_facing:
        from .keyframes import _headings

        facing = _headings(sk, rot, root)
        for i, v in given_facing.items():
            facing[i] = v
    return Keyframes(sk, frames, rot, root, fps, scale, joint_mask=jmask, root_mask=rmask, ground_only=ground,
                     positions=positions, facing=facing)


def _read_rotations(value: Any, rp: str, sk: "Skeleton", index: Mapping[str, int], axes: Sequence[str], rot_kind: str,
                    out: np.ndarray) -> None:
    """A full-body key's ``rotations`` (every joint) into ``out`` (J, 4)."""
    from .rotations import euler_to_quat, quat_length

    rots = _obj(value, rp)
    for name in rots:
        if name not in index:
            raise _fail(_key(rp, name), "joint is not in the skeleton")
    for name in sk.names:
        np_ = _key(rp, name)
        if name not in rots:
            raise _fail(np_, "required: a rotation for every joint of a full-body key")
        j = index[name]
        if rot_kind == "quaternion":
            q = np.array(_vec(rots[name], np_, 4, "quaternion x, y, z, w"))
            if float(quat_length(q)) < 1e-6:
                raise _fail(np_, "a zero quaternion is not a rotation")
            out[j] = q
        else:
            ax = axes[j]
            if len(ax) != 3 or len(set(ax)) != 3:
                raise _fail(np_, f"joint {name!r} has rotation channels {ax or 'none'}; Euler keys need three distinct axes (use quaternions)")
            ang = _vec(rots[name], np_, 3, f"degrees about {', '.join(ax)} in channel order")
            out[j] = euler_to_quat(np.array([ang]), ax)[0]


def keyframes_to_dict(keys: "Keyframes", rotation: str = "quaternion", length_unit: str = "m") -> Dict[str, Any]:
    """The document of ``keys`` (plain dicts, lists and floats): version 1 when every key is
    full-body, else version 2 (partial keys as ``positions`` / ``root_position`` /
    ``root_ground`` / ``facing``)."""
    check_choice(rotation, "rotation", ROTATIONS, error=KeyframeError)
    check_choice(length_unit, "length_unit", tuple(LENGTH_UNITS), error=KeyframeError)
    from .rotations import quat_to_euler

    unit = LENGTH_UNITS[length_unit]
    to_unit = (lambda a: a) if unit == 1.0 else (lambda a: a / unit)
    sk = keys.skeleton
    axes = [_euler_axes(ch) for ch in sk.channels]
    full = keys.full_keys
    if rotation == "euler" and full.any():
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
    # whole arrays converted at once (a motion answer keys every frame): one tolist, not one per joint
    if rotation == "quaternion":
        values = keys.local_rot.tolist()
    else:
        ang = np.stack([quat_to_euler(np.ascontiguousarray(keys.local_rot[:, j]), axes[j]) for j in range(sk.n_joints)], 1)
        values = ang.tolist()
    roots = to_unit(keys.root_pos).tolist()
    frames = keys.frames.tolist()
    names = list(sk.names)
    partial = keys.is_partial
    if partial:
        assert keys.joint_mask is not None and keys.root_mask is not None and keys.ground_only is not None
        jm, rm, go = keys.joint_mask, keys.root_mask, keys.ground_only
        pos = to_unit(keys.positions).tolist()
        facing = np.asarray(keys.facing)
    out_keys = []
    for i in range(len(keys)):
        entry: Dict[str, Any] = {"frame": int(frames[i])}
        if full[i]:
            entry["root_position"] = roots[i]
            entry["rotations"] = dict(zip(names, values[i]))
        else:
            if rm[i] and go[i]:
                entry["root_ground"] = [roots[i][0], roots[i][2]]
            elif rm[i]:
                entry["root_position"] = roots[i]
            if jm[i, 0]:
                entry["facing"] = math.degrees(float(facing[i]))
            named = {n: pos[i][j] for j, n in enumerate(names) if j and jm[i, j]}
            if named:
                entry["positions"] = named
        out_keys.append(entry)
    return {"format": FORMAT, "version": VERSION if partial else 1, "fps": float(keys.fps),
            "units": {"length": length_unit, "rotation": rotation}, "file_scale": float(keys.scale),
            "skeleton": skel, "keys": out_keys}


def keyframes_to_json(keys: "Keyframes", rotation: str = "quaternion", length_unit: str = "m",
                      indent: Optional[int] = None) -> str:
    """:func:`keyframes_to_dict` as JSON text (floats written exactly: ``repr`` round-trips)."""
    return json.dumps(keyframes_to_dict(keys, rotation, length_unit), indent=indent, allow_nan=False)
