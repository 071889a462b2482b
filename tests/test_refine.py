"""The keyframe refinement post-process (guidance/refine.py): named, off by default, any method,
and what IMG's final_inner_steps stands for."""

from __future__ import annotations

import pytest

from model_fixtures import STEPS, key_error, walk_motion

from ninb.errors import NinbValueError
from ninb.guidance import GuidanceConfig
from ninb.guidance.refine import refine_count
from ninb.keyframes import Keyframes


def test_refine_count_rules():
    g = GuidanceConfig()
    assert refine_count("none", g) == 0 and refine_count("dps", g) == 0
    assert refine_count("img", g) == g.final_inner_steps - g.inner_steps  # the shipped default, as before
    assert refine_count("img", GuidanceConfig(final_inner_steps=None)) == 0
    assert refine_count("dps", GuidanceConfig(refine_steps=7)) == 7
    assert refine_count("img", GuidanceConfig(refine_steps=7)) == 7
    with pytest.raises(NinbValueError, match="refine_steps"):
        GuidanceConfig(refine_steps=-1)


@pytest.mark.parametrize("method", ["none", "dps", "slerp"])
def test_refinement_lowers_keyframe_error_of_any_method(tiny_pipe, method):
    walk = walk_motion()
    frames = [0, 20, 40]
    keys = Keyframes.from_motion(walk, frames)
    kw = dict(length=41, n_samples=2, steps=STEPS, seed=0, method=method)
    # slerp hits the keys exactly; refined, it starts from its (tiny-VAE) encoding, so compare 1 vs 20 steps
    base = key_error(tiny_pipe.inbetween(keys, guidance={"refine_steps": 1} if method == "slerp" else None, **kw), walk, frames)
    refined = key_error(tiny_pipe.inbetween(keys, **kw, guidance=dict(refine_steps=20)), walk, frames)
    assert refined < base - 0.02, (base, refined)
