"""``ninb.Keyframes``: construction, and every bad-keyframe case raising a clear ``KeyframeError``,
on its own and through the pipeline (lengths, skeleton mismatch, unknown method)."""

from __future__ import annotations


import numpy as np
import pytest

from model_fixtures import walk_motion

from ninb.errors import KeyframeError, NinbValueError
from ninb.keyframes import Keyframes
from ninb.motion import Skeleton


@pytest.fixture(scope="module")
def walk():
    return walk_motion()


def _poses(m, frames):
    return m.local_rot[frames].copy(), m.root_pos[frames].copy()


# --- construction ------------------------------------------------------------------------
def test_from_motion_takes_the_poses(walk):
    k = Keyframes.from_motion(walk, [0, 20, 40])
    assert len(k) == 3
    assert k.frames.dtype == np.int64 and k.frames.tolist() == [0, 20, 40]
    np.testing.assert_allclose(k.local_rot, walk.local_rot[[0, 20, 40]], atol=1e-12)
    np.testing.assert_allclose(k.root_pos, walk.root_pos[[0, 20, 40]])
    assert k.fps == walk.fps and k.scale == walk.scale and k.skeleton is walk.skeleton
    m = k.as_motion()
    assert m.n_frames == 3
    np.testing.assert_allclose(m.global_positions(), walk.global_positions()[[0, 20, 40]], atol=1e-9)


def test_from_poses_normalises_quaternions(walk):
    rot, root = _poses(walk, [0, 30])
    k = Keyframes.from_poses(walk.skeleton, [0, 30], 3.0 * rot, root, fps=30.0)
    np.testing.assert_allclose(np.linalg.norm(k.local_rot, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(k.local_rot, walk.local_rot[[0, 30]], atol=1e-12)


def test_from_poses_carries_the_file_scale(walk, tmp_path):
    """Saving an in-between of explicit poses writes the skeleton's file units (root OFFSET included)."""
    from ninb.io.bvh import load_bvh, save_bvh

    rot, root = _poses(walk, [0, 30])
    assert Keyframes.from_poses(walk.skeleton, [0, 30], rot, root).scale == 1.0
    k = Keyframes.from_poses(walk.skeleton, [0, 30], rot, root, scale=0.01)
    assert k.scale == 0.01
    save_bvh(k.as_motion(), tmp_path / "k.bvh")
    back = load_bvh(tmp_path / "k.bvh", scale=0.01)
    np.testing.assert_allclose(back.skeleton.offsets, walk.skeleton.offsets, atol=1e-5)
    np.testing.assert_allclose(back.global_positions(), walk.global_positions()[[0, 30]], atol=1e-4)


def test_a_single_keyframe_is_allowed(walk):
    assert len(Keyframes.from_motion(walk, [7])) == 1


def test_integral_float_frames_are_accepted_by_from_poses(walk):
    rot, root = _poses(walk, [0, 10])
    k = Keyframes.from_poses(walk.skeleton, [0.0, 10.0], rot, root)
    assert k.frames.dtype == np.int64 and k.frames.tolist() == [0, 10]


# --- bad keyframes ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "frames, words",
    [
        ([0, 20, 20], "duplicated"),
        ([20, 0, 40], "increasing"),
        ([0, 500], "out of range"),
        ([-1, 10], "out of range"),
        ([], "at least one"),
        ([0.5, 10], "integer"),
    ],
)
def test_from_motion_rejects_bad_frames(walk, frames, words):
    with pytest.raises(KeyframeError, match=words):
        Keyframes.from_motion(walk, frames)


@pytest.mark.parametrize(
    "frames, words",
    [([0, 10, 10], "duplicated"), ([10, 0], "increasing"), ([-3, 10], "negative"), ([0, 1.5], "integer"),
     ([], "non-empty")],
)
def test_from_poses_rejects_bad_frames(walk, frames, words):
    n = max(len(frames), 1)
    rot, root = _poses(walk, list(range(n)))
    with pytest.raises(KeyframeError, match=words):
        Keyframes.from_poses(walk.skeleton, frames, rot[: len(frames)], root[: len(frames)])


def test_nan_and_inf_are_rejected(walk):
    rot, root = _poses(walk, [0, 10])
    bad = rot.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(KeyframeError, match="NaN"):
        Keyframes.from_poses(walk.skeleton, [0, 10], bad, root)
    bad_root = root.copy()
    bad_root[0, 1] = np.inf
    with pytest.raises(KeyframeError, match="NaN or inf"):
        Keyframes.from_poses(walk.skeleton, [0, 10], rot, bad_root)


def test_zero_quaternion_is_rejected(walk):
    rot, root = _poses(walk, [0, 10])
    rot[0, 5] = 0.0
    with pytest.raises(KeyframeError, match="zero quaternion"):
        Keyframes.from_poses(walk.skeleton, [0, 10], rot, root)


def test_wrong_joint_count_is_rejected(walk):
    rot, root = _poses(walk, [0, 10])
    j = walk.skeleton.n_joints
    with pytest.raises(KeyframeError, match=rf"\(2, {j}, 4\).*{j}-joint"):
        Keyframes.from_poses(walk.skeleton, [0, 10], rot[:, :-1], root)


def test_wrong_keyframe_count_is_rejected(walk):
    rot, root = _poses(walk, [0, 10, 20])
    with pytest.raises(KeyframeError, match="local_rot: expected shape"):
        Keyframes.from_poses(walk.skeleton, [0, 10], rot, root[:2])
    with pytest.raises(KeyframeError, match="root_pos: expected shape"):
        Keyframes.from_poses(walk.skeleton, [0, 10, 20], rot, root[:2])


# --- through the pipeline ---------------------------------------------------------------------
def test_length_above_the_limit_raises(tiny_pipe, walk):
    keys = Keyframes.from_motion(walk, [0, 20])
    with pytest.raises(KeyframeError, match=r"length: .*at most 4096"):
        tiny_pipe.inbetween(keys, length=4097, method="slerp")


def test_keyframes_beyond_the_length_raise(tiny_pipe, walk):
    keys = Keyframes.from_motion(walk, [0, 20, 40])
    with pytest.raises(KeyframeError, match=r"\[40\] out of range for length 30"):
        tiny_pipe.inbetween(keys, length=30, method="slerp")


@pytest.mark.parametrize("length", [0, -5, 12.5, "64"])
def test_bad_length_raises(tiny_pipe, walk, length):
    keys = Keyframes.from_motion(walk, [0])
    with pytest.raises(KeyframeError, match="length"):
        tiny_pipe.inbetween(keys, length=length, method="slerp")


def test_not_keyframes_raises(tiny_pipe, walk):
    with pytest.raises(KeyframeError, match="expected ninb.Keyframes"):
        tiny_pipe.inbetween(walk, length=64, method="slerp")


def test_skeleton_mismatch_raises(tiny_pipe, walk):
    sk = walk.skeleton
    # fewer joints
    small = Skeleton(sk.names[:5], sk.parents[:5], sk.offsets[:5])
    k = Keyframes.from_poses(small, [0, 10], np.tile([0.0, 0.0, 0.0, 1.0], (2, 5, 1)), np.zeros((2, 3)))
    with pytest.raises(KeyframeError, match="5 joints.*21"):
        tiny_pipe.inbetween(k, length=20, method="slerp", rig=None)
    # rig="auto" (the default) looks for a humanoid in it and names what is missing
    with pytest.raises(KeyframeError, match="no left hand"):
        tiny_pipe.inbetween(k, length=20, method="slerp")
    # same count, a renamed joint
    names = list(sk.names)
    names[3] = names[3] + "_other"
    renamed = Skeleton(names, sk.parents, sk.offsets)
    rot, root = _poses(walk, [0, 10])
    k = Keyframes.from_poses(renamed, [0, 10], rot, root)
    with pytest.raises(KeyframeError, match="joint 3 is 'Neck_other'.*'Neck'"):
        tiny_pipe.inbetween(k, length=20, method="slerp", rig=None)


def test_unknown_method_raises(tiny_pipe, walk):
    keys = Keyframes.from_motion(walk, [0, 20])
    with pytest.raises(NinbValueError, match="method: expected one of .*img.*'magic'"):
        tiny_pipe.inbetween(keys, length=21, method="magic")


def test_bad_options_raise(tiny_pipe, walk):
    keys = Keyframes.from_motion(walk, [0, 20])
    with pytest.raises(NinbValueError, match="unknown guidance options: no_such_option"):
        tiny_pipe.inbetween(keys, length=21, method="none", steps=2, guidance=dict(no_such_option=1))
    with pytest.raises(NinbValueError, match="steps"):
        tiny_pipe.inbetween(keys, length=21, method="none", steps=0)
    with pytest.raises(NinbValueError, match="n_samples"):
        tiny_pipe.inbetween(keys, length=21, method="none", steps=2, n_samples=0)
    with pytest.raises(NinbValueError, match="cfg"):
        tiny_pipe.inbetween(keys, length=21, method="none", steps=2, cfg=float("nan"))


def test_empty_batch_raises(tiny_pipe):
    with pytest.raises(KeyframeError, match="at least one set"):
        tiny_pipe.inbetween_batch([], length=20, method="slerp")


def test_keyframes_colliding_after_resampling_raise(tiny_pipe, walk):
    m60 = walk.resample(60.0)
    keys = Keyframes.from_motion(m60, [0, 20, 21])
    with pytest.raises(KeyframeError, match="fall between the model's 30 fps frames"):
        tiny_pipe.inbetween(keys, length=40, method="slerp")
    with pytest.raises(KeyframeError, match="collide"):  # snapped onto the model's frames, 20 and 21 meet
        tiny_pipe.inbetween(keys, length=40, method="slerp", snap_keys=True)
