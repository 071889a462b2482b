"""The networks of ninb, one file per model with its config, presets and save/load:
:mod:`~ninb.models.vae`, :mod:`~ninb.models.dit`, :mod:`~ninb.models.evaluator`; model
lookup (shipped names, folders) in :mod:`~ninb.models.hub`."""

from ninb.models.dit import DIT_PRESETS, DiT, DiTConfig, dit_from_preset

__all__ = ["DIT_PRESETS", "DiT", "DiTConfig", "dit_from_preset"]
