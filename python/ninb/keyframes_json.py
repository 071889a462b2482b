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
from importlib import resources
from typing import TYPE_CHECKING, Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from ._checks import UNITS_TOLERANCE, check_choice, exp_text, log_bone_ratio
from .errors import KeyframeError
from .json_text import (expect_int, expect_list, expect_number, expect_object, expect_string, expect_vector,
                        field_path, kind_of, parse_document, path_error, refuse_unknown)

if TYPE_CHECKING:  # pragma: no cover
    from .keyframes import Keyframes
    from .motion import Skeleton

__all__ = ["FORMAT", "VERSION", "READ_VERSIONS", "LENGTH_UNITS", "schema", "keyframes_fields", "keyframes_to_dict",
           "keyframes_to_json"]

FORMAT = "ninb-keyframes"
VERSION = 2
#: versions :func:`keyframes_fields` reads
READ_VERSIONS = (1, 2)
LENGTH_UNITS: Dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ROTATIONS = ("quaternion", "euler")
_TOP = {"format", "version", "fps", "units", "file_scale", "skeleton", "keys"}
_KEY_V1 = {"frame", "root_position", "rotations", "joints"}
_KEY_V2 = {"frame", "root_position", "rotations", "root_ground", "positions", "facing"}
_PARTIAL_FIELDS = ("positions", "root_position", "root_ground", "facing")
_SKEL = {"joints", "parents", "offsets", "channels", "end_sites"}
_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


MAX_FRAME = 2**31 - 1


def schema() -> Dict[str, Any]:
    """The JSON Schema (draft-07) of version 2 (it accepts version-1 documents too), as shipped."""
    text = resources.files("ninb").joinpath("schema/keyframes-v2.json").read_text(encoding="utf-8")
    return json.loads(text)


def _euler_axes(channels: Sequence[str]) -> str:
    return "".join(c[0].upper() for c in channels if c.endswith("rotation"))


def _skeleton(doc: Mapping[str, Any], skeleton: "Optional[Skeleton]", unit: float, path: str) -> "Skeleton":
    from .motion import Skeleton

    sp = f"{path}.skeleton"
    sk = expect_object(doc.get("skeleton"), sp) if "skeleton" in doc else None
    if sk is None:
        raise path_error(sp, "required field missing")
    refuse_unknown(sk, _SKEL, sp)
    if "joints" not in sk:
        raise path_error(f"{sp}.joints", "required field missing")
    names = [expect_string(n, f"{sp}.joints[{i}]") for i, n in enumerate(expect_list(sk["joints"], f"{sp}.joints", min_n=1))]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise path_error(f"{sp}.joints", f"joint {dup!r} is listed twice")
    j = len(names)
    parents = None
    if "parents" in sk:
        parents = [expect_int(p, f"{sp}.parents[{i}]", -1, j - 1) for i, p in enumerate(expect_list(sk["parents"], f"{sp}.parents", n=j))]
        from .skeleton import roots_problem

        problem = roots_problem(names, parents)
        if problem is not None:
            raise path_error(f"{sp}.parents", problem)
        for i, p in enumerate(parents):
            if (i == 0) != (p == -1) or p >= i:
                raise path_error(f"{sp}.parents[{i}]", f"joint {names[i]!r} has parent {p}; expected a single root at index 0 and parents[j] < j")
    if skeleton is not None:
        if names != list(skeleton.names):
            missing = [n for n in skeleton.names if n not in names]
            extra = [n for n in names if n not in skeleton.names]
            detail = (f"missing {missing[:5]}" if missing else "") + (f" unknown {extra[:5]}" if extra else "")
            raise path_error(f"{sp}.joints", f"expected the {skeleton.n_joints} joints of the skeleton in its order "
                        f"({', '.join(skeleton.names[:4])}, ...); {detail.strip() or 'order differs'}")
        if parents is not None and parents != [int(p) for p in skeleton.parents]:
            raise path_error(f"{sp}.parents", "do not match the skeleton's parents")
        if "offsets" in sk:
            offsets = [expect_vector(o, f"{sp}.offsets[{i}]", 3, "x, y, z") for i, o in enumerate(expect_list(sk["offsets"], f"{sp}.offsets", n=j))]
            _check_length_unit(np.array(offsets, dtype=np.float64), unit, skeleton, path)
        return skeleton
    if parents is None:
        raise path_error(f"{sp}.parents", "required when no skeleton is given to load the keys onto")
    if "offsets" not in sk:
        raise path_error(f"{sp}.offsets", "required when no skeleton is given to load the keys onto")
    offsets = [expect_vector(o, f"{sp}.offsets[{i}]", 3, "x, y, z") for i, o in enumerate(expect_list(sk["offsets"], f"{sp}.offsets", n=j))]
    channels: List[List[str]] = []
    if "channels" in sk:
        for i, ch in enumerate(expect_list(sk["channels"], f"{sp}.channels", n=j)):
            cp = f"{sp}.channels[{i}]"
            ch = expect_list(ch, cp)
            for c, name in enumerate(ch):
                check_choice(name, f"{cp}[{c}]", sorted(_CHANNELS), error=KeyframeError)
            if len(set(ch)) != len(ch):
                raise path_error(cp, "a channel is listed twice")
            channels.append(list(ch))
    end_sites: List[Optional[np.ndarray]] = []
    if "end_sites" in sk:
        for i, e in enumerate(expect_list(sk["end_sites"], f"{sp}.end_sites", n=j)):
            end_sites.append(None if e is None else np.array(expect_vector(e, f"{sp}.end_sites[{i}]", 3, "x, y, z")) * unit)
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
        raise path_error(f"{path}.skeleton.offsets", "the bones have zero length")
    fit = min(LENGTH_UNITS, key=lambda k: abs(math.log(LENGTH_UNITS[k]) - (math.log(unit) - lr)))
    if abs(math.log(LENGTH_UNITS[fit]) - (math.log(unit) - lr)) < math.log(1.25):
        hint = f"the values look like {fit!r}: set units.length to {fit!r}"
    else:
        hint = "it does not look like the same skeleton in any length unit"
    raise path_error(f"{path}.units.length", f"read in {given!r}, skeleton.offsets give bones {exp_text(lr)}x the "
                                        f"skeleton's the keys are loaded onto; {hint}")


def keyframes_fields(source: Union[str, bytes, os.PathLike, Mapping[str, Any]],
                     skeleton: "Optional[Skeleton]" = None, path: str = "$") -> Dict[str, Any]:
    """Parse and validate a version-2 or version-1 document into the arguments of
    :class:`~ninb.keyframes.Keyframes` (what :meth:`Keyframes.from_json` builds).

    Args:
        source: JSON text, a file path, or a parsed dict.
        skeleton: load the keys onto this skeleton (its joint names must match the document's);
            without it the document must carry ``parents`` and ``offsets``.
        path: JSON path of the document inside a larger one (error messages start with it).
    Raises:
        KeyframeError: naming the JSON path of the first bad field.
    """
    from .kinematics import forward_kinematics
    from .motion import heading_rotation, pose_headings

    doc = expect_object(parse_document(source), path)
    refuse_unknown(doc, _TOP, path)
    for field in ("format", "version", "fps", "keys"):
        if field not in doc:
            raise path_error(f"{path}.{field}", "required field missing")
    if doc["format"] != FORMAT:
        raise path_error(f"{path}.format", f"expected {FORMAT!r}, got {kind_of(doc['format'])}")
    if isinstance(doc["version"], bool) or doc["version"] not in READ_VERSIONS:
        raise path_error(f"{path}.version", f"this build reads versions {', '.join(map(str, READ_VERSIONS))}, "
                                       f"got {kind_of(doc['version'])}")
    version = int(doc["version"])
    fps = expect_number(doc["fps"], f"{path}.fps")
    if not 0 < fps <= 1000:
        raise path_error(f"{path}.fps", f"expected a frame rate in (0, 1000], got {fps:g}")
    units = expect_object(doc.get("units", {}), f"{path}.units")
    refuse_unknown(units, {"length", "rotation"}, f"{path}.units")
    lu = units.get("length", "m")
    check_choice(lu, f"{path}.units.length", tuple(LENGTH_UNITS), error=KeyframeError)
    rot_kind = units.get("rotation", "quaternion")
    check_choice(rot_kind, f"{path}.units.rotation", ROTATIONS, error=KeyframeError)
    unit = LENGTH_UNITS[lu]
    scale = expect_number(doc.get("file_scale", 1.0), f"{path}.file_scale")
    if scale <= 0:
        raise path_error(f"{path}.file_scale", f"expected a positive number, got {scale:g}")
    sk = _skeleton(doc, skeleton, unit, path)
    index = {n: i for i, n in enumerate(sk.names)}
    axes = [_euler_axes(ch) for ch in sk.channels]

    keys = expect_list(doc["keys"], f"{path}.keys", min_n=1)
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
        key = expect_object(key, kp)
        refuse_unknown(key, _KEY_V1 if version == 1 else _KEY_V2, kp)
        if "frame" not in key:
            raise path_error(f"{kp}.frame", "required field missing")
        frames[i] = expect_int(key["frame"], f"{kp}.frame", 0, MAX_FRAME)
        if i and frames[i] <= frames[i - 1]:
            raise path_error(f"{kp}.frame", f"keys must be in increasing frame order; frame {frames[i]} follows {frames[i - 1]}")
        if version == 1 and "joints" in key:
            jp = f"{kp}.joints"
            names = [expect_string(n, f"{jp}[{c}]") for c, n in enumerate(expect_list(key["joints"], jp, min_n=1))]
            for c, n in enumerate(names):
                if n not in index:
                    raise path_error(f"{jp}[{c}]", f"joint {n!r} is not in the skeleton")
            raise path_error(jp, "version 1's rotation-only keys (a joint_mask of rotations) are not read by this build "
                            "(no sampler honoured them); write a version-2 partial key: `positions`, "
                            "`root_position` or `root_ground`, `facing`")
        if "rotations" not in key and version == 1:
            raise path_error(f"{kp}.rotations", "required field missing")
        if "rotations" in key:
            for field in ("positions", "root_ground", "facing"):
                if field in key:
                    raise path_error(f"{kp}.{field}", "a full-body key (with `rotations`) constrains its whole pose; "
                                                 "partial constraints go in a key without `rotations`")
            if "root_position" not in key:
                raise path_error(f"{kp}.root_position", "required field missing (a full-body key gives its root position)")
            root[i] = np.array(expect_vector(key["root_position"], f"{kp}.root_position", 3, "x, y, z")) * unit
            _read_rotations(key["rotations"], f"{kp}.rotations", sk, index, axes, rot_kind, rot[i])
            continue
        # a partial key (version 2)
        partial = True
        if not any(f in key for f in _PARTIAL_FIELDS):
            raise path_error(kp, "constrains nothing: give `rotations` (a full-body key) or any of "
                            "positions, root_position, root_ground, facing")
        jmask[i] = False
        if "root_position" in key and "root_ground" in key:
            raise path_error(f"{kp}.root_ground", "give root_position (x, y, z) or root_ground (x, z), not both")
        if "root_position" in key:
            root[i] = np.array(expect_vector(key["root_position"], f"{kp}.root_position", 3, "x, y, z")) * unit
        elif "root_ground" in key:
            x, z = expect_vector(key["root_ground"], f"{kp}.root_ground", 2, "x, z on the ground")
            root[i] = np.array([x, 0.0, z]) * unit
            ground[i] = True
        else:
            rmask[i] = False
        if "facing" in key:
            given_facing[i] = math.radians(expect_number(key["facing"], f"{kp}.facing"))
            jmask[i, 0] = True
            rot[i, 0] = heading_rotation(sk, np.array([given_facing[i]]))[0]
        if "positions" in key:
            pp = f"{kp}.positions"
            pos = expect_object(key["positions"], pp)
            if not pos and not (rmask[i] or jmask[i, 0]):
                raise path_error(pp, "names no joint, and the key constrains nothing else")
            for name, v in pos.items():
                if name not in index:
                    raise path_error(field_path(pp, name), "joint is not in the skeleton")
                if index[name] == 0:
                    raise path_error(field_path(pp, name), "the root's position is `root_position` (or `root_ground`)")
                given_pos[(i, index[name])] = np.array(expect_vector(v, field_path(pp, name), 3, "x, y, z")) * unit
                jmask[i, index[name]] = True
    fields = dict(skeleton=sk, frames=frames, local_rot=rot, root_pos=root, fps=fps, scale=scale)
    if not partial:
        return fields
    positions = forward_kinematics(rot, root, np.ascontiguousarray(sk.offsets), sk.parents)[0]
    for (i, j), v in given_pos.items():
        positions[i, j] = v
    facing = None
    if given_facing:
        facing = pose_headings(sk, rot, root)
        for i, v in given_facing.items():
            facing[i] = v
    return dict(fields, joint_mask=jmask, root_mask=rmask, ground_only=ground, positions=positions, facing=facing)


def _read_rotations(value: Any, rp: str, sk: "Skeleton", index: Mapping[str, int], axes: Sequence[str], rot_kind: str,
                    out: np.ndarray) -> None:
    """A full-body key's ``rotations`` (every joint) into ``out`` (J, 4)."""
    from .rotations import euler_to_quat, quat_length

    rots = expect_object(value, rp)
    for name in rots:
        if name not in index:
            raise path_error(field_path(rp, name), "joint is not in the skeleton")
    for name in sk.names:
        np_ = field_path(rp, name)
        if name not in rots:
            raise path_error(np_, "required: a rotation for every joint of a full-body key")
        j = index[name]
        if rot_kind == "quaternion":
            q = np.array(expect_vector(rots[name], np_, 4, "quaternion x, y, z, w"))
            if float(quat_length(q)) < 1e-6:
                raise path_error(np_, "a zero quaternion is not a rotation")
            out[j] = q
        else:
            ax = axes[j]
            if len(ax) != 3 or len(set(ax)) != 3:
                raise path_error(np_, f"joint {name!r} has rotation channels {ax or 'none'}; Euler keys need three distinct axes (use quaternions)")
            ang = expect_vector(rots[name], np_, 3, f"degrees about {', '.join(ax)} in channel order")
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
