"""The model's default sampler: the step count a call samples with when it names none, and the
guidance settings that step count takes.

A model card (``model.json``) may hold::

    "sampler": {"steps": 8, "student": "student", "guidance": {"guide_frac": 0.25, "final_inner_steps": 13}}

``steps`` is the default DDIM step count of :meth:`ninb.InBetweener.inbetween` (and of
``ninb inbetween``, ``ninb demo``, the service and the Blender add-on, which pass none);
``guidance`` holds :class:`~ninb.guidance.GuidanceConfig` fields that apply on top of the card's
``guidance`` whenever a call samples with exactly ``steps`` steps, explicit or by default. Any other
step count (``steps=100``: the sampler the card's ``guidance`` was tuned for) samples with the card's
``guidance`` alone, bit for bit as without this field. A call's own guidance options win over both.
A card without ``sampler`` samples 100 steps by default.

``student`` names a folder of the model folder holding a distilled student of its DiT (``ninb train
distill``: its CFG built in, one DiT pass per step, trained for exactly ``steps`` steps). A call samples
with it instead of the DiT when it runs ``steps`` DDIM steps of a method in :data:`STUDENT_METHODS`
at the scale the student learnt (:func:`denoiser_for`); with any other step count or scale the DiT
samples, with CFG, as without a student.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

from ._checks import check_int
from .errors import CheckpointError, NinbValueError
from .guidance.config import GuidanceConfig

__all__ = ["SamplerDefaults", "Student", "check_sampler", "denoiser_for", "REFERENCE_STEPS", "STUDENT_METHODS"]

#: the step count of the sampler every model card's ``guidance`` was chosen at, and the default of a
#: card without ``sampler``
REFERENCE_STEPS = 100
_FIELDS = ("steps", "guidance", "student")
#: the methods that sample the DiT with DDIM at ``steps`` steps, so that a student can stand in for it
STUDENT_METHODS = ("none", "img", "img-geo", "img-slerp", "dps")


@dataclass(frozen=True)
class SamplerDefaults:
    """A model's default sampler (see the module docstring).

    Attributes:
        steps: DDIM steps of a call that names none.
        guidance: :class:`~ninb.guidance.GuidanceConfig` fields applied at exactly ``steps`` steps.
        student: the model folder's subfolder holding the distilled student, or None.
    """

    steps: int = REFERENCE_STEPS
    guidance: Dict[str, Any] = field(default_factory=dict)
    student: Optional[str] = None

    def overrides(self, steps: int) -> Dict[str, Any]:
        """The guidance fields a call with ``steps`` steps takes on top of the card's guidance."""
        return dict(self.guidance) if steps == self.steps else {}

    def to_dict(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"steps": self.steps, "guidance": dict(self.guidance)}
        return out if self.student is None else {**out, "student": self.student}


@dataclass(frozen=True)
class Student:
    """A loaded student (:func:`ninb.model_card.load_student`): its DiT, the step count it was
    distilled for and the CFG scale it learnt."""

    dit: Any
    steps: int
    cfg: float

    def applies(self, method: str, steps: int, cfg: float) -> bool:
        """Whether a call of ``method`` with ``steps`` steps at scale ``cfg`` samples with the student."""
        return method in STUDENT_METHODS and steps == self.steps and abs(cfg - self.cfg) <= 1e-9


def denoiser_for(dit: Any, student: Optional[Student], method: str, steps: int, cfg: float) -> Tuple[Any, float]:
    """(the DiT, the CFG scale) a call samples with: the student at scale 1 (its guidance is built
    in) where it applies, else ``dit`` at ``cfg``."""
    if student is not None and student.applies(method, steps, cfg):
        return student.dit, 1.0
    return dit, cfg


def check_sampler(value: Any, where: Union[str, Path], num_steps: int, base: GuidanceConfig) -> SamplerDefaults:
    """The card's ``sampler`` field, checked against the schedule (``num_steps``) and, merged with
    the card's guidance ``base``, by :class:`GuidanceConfig`; a :class:`CheckpointError` naming
    ``where`` and the field when it is bad."""
    if not isinstance(value, dict):
        raise CheckpointError(f"{where}: sampler: expected an object {{steps, guidance}}, got {type(value).__name__}")
    unknown = sorted(set(value) - set(_FIELDS))
    if unknown:
        raise CheckpointError(f"{where}: sampler: unknown fields {unknown}; expected {', '.join(_FIELDS)}")
    if "steps" not in value:
        raise CheckpointError(f"{where}: sampler.steps: missing (the default number of sampling steps)")
    try:
        steps = check_int(value["steps"], "sampler.steps", 1, num_steps, error=CheckpointError)
    except CheckpointError as e:
        raise CheckpointError(f"{where}: {e}") from None
    guidance = value.get("guidance", {})
    if not isinstance(guidance, dict):
        raise CheckpointError(f"{where}: sampler.guidance: expected an object of GuidanceConfig fields, "
                              f"got {type(guidance).__name__}")
    try:
        GuidanceConfig.from_dict({**base.to_dict(), **guidance})
    except (NinbValueError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: sampler.guidance: {e}") from None
    student = value.get("student")
    if student is not None and (not isinstance(student, str) or not student or Path(student).name != student
                                or student in (".", "..")):
        raise CheckpointError(f"{where}: sampler.student: expected the name of a folder beside model.json, "
                              f"got {student!r}")
    return SamplerDefaults(steps, dict(guidance), student)
