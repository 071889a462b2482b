"""Partial keyframes: some joints' global positions, the root position, the
facing. Semantics against independent references (the native FK, ``Motion.facing``,
``Motion.canonical_transform``), the masked loss and IMG's reference, every method on the tiny
model, ``exact=True``, the masked keyframe-error metric (against a float64 loop), JSON v2."""

from __future__ import annotations

import copy
import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch

from model_fixtures import FAST, smooth_miss, walk_motion

import ninb
from ninb.errors import KeyframeError, NinbValueError, ShapeError
from ninb.guidance.conditioning import KeyframeBatch, keyframe_loss
from ninb.guidance.keys import pack_partial, partial_channels
from ninb.guidance.postprocess import exact_hits
from ninb.keyframes import heading_rotation
from ninb.metrics import keyframe_error

FEET = ["Hips", "Foot_L", "Foot_R"]
FRAMES = [3, 30, 64, 90, 120]


@pytest.fixture(scope="module")
def walk():
    return walk_motion().slice(0, 128)


def _heading(m: ninb.Motion, f: int) -> float:
    fwd = m.facing(f)
    return float(np.arctan2(fwd[0], fwd[2]))


# --- what the keys constrain ---------------------------------------------------------------------
def test_from_motion_with_joints_keys_positions_root_and_facing(walk):
    k = ninb.Keyframes.from_motion(walk, FRAMES, joints=FEET)
    sk = walk.skeleton
    assert k.is_partial and not k.full_keys.any()
    on = [sk.index(n) for n in FEET]
    assert k.joint_mask.sum(1).tolist() == [3] * 5 and k.joint_mask[:, on].all()
    assert k.root_mask.all() and not k.ground_only.any() and k.root_axes().all()
    gp = walk.global_positions()  # the native FK of the poses, an independent path
    np.testing.assert_allclose(k.positions[:, on], gp[FRAMES][:, on], atol=1e-12)
    np.testing.assert_allclose(k.facing, [_heading(walk, f) for f in FRAMES], atol=1e-12)
    hand = k.constrain(["Hand_L"])
    assert not hand.root_mask.any() and not hand.joint_mask[:, 0].any() and hand.joint_mask.sum() == 5
    ground = k.constrain(["Foot_L"], root="ground", facing=True)
    assert ground.root_axes()[0].tolist() == [True, False, True] and ground.joint_mask[:, 0].all()
    assert not k.constrain().is_partial  # every joint and the root: full-body keys again


@pytest.mark.parametrize("kwargs, words", [
    (dict(joints=["Hips", "Nope"]), ["joints", "'Nope'", "not a joint"]),
    (dict(joints=[]), ["joints", "at least one"]),
    (dict(joints="Hips"), ["joints", "list"]),
    (dict(joints=["Hand_L"], root="up"), ["root", "'up'"]),
    (dict(joints=["Hand_L"], facing="yes"), ["facing"]),
    (dict(joints=np.zeros((5, 21), bool), root=False), ["constrain nothing"]),
])
def test_masks_that_constrain_nothing_or_name_no_joint_raise(walk, kwargs, words):
    with pytest.raises(KeyframeError) as e:
        ninb.Keyframes.from_motion(walk, FRAMES, **kwargs)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_constructor_checks_partial_fields(walk):
    k, j = len(FRAMES), walk.n_joints
    base = dict(skeleton=walk.skeleton, frames=FRAMES, local_rot=walk.local_rot[FRAMES], root_pos=walk.root_pos[FRAMES])
    jm = np.zeros((k, j), bool)
    jm[:, 15] = True
    cases = [
        (dict(joint_mask=jm, root_mask=np.zeros(k, bool), ground_only=np.ones(k, bool)), "ground_only"),
        (dict(joint_mask=jm, root_mask=np.zeros(k, bool), positions=np.zeros((k, j))), "positions"),
        (dict(joint_mask=jm, root_mask=np.zeros(k, bool), positions=np.full((k, j, 3), np.nan)), "positions"),
        (dict(joint_mask=jm | (np.arange(j) == 0), root_mask=np.zeros(k, bool), facing=np.full(k, np.nan)), "facing"),
        (dict(joint_mask=jm.astype(int), root_mask=np.zeros(k, bool)), "joint_mask"),
        (dict(positions=np.zeros((k, j, 3))), "positions"),
    ]
    for extra, word in cases:
        with pytest.raises(KeyframeError, match=word):
            ninb.Keyframes(**base, **extra)


def test_heading_rotation_faces_where_it_says(walk):
    h = np.array([0.0, 0.5, -2.0, 3.0])
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (4, walk.n_joints, 1))
    rot[:, 0] = heading_rotation(walk.skeleton, h)
    m = ninb.Motion(walk.skeleton, rot, np.zeros((4, 3)))
    got = [_heading(m, i) for i in range(4)]
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.array(got) - h))), 0.0, atol=1e-12)


def test_placement_of_partial_keys_matches_the_full_pose_when_they_key_the_hips(walk):
    full = ninb.Keyframes.from_motion(walk, FRAMES)
    part = full.constrain(FEET)
    want = walk.slice(FRAMES[0], FRAMES[0] + 1).canonical_transform(0)
    for keys in (full, part):
        yaw, shift = keys.canonical_transform()
        assert yaw == pytest.approx(want[0], abs=1e-12)
        np.testing.assert_allclose(shift, want[1], atol=1e-12)
    # transformed targets are the FK / heading of the transformed poses
    c = part.transformed(*part.canonical_transform())
    gp = ninb.Motion(walk.skeleton, c.local_rot, c.root_pos).global_positions()
    np.testing.assert_allclose(c.positions, gp, atol=1e-12)
    np.testing.assert_allclose(c.facing[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(c.root_pos[0, [0, 2]], 0.0, atol=1e-12)
    feet_only = full.constrain(["Foot_L", "Foot_R"])  # no root, no facing: placed by the feet and travel
    yaw, shift = feet_only.canonical_transform()
    c = feet_only.transformed(yaw, shift)
    np.testing.assert_allclose(c.positions[0, [15, 19]][:, [0, 2]].mean(0), 0.0, atol=1e-12)
    back = c.transformed(*ninb.motion.inverse_transform(yaw, shift))
    np.testing.assert_allclose(back.positions, feet_only.positions, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back.facing - feet_only.facing))), 0.0, atol=1e-12)


# --- the loss and IMG's reference on canonical windows ---------------------------------------------
def _decoded_targets(pipe, z, frames):
    """Targets that a latent meets exactly: its own decoded world positions, root and heading."""
    vae = pipe.vae
    with torch.no_grad():
        out = vae.decode(vae.denormalize_latent(z), torch.arange(128, dtype=torch.float32))
    world, root = out["world_pos"][0].double().numpy(), out["root_pos"][0].double().numpy()
    left, right = vae.skeleton.hip_pair()
    across = world[:, left] - world[:, right]
    heading = np.arctan2(-across[:, 2], across[:, 0])
    return world, root, heading


def _cons(j, t, frames, joints, root_axes, world, root, heading, facing=True):
    jm = np.zeros((1, t, j), bool)
    ax = np.zeros((1, t, 3), bool)
    pos = np.zeros((1, t, j, 3), np.float32)
    fac = np.zeros((1, t), np.float32)
    for f in frames:
        jm[0, f, joints] = True
        jm[0, f, 0] = facing
        ax[0, f] = root_axes
        pos[0, f] = world[f]
        fac[0, f] = heading[f]
    return pack_partial(torch.from_numpy(jm), torch.from_numpy(ax), torch.from_numpy(pos), torch.from_numpy(fac))


def test_partial_loss_is_zero_on_its_targets_and_weighs_one_error_as_documented(tiny_pipe):
    pipe, sk = tiny_pipe, tiny_pipe.skeleton
    j = sk.n_joints
    z = torch.randn(1, pipe.vae.latent_dim, generator=torch.Generator().manual_seed(3))
    world, root, heading = _decoded_targets(pipe, z, FRAMES)
    feet = [sk.index("Foot_L"), sk.index("Foot_R")]
    rot = torch.zeros(1, 128, j, 4)
    rot[..., 3] = 1
    key_root = torch.from_numpy(root[None]).float()
    cons = _cons(j, 128, FRAMES, feet, [True, True, True], world, root, heading)
    kb = KeyframeBatch.build(pipe.vae, rot, key_root, cons)
    w = {"pos": 10.0, "trans": 1.0, "rot": 1.0, "ori": 1.0, "world": 30.0}
    zd = pipe.vae.denormalize_latent(z)
    base = float(keyframe_loss(pipe.vae, zd, kb, w))
    assert base < 1e-3  # float32 decode round-off and the sqrt's eps only
    moved = world.copy()
    moved[FRAMES[2], feet[0], 1] += 0.01  # 1 cm on one foot at one key
    kb2 = KeyframeBatch.build(pipe.vae, rot, key_root, _cons(j, 128, FRAMES, feet, [True] * 3, moved, root, heading))
    got = float(keyframe_loss(pipe.vae, zd, kb2, w)) - base
    # per key: (w_pos + w_world) x mean L2 over its 3 points (2 feet + the root); then the mean over 5 keys
    assert got == pytest.approx((10 + 30) * 0.01 / 3 / 5, rel=2e-3)
    turned = heading.copy()
    turned[FRAMES[0]] += 0.02
    kb3 = KeyframeBatch.build(pipe.vae, rot, key_root, _cons(j, 128, FRAMES, feet, [True] * 3, world, root, turned))
    got = float(keyframe_loss(pipe.vae, zd, kb3, w)) - base
    assert got == pytest.approx(1.0 * 2 * np.sin(0.01) / 5, rel=2e-3)  # w_ori x chord of the turn, over 5 keys


def test_full_body_keys_in_a_constraint_tensor_give_the_full_body_loss(tiny_pipe, walk):
    pipe = tiny_pipe
    keys = ninb.Keyframes.from_motion(walk, FRAMES)
    rot, root, mask, _ = pipe._canonical_batch([keys], [np.array(FRAMES)])
    part = keys.constrain(["Hand_L"])  # a second, partial set forces the constraint tensor
    rot2, root2, cons, _ = pipe._canonical_batch([keys, part], [np.array(FRAMES)] * 2)
    assert cons.shape == (2, 128, partial_channels(walk.n_joints))
    kb_full = KeyframeBatch.build(pipe.vae, rot, root, mask)
    kb_cons = KeyframeBatch.build(pipe.vae, rot2[:1], root2[:1], cons[:1])
    z = torch.randn(2, pipe.vae.latent_dim, generator=torch.Generator().manual_seed(1))[:1]
    w = pipe.guidance.loss_weights
    a = keyframe_loss(pipe.vae, pipe.vae.denormalize_latent(z), kb_full, w)
    b = keyframe_loss(pipe.vae, pipe.vae.denormalize_latent(z), kb_cons, w)
    torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    assert torch.equal(kb_cons.mask, kb_full.mask)  # the DiT sees the same full-body tokens


def test_dit_tokens_and_imgs_reference_for_partial_keys(tiny_pipe, walk):
    pipe = tiny_pipe
    keys = ninb.Keyframes.from_motion(walk, FRAMES, joints=["Foot_L"], root="ground")
    rot, root, cons, _ = pipe._canonical_batch([keys], [np.array(FRAMES)])
    drop = KeyframeBatch.build(pipe.vae, rot, root, cons, partial_tokens="drop")
    zero = KeyframeBatch.build(pipe.vae, rot, root, cons, partial_tokens="zero")
    assert not drop.mask.any() and not drop.feats.any()  # no full-body key: no DiT token
    assert zero.mask[0, FRAMES].all() and zero.mask.sum() == len(FRAMES)
    # "zero": only the constrained root axes (x, z) of the root-position channels survive
    j = walk.n_joints
    nz = torch.nonzero(zero.feats[0, FRAMES[1]]).flatten().tolist()
    assert set(nz) <= {9 * j + 6, 9 * j + 8}
    with pytest.raises(KeyframeError, match="partial_tokens"):
        KeyframeBatch.build(pipe.vae, rot, root, cons, partial_tokens="all")
    # IMG's reference moves the decoded root onto the constrained axes at the keys, nothing else
    q = torch.nn.functional.normalize(torch.randn(1, 128, j, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    r = torch.randn(1, 128, 3, generator=torch.Generator().manual_seed(1))
    q2, r2 = drop.blend(q, r, 9)
    torch.testing.assert_close(q2, q)
    torch.testing.assert_close(r2[0, FRAMES][:, [0, 2]], root[0, FRAMES][:, [0, 2]])
    torch.testing.assert_close(r2[..., 1], r[..., 1])
    far = [t for t in range(128) if min(abs(t - f) for f in FRAMES) > 9]
    torch.testing.assert_close(r2[0, far], r[0, far])


# --- the pipeline ----------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["img", "img-geo", "img-slerp", "dps", "dno", "latent-opt", "none"])
def test_every_method_samples_partial_keys_and_ignores_what_they_leave_free(tiny_pipe, walk, method):
    keys = ninb.Keyframes.from_motion(walk, FRAMES, joints=["Foot_L", "Hand_R"], root="ground")
    other = walk.copy()
    for n in ("Head", "Hand_L", "LowerArm_L"):  # joints the keys leave free (not on a keyed chain)
        other.local_rot[:, walk.skeleton.index(n)] = [0.0, 0.0, 0.0, 1.0]
    keys2 = ninb.Keyframes.from_motion(other, FRAMES, joints=["Foot_L", "Hand_R"], root="ground")
    np.testing.assert_array_equal(keys.positions[:, [15, 12]], keys2.positions[:, [15, 12]])
    kw = dict(length=124, steps=3, seed=4, method=method, guidance=dict(FAST, refine_steps=2))
    a = tiny_pipe.inbetween(keys, **kw)[0]
    b = tiny_pipe.inbetween(keys2, **kw)[0]
    assert a.n_frames == 124 and np.isfinite(a.local_rot).all()
    np.testing.assert_array_equal(a.local_rot, b.local_rot)
    np.testing.assert_array_equal(a.root_pos, b.root_pos)


def test_sample_windows_takes_a_constraint_tensor(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, FRAMES, joints=FEET)
    rot, root, cons, _ = tiny_pipe._canonical_batch([keys], [np.array(FRAMES)])
    q, r = tiny_pipe.sample_windows(rot, root, cons, steps=2, seed=0, guidance=dict(refine_steps=1))
    assert q.shape == (1, 128, walk.n_joints, 4) and r.shape == (1, 128, 3)
    with pytest.raises(KeyframeError, match="channels"):
        tiny_pipe.sample_windows(rot, root, cons[..., :-1], steps=2, seed=0)


def test_slerp_refuses_partial_keys(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, FRAMES, joints=FEET)
    with pytest.raises(KeyframeError, match="slerp"):
        tiny_pipe.inbetween(keys, length=128, method="slerp")


def test_the_masked_loss_fits_what_a_latent_can_reach(tiny_pipe):
    """Refinement steps on the masked loss bring a latent's feet and root onto targets that
    another latent decodes to (reachable by construction) from a nearby start."""
    from ninb.guidance.refine import refine_latent

    pipe, sk = tiny_pipe, tiny_pipe.skeleton
    j = sk.n_joints
    gen = torch.Generator().manual_seed(3)
    zt = torch.randn(1, pipe.vae.latent_dim, generator=gen)
    world, root, heading = _decoded_targets(pipe, zt, FRAMES)
    feet = [sk.index("Foot_L"), sk.index("Foot_R")]
    rot = torch.zeros(1, 128, j, 4)
    rot[..., 3] = 1
    kb = KeyframeBatch.build(pipe.vae, rot, torch.from_numpy(root[None]).float(),
                             _cons(j, 128, FRAMES, feet, [True] * 3, world, root, heading))
    start = torch.zeros(1, pipe.vae.latent_dim)

    def feet_error(z):
        with torch.no_grad():
            out = pipe.vae.decode(pipe.vae.denormalize_latent(z), torch.tensor(FRAMES, dtype=torch.float32))
        return float(np.linalg.norm(out["world_pos"][0][:, feet].numpy() - world[FRAMES][:, feet], axis=-1).mean())

    gcfg = dataclasses.replace(pipe.guidance, refine_steps=50)  # explicit: exactly these steps
    before, after = feet_error(start), feet_error(refine_latent(pipe.vae, start, kb, gcfg, 50))
    assert after < 0.1 * before and after < 0.01, (before, after)


def _missed(m: ninb.Motion, deg: float = 6.0, root: float = 0.05, seed: int = 0) -> ninb.Motion:
    return smooth_miss(m, deg, root, seed)


def test_exact_makes_only_the_constrained_joints_match(walk):
    frames = [3, 20, 30]
    raw = _missed(walk)
    for joints, root in ((FEET, None), (["Hand_L", "Head"], False), (["Foot_R"], "ground"), (["Toes_L", "Hand_R"], True)):
        keys = ninb.Keyframes.from_motion(walk, frames, joints=joints, root=root)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # every target is reachable: no warning
            ex = exact_hits(raw, keys)
        gp = ex.global_positions()
        pos_on = keys.joint_mask.copy()
        pos_on[:, 0] = False
        for i, f in enumerate(frames):
            assert np.linalg.norm(gp[f][pos_on[i]] - keys.positions[i][pos_on[i]], axis=-1).max() < 1e-3
            ax = keys.root_axes()[i]
            np.testing.assert_allclose(ex.root_pos[f, ax], keys.root_pos[i, ax], atol=1e-9)
            if keys.joint_mask[i, 0]:
                assert abs(np.angle(np.exp(1j * (_heading(ex, f) - keys.facing[i])))) < 1e-6
        far = np.arange(76, 128)  # beyond the blend (45 frames) of every key: bit-identical
        np.testing.assert_array_equal(ex.local_rot[far], raw.local_rot[far])
        np.testing.assert_array_equal(ex.root_pos[far], raw.root_pos[far])
        # only the chains above the constrained joints (and the root) move
        moved = np.flatnonzero(np.any(ex.local_rot[frames] != raw.local_rot[frames], axis=(0, 2)))
        chains = {0}
        for n in joints:
            a = int(walk.skeleton.parents[walk.skeleton.index(n)])
            while a > 0:
                chains.add(a)
                a = int(walk.skeleton.parents[a])
        assert set(moved.tolist()) <= chains and len(moved), (joints, moved)


def test_exact_through_the_pipeline(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [3, 30], joints=["Hand_R"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tiny model's poses may leave a hand out of reach: warned, not tested
        raw, ex = (tiny_pipe.inbetween(keys, length=128, steps=2, seed=2, exact=e, guidance=dict(refine_steps=1))[0] for e in (False, True))
    assert not np.array_equal(raw.local_rot, ex.local_rot)
    np.testing.assert_array_equal(ex.local_rot[90:], raw.local_rot[90:])


def test_exact_warns_when_a_target_is_out_of_reach(walk):
    keys = ninb.Keyframes.from_motion(walk, [10], joints=["Hand_L"], root=False)
    keys.positions[0, walk.skeleton.index("Hand_L")] += [0.0, 5.0, 0.0]  # 5 m above: no arm reaches
    keys.root_mask[0] = True  # and the body may not move up to it
    keys.ground_only[0] = False
    with pytest.warns(UserWarning, match="Hand_L"):
        exact_hits(walk, keys)


# --- the masked keyframe-error metric --------------------------------------------------------------
def _masked_reference(pos, gt, frames_mask, jm):
    out = []
    for b in range(pos.shape[0]):
        vals = []
        for t in range(pos.shape[1]):
            if frames_mask[b, t] and jm[b, t].any():
                d = [np.sqrt(sum((float(pos[b, t, j, c]) - float(gt[b, t, j, c])) ** 2 for c in range(3)))
                     for j in range(pos.shape[2]) if jm[b, t, j]]
                vals.append(sum(d) / len(d))
        out.append(sum(vals) / len(vals))
    return np.array(out)


def test_masked_keyframe_error_against_a_float64_loop():
    rng = np.random.default_rng(0)
    pos, gt = rng.normal(size=(3, 12, 5, 3)).astype(np.float32), rng.normal(size=(3, 12, 5, 3)).astype(np.float32)
    fm = rng.random((3, 12)) < 0.4
    fm[:, 0] = True
    jm = rng.random((3, 12, 5)) < 0.5
    jm[:, 0, 1] = True
    got = keyframe_error(pos, gt, fm, joint_mask=jm)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, _masked_reference(pos, gt, fm, jm), rtol=1e-6)
    full = np.ones_like(jm)
    np.testing.assert_allclose(keyframe_error(pos.astype(np.float64), gt.astype(np.float64), fm, joint_mask=full),
                               keyframe_error(pos.astype(np.float64), gt.astype(np.float64), fm), rtol=1e-12)
    idx = np.array([0, 4, 4, 9])  # a duplicated index takes the union of its rows
    kj = rng.random((4, 5)) < 0.5
    kj[0, 0] = True
    want_f = np.zeros((3, 12), bool)
    want_f[:, idx] = True
    want_j = np.zeros((3, 12, 5), bool)
    for r, i in enumerate(idx):
        want_j[:, i] |= kj[r]
    np.testing.assert_allclose(keyframe_error(pos, gt, idx, joint_mask=kj), _masked_reference(pos, gt, want_f, want_j),
                               rtol=1e-6)


def test_masked_keyframe_error_bad_input():
    pos = np.zeros((2, 8, 4, 3))
    fm = np.zeros((2, 8), bool)
    fm[:, 1] = True
    with pytest.raises(ShapeError, match="joint_mask"):
        keyframe_error(pos, pos, fm, joint_mask=np.ones((2, 8, 3), bool))
    with pytest.raises(ShapeError, match="joint_mask"):
        keyframe_error(pos, pos, fm, joint_mask=np.ones((2, 8, 4)))
    with pytest.raises(NinbValueError, match="constrained joint"):
        keyframe_error(pos, pos, fm, joint_mask=np.zeros((2, 8, 4), bool))
    with pytest.raises(NinbValueError, match="key_frames"):
        keyframe_error(pos, pos, np.array([1, 9]), joint_mask=np.ones((2, 4), bool))
    bad = pos.copy()
    bad[0, 1, 0, 0] = np.nan
    with pytest.raises(NinbValueError):
        keyframe_error(bad, pos, fm, joint_mask=np.ones((2, 8, 4), bool))


# --- JSON, version 2 ---------------------------------------------------------------------------------
def _err(doc, skeleton=None) -> str:
    with pytest.raises(KeyframeError) as e:
        ninb.Keyframes.from_json(doc, skeleton=skeleton)
    return str(e.value)


def test_partial_keys_round_trip_through_json_v2(walk):
    jsonschema = pytest.importorskip("jsonschema")
    from ninb.keyframes_json import schema

    mixed = ninb.Keyframes(walk.skeleton, np.array(FRAMES), walk.local_rot[FRAMES], walk.root_pos[FRAMES], walk.fps,
                           walk.scale, joint_mask=np.ones((5, walk.n_joints), bool), root_mask=np.ones(5, bool))
    part = ninb.Keyframes.from_motion(walk, FRAMES, joints=FEET)
    mixed.joint_mask[1:] = part.joint_mask[1:]
    mixed = ninb.Keyframes(walk.skeleton, mixed.frames, mixed.local_rot, mixed.root_pos, walk.fps, walk.scale,
                           joint_mask=mixed.joint_mask, root_mask=np.ones(5, bool),
                           ground_only=np.array([False, False, True, False, False]))
    for keys in (part, mixed):
        doc = json.loads(keys.to_json(length_unit="cm"))
        assert doc["version"] == 2
        jsonschema.validate(doc, schema())
        back = ninb.Keyframes.from_json(doc)
        np.testing.assert_array_equal(back.joint_mask, keys.joint_mask)
        np.testing.assert_array_equal(back.root_axes(), keys.root_axes())
        np.testing.assert_array_equal(back.full_keys, keys.full_keys)
        on = keys.joint_mask.copy()
        on[:, 0] = False
        on &= ~keys.full_keys[:, None]
        np.testing.assert_allclose(back.positions[on], keys.positions[on], atol=1e-12)
        ax = keys.root_axes()
        np.testing.assert_allclose(back.root_pos[ax], keys.root_pos[ax], atol=1e-12)
        f = keys.joint_mask[:, 0] & ~keys.full_keys
        np.testing.assert_allclose(back.facing[f], keys.facing[f], atol=1e-12)
        np.testing.assert_array_equal(back.local_rot[keys.full_keys], keys.local_rot[keys.full_keys])
    assert mixed.to_dict()["keys"][0]["rotations"]  # the full-body key stays a pose
    assert "root_ground" in mixed.to_dict()["keys"][2]


def test_json_v2_errors_name_the_path(walk):
    good = json.loads(ninb.Keyframes.from_motion(walk, FRAMES, joints=FEET).to_json())
    full = json.loads(ninb.Keyframes.from_motion(walk, FRAMES).to_json())
    cases = [
        (good, lambda d: d["keys"][1]["positions"].__setitem__("Nope", [0, 0, 0]), '$.keys[1].positions.Nope:'),
        (good, lambda d: d["keys"][1]["positions"].__setitem__("Hips", [0, 0, 0]), "$.keys[1].positions.Hips:"),
        (good, lambda d: d["keys"][1]["positions"]["Foot_L"].__setitem__(2, float("nan")), "$.keys[1].positions.Foot_L[2]:"),
        (good, lambda d: d["keys"][1]["positions"].__setitem__("Foot_L", [1, 2]), "$.keys[1].positions.Foot_L:"),
        (good, lambda d: d["keys"][2].__setitem__("root_ground", [0, 1]), "$.keys[2].root_ground:"),
        (good, lambda d: d["keys"][3].__setitem__("facing", "north"), "$.keys[3].facing:"),
        (good, lambda d: d["keys"].__setitem__(0, {"frame": 0}), "$.keys[0]:"),
        (good, lambda d: d["keys"][0].__setitem__("joints", ["Hips"]), "$.keys[0].joints:"),
        (full, lambda d: d["keys"][1].__setitem__("positions", {}), "$.keys[1].positions:"),
        (full, lambda d: d.__setitem__("version", 3), "$.version:"),
        (full, lambda d: d["keys"][1].__setitem__("joints", ["Hips"]), "$.keys[1].joints:"),  # v1 rotation masks
    ]
    for doc, mutate, where in cases:
        d = copy.deepcopy(doc)
        mutate(d)
        msg = _err(d)
        assert msg.startswith(where), (where, msg)
    assert "joint_mask" in _err({**copy.deepcopy(full), "keys": [{**full["keys"][0], "joints": ["Hips"]}]})


# --- a DiT trained with partial keys (channel-masked tokens, train.ldm key_masks) -----------------
def test_partial_training_tokens_keep_the_root_channels_of_partial_rows(tiny_pipe):
    from ninb.guidance.conditioning import key_feature_dim
    from ninb.train.ldm import partial_training_tokens

    vae, j = tiny_pipe.vae, tiny_pipe.skeleton.n_joints
    f = key_feature_dim(j)
    b, t = 3, 128
    raw = torch.randn(b, t, f)
    mask = torch.zeros(b, t, dtype=torch.bool)
    mask[:, [0, 50, 100]] = True
    part, dense = torch.tensor([False, True, True]), torch.tensor([False, False, True])
    valid = torch.tensor([128, 128, 90])
    feats, frames = partial_training_tokens(raw * 0, raw, mask, part, dense, valid, vae)
    keep = feats[..., f:] > 0
    assert feats.shape == (b, t, 2 * f)
    assert keep[0, mask[0]].all() and not keep[0, ~mask[0]].any()  # full-body keys: every channel
    root = torch.zeros(f, dtype=torch.bool)
    root[9 * j + 6:] = True
    assert (keep[1, mask[1]] == root).all() and torch.equal(frames[1], mask[1])  # sparse root keys
    assert torch.equal(frames[2], torch.arange(t) < 90) and (keep[2, :90] == root).all()  # dense path, real frames
    assert bool((feats[..., :f][~keep] == 0).all())  # unconstrained channels carry nothing


def test_a_channel_mask_dit_sees_root_path_tokens_and_v1_does_not(tiny_pipe, walk):
    from ninb.guidance.conditioning import key_feature_dim, reads_channel_masks, token_features
    from ninb.models.dit import dit_from_preset

    j = tiny_pipe.skeleton.n_joints
    masked = dit_from_preset("tiny", tiny_pipe.vae.latent_dim, 2 * key_feature_dim(j))
    assert reads_channel_masks(masked, j) and not reads_channel_masks(tiny_pipe.dit, j)
    path = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos)
    rot, root, cons, _ = tiny_pipe._canonical_batch([path], [np.arange(128)])
    zero = KeyframeBatch.build(tiny_pipe.vae, rot, root, cons, partial_tokens="zero")
    assert int(zero.mask.sum()) == 128  # every frame of the path is a token
    tok = token_features(zero.feats, zero.mask, zero.feat_keep, True)
    assert tok.shape[-1] == 2 * key_feature_dim(j)
    assert set(torch.nonzero(tok[0, :, key_feature_dim(j):].sum(0)).flatten().tolist()) == \
        {9 * j + 6 + a for a in range(3)}  # the mask half: the root position channels only
    pipe = ninb.InBetweener(tiny_pipe.vae, masked, tiny_pipe.schedule)
    out = pipe.inbetween(path, length=128, method="img", steps=3, seed=0)[0]
    assert np.isfinite(out.root_pos).all()
