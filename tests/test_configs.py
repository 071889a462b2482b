"""One strict policy for every config dataclass (ninb._config.StrictConfig): unknown keys raise
naming the key; fields are checked for type, range and finiteness, naming the field."""

from __future__ import annotations

import dataclasses
import json
import math
import typing

import numpy as np
import pytest

import importlib
import pkgutil

import ninb
from ninb._config import StrictConfig
from ninb.data.prepare import PrepareConfig
from ninb.diffusion import NoiseSchedule
from ninb.errors import NinbValueError
from ninb.eval.train_evaluator import EvaluatorTrainConfig
from ninb.guidance import GuidanceConfig
from ninb.models.dit import DiTConfig
from ninb.train.ldm import LDMTrainConfig
from ninb.train.vae import VAETrainConfig

#: the arguments a config's required fields need (every other config is built with no arguments)
REQUIRED = {
    "DiTConfig": {"latent_dim": 64, "key_feat_dim": 10},
    "EvaluatorConfig": {"n_joints": 21, "n_content": 3, "n_style": 2},
    "FrameModelConfig": {"n_joints": 21},
}
#: modules that need an optional extra, left out when it is not installed
OPTIONAL = {"ninb.serve": "fastapi", "ninb.eval.engines_ray": "ray"}


def _all_configs():
    """Every StrictConfig subclass of the package: its modules are imported first, so a new
    config is tested without being listed here."""
    for mod in pkgutil.walk_packages(ninb.__path__, "ninb."):
        if any(mod.name.startswith(p) and importlib.util.find_spec(dep) is None for p, dep in OPTIONAL.items()):
            continue
        if not mod.name.endswith("__main__"):
            importlib.import_module(mod.name)
    out, todo = {}, list(StrictConfig.__subclasses__())
    while todo:
        c = todo.pop()
        todo += c.__subclasses__()
        if dataclasses.is_dataclass(c) and c.__module__.startswith("ninb."):
            out[c.__qualname__] = c
    return [out[k] for k in sorted(out)]


ALL = _all_configs()
CONFIGS = {c: REQUIRED.get(c.__name__, {}) for c in ALL}


def test_discovery_finds_the_configs_of_every_layer():
    names = {c.__name__ for c in ALL}
    assert {"GuidanceConfig", "VAEConfig", "DiTConfig", "EvaluatorConfig", "NoiseSchedule", "LDMTrainConfig",
            "VAETrainConfig", "EvaluatorTrainConfig", "PrepareConfig", "ProtocolParams"} <= names, names


@pytest.mark.parametrize("cls", list(CONFIGS), ids=lambda c: c.__name__)
def test_every_config_follows_the_policy(cls):
    assert issubclass(cls, StrictConfig) and dataclasses.is_dataclass(cls)
    c = cls(**CONFIGS[cls])
    d = c.to_dict()
    json.dumps(d)  # JSON-serialisable
    assert cls.from_dict(d) == c
    with pytest.raises(NinbValueError, match=r"unknown option 'not_a_field'"):
        cls.from_dict({**d, "not_a_field": 1})


@pytest.mark.parametrize("cls", list(CONFIGS), ids=lambda c: c.__name__)
def test_every_numeric_field_rejects_strings_nan_bools_and_none(cls):
    base = CONFIGS[cls]
    hints = typing.get_type_hints(cls)
    checked = 0
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        optional = typing.get_origin(tp) is typing.Union and type(None) in typing.get_args(tp)
        if optional:
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        if not f.init or tp not in (int, float):
            continue
        for bad in ["1", float("nan"), True] + ([] if optional else [None]):
            with pytest.raises(NinbValueError, match=rf"^{f.name}: expected"):
                cls(**{**base, f.name: bad})
        checked += 1
    assert checked > 0


@pytest.mark.parametrize("cls", [c for c in CONFIGS if any(
    typing.get_type_hints(c).get(f.name) is bool for f in dataclasses.fields(c))], ids=lambda c: c.__name__)
def test_every_bool_field_rejects_numbers_and_strings(cls):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.init and hints.get(f.name) is bool:
            for bad in (1, 0.0, "true", None):
                with pytest.raises(NinbValueError, match=rf"^{f.name}: .*True or False"):
                    cls(**{**CONFIGS[cls], f.name: bad})


@pytest.mark.parametrize("field, value, why", [
    ("geo_scale", -5, ">= 0"),
    ("guide_frac", 2, r"in \[0.0, 1.0\]"),
    ("guide_frac", -0.1, r"in \[0.0, 1.0\]"),
    ("denoiser_precision", "fp16", "one of 'auto', 'bf16', 'fp32'"),
    ("geo_scale", float("nan"), "finite"),
    ("geo_scale", float("inf"), "finite"),
    ("geo_scale", "0.5", "expected a finite number"),
    ("inner_steps", 1.5, "expected an integer"),
    ("inner_steps", True, "expected an integer"),
    ("inner_steps", 0, ">= 1|in \\[1,"),
    ("lo_steps", 10**9, "in \\[1, 10000\\]"),
    ("dno_steps", 10**9, "in \\[1, 10000\\]"),
    ("window", -1, "in \\[0,"),
    ("loss_weights", {"pos": -1.0}, "\\['pos'\\]: expected a finite number >= 0"),
    ("loss_weights", {"typo": 1.0}, "unknown terms"),
    ("loss_weights", "pos", "expected a mapping"),
    ("max_step_rms", 0.0, "> 0"),
    ("final_inner_steps", "40", "expected an integer"),
])
def test_guidance_config_rejects_bad_values(field, value, why):
    with pytest.raises(NinbValueError, match=rf"{field}.*({why})"):
        GuidanceConfig(**{field: value})


def test_values_are_normalised():
    g = GuidanceConfig(geo_scale=np.float32(0.25), inner_steps=np.int64(3), final_inner_steps=None, eta=1)
    assert type(g.geo_scale) is float and type(g.inner_steps) is int and type(g.eta) is float
    assert g.final_inner_steps is None
    assert GuidanceConfig().replace(geo_scale=0.1).geo_scale == 0.1
    with pytest.raises(NinbValueError, match="unknown option 'geo'"):
        GuidanceConfig().replace(geo=0.1)


def test_assignment_after_construction_is_checked():
    g = GuidanceConfig()
    with pytest.raises(NinbValueError, match="geo_scale"):
        g.geo_scale = -5
    g.geo_scale = 2
    assert g.geo_scale == 2.0 and type(g.geo_scale) is float
    with pytest.raises(dataclasses.FrozenInstanceError):
        NoiseSchedule().num_steps = 10  # frozen configs stay frozen


def test_cross_field_checks_still_apply():
    with pytest.raises(NinbValueError, match="divisible by heads"):
        DiTConfig(latent_dim=64, key_feat_dim=10, hidden=30, heads=4)
    with pytest.raises(NinbValueError, match="beta_start <= beta_end"):
        NoiseSchedule(beta_start=0.5, beta_end=0.1)
    with pytest.raises(NinbValueError, match="sum to 1"):
        PrepareConfig(split=(0.8, 0.3, 0.1))
    with pytest.raises(NinbValueError, match=r"split: expected 3 values"):
        PrepareConfig(split=(0.5, 0.5))
    with pytest.raises(NinbValueError, match="preset: expected one of"):
        LDMTrainConfig(preset="huge")
    with pytest.raises(NinbValueError, match="seed: expected an integer in"):
        VAETrainConfig(seed=2**70)
    with pytest.raises(NinbValueError, match="threads"):
        EvaluatorTrainConfig(threads=0)
    assert math.isclose(NoiseSchedule.from_dict(NoiseSchedule().to_dict()).beta_end, 0.02)


def test_from_dict_needs_a_mapping_and_required_fields():
    with pytest.raises(NinbValueError, match="expected a mapping"):
        GuidanceConfig.from_dict([("geo_scale", 1.0)])
    with pytest.raises(NinbValueError, match="DiTConfig"):
        DiTConfig.from_dict({"latent_dim": 8})
