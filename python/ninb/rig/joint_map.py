"""``JointMap``: which joint of one skeleton plays each humanoid role."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Union


from ..errors import KeyframeError
from ..skeleton import Skeleton
from .roles import REQUIRED, ROLES

__all__ = ["JointMap", "MAP_FORMAT"]

#: the ``format`` field of a joint map JSON document
MAP_FORMAT = "ninb-joint-map"


@dataclass
class JointMap:
    """role -> joint name of one skeleton (roles: :data:`ninb.rig.roles.ROLES`).

    Attributes:
        roles: the mapped roles; optional roles (:data:`~ninb.rig.roles.OPTIONAL`) may be absent.
        preset: the well-known rig these names are (``"mixamo"``, ...), or ``None``.
    """

    roles: Dict[str, str]
    preset: Optional[str] = None
    _checked: Dict[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.roles, dict):
            raise KeyframeError(f"joint map: expected an object of role -> joint name, got {type(self.roles).__name__}")
        for role, name in self.roles.items():
            if role not in ROLES:
                raise KeyframeError(f"joint map: unknown role {role!r}; roles: {', '.join(ROLES)}")
            if not isinstance(name, str) or not name:
                raise KeyframeError(f"joint map: role {role!r}: expected a joint name, got {name!r}")
        missing = [r for r in REQUIRED if r not in self.roles]
        if missing:
            raise KeyframeError(f"joint map: no joint for the roles {', '.join(missing)}")
        seen: Dict[str, str] = {}
        for role in ROLES:
            if role not in self.roles:
                continue
            name = self.roles[role]
            if name in seen:
                raise KeyframeError(f"joint map: joint {name!r} is mapped to two roles, {seen[name]} and {role}")
            seen[name] = role
        self.roles = {r: self.roles[r] for r in ROLES if r in self.roles}

    # --- construction ------------------------------------------------------------------------
    @classmethod
    def detect(cls, skeleton: Skeleton) -> "JointMap":
        """The map of a humanoid ``skeleton``: a preset whose every name the skeleton has (and whose
        chains follow its hierarchy), else found from names and topology (:mod:`ninb.rig.detect`);
        raises :class:`KeyframeError` naming what it could not find."""
        from .detect import detect_roles, preset_candidates, preset_of

        for name, roles in preset_candidates(skeleton):
            try:
                found = cls(roles, name)
                found.indices(skeleton)
            except KeyframeError:
                continue
            return found
        roles = detect_roles(skeleton)
        out = cls(roles, preset_of(roles))
        out.indices(skeleton)
        return out

    @classmethod
    def from_preset(cls, name: str, skeleton: Skeleton) -> "JointMap":
        """Preset ``name`` (:data:`ninb.rig.presets.PRESETS`) applied to ``skeleton``'s names."""
        from .detect import preset_roles

        out = cls(preset_roles(name, skeleton), name)
        out.indices(skeleton)
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "joint map") -> "JointMap":
        if not isinstance(data, dict):
            raise KeyframeError(f"{where}: expected a JSON object, got {type(data).__name__}")
        if data.get("format", MAP_FORMAT) != MAP_FORMAT:
            raise KeyframeError(f"{where}: format: expected {MAP_FORMAT!r}, got {data.get('format')!r}")
        roles = data.get("roles")
        preset = data.get("preset")
        if preset is not None and not isinstance(preset, str):
            raise KeyframeError(f"{where}: preset: expected a string, got {preset!r}")
        try:
            return cls(roles, preset)  # type: ignore[arg-type]  # checked by __post_init__
        except KeyframeError as e:
            raise KeyframeError(f"{where}: {str(e).split(': ', 1)[-1]}") from None

    @classmethod
    def from_json(cls, source: Union[str, os.PathLike]) -> "JointMap":
        """A map from a JSON file path, or from JSON text (a string starting with ``{``)."""
        text, where = (source, "joint map") if isinstance(source, str) and source.lstrip().startswith("{") else (None, str(source))
        if text is None:
            try:
                text = Path(source).read_text(encoding="utf-8")
            except OSError as e:
                raise KeyframeError(f"{where}: cannot read the joint map ({e.strerror or e})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise KeyframeError(f"{where}:{e.lineno}: not JSON ({e.msg})") from None
        return cls.from_dict(data, where)

    def to_dict(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"format": MAP_FORMAT, "roles": dict(self.roles)}
        if self.preset is not None:
            out["preset"] = self.preset
        return out

    def to_json(self, path: Union[None, str, os.PathLike] = None) -> str:
        """The map as JSON text; written to ``path`` too when given."""
        text = json.dumps(self.to_dict(), indent=2) + "\n"
        if path is not None:
            Path(path).write_text(text, encoding="utf-8")
        return text

    # --- use ---------------------------------------------------------------------------------
    def indices(self, skeleton: Skeleton) -> Dict[str, int]:
        """role -> joint index in ``skeleton``; raises :class:`KeyframeError` for a name it lacks
        or a map whose chains do not follow the hierarchy."""
        index = {n: i for i, n in enumerate(skeleton.names)}
        missing = [(r, n) for r, n in self.roles.items() if n not in index]
        if missing:
            r, n = missing[0]
            raise KeyframeError(f"joint map: role {r} names joint {n!r}, which the skeleton does not have "
                                f"({skeleton.n_joints} joints: {', '.join(skeleton.names[:12])}"
                                f"{' ...' if skeleton.n_joints > 12 else ''})")
        out = {r: index[n] for r, n in self.roles.items()}
        par = skeleton.parents
        def above(a: int, b: int) -> bool:
            while b >= 0:
                b = int(par[b])
                if b == a:
                    return True
            return False
        from .roles import AIMS
        for role, aims in AIMS.items():
            for aim in aims:
                if role in out and aim in out:
                    if not above(out[role], out[aim]):
                        raise KeyframeError(f"joint map: {role} ({self.roles[role]}) is not above {aim} "
                                            f"({self.roles[aim]}) in the hierarchy")
                    break
        for top in ("chest", "thigh_l", "thigh_r"):
            if not above(out["hips"], out[top]):
                raise KeyframeError(f"joint map: hips ({self.roles['hips']}) is not above {top} ({self.roles[top]})")
        return out

    def unmapped(self, skeleton: Skeleton) -> List[str]:
        """Joints of ``skeleton`` that no role names (fingers, twist bones, end joints, ...)."""
        used = set(self.roles.values())
        return [n for n in skeleton.names if n not in used]

    def missing(self) -> List[str]:
        """Optional roles this map leaves out."""
        return [r for r in ROLES if r not in self.roles]

