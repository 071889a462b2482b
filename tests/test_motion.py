"""The Motion type: construction checks, slicing, resampling, mirroring, canonicalisation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from data_paths import bandai_fixtures, fixture, needs_data
from ninb.errors import KeyframeError, NinbValueError, ShapeError
from ninb.io.bvh import load_bvh
from ninb.motion import Motion, Skeleton, stack_motions

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


_CACHE: dict = {}


def bandai(name: str = "dataset-2_walk_normal_003.bvh") -> Motion:
    if name not in _CACHE:
        _CACHE[name] = load_bvh(fixture(name), scale=0.01)
    return _CACHE[name].copy()


def tiny_skeleton() -> Skeleton:
    return Skeleton(
        names=["Hips", "Spine", "UpperLeg_L", "UpperLeg_R"],
        parents=[-1, 0, 0, 0],
        offsets=[[0, 0, 0], [0, 0.2, 0], [0.1, -0.05, 0], [-0.1, -0.05, 0]],
    )


def ident(t: int, j: int) -> np.ndarray:
    q = np.zeros((t, j, 4))
    q[..., 3] = 1.0
    return q


def _mats(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# --- construction --------------------------------------------------------------------------------
def test_constructor_shape_errors():
    sk = tiny_skeleton()
    with pytest.raises(ShapeError, match="local_rot"):
        Motion(sk, ident(5, 3), np.zeros((5, 3)))
    with pytest.raises(ShapeError, match="local_rot"):
        Motion(sk, ident(5, 4)[..., :3], np.zeros((5, 3)))
    with pytest.raises(ShapeError, match="local_rot"):
        Motion(sk, ident(5, 4)[0], np.zeros((5, 3)))
    with pytest.raises(ShapeError, match="root_pos"):
        Motion(sk, ident(5, 4), np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="root_pos"):
        Motion(sk, ident(5, 4), np.zeros((5, 2)))
    with pytest.raises(ShapeError, match="offsets"):
        Skeleton(names=["a", "b"], parents=[-1, 0], offsets=np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="parents"):
        Skeleton(names=["a", "b"], parents=[-1, 0, 1], offsets=np.zeros((2, 3)))


def test_constructor_value_errors():
    sk = tiny_skeleton()
    q = ident(5, 4)
    q[2, 1, 0] = np.nan
    with pytest.raises(NinbValueError, match="NaN"):
        Motion(sk, q, np.zeros((5, 3)))
    r = np.zeros((5, 3))
    r[4, 2] = np.inf
    with pytest.raises(NinbValueError):
        Motion(sk, ident(5, 4), r)
    for fps in (0.0, -30.0, float("nan"), float("inf")):
        with pytest.raises(NinbValueError, match="fps"):
            Motion(sk, ident(5, 4), np.zeros((5, 3)), fps=fps)
    with pytest.raises(NinbValueError):
        Skeleton(names=["a", "b"], parents=[-1, 1], offsets=np.zeros((2, 3)))
    with pytest.raises(KeyframeError, match="2 roots \\('a', 'b' have no parent joint\\)"):  # the rig check's
        Skeleton(names=["a", "b"], parents=[-1, -1], offsets=np.zeros((2, 3)))
    assert issubclass(ShapeError, ValueError) and issubclass(NinbValueError, ValueError)


@needs_data
def test_skeleton_dict_round_trip_and_helpers():
    sk = bandai().skeleton
    back = Skeleton.from_dict(sk.to_dict())
    assert back.same_as(sk) and back.channels == sk.channels
    assert [n.name for n in back.bvh_prefix] == ["joint_Root"]
    np.testing.assert_allclose(back.bvh_root_offset, sk.bvh_root_offset)
    m = sk.mirror_map()
    assert sk.names[m[sk.index("Hand_L")]] == "Hand_R" and m[sk.index("Spine")] == sk.index("Spine")
    np.testing.assert_array_equal(m[m], np.arange(sk.n_joints))
    assert [sk.names[j] for j in sk.foot_joints()] == ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]
    left, right = sk.hip_pair()
    assert (sk.names[left], sk.names[right]) == ("UpperLeg_L", "UpperLeg_R")
    with pytest.raises(NinbValueError, match="Tail"):
        sk.index("Tail")


def test_fk_of_identity_pose_adds_offsets():
    sk = tiny_skeleton()
    root = np.array([[1.0, 2.0, 3.0]] * 2)
    m = Motion(sk, ident(2, 4), root)
    np.testing.assert_allclose(m.global_positions(), root[:, None] + sk.offsets[None], atol=1e-12)


# --- slicing --------------------------------------------------------------------------------------
@needs_data
def test_slicing():
    m = bandai()
    a = m[10:50]
    assert a.n_frames == 40 and len(a) == 40
    np.testing.assert_array_equal(a.local_rot, m.local_rot[10:50])
    np.testing.assert_array_equal(a.root_pos, m.root_pos[10:50])
    np.testing.assert_array_equal(m.slice(10, 50).local_rot, a.local_rot)
    assert m[-5:].n_frames == 5 and m[:7].n_frames == 7 and m.slice(3).n_frames == m.n_frames - 3
    a.local_rot[:] = 0.0  # a copy, not a view
    assert np.abs(m.local_rot).sum() > 0
    assert a.fps == m.fps and a.skeleton.same_as(m.skeleton)


@needs_data
def test_slicing_errors():
    m = bandai()
    n = m.n_frames
    for start, stop in [(5, 5), (6, 5), (-1, 4), (0, n + 1), (n, n + 1)]:
        with pytest.raises(NinbValueError, match="slice"):
            m.slice(start, stop)
    with pytest.raises(NinbValueError):
        m[20:10]
    with pytest.raises(NinbValueError):
        m[n + 3 :]
    with pytest.raises(TypeError):
        m[::2]
    with pytest.raises(TypeError):
        m[3]


# --- resampling -------------------------------------------------------------------------------------
@needs_data
def test_resample_up_and_down():
    m = bandai()[:100]
    up = m.resample(60.0)
    assert up.fps == 60.0 and up.n_frames == 2 * m.n_frames - 1
    # even frames are the source frames, odd ones lie between their neighbours
    np.testing.assert_allclose(_mats(up.local_rot[::2]), _mats(m.local_rot), atol=1e-4)
    np.testing.assert_allclose(up.root_pos[::2], m.root_pos, atol=1e-4)
    mid = 0.5 * (m.root_pos[:-1] + m.root_pos[1:])
    np.testing.assert_allclose(up.root_pos[1::2], mid, atol=1e-3)
    down = m.resample(10.0)
    assert down.n_frames == (m.n_frames - 1) // 3 + 1 == 34
    np.testing.assert_allclose(down.global_positions(), m.global_positions()[::3][: down.n_frames], atol=5e-3)
    same = m.resample(m.fps)
    np.testing.assert_array_equal(same.local_rot, m.local_rot)
    with pytest.raises(NinbValueError):
        m.resample(0.0)
    with pytest.raises(NinbValueError):
        m.resample(float("nan"))


def test_resample_slerps_constant_rate():
    sk = tiny_skeleton()
    t = np.arange(11)
    rot = Rotation.from_rotvec(np.outer(0.1 * t, [0.0, 0.0, 1.0])).as_quat()
    q = ident(11, 4)
    q[:, 1] = rot
    m = Motion(sk, q, np.zeros((11, 3)), fps=10.0)
    up = m.resample(40.0)
    assert up.n_frames == 41
    ang = Rotation.from_quat(up.local_rot[:, 1]).as_rotvec()[:, 2]
    np.testing.assert_allclose(ang, 0.025 * np.arange(41), atol=1e-9)


# --- mirroring --------------------------------------------------------------------------------------
MIRROR_FIXTURES = bandai_fixtures()


@needs_data
@pytest.mark.parametrize("path", MIRROR_FIXTURES, ids=[p.name for p in MIRROR_FIXTURES])
def test_mirror_twice_is_identity_and_reflects_positions(path):
    m = load_bvh(path, scale=0.01)
    k = m.mirror_frames()
    assert k.shape == (m.n_joints, 3, 3)
    np.testing.assert_allclose(np.abs(np.linalg.det(k)), 1.0)
    once = m.mirror(k)
    twice = once.mirror(k)
    np.testing.assert_allclose(_mats(twice.local_rot), _mats(m.local_rot), atol=1e-9)
    np.testing.assert_allclose(twice.root_pos, m.root_pos, atol=1e-12)
    np.testing.assert_allclose(twice.global_positions(), m.global_positions(), atol=1e-9)
    # default frames (computed from each motion) also give the identity
    np.testing.assert_allclose(_mats(m.mirror().mirror().local_rot), _mats(m.local_rot), atol=1e-9)
    # positions: x reflected, left and right swapped, up to the skeleton's own asymmetry (< 1 mm)
    swap = m.skeleton.mirror_map()
    ref = m.global_positions()[:, swap] * np.array([-1.0, 1.0, 1.0])
    assert np.abs(once.global_positions() - ref).max() < 1e-3
    assert once.skeleton.same_as(m.skeleton)


@needs_data
def test_mirror_swaps_a_waving_hand():
    m = bandai("dataset-2_wave-left-hand_normal_002.bvh")
    sk = m.skeleton
    hl, hr = sk.index("Hand_L"), sk.index("Hand_R")
    p, q = m.global_positions(), m.mirror().global_positions()
    assert p[:, hl, 1].max() > p[:, hr, 1].max() + 0.2
    assert q[:, hr, 1].max() > q[:, hl, 1].max() + 0.2


def test_mirror_of_a_symmetric_skeleton_is_exact():
    sk = tiny_skeleton()
    rng = np.random.default_rng(3)
    q = Rotation.random(20 * 4, random_state=rng).as_quat().reshape(20, 4, 4)
    m = Motion(sk, q, rng.normal(size=(20, 3)))
    mm = m.mirror()
    ref = m.global_positions()[:, sk.mirror_map()] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mm.global_positions(), ref, atol=1e-9)


# --- facing, transforms, canonicalisation -----------------------------------------------------
@needs_data
@pytest.mark.parametrize("name", ["dataset-2_walk_normal_003.bvh", "dataset-2_walk-turn-left_normal_001.bvh",
                                  "dataset-1_dance-short_normal_001.bvh"])
def test_canonicalize(name):
    m = bandai(name)
    c = m.canonicalize()
    np.testing.assert_allclose(c.root_pos[0, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(c.facing(0), [0.0, 0.0, 1.0], atol=1e-9)
    pos = c.global_positions()
    assert abs(pos[0, :, 1].min()) < 1e-9  # grounded on frame 0
    # a rigid motion of the whole clip: pairwise distances across time are kept
    a, b = m.global_positions(), pos
    pick = np.random.default_rng(0).integers(0, m.n_frames, 40)
    pa, pb = a[pick].reshape(-1, 3), b[pick].reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(pa[:, None] - pa[None], axis=-1),
                               np.linalg.norm(pb[:, None] - pb[None], axis=-1), atol=1e-6)
    # ground=False keeps heights; another frame can be the reference
    c2 = m.canonicalize(ground=False, frame=30)
    np.testing.assert_allclose(c2.root_pos[:, 1], m.root_pos[:, 1], atol=1e-12)
    np.testing.assert_allclose(c2.root_pos[30, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(c2.facing(30), [0.0, 0.0, 1.0], atol=1e-9)


@needs_data
def test_facing_is_forward_for_a_walk():
    m = bandai()
    c = m.canonicalize()
    # the walk moves along its facing direction
    travel = c.root_pos[-1] - c.root_pos[0]
    assert travel[2] > 0.5 * np.linalg.norm(travel)


@needs_data
@SETTINGS
@given(yaw=st.floats(-np.pi, np.pi), shift=st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_transformed_is_a_rigid_yaw_and_shift(yaw, shift):
    m = bandai()[:20]
    out = m.transformed(yaw, np.array(shift))
    ref = m.global_positions() @ _yaw_matrix(yaw).T + np.array(shift)
    np.testing.assert_allclose(out.global_positions(), ref, atol=1e-9)
    f0, f1 = m.facing(5), out.facing(5)
    np.testing.assert_allclose(f1, _yaw_matrix(yaw) @ f0, atol=1e-9)


@needs_data
@SETTINGS
@given(yaw=st.floats(-np.pi, np.pi), shift=st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_canonical_transform_is_invariant_to_placement(yaw, shift):
    m = bandai()[:30]
    moved = m.transformed(yaw, np.array(shift))
    np.testing.assert_allclose(moved.canonicalize().global_positions(), m.canonicalize().global_positions(), atol=1e-7)


@needs_data
def test_with_arrays_and_stack():
    m = bandai()[:16]
    w = m.with_arrays(m.local_rot[:8], m.root_pos[:8], fps=60.0)
    assert w.n_frames == 8 and w.fps == 60.0 and w.skeleton is m.skeleton
    with pytest.raises(ShapeError):
        m.with_arrays(m.local_rot[:8], m.root_pos[:7])
    q, r = stack_motions([m, m])
    assert q.shape == (2, 16, 21, 4) and r.shape == (2, 16, 3)
    with pytest.raises(NinbValueError):
        stack_motions([m, m[:8]])
    with pytest.raises(NinbValueError):
        stack_motions([])
