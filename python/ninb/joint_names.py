"""Joint names reduced to what they say about the body: a side and a base word.

``mixamorig:LeftForeArm``, ``Bip01 L Forearm``, ``DEF-forearm.L``, ``forearm_l`` and
``L_Elbow`` all become a left side and a base (``forearm``, ``elbow``) once namespaces and
tool prefixes are gone, the side token is taken out and the rest is lower-cased without
separators. :func:`matches` then compares bases with a role's aliases.
"""

from __future__ import annotations

import re
from typing import Dict, Optional, Tuple

__all__ = ["split_name", "matches", "ALIASES", "FINGER_WORDS"]

# tool prefixes, tried after the namespace (anything up to a ':' or '|') is dropped
_PREFIXES = re.compile(r"^(valvebiped\.bip01_|bip0*1[ _]|def-|org-|mch-|j_bip_[clr]_|j_bip_|cc_base_|b_)", re.I)

#: per role part, the base words that name it (sides removed, lower case, no separators)
ALIASES: Dict[str, Tuple[str, ...]] = {
    "hips": ("hips", "pelvis", "hip"),
    "head": ("head",),
    "hand": ("hand", "wrist"),
    "forearm": ("forearm", "lowerarm", "elbow", "lowarm", "radius"),
    "upper_arm": ("upperarm", "arm", "shoulder", "uparm", "humerus"),
    "clavicle": ("clavicle", "collar", "shoulder", "clav"),
    "thigh": ("upleg", "upperleg", "thigh", "hip", "femur"),
    "shin": ("leg", "lowerleg", "calf", "knee", "shin", "lowleg", "crus"),
    "foot": ("foot", "ankle"),
}

#: words of finger joints: a "hand" base that holds one of them is a finger
FINGER_WORDS = ("thumb", "index", "middle", "ring", "pinky", "little", "finger")

_BODY_WORDS = {w for words in ALIASES.values() for w in words} | {"toe", "toes", "toebase", "ball", "eye", "thumb",
                                                                   "fingers", "fingerbase", "handtip"}
_TOKEN = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|[0-9]+")


def _strip(name: str) -> str:
    name = re.split(r"[:|]", name)[-1]
    return _PREFIXES.sub("", name.strip())


def split_name(name: str) -> Tuple[Optional[str], str]:
    """``(side, base)``: side ``"l"``, ``"r"`` or ``None``; base lower case, no separators.

    Sides come from a whole token (``L``, ``Left``, ``r``, ``right``), a capital ``L``/``R``
    before a capitalised word (``LHipJoint``), or a lower-case ``l``/``r`` glued to a body word
    (``lhand``); ``lowerback`` keeps its ``l``.
    """
    core = _strip(name)
    parts = [p for p in re.split(r"[\s._\-]+", core) if p]
    side: Optional[str] = None
    tokens = []
    for part in parts:
        low = part.lower()
        if side is None and low in ("l", "left"):
            side = "l"
            continue
        if side is None and low in ("r", "right"):
            side = "r"
            continue
        for tok in _TOKEN.findall(part):
            tokens.append(tok)
    out = []
    for i, tok in enumerate(tokens):
        low = tok.lower()
        if side is None and low in ("left", "right"):
            side = low[0]
            continue
        if side is None and tok in ("L", "R") and i + 1 < len(tokens):
            side = low
            continue
        out.append(low)
    base = "".join(out)
    if side is None and len(base) > 1 and base[0] in "lr" and base[1:] in _BODY_WORDS:
        side, base = base[0], base[1:]
    return side, base


def matches(base: str, part: str) -> bool:
    """Whether ``base`` (from :func:`split_name`) names the role part ``part`` (a key of :data:`ALIASES`)."""
    if part == "hand" and any(w in base for w in FINGER_WORDS):
        return False
    words = ALIASES[part]
    return base in words or base.rstrip("0123456789") in words
