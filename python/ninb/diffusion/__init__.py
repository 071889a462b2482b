"""Noise schedules and samplers (model-agnostic)."""

from ninb.diffusion.sampler import (
    DDIMSampler,
    SampleState,
    ddim_differentiable,
    training_targets,
)
from ninb.diffusion.schedule import SCHEDULE_KINDS, NoiseSchedule

__all__ = [
    "NoiseSchedule",
    "SCHEDULE_KINDS",
    "DDIMSampler",
    "SampleState",
    "ddim_differentiable",
    "training_targets",
]
