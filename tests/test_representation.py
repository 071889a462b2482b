"""The NeMF-style representation (ninb.data.representation) and its exact inverse."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from data_paths import fixture, needs_data
from ninb.data.representation import (
    CONTACT_HEIGHT,
    GLOBAL_CHANNELS,
    LOCAL_CHANNELS_PER_JOINT,
    angular_velocity,
    compute_features,
    finite_velocity,
    global_features,
    local_features,
    to_motion_arrays,
)
from ninb.io.bvh import load_bvh
from ninb.ops.geometry import matrix_to_quat, quat_to_matrix

pytestmark = needs_data
SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


WINDOWS = [
    ("dataset-2_walk_normal_003.bvh", 40),
    ("dataset-2_walk-turn-right_normal_001.bvh", 0),  # < 128 frames: the whole clip
    ("dataset-1_dance-short_normal_001.bvh", 900),
    ("dataset-2_wave-both-hands_normal_001.bvh", 50),
]


def window(name: str, start: int, canonical: bool = True):
    m = load_bvh(fixture(name), scale=0.01)
    w = m.slice(start, min(m.n_frames, start + 128))
    return w.canonicalize(ground=False) if canonical else w


def features_of(m):
    q = torch.tensor(m.local_rot[None])
    r = torch.tensor(m.root_pos[None])
    off = torch.tensor(m.skeleton.offsets)
    return compute_features(quat_to_matrix(q), r, off, m.skeleton.parents, m.skeleton.foot_joints(), m.fps)


@pytest.mark.parametrize("name,start", WINDOWS)
@pytest.mark.parametrize("canonical", [True, False])
def test_round_trip_to_the_same_global_positions(name, start, canonical):
    m = window(name, start, canonical)
    f = features_of(m)
    local, root_pos = to_motion_arrays(f["rot6"], f["root_orient"], f["root_pos"], m.skeleton.parents)
    assert local.shape == (1, m.n_frames, m.n_joints, 3, 3)
    back = m.with_arrays(matrix_to_quat(local)[0].numpy(), root_pos[0].numpy())
    ref = m.global_positions()
    err = np.linalg.norm(back.global_positions() - ref, axis=-1).max()
    assert err < 1e-3  # within 1 mm (float64: far below)
    assert err < 1e-8
    # the parent-relative rotations themselves come back
    np.testing.assert_allclose(local[0].numpy(), quat_to_matrix(torch.tensor(m.local_rot)).numpy(), atol=1e-9)
    # world_pos is the native FK's answer
    np.testing.assert_allclose(f["world_pos"][0].numpy(), ref, atol=1e-9)


def test_round_trip_in_float32_within_a_millimetre():
    m = window("dataset-2_walk_normal_003.bvh", 100)
    q = torch.tensor(m.local_rot[None], dtype=torch.float32)
    r = torch.tensor(m.root_pos[None], dtype=torch.float32)
    off = torch.tensor(m.skeleton.offsets, dtype=torch.float32)
    f = compute_features(quat_to_matrix(q), r, off, m.skeleton.parents, m.skeleton.foot_joints(), 30.0)
    local, root_pos = to_motion_arrays(f["rot6"], f["root_orient"], f["root_pos"], m.skeleton.parents)
    back = m.with_arrays(matrix_to_quat(local.double())[0].numpy(), root_pos[0].double().numpy())
    assert np.linalg.norm(back.global_positions() - m.global_positions(), axis=-1).max() < 1e-3


def test_feature_meanings_and_shapes():
    m = window("dataset-2_walk_normal_003.bvh", 0)
    t, j = m.n_frames, m.n_joints
    f = features_of(m)
    assert f["pos"].shape == (1, t, j, 3) and f["rot6"].shape == (1, t, j, 6) and f["ang"].shape == (1, t, j, 3)
    assert f["root_orient"].shape == (1, t, 6) and f["root_vel"].shape == (1, t, 3)
    assert f["contacts"].shape == (1, t, 4)
    assert local_features(f).shape == (1, t, j * LOCAL_CHANNELS_PER_JOINT)
    assert global_features(f).shape == (1, t, GLOBAL_CHANNELS)
    world = m.global_positions()
    groot = Rotation.from_quat(m.local_rot[:, 0]).as_matrix()
    # pos: positions in the root's frame (root rotation removed, no translation)
    rel = np.einsum("tji,tkj->tki", groot, world - m.root_pos[:, None])
    np.testing.assert_allclose(f["pos"][0].numpy(), rel, atol=1e-9)
    np.testing.assert_allclose(f["pos"][0, :, 0].numpy(), 0.0, atol=1e-12)
    # rot6: first two rows of root-relative global rotations; root's is the identity
    np.testing.assert_allclose(f["rot6"][0, :, 0].numpy(), np.tile([1, 0, 0, 0, 1, 0], (t, 1)), atol=1e-12)
    g = Rotation.from_quat(m.global_rotations().reshape(-1, 4)).as_matrix().reshape(t, j, 3, 3)
    rel_rot = np.einsum("tba,tjbc->tjac", groot, g)
    np.testing.assert_allclose(f["rot6"][0].numpy(), rel_rot[..., :2, :].reshape(t, j, 6), atol=1e-9)
    np.testing.assert_allclose(f["root_orient"][0].numpy(), groot[:, :2, :].reshape(t, 6), atol=1e-9)
    np.testing.assert_allclose(f["vel"][0].numpy(), np.gradient(rel, axis=0) * m.fps, atol=1e-9)
    np.testing.assert_allclose(f["root_vel"][0].numpy(), np.gradient(m.root_pos, axis=0) * m.fps, atol=1e-9)


def test_contacts_follow_the_feet():
    m = window("dataset-2_walk_normal_003.bvh", 0)
    f = features_of(m)
    c = f["contacts"][0].numpy()
    feet = f["world_pos"][0, :, m.skeleton.foot_joints()].numpy()
    assert set(np.unique(c)) == {0.0, 1.0}
    assert (c[feet[..., 1] >= CONTACT_HEIGHT] == 0).all()
    # walking: each foot is planted for a good part of the window, and not always
    left = c[:, :2].max(1)
    right = c[:, 2:].max(1)
    assert 0.2 < left.mean() < 0.9 and 0.2 < right.mean() < 0.9


# --- the velocity estimator --------------------------------------------------------------------
@SETTINGS
@given(t=st.integers(2, 40), fps=st.sampled_from([24.0, 30.0, 120.0]), seed=st.integers(0, 2**16))
def test_finite_velocity_matches_numpy(t, fps, seed):
    x = np.random.default_rng(seed).normal(size=(3, t, 5, 3))
    v = finite_velocity(torch.tensor(x), fps, dim=1).numpy()
    np.testing.assert_allclose(v, np.gradient(x, axis=1, edge_order=1) * fps, atol=1e-10)
    v0 = finite_velocity(torch.tensor(x[0]), fps, dim=0).numpy()
    np.testing.assert_allclose(v0, np.gradient(x[0], axis=0) * fps, atol=1e-10)


def test_finite_velocity_edge_cases():
    x = torch.randn(2, 1, 3, dtype=torch.float64)
    assert torch.equal(finite_velocity(x, 30.0), torch.zeros_like(x))
    x = torch.tensor([[[0.0], [1.0]]], dtype=torch.float64)
    np.testing.assert_allclose(finite_velocity(x, 30.0).numpy().ravel(), [30.0, 30.0])
    lin = torch.arange(10, dtype=torch.float64).reshape(1, 10, 1) * 0.5
    np.testing.assert_allclose(finite_velocity(lin, 30.0).numpy(), 15.0)


@SETTINGS
@given(
    axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.2),
    rate=st.floats(-4.0, 4.0),
    fps=st.sampled_from([30.0, 60.0, 120.0]),
    seed=st.integers(0, 1000),
)
def test_angular_velocity_of_a_constant_rate_rotation(axis, rate, fps, seed):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    t = np.arange(24) / fps
    start = Rotation.random(random_state=seed)
    rots = Rotation.from_rotvec(np.outer(rate * t, axis)) * start  # spin about a world axis
    mats = torch.tensor(rots.as_matrix()[None])
    w = angular_velocity(mats, fps, dim=1)[0].numpy()
    # equals the rate about the axis, within 1 % at these rates ...
    np.testing.assert_allclose(w, np.tile(rate * axis, (24, 1)), atol=1e-9 + 0.01 * abs(rate))
    # ... and exactly what finite differences of a rotation give: sin(rate / fps) * fps
    np.testing.assert_allclose(w, np.tile(np.sin(rate / fps) * fps * axis, (24, 1)), atol=1e-9)


def test_angular_velocity_per_joint_layout():
    fps = 30.0
    t = np.arange(10) / fps
    a = Rotation.from_rotvec(np.outer(1.5 * t, [0, 1, 0])).as_matrix()
    b = Rotation.from_rotvec(np.outer(-0.5 * t, [1, 0, 0])).as_matrix()
    mats = torch.tensor(np.stack([a, b], axis=1)[None])  # (1, T, 2, 3, 3)
    w = angular_velocity(mats, fps, dim=1)[0].numpy()
    np.testing.assert_allclose(w[:, 0], np.tile([0, 1.5, 0], (10, 1)), atol=1e-3)
    np.testing.assert_allclose(w[:, 1], np.tile([-0.5, 0, 0], (10, 1)), atol=1e-3)
