"""Joint names of well-known rigs, per role (tool prefixes and namespaces left out).

A preset is what :meth:`ninb.rig.JointMap.preset` applies by name (``--rig mixamo``) and what
:func:`ninb.rig.detect.detect_roles` reports when a detected map is exactly one of them.
Names compare without their namespace (``mixamorig:``) or tool prefix (``Bip01 ``, ``DEF-``),
case-insensitively.
"""

from __future__ import annotations

from typing import Dict

__all__ = ["PRESETS", "preset_names"]


def _sided(left: Dict[str, str], right: Dict[str, str]) -> Dict[str, str]:
    out = {f"{k}_l": v for k, v in left.items()}
    out.update({f"{k}_r": v for k, v in right.items()})
    return out


def _lr(pattern: str, parts: Dict[str, str], sides=("Left", "Right")) -> Dict[str, str]:
    return _sided({k: pattern.format(side=sides[0], name=v) for k, v in parts.items()},
                  {k: pattern.format(side=sides[1], name=v) for k, v in parts.items()})


_LIMB = ("clavicle", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")


def _limbs(pattern: str, names, sides=("Left", "Right")) -> Dict[str, str]:
    return _lr(pattern, {k: v for k, v in zip(_LIMB, names) if v}, sides)


PRESETS: Dict[str, Dict[str, str]] = {
    "bandai": {"hips": "Hips", "spine": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
               **_limbs("{name}_{side}", ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot",
                                          "Toes"), ("L", "R"))},
    "cmu": {"hips": "Hips", "spine": "LowerBack", "spine1": "Spine", "chest": "Spine1", "neck": "Neck", "head": "Head",
            **_limbs("{side}{name}", ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase"))},
    "cmu-asf": {"hips": "Hips", "spine": "lowerback", "spine1": "Chest", "chest": "Chest2", "neck": "lowerneck",
                "head": "Head",
                **_limbs("{side}{name}", ("Collar", "Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle", "Toe"))},
    "mixamo": {"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "chest": "Spine2", "neck": "Neck", "head": "Head",
               **_limbs("{side}{name}", ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase"))},
    "lafan1": {"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "chest": "Spine2", "neck": "Neck", "head": "Head",
               **_limbs("{side}{name}", ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "Toe"))},
    "smpl": {"hips": "Pelvis", "spine": "Spine1", "spine1": "Spine2", "chest": "Spine3", "neck": "Neck", "head": "Head",
             **_limbs("{side}_{name}", ("Collar", "Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle", "Foot"),
                      ("L", "R"))},
    "smplx": {"hips": "pelvis", "spine": "spine1", "spine1": "spine2", "chest": "spine3", "neck": "neck", "head": "head",
              **_limbs("{side}_{name}", ("collar", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "foot"),
                       ("left", "right"))},
    "unreal": {"hips": "pelvis", "spine": "spine_01", "spine1": "spine_02", "chest": "spine_03", "neck": "neck_01",
               "head": "head",
               **_limbs("{name}_{side}", ("clavicle", "upperarm", "lowerarm", "hand", "thigh", "calf", "foot", "ball"),
                        ("l", "r"))},
    "rigify": {"hips": "spine", "spine": "spine.001", "spine1": "spine.002", "chest": "spine.003", "neck": "spine.004",
               "head": "spine.006",
               **_limbs("{name}.{side}", ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe"),
                        ("L", "R"))},
    "biped": {"hips": "Pelvis", "spine": "Spine", "spine1": "Spine1", "chest": "Neck", "head": "Head",
              **_limbs("{side} {name}", ("Clavicle", "UpperArm", "Forearm", "Hand", "Thigh", "Calf", "Foot", "Toe0"),
                       ("L", "R"))},
}


def preset_names() -> str:
    """The preset names, comma-separated (for help texts and errors)."""
    return ", ".join(PRESETS)
