"""One placement convention: training, ``inbetween`` and a protocol-style condition place a
window the same way (its first keyframe's root at the origin facing +Z), for any first frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from data_paths import needs_data
from model_fixtures import walk_motion

from ninb.data.placing import draw_key_masks, first_key_frames, place_globals, placed_global_features
from ninb.errors import NinbValueError
from ninb.keyframes import Keyframes
from ninb.motion import Motion, place_windows, placement_transform
from ninb.ops.geometry import quat_to_matrix
from ninb.rotations import quat_to_matrix as np_quat_to_matrix



def _world_window(start: int, yaw: float, shift) -> Motion:
    """A 128-frame walk window, moved anywhere in the world (far from the origin, any facing)."""
    return walk_motion().slice(start, start + 128).transformed(yaw, np.asarray(shift, dtype=np.float64))


def _training_placement(w: Motion, frames: torch.Tensor):
    """What the trainers do: root-relative features once, then the root channels re-placed."""
    sk = w.skeleton
    c = w.canonicalize(ground=False)  # the cache stores frame-0 placement
    q = torch.tensor(c.local_rot[None])
    r = torch.tensor(c.root_pos[None])
    from ninb.data.representation import compute_features

    f = compute_features(quat_to_matrix(q), r, torch.tensor(sk.offsets), sk.parents, sk.foot_joints())
    hips = f["pos"][:, :, list(sk.hip_pair())]
    mats, pos = place_globals(quat_to_matrix(q[:, :, 0]), r, hips, frames)
    return mats[0], pos[0], f


@needs_data
@pytest.mark.parametrize("keys", [[0, 40, 127], [1, 64], [37, 90, 127], [69, 116], [100]])
@pytest.mark.parametrize("yaw,shift", [(0.0, (0.0, 0.0, 0.0)), (2.5, (12.0, 0.0, -7.5)), (-1.9, (-40.0, 0.3, 3.0))])
def test_training_inbetween_and_protocol_place_a_window_the_same_way(tiny_pipe, keys, yaw, shift):
    w = _world_window(60, yaw, shift)
    frames = np.asarray(keys)
    # inbetween: keys taken from the world-space window (a protocol condition is built the same way)
    rot, root, mask, _ = tiny_pipe._canonical_batch([Keyframes.from_motion(w, frames)], [frames])
    # the evaluation protocol's condition (ninb.eval.protocol.build_conditions) of the same clip,
    # at another placement in the world
    from ninb.eval.protocol import build_conditions

    w2 = _world_window(60, yaw + 0.7, np.asarray(shift) + np.array([3.0, 0.0, 5.0]))
    key_mask = np.zeros((1, 128), dtype=bool)
    key_mask[0, frames] = True
    cond = build_conditions(w2.local_rot[None], w2.root_pos[None], key_mask, w2.skeleton)
    rot2, root2, _, _ = tiny_pipe._canonical_batch(cond, [frames])
    # training: frame-0 cache window re-placed at the first keyframe drawn from the mask
    first = first_key_frames(mask)
    assert int(first[0]) == keys[0]
    mats, pos, _ = _training_placement(w, first)
    np.testing.assert_allclose(pos[frames].numpy(), root[0, frames].numpy(), atol=2e-5)
    np.testing.assert_allclose(root2[0, frames].numpy(), root[0, frames].numpy(), atol=2e-5)
    got = quat_to_matrix(rot[0, frames, 0].double())
    np.testing.assert_allclose(mats[frames].numpy(), got.numpy(), atol=2e-5)
    np.testing.assert_allclose(quat_to_matrix(rot2[0, frames, 0].double()).numpy(), got.numpy(), atol=2e-5)
    # the convention itself: first key's root at the origin (x, z), facing +Z, heights kept
    assert np.abs(pos[keys[0], [0, 2]].numpy()).max() < 1e-9
    placed = w.with_arrays(w.local_rot, w.root_pos).canonicalize(ground=False, frame=keys[0])
    np.testing.assert_allclose(placed.facing(keys[0]), [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(pos.numpy(), placed.root_pos, atol=1e-9)
    # the lead-in before the first key lies in the same frame, and far from the origin for a late key
    if keys[0] >= 60:
        assert np.linalg.norm(pos[0, [0, 2]].numpy()) > 0.5


@needs_data
def test_place_windows_equals_motion_canonical_transform_per_window():
    m = walk_motion()
    wins = [m.slice(s, s + 128).transformed(0.3 * s, np.array([s * 0.1, 0.0, -s * 0.05])) for s in (0, 40, 80)]
    frames = np.array([0, 33, 127])
    rot, root, yaw, shift = place_windows(np.stack([w.local_rot for w in wins]), np.stack([w.root_pos for w in wins]),
                                          frames, m.skeleton)
    for i, (w, f) in enumerate(zip(wins, frames)):
        y, s = w.canonical_transform(int(f))
        assert abs(y - yaw[i]) < 1e-12
        np.testing.assert_allclose(s, shift[i], atol=1e-12)
        c = w.transformed(y, s)
        np.testing.assert_allclose(root[i], c.root_pos, atol=1e-12)
        np.testing.assert_allclose(np_quat_to_matrix(np.ascontiguousarray(rot[i])),
                                   np_quat_to_matrix(np.ascontiguousarray(c.local_rot)), atol=1e-12)
    with pytest.raises(NinbValueError, match="frames"):
        place_windows(rot, root, np.array([0, 1, 128]), m.skeleton)


def test_placement_transform_faces_plus_z_and_rejects_vertical_hips():
    rng = np.random.default_rng(0)
    left, right = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    root = rng.normal(size=(50, 3)) * 10
    yaw, shift = placement_transform(left, right, root)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = lambda v: np.stack([c * v[:, 0] + s * v[:, 2], v[:, 1], -s * v[:, 0] + c * v[:, 2]], -1)  # noqa: E731
    placed = rot(root) + shift
    np.testing.assert_allclose(placed[:, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(placed[:, 1], root[:, 1])
    fwd = np.cross(rot(left) - rot(right), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(fwd[:, 0], 0.0, atol=1e-9)
    assert (fwd[:, 2] > 0).all()
    with pytest.raises(NinbValueError, match="vertical"):
        placement_transform(np.array([0.0, 1.0, 0.0]), np.zeros(3), np.zeros(3))


def test_key_masks_leave_late_starts_and_respect_padded_tails():
    g = torch.Generator().manual_seed(0)
    valid = torch.randint(64, 129, (4000,), generator=g)
    m = draw_key_masks(4000, 128, g, valid=valid)
    assert m.any(1).all()
    ar = torch.arange(128)[None]
    assert not (m & (ar >= valid[:, None])).any(), "a key in a padded tail"
    first = first_key_frames(m)
    assert (first == 0).float().mean() > 0.2  # frame 0 often
    assert (first >= 32).float().mean() > 0.15  # and late starts, as users leave them
    assert (first >= 64).any()
    m0 = draw_key_masks(2000, 128, torch.Generator().manual_seed(1), p_late=0.0)
    assert (first_key_frames(m0) == 0).float().mean() > 0.35


def test_max_startend_keys_bounds_the_start_end_rows_and_keeps_the_default_draws():
    g = lambda: torch.Generator().manual_seed(3)
    # with no Bernoulli rows and no late starts every row is a start/end block of 1..max keys
    m = draw_key_masks(3000, 128, g(), p_bernoulli=0.0, p_late=0.0, max_startend_keys=2)
    k = m.sum(1)
    assert set(k.tolist()) == {1, 2}
    assert m[:, 0].all() and (m[k == 2, 127]).all()
    # the default is 10: the same generator gives the same masks as before the option existed
    assert torch.equal(draw_key_masks(500, 128, g()), draw_key_masks(500, 128, g(), max_startend_keys=10))
    assert set(draw_key_masks(3000, 128, g(), p_bernoulli=0.0, p_late=0.0).sum(1).tolist()) == set(range(1, 11))
    from ninb.errors import NinbValueError

    with pytest.raises(NinbValueError, match="max_startend_keys"):
        draw_key_masks(4, 128, g(), max_startend_keys=0)


def test_placed_global_features_match_the_representation():
    from ninb.data.representation import compute_features, global_features

    rng = np.random.default_rng(1)
    q = rng.normal(size=(2, 16, 3, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    r = rng.normal(size=(2, 16, 3))
    mats = quat_to_matrix(torch.tensor(q))
    f = compute_features(mats, torch.tensor(r), torch.tensor(rng.normal(size=(3, 3))), [-1, 0, 0], [1, 2])
    np.testing.assert_allclose(placed_global_features(mats[:, :, 0], torch.tensor(r), 30.0).numpy(),
                               global_features(f).numpy(), atol=1e-12)
