"""Any humanoid rig: roles, joint maps, detection and retargeting.

:class:`JointMap` says which joint of a skeleton plays each humanoid role
(:mod:`ninb.rig.roles`); :meth:`JointMap.detect` finds it from names and topology
(:mod:`ninb.rig.detect`, presets in :mod:`ninb.rig.presets`); :func:`retarget` moves a motion
onto another rig from world positions (:mod:`ninb.rig.retarget`); :mod:`ninb.rig.units` infers
a rig's units from its height; :mod:`ninb.rig.adapter` carries keyframes onto a model's
skeleton and in-betweens back.
"""

from __future__ import annotations

from .joint_map import JointMap
from .retarget import retarget

__all__ = ["JointMap", "retarget"]
