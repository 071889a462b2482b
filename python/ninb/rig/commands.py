"""``ninb rig detect FILE`` and ``ninb rig retarget SRC --to TARGET --out OUT``, and the unit
inference ``ninb inbetween`` uses for a file loaded without ``--scale``."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from ..errors import KeyframeError, NinbError

__all__ = ["add_parser", "RIG_HELP", "load_rig_motion", "rig_option", "own_skeleton", "own_skeleton_doc"]


def own_skeleton(path: Path, model_skeleton: Any) -> bool:
    """Whether a keys JSON document gives a skeleton of its own (joints, parents, offsets) that is
    not the model's: its keys are then on that rig."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False  # the loader reports what is wrong with the file
    return own_skeleton_doc(doc, model_skeleton)


def own_skeleton_doc(doc: Any, model_skeleton: Any) -> bool:
    """:func:`own_skeleton` of a parsed keys document: its joints are not the model's, and its keys
    name its own joints (a document that names the model's joints is read as meant for the model,
    whose loader then says what differs)."""
    sk = doc.get("skeleton") if isinstance(doc, dict) else None
    if not (isinstance(sk, dict) and "parents" in sk and "offsets" in sk and isinstance(sk.get("joints"), list)):
        return False
    joints = [j for j in sk["joints"] if isinstance(j, str)]
    if joints == list(model_skeleton.names):
        return False
    keys = doc.get("keys")
    for k in keys if isinstance(keys, list) else []:
        named = k.get("rotations") if isinstance(k, dict) else None
        if isinstance(named, dict) and not set(named) <= set(joints):
            return False
    return True

RIG_HELP = ("the input's joint map: auto (detect it from names and topology), a preset "
            "(bandai, cmu, cmu-asf, mixamo, lafan1, smpl, smplx, unreal, rigify, biped) or a joint map JSON file")


def rig_option(text: str) -> str:
    """``--rig``: checked before anything loads (a map file must exist)."""
    from .presets import PRESETS

    if text in ("auto", "none") or text.lower() in PRESETS:
        return text
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"expected auto, a preset ({', '.join(PRESETS)}) or a joint map JSON file; "
                                         f"{text!r} is none of them")
    return text


def load_rig_motion(path: Path, scale: Optional[float], rig: Any = "auto", model_skeleton: Any = None
                    ) -> Tuple[Any, Dict[str, Any]]:
    """A BVH file as a Motion in metres and what was inferred: with ``scale`` ``None`` the unit
    comes from the rig's height (:func:`ninb.rig.units.infer_units`), else ``scale`` is used.

    A file on ``model_skeleton`` with ``rig`` ``None`` is only loaded (its units are the model's check)."""
    from ..io.bvh import load_bvh
    from .adapter import resolve_rig, same_rig
    from .units import check_height, infer_units

    motion = load_bvh(path, scale=1.0 if scale is None else scale)
    if rig is None and (model_skeleton is None or same_rig(motion.skeleton, model_skeleton)):
        return motion, {}
    # the height is measured in file units (a huge --scale would overflow the bone lengths), and
    # a given --scale is taken as it is: the pipeline's units check judges it against the model
    in_file_units = motion if scale in (None, 1.0) else load_bvh(path, scale=1.0)
    try:
        jm = resolve_rig(rig if rig is not None else "auto", in_file_units.skeleton)
        idx = jm.indices(in_file_units.skeleton)
        if scale is None:
            unit, per, height = infer_units(in_file_units.skeleton, idx)
        else:
            height = check_height(motion.skeleton, idx, scale)
    except KeyframeError as e:
        raise KeyframeError(f"{path}: {e}") from None
    record: Dict[str, Any] = {"preset": jm.preset, "height_m": round(height, 4)}
    if scale is None:
        record.update(unit=unit, metres_per_unit=per, inferred=True)
        motion = load_bvh(path, scale=per)
    else:
        record.update(unit=None, metres_per_unit=scale, inferred=False)
    return motion, record


def _cmd_detect(a: argparse.Namespace) -> int:
    from ..io.bvh import load_bvh
    from .adapter import resolve_rig
    from .units import infer_units

    path = Path(a.file)
    if not path.is_file():
        raise NinbError(f"file {a.file}: not found")
    motion = load_bvh(path)
    try:
        jm = resolve_rig(a.rig, motion.skeleton)
        unit, per, height = infer_units(motion.skeleton, jm.indices(motion.skeleton))
    except KeyframeError as e:
        raise KeyframeError(f"{path}: {e}") from None
    doc = {**jm.to_dict(), "missing": jm.missing(), "unmapped": jm.unmapped(motion.skeleton),
           "joints": motion.skeleton.n_joints, "height": round(height / per, 4), "unit": unit,
           "metres_per_unit": per, "height_m": round(height, 4)}
    if a.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"{path}: {motion.skeleton.n_joints} joints, preset {jm.preset or 'none (detected by names and topology)'}")
    for role, name in jm.roles.items():
        print(f"  {role:12s} {name}")
    print(f"roles not found: {', '.join(doc['missing']) or 'none'}")
    print(f"joints left over: {len(doc['unmapped'])}" + (f" ({', '.join(doc['unmapped'])})" if doc["unmapped"] else ""))
    print(f"height: {doc['height']:g} file units = {height:.2f} m if the unit is {unit} ({per:g} m); "
          "--scale overrides")
    return 0


def _cmd_retarget(a: argparse.Namespace) -> int:
    from ..io.bvh import load_bvh, save_bvh
    from .joint_map import JointMap
    from .retarget import retarget
    from .units import infer_units

    src, to, out = Path(a.src), Path(a.to), Path(a.out)
    for p, what in ((src, "src"), (to, "--to")):
        if not p.is_file():
            raise NinbError(f"{what} {p}: not found")
    if out.exists() and not a.overwrite:
        raise NinbError(f"--out {out}: exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise NinbError(f"--out {out}: folder {out.parent} does not exist")
    maps: List[Optional[JointMap]] = []
    for given in (a.source_map, a.target_map):
        maps.append(None if given is None else JointMap.from_json(given))
    source, target = load_bvh(src), load_bvh(to)
    for k, (motion, path) in enumerate(((source, src), (target, to))):
        try:  # each a humanoid of a person's height in some unit
            given = maps[k]
            jm = JointMap.detect(motion.skeleton) if given is None else given
            infer_units(motion.skeleton, jm.indices(motion.skeleton))
            maps[k] = jm
        except KeyframeError as e:
            raise KeyframeError(f"{path}: {e}") from None
    try:
        moved = retarget(source, target, maps[0], maps[1])
    except KeyframeError as e:
        raise KeyframeError(f"{src} -> {to}: {e}") from None
    tmp = out.with_name(f".{out.name}.part")
    save_bvh(moved, tmp, overwrite=True)
    os.replace(tmp, out)
    print(out)
    return 0


def add_parser(sub: Any) -> None:
    """Registers ``ninb rig`` and its subcommands."""
    rig = sub.add_parser("rig", help="humanoid rigs: detect a joint map, retarget between rigs").add_subparsers(
        dest="rig_command", required=True, metavar="{detect,retarget}")
    d = rig.add_parser("detect", help="the joint map of a BVH file's rig, the roles not found, the joints left "
                                      "over, its height and the units inferred from it")
    d.add_argument("file", help="BVH file")
    d.add_argument("--rig", type=rig_option, default="auto", help=RIG_HELP)
    d.add_argument("--json", action="store_true", help="print the map as a joint map JSON document (with the "
                                                       "rest as extra fields); save it to pass it as --rig")
    d.set_defaults(fn=_cmd_detect)
    r = rig.add_parser("retarget", help="move a BVH motion onto another rig's hierarchy, fps and units")
    r.add_argument("src", help="BVH file of the motion")
    r.add_argument("--to", required=True, help="BVH file of the target rig (its hierarchy, frame rate and units)")
    r.add_argument("--out", required=True, help="BVH file to write (not replaced unless --overwrite)")
    r.add_argument("--source-map", default=None, help="joint map JSON of SRC (default: detected)")
    r.add_argument("--target-map", default=None, help="joint map JSON of the target (default: detected)")
    r.add_argument("--overwrite", action="store_true", help="replace --out")
    r.set_defaults(fn=_cmd_retarget)


