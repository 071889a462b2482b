"""Neural networks of ninb (pure ``nn.Module``s)."""

from ninb.models.dit import DIT_PRESETS, DiT, DiTConfig, dit_from_preset
