"""Noise schedules and samplers (model-agnostic: they know nothing of architectures)."""

from ninb.diffusion.noise import Generators, randn_rows, training_targets
from ninb.diffusion.sampler import DDIMSampler, SampleState, SamplerHooks, StepContext, ddim_differentiable
from ninb.diffusion.schedule import SCHEDULE_KINDS, NoiseSchedule

__all__ = [
    "NoiseSchedule",
    "SCHEDULE_KINDS",
    "DDIMSampler",
    "Generators",
    "SampleState",
    "SamplerHooks",
    "StepContext",
    "ddim_differentiable",
    "randn_rows",
    "training_targets",
]
