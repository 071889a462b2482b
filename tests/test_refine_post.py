"""``InBetweener.refine``: keyframe refinement as a post-process on any method's output."""

from __future__ import annotations


import numpy as np
import pytest

from model_fixtures import key_error, walk_motion

import ninb
from ninb.errors import KeyframeError, NinbValueError
from ninb.metrics import keyframe_error


@pytest.fixture(scope="module")
def walk():
    return walk_motion().slice(0, 128)


@pytest.fixture(scope="module")
def shipped():
    return ninb.InBetweener.from_pretrained("bandai-small", threads=1)


@pytest.mark.parametrize("method", ["none", "slerp"])
def test_refine_lowers_keyframe_error_of_any_methods_output_in_the_world_frame(shipped, walk, method):
    # the walk is far from the origin and turned: refinement must place the motions as inbetween does
    moved = walk.transformed(1.1, np.array([3.0, 0.0, -2.0]))
    frames = [10, 50, 90, 127]
    keys = ninb.Keyframes.from_motion(moved, frames)
    out = shipped.inbetween(keys, length=128, n_samples=2, method=method, steps=4, seed=0)
    # SLERP hits its keys, and the shipped model's samples come within a few cm of them: move the keys
    # 22 cm, so that there is something to refine
    target = moved.transformed(0.0, np.array([0.2, 0.0, 0.1]))
    keys = ninb.Keyframes.from_motion(target, frames)
    before = key_error(out, target, frames, per_motion=True)
    refined = shipped.refine(keys, out, steps=100)
    after = key_error(refined, target, frames, per_motion=True)
    assert len(refined) == 2 and refined[0].n_frames == 128 and refined[0].fps == moved.fps
    # v2 as shipped: none 31 / 23 -> 1.3 / 2.1 cm, slerp 22.4 -> 12.6 cm (v1 took slerp below 12 cm)
    assert (after < 0.6 * before).all() and (after < 0.14).all(), (before, after)
    # zero steps is the VAE round trip alone: the motion stays where it was, in the keys' world frame
    rt = shipped.refine(keys, out, steps=0)
    assert np.abs(rt[0].root_pos - out[0].root_pos).mean() < 0.15


def test_refine_batch_keeps_sets_apart(tiny_pipe, walk):
    full = ninb.Keyframes.from_motion(walk, [0, 64, 127])
    other = ninb.Keyframes.from_motion(walk.transformed(2.0, np.array([1.0, 0.0, 1.0])), [5, 70])
    outs = tiny_pipe.inbetween_batch([full, other], length=128, n_samples=2, method="none", steps=3, seed=1)
    res = tiny_pipe.refine_batch([full, other], outs, steps=20)
    assert [len(r) for r in res] == [2, 2]
    alone = tiny_pipe.refine(other, outs[1], steps=20)
    np.testing.assert_allclose(res[1][1].root_pos, alone[1].root_pos, atol=1e-4)


def test_refine_fits_partial_keys_on_what_they_constrain(shipped, walk):
    feet = ["Hips", "Foot_L", "Foot_R"]
    frames = [20, 60, 100]
    keys = ninb.Keyframes.from_motion(walk, frames, joints=feet)
    out = shipped.inbetween(keys, length=128, n_samples=1, method="none", steps=4, seed=2)
    jm = np.zeros((1, 128, walk.skeleton.n_joints), bool)
    jm[:, :, [walk.skeleton.index(j) for j in feet]] = True
    mask = np.zeros((1, 128), bool)
    mask[:, frames] = True
    gt = walk.global_positions()[None]
    err = lambda ms: keyframe_error(np.stack([m.global_positions() for m in ms]), gt, mask, joint_mask=jm)  # noqa: E731
    assert err(shipped.refine(keys, out, steps=100))[0] < 0.5 * err(out)[0]


@pytest.mark.parametrize("call, words", [
    (lambda p, k, m: p.refine(k, m, steps=-1), "steps"),
    (lambda p, k, m: p.refine(k, m, steps="3"), "steps"),
    (lambda p, k, m: p.refine(k, [m[0].slice(0, 10).resample(60.0)]), "fps"),
    (lambda p, k, m: p.refine_batch([k], m), "samples\\[0\\]"),
    (lambda p, k, m: p.refine_batch([k, k], [m]), "one list"),
    (lambda p, k, m: p.refine(k, ["not a motion"]), "samples\\[0\\]\\[0\\]"),
    (lambda p, k, m: p.refine(k, m, guidance=dict(geo_scale=-1.0)), "geo_scale"),
])
def test_refine_rejects_bad_input_by_name(tiny_pipe, walk, call, words):
    keys = ninb.Keyframes.from_motion(walk, [0, 127])
    motions = [walk.copy()]
    with pytest.raises((NinbValueError, KeyframeError), match=words):
        call(tiny_pipe, keys, motions)


def test_refine_rejects_motion_longer_than_a_window(tiny_pipe):
    long = walk_motion()
    assert long.n_frames > 128
    keys = ninb.Keyframes.from_motion(long, [0, 100])
    with pytest.raises(NinbValueError, match="frames"):
        tiny_pipe.refine(keys, [long])
