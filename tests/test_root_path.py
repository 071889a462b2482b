"""Root paths and ground waypoints as the only condition: ``Keyframes.root_path``,
its bad input, its placement, sampling on the tiny model and ``exact=True`` along the path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from model_fixtures import walk_motion

import ninb
from ninb.errors import KeyframeError
from ninb.keyframes import MAX_FRAME


@pytest.fixture(scope="module")
def walk():
    return walk_motion().slice(0, 128)


def test_a_dense_path_keys_the_root_only(walk):
    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos, fps=walk.fps)
    assert len(k) == 128 and k.frames.tolist() == list(range(128))
    assert k.is_partial and not k.joint_mask.any() and k.root_mask.all() and not k.ground_only.any()
    np.testing.assert_array_equal(k.root_pos, walk.root_pos)
    np.testing.assert_array_equal(k.root_axes(), np.ones((128, 3), bool))


def test_ground_waypoints_leave_the_height_free(walk):
    f = [0, 40, 90]
    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[f][:, [0, 2]], frames=f)
    assert k.frames.tolist() == f and k.ground_only.all()
    assert k.root_axes().tolist() == [[True, False, True]] * 3
    np.testing.assert_array_equal(k.root_pos[:, [0, 2]], walk.root_pos[f][:, [0, 2]])


def test_facing_along_the_path(walk):
    h = np.linspace(0.0, 1.5, 128)
    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos, facing=h)
    assert k.joint_mask[:, 0].all() and k.joint_mask[:, 1:].sum() == 0
    np.testing.assert_array_equal(k.facing, h)
    # the key poses face where they say (measured as the placement convention does)
    m = ninb.Motion(walk.skeleton, k.local_rot, k.root_pos)
    got = [np.arctan2(*m.facing(i)[[0, 2]]) for i in (0, 64, 127)]
    np.testing.assert_allclose(got, h[[0, 64, 127]], atol=1e-12)


def test_the_path_is_placed_along_its_direction_of_travel(walk):
    t = np.arange(20) * 0.05
    path = np.stack([3.0 + t, np.full(20, 0.9), np.full(20, -2.0)], 1)  # walking along +X from (3, -2)
    k = ninb.Keyframes.root_path(walk.skeleton, path)
    yaw, shift = k.canonical_transform()
    c = k.transformed(yaw, shift)
    np.testing.assert_allclose(c.root_pos[0], [0.0, 0.9, 0.0], atol=1e-12)
    np.testing.assert_allclose(c.root_pos[-1], [0.0, 0.9, t[-1]], atol=1e-12)  # now along +Z, as windows face


@pytest.mark.parametrize("args, kwargs, words", [
    ((np.zeros((5, 4)),), {}, ["positions", "(T, 3)", "(T, 2)"]),
    ((np.zeros(5),), {}, ["positions"]),
    ((np.zeros((0, 3)),), {}, ["positions"]),
    (([[0, 0, 0], [1, 2]],), {}, ["positions"]),
    ((np.array([[0.0, 0, 0], [np.nan, 0, 0]]),), {}, ["positions", "NaN", "index 1"]),
    ((np.zeros((3, 3)),), dict(frames=[0, 5]), ["frames", "3 frame indices"]),
    ((np.zeros((3, 3)),), dict(frames=[0, 5, 5]), ["frames", "duplicated"]),
    ((np.zeros((3, 3)),), dict(frames=[0, 5, MAX_FRAME + 1]), ["frames", "beyond"]),
    ((np.zeros((3, 3)),), dict(facing=[0.0, 1.0]), ["facing", "3 headings"]),
    ((np.zeros((3, 3)),), dict(facing=[0.0, np.inf, 1.0]), ["facing", "NaN"]),
    ((np.zeros((3, 3)),), dict(facing="north"), ["facing"]),
])
def test_bad_paths_raise_naming_the_field(walk, args, kwargs, words):
    with pytest.raises(KeyframeError) as e:
        ninb.Keyframes.root_path(walk.skeleton, *args, **kwargs)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_paths_longer_than_the_request_or_the_limit_raise(tiny_pipe, walk):
    from ninb.pipeline import MAX_LENGTH

    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos)
    with pytest.raises(KeyframeError, match="out of range for length 100"):
        tiny_pipe.inbetween(k, length=100)
    long = ninb.Keyframes.root_path(walk.skeleton, np.zeros((2, 3)), frames=[0, MAX_LENGTH + 10])
    with pytest.raises(KeyframeError, match="length"):
        tiny_pipe.inbetween(long, length=MAX_LENGTH + 11)


def test_a_path_is_followed_exactly_with_exact(tiny_pipe, walk):
    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos)
    raw, ex = (tiny_pipe.inbetween(k, length=128, steps=3, seed=0, exact=e, guidance=dict(refine_steps=2))[0] for e in (False, True))
    assert np.abs(raw.root_pos - walk.root_pos).max() > 1e-2  # the tiny model alone does not follow it
    np.testing.assert_allclose(ex.root_pos, walk.root_pos, atol=1e-9)
    np.testing.assert_array_equal(ex.local_rot, raw.local_rot)  # a root-only key moves only the root


def test_waypoints_are_hit_on_the_ground_and_the_height_stays_free(tiny_pipe, walk):
    f = np.array([5, 50, 100])
    k = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[f][:, [0, 2]], frames=f)
    raw, ex = (tiny_pipe.inbetween(k, length=128, steps=3, seed=0, exact=e, guidance=dict(refine_steps=2))[0] for e in (False, True))
    np.testing.assert_allclose(ex.root_pos[f][:, [0, 2]], walk.root_pos[f][:, [0, 2]], atol=1e-9)
    np.testing.assert_array_equal(ex.root_pos[:, 1], raw.root_pos[:, 1])


def test_root_paths_round_trip_through_json(walk):
    f = [0, 40, 90]
    for k in (ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[:30], facing=np.linspace(0, 1, 30)),
              ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[f][:, [0, 2]], frames=f)):
        doc = json.loads(k.to_json())
        assert doc["version"] == 2 and all("rotations" not in key for key in doc["keys"])
        back = ninb.Keyframes.from_json(doc)
        np.testing.assert_array_equal(back.root_axes(), k.root_axes())
        ax = k.root_axes()
        np.testing.assert_array_equal(back.root_pos[ax], k.root_pos[ax])
        np.testing.assert_array_equal(back.joint_mask, k.joint_mask)
        on = k.joint_mask[:, 0]
        np.testing.assert_allclose(back.facing[on], k.facing[on], atol=1e-12)
