"""The guidance hyper-parameters: one set for every method, each method reads its own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Dict, Mapping, Optional, Union

from .._config import StrictConfig, option
from ..errors import NinbValueError

__all__ = ["GuidanceConfig", "GuidanceArg", "guidance_overrides", "DEFAULT_CFG", "DENOISER_PRECISIONS", "LOSS_TERMS", "MAX_ITERATIONS", "MAX_INNER_STEPS"]

#: classifier-free guidance scale of a method a model card's ``cfg`` does not name (the paper's)
DEFAULT_CFG = 1.2
DENOISER_PRECISIONS = ("auto", "bf16", "fp32")
LOSS_TERMS = ("pos", "trans", "rot", "ori", "world")
#: Cap on the optimisers' iteration counts (DNO, latent optimisation, the keyframe refinement): a
#: typo such as ``lo_steps=6000000`` should fail at once, not run for a day.
MAX_ITERATIONS = 10_000
#: Cap on IMG's gradient steps per sampling step (``inner_steps``, ``final_inner_steps``).
MAX_INNER_STEPS = 1_000


def _default_loss_weights() -> Dict[str, float]:
    return {"pos": 10.0, "trans": 1.0, "rot": 1.0, "ori": 1.0, "world": 30.0}


@dataclass
class GuidanceConfig(StrictConfig):
    """Guidance hyper-parameters (one set for all methods; each reads its own).

    Defaults were chosen on the validation split of the Bandai data with
    ``python -m ninb.eval.calibrate`` (Random K=5 and Start/End K=2, 32 windows, 100 steps); model cards override them.
    Unknown keys, wrong types, NaN and out-of-range values raise :class:`ninb.NinbValueError`
    naming the field (see :mod:`ninb._config`).
    """

    RETIRED: ClassVar[Mapping[str, Any]] = {"cfg_frac": 1.0, "step_schedule": "constant", "detach_inp": True}

    eta: float = option(0.0, lo=0.0, doc="DDIM stochasticity")
    geo_scale: float = option(0.5, lo=0.0, doc="λ of IMG's geometric step")
    manifold_scale: float = option(0.25, lo=0.0)
    slerp_scale: float = option(0.9, lo=0.0)
    max_step_rms: float = option(1.0, lo=0.0, lo_open=True)
    window: int = option(9, lo=0, hi=10_000, doc="half-width of the keyframe weights, frames")
    guide_frac: float = option(0.3, lo=0.0, hi=1.0)
    inner_steps: int = option(5, lo=1, hi=MAX_INNER_STEPS)
    final_inner_steps: Optional[int] = option(40, lo=1, hi=MAX_INNER_STEPS,
                                              doc="IMG methods: final_inner_steps - inner_steps refinement steps (refine.py)")
    refine_steps: int = option(0, lo=0, hi=MAX_ITERATIONS, doc="keyframe refinement after any method (refine.py)")
    dps_scale: float = option(0.25, lo=0.0)
    recon_scale: float = option(0.25, lo=0.0, doc="condmdi: the damped step of its reconstruction guidance")
    dno_steps: int = option(300, lo=1, hi=MAX_ITERATIONS)
    dno_lr: float = option(5e-2, lo=0.0, lo_open=True)
    dno_ode_steps: int = option(10, lo=1, hi=1000)
    lo_steps: int = option(600, lo=1, hi=MAX_ITERATIONS)
    lo_lr: float = option(0.1, lo=0.0, lo_open=True)
    denoiser_precision: str = option("auto", choices=DENOISER_PRECISIONS)
    loss_weights: Dict[str, float] = option(default_factory=_default_loss_weights, lo=0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        unknown = sorted(set(self.loss_weights) - set(LOSS_TERMS))
        if unknown:
            raise NinbValueError(f"loss_weights: unknown terms {unknown}; expected {', '.join(LOSS_TERMS)}")


#: what a call's ``guidance`` argument takes: ``None`` (the model card's), a mapping of
#: :class:`GuidanceConfig` fields that override the card's, or a whole ``GuidanceConfig``
GuidanceArg = Union[None, GuidanceConfig, Mapping[str, Any]]


def guidance_overrides(guidance: GuidanceArg) -> Dict[str, Any]:
    """The fields a call's ``guidance`` argument sets (see :data:`GuidanceArg`); a
    :class:`NinbValueError` naming ``guidance`` for anything else."""
    if guidance is None:
        return {}
    if isinstance(guidance, GuidanceConfig):
        return guidance.to_dict()
    if not isinstance(guidance, Mapping):
        raise NinbValueError(f"guidance: expected a mapping of GuidanceConfig fields or a GuidanceConfig, "
                             f"got {type(guidance).__name__}")
    bad = [k for k in guidance if not isinstance(k, str)]
    if bad:
        raise NinbValueError(f"guidance: field names are strings, got {bad[0]!r}")
    return dict(guidance)
