"""Post-processes: exact keyframe hits and foot-contact cleanup (ninb.guidance.postprocess)."""

from __future__ import annotations

import numpy as np
import pytest

import ninb
from ninb import contacts, metrics
from ninb.errors import KeyframeError, NinbValueError
from ninb.guidance.postprocess import cleanup_feet, exact_hits
from ninb.motion import Motion, Skeleton

from data_paths import BANDAI_FIXTURES
from model_fixtures import smooth_miss

from test_contacts import sway  # the synthetic sliding the contact tests use

WALK = BANDAI_FIXTURES / "dataset-2_walk_normal_003.bvh"
WAVE = BANDAI_FIXTURES / "dataset-2_wave-both-hands_normal_001.bvh"
needs_bandai = pytest.mark.skipif(not (WALK.is_file() and WAVE.is_file()), reason="Bandai fixture clips not found")
FRAMES = [0, 30, 64, 90, 127]


@pytest.fixture(scope="module")
def walk():
    return ninb.load_bvh(WALK, scale=0.01).slice(0, 128)


@pytest.fixture(scope="module")
def wave():
    return ninb.load_bvh(WAVE, scale=0.01)


@pytest.fixture(scope="module")
def calibration():
    return contacts.calibrate_feet([ninb.load_bvh(p, scale=0.01) for p in sorted(BANDAI_FIXTURES.glob("*.bvh"))])


perturb = smooth_miss


def mean_jerk(m: Motion) -> float:
    return float(metrics.jerk(m.global_positions()[None]).mean())


# --- exact hits ----------------------------------------------------------------------


@needs_bandai
def test_exact_hits_at_keys_and_untouched_far_away(walk):
    keys = ninb.Keyframes.from_motion(walk, [20, 60])
    gen = perturb(walk)
    before = np.linalg.norm(gen.global_positions()[[20, 60]] - walk.global_positions()[[20, 60]], axis=-1)
    assert before.mean() > 0.01  # the perturbation misses the keys by centimetres
    out = exact_hits(gen, keys, window=9)
    err = np.linalg.norm(out.global_positions()[[20, 60]] - walk.global_positions()[[20, 60]], axis=-1)
    assert err.max() < 1e-3
    np.testing.assert_allclose(out.local_rot[[20, 60]], keys.local_rot, atol=1e-12)
    np.testing.assert_allclose(out.root_pos[[20, 60]], keys.root_pos, atol=1e-12)
    far = np.r_[0:11, 30:51, 70:128]  # more than 9 frames from both keys
    np.testing.assert_array_equal(out.local_rot[far], gen.local_rot[far])
    np.testing.assert_array_equal(out.root_pos[far], gen.root_pos[far])
    near = [15, 25, 55, 65]
    assert np.abs(out.root_pos[near] - gen.root_pos[near]).max() > 1e-4  # the correction is blended in


@needs_bandai
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_hits_jerk_within_ten_percent(walk, seed):
    gen = perturb(walk, seed=seed)
    keys = ninb.Keyframes.from_motion(walk, FRAMES)
    out = exact_hits(gen, keys)
    err = np.linalg.norm(out.global_positions()[FRAMES] - walk.global_positions()[FRAMES], axis=-1)
    assert err.max() < 1e-3
    assert mean_jerk(out) <= 1.10 * mean_jerk(gen)


@needs_bandai
def test_exact_hits_lists_and_inputs_kept(walk):
    gens = [perturb(walk, seed=s) for s in (3, 4)]
    copies = [(g.local_rot.copy(), g.root_pos.copy()) for g in gens]
    keys = ninb.Keyframes.from_motion(walk, FRAMES)
    outs = exact_hits(gens, keys)
    assert isinstance(outs, list) and len(outs) == 2
    for g, (r, p), o in zip(gens, copies, outs):
        np.testing.assert_array_equal(g.local_rot, r)
        np.testing.assert_array_equal(g.root_pos, p)
        assert o.skeleton is g.skeleton and o.fps == g.fps and o.scale == g.scale and o.units == g.units
        assert not np.shares_memory(o.local_rot, g.local_rot)


@needs_bandai
def test_exact_hits_partial_keys(walk):
    # a partial key constrains a joint's global position: LowerArm_L's position is
    # met by bending the joints above it; the joints below it and the other limbs stay as they were
    gen = perturb(walk)
    sk = walk.skeleton
    j = sk.index("LowerArm_L")
    mask = np.zeros((2, walk.n_joints), bool)
    mask[:, j] = True
    keys = ninb.Keyframes(walk.skeleton, np.array([20, 60]), walk.local_rot[[20, 60]], walk.root_pos[[20, 60]],
                          walk.fps, walk.scale, joint_mask=mask, root_mask=np.array([False, False]))
    out = exact_hits(gen, keys)
    np.testing.assert_allclose(out.global_positions()[[20, 60], j], walk.global_positions()[[20, 60], j], atol=1e-6)
    chain = {0, sk.index("Spine"), sk.index("Chest"), sk.index("Shoulder_L"), sk.index("UpperArm_L")}
    others = [k for k in range(walk.n_joints) if k not in chain]
    np.testing.assert_array_equal(out.local_rot[:, others], gen.local_rot[:, others])


@needs_bandai
def test_exact_hits_bad_input(walk):
    keys = ninb.Keyframes.from_motion(walk, FRAMES)
    with pytest.raises(KeyframeError, match="keyframes.frames"):
        exact_hits(walk.slice(0, 100), keys)
    with pytest.raises(KeyframeError, match="keyframes.fps"):
        exact_hits(walk.resample(60.0), keys)
    other = Skeleton(["Hips", "Leg"], np.array([-1, 0]), np.array([[0.0, 0, 0], [0, -0.5, 0]]))
    om = Motion(other, np.tile([0.0, 0, 0, 1], (128, 2, 1)), np.zeros((128, 3)))
    with pytest.raises(KeyframeError, match="keyframes.skeleton"):
        exact_hits(om, keys)
    with pytest.raises(KeyframeError, match="keyframes"):
        exact_hits(walk, "keys")  # type: ignore[arg-type]
    bad = walk.copy()
    bad.local_rot[5, 3, 0] = np.nan
    with pytest.raises(NinbValueError, match=r"motions\[1\]"):
        exact_hits([walk, bad], keys)
    with pytest.raises(NinbValueError, match="window"):
        exact_hits(walk, keys, window=-1)
    with pytest.raises(NinbValueError, match="motions"):
        exact_hits([], keys)


# --- foot cleanup --------------------------------------------------------------------


@needs_bandai
def test_cleanup_removes_synthetic_sliding(wave, calibration):
    slid = sway(wave)
    before = contacts.skating_ratio(slid, calibration)[0]
    out = cleanup_feet(slid, calibration)
    after = contacts.skating_ratio(out, calibration)[0]
    real = contacts.skating_ratio(wave, calibration)[0]
    assert before > 0.3
    assert after <= real + 0.01
    # the feet move back toward where the real clip has them (a pinned foot may still creep
    # at pin_speed), the body keeps swaying
    feet = calibration.joints(wave.skeleton)

    def drift(m: Motion) -> float:
        d = m.global_positions()[:, feet][..., [0, 2]] - wave.global_positions()[:, feet][..., [0, 2]]
        return float(np.median(np.linalg.norm(d, axis=-1)))

    assert drift(out) < 0.6 * drift(slid)
    rigid = cleanup_feet(slid, calibration, pin_speed=0.0)  # rigid pins: the IK puts the feet back
    assert drift(rigid) < 0.003 < 0.01 < drift(slid)
    np.testing.assert_array_equal(out.root_pos, slid.root_pos)
    up = np.abs(out.global_positions()[:, feet, 1] - slid.global_positions()[:, feet, 1]).max()
    assert up < 1e-9  # heights untouched


@needs_bandai
def test_cleanup_leaves_real_walk_nearly_unchanged(walk, calibration):
    out = cleanup_feet(walk, calibration)
    d = np.linalg.norm(out.global_positions() - walk.global_positions(), axis=-1)
    assert d.mean() < 0.003
    assert d.max() < 0.05
    assert contacts.skating_ratio(out, calibration)[0] <= contacts.skating_ratio(walk, calibration)[0]
    legs = {walk.skeleton.index(n) for n in ("UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R")}
    others = [j for j in range(walk.n_joints) if j not in legs]
    np.testing.assert_array_equal(out.local_rot[:, others], walk.local_rot[:, others])


@needs_bandai
def test_exact_then_cleanup_keeps_keys_exact(walk, calibration):
    keys = ninb.Keyframes.from_motion(walk, FRAMES)
    gen = sway(perturb(walk), amplitude=0.03)
    out = cleanup_feet(exact_hits(gen, keys), calibration, keyframes=keys)
    err = np.linalg.norm(out.global_positions()[FRAMES] - walk.global_positions()[FRAMES], axis=-1)
    assert err.max() < 1e-3
    assert contacts.skating_ratio(out, calibration)[0] < contacts.skating_ratio(gen, calibration)[0]


@needs_bandai
def test_cleanup_self_calibrates_and_takes_lists(wave):
    slid = [sway(wave), sway(wave, hz=1.0)]
    out = cleanup_feet(slid)
    assert isinstance(out, list) and len(out) == 2
    cal = contacts.calibrate_feet(wave)
    for s, o in zip(slid, out):
        assert contacts.skating_ratio(o, cal)[0] < 0.5 * contacts.skating_ratio(s, cal)[0]


@needs_bandai
def test_cleanup_bad_input(wave, calibration):
    with pytest.raises(NinbValueError, match="calibration"):
        cleanup_feet(wave, calibration={"Toes_L": 0.04})  # type: ignore[arg-type]
    other = Skeleton(["Hips", "Leg", "Shin", "Foot"], np.array([-1, 0, 1, 2]),
                     np.array([[0.0, 0, 0], [0.1, 0, 0], [0, -0.45, 0], [0, -0.45, 0]]))
    om = Motion(other, np.tile([0.0, 0, 0, 1], (10, 4, 1)), np.tile([0.0, 0.95, 0], (10, 1)))
    with pytest.raises(NinbValueError, match="calibration"):
        cleanup_feet(om, calibration)
    bad = wave.copy()
    bad.root_pos[3, 1] = np.inf
    with pytest.raises(NinbValueError, match="motions"):
        cleanup_feet(bad, calibration)
    with pytest.raises(NinbValueError, match="pin_speed"):
        cleanup_feet(wave, calibration, pin_speed=2.0)
    with pytest.raises(NinbValueError, match="max_lag"):
        cleanup_feet(wave, calibration, max_lag=0.0)
    with pytest.raises(NinbValueError, match="blend"):
        cleanup_feet(wave, calibration, blend=-2)
    keys = ninb.Keyframes.from_motion(wave, [0, 10])
    with pytest.raises(KeyframeError, match="keyframes.frames"):
        cleanup_feet(wave.slice(0, 5), calibration, keyframes=keys)


@needs_bandai
def test_cleanup_keeps_keyed_leg_rotations(wave, calibration):
    # keys that set only the legs' rotations (no root) fix no foot position: the cleanup must
    # leave those frames' leg rotations as keyed and still remove the sliding elsewhere
    slid = sway(wave)
    legs = [wave.skeleton.index(n) for n in ("UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Foot_R")]
    mask = np.zeros((2, wave.n_joints), bool)
    mask[:, legs] = True
    keys = ninb.Keyframes(wave.skeleton, np.array([40, 120]), slid.local_rot[[40, 120]], slid.root_pos[[40, 120]],
                          wave.fps, wave.scale, joint_mask=mask, root_mask=np.array([False, False]))
    out = cleanup_feet(slid, calibration, keyframes=keys)
    np.testing.assert_array_equal(out.local_rot[[40, 120]], slid.local_rot[[40, 120]])
    assert contacts.skating_ratio(out, calibration)[0] < 0.1 * contacts.skating_ratio(slid, calibration)[0]
