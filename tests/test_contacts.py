"""Foot contacts calibrated per skeleton (ninb.contacts)."""

from __future__ import annotations

import numpy as np
import pytest

import ninb
from ninb import contacts, metrics
from ninb.errors import NinbValueError, ShapeError
from ninb.motion import Motion, Skeleton

from data_paths import bandai_fixtures

FIXTURES = bandai_fixtures()
needs_bandai = pytest.mark.skipif(not FIXTURES, reason="Bandai fixture clips not found (NINB_DATA)")


@pytest.fixture(scope="module")
def real():
    return [ninb.load_bvh(p, scale=0.01) for p in FIXTURES]


@pytest.fixture(scope="module")
def calibration(real):
    return contacts.calibrate_feet(real)


def biped(toe_height: float = 0.0) -> Skeleton:
    """Hips -> UpperLeg -> LowerLeg -> Foot -> Toes per side; standing at root height 0.95
    with identity rotations, the ankles are 5 cm and the toes ``toe_height`` above y = 0."""
    names, parents, offsets = ["Hips"], [-1], [[0.0, 0.0, 0.0]]
    for side, x in (("L", 0.1), ("R", -0.1)):
        base = len(names)
        names += [f"UpperLeg_{side}", f"LowerLeg_{side}", f"Foot_{side}", f"Toes_{side}"]
        parents += [0, base, base + 1, base + 2]
        offsets += [[x, 0.0, 0.0], [0.0, -0.45, 0.01], [0.0, -0.45, -0.01], [0.0, toe_height - 0.05, 0.12]]
    return Skeleton(names, np.array(parents), np.array(offsets))


def standing(sk: Skeleton, frames: int = 60, lift: float = 0.0) -> Motion:
    rot = np.zeros((frames, sk.n_joints, 4))
    rot[..., 3] = 1.0
    root = np.tile([0.0, 0.95 + lift, 0.0], (frames, 1))
    return Motion(sk, rot, root, fps=30.0)


def sway(m: Motion, amplitude: float = 0.04, hz: float = 1.5) -> Motion:
    """The whole body (planted feet included) drifts sideways and back: synthetic sliding."""
    t = np.arange(m.n_frames) / m.fps
    root = m.root_pos.copy()
    root[:, 0] += amplitude * np.sin(2 * np.pi * hz * t)
    root[:, 2] += 0.5 * amplitude * np.sin(2 * np.pi * hz * t + 1.0)
    return Motion(m.skeleton, m.local_rot.copy(), root, m.fps, m.scale, m.units, m.name)


# --- the finding --------------------------------------------------------------------


def hover(m: Motion, dy: float) -> Motion:
    root = m.root_pos.copy()
    root[:, 1] += dy
    return Motion(m.skeleton, m.local_rot.copy(), root, m.fps, m.scale, m.units, m.name)


@needs_bandai
def test_fixed_threshold_misses_sliding_a_centimetre_up(real, calibration):
    # toes rest about 4.25 cm up, so the paper's absolute 5 cm leaves 0.75 cm: real clips score
    # (almost) nothing, and so does a sliding body whose feet hover 1 cm above their rest
    # (generated feet do: the shipped model's walking samples hold the toes near 5 cm)
    toes = [real[0].skeleton.index("Toes_L"), real[0].skeleton.index("Toes_R")]
    r = [metrics.foot_skating_ratio(m.global_positions()[None], toes, m.fps, preset="paper")[0] for m in real]
    assert np.mean(r) < 0.001
    standing_clips = [hover(sway(m), 0.01) for m in real if "wave" in m.name or "raise" in m.name]
    fixed = [metrics.foot_skating_ratio(m.global_positions()[None], toes, m.fps, preset="paper")[0]
             for m in standing_clips]
    assert max(fixed) == 0.0
    assert contacts.skating_ratio(standing_clips, calibration).min() > 0.3


@needs_bandai
def test_bandai_rest_heights(calibration):
    rest = dict(zip(calibration.names, calibration.rest_height))
    assert set(rest) == {"Foot_L", "Toes_L", "Foot_R", "Toes_R"}
    for side in "LR":
        assert rest[f"Toes_{side}"] == pytest.approx(0.0425, abs=0.002)
        assert rest[f"Foot_{side}"] == pytest.approx(0.1174, abs=0.002)
    assert calibration.distal == ("Toes_L", "Toes_R")
    np.testing.assert_allclose(calibration.thresholds, calibration.rest_height + calibration.margin)


@needs_bandai
@pytest.mark.parametrize("preset,real_max,slid_min,amplitude", [("paper", 0.02, 0.3, 0.04), ("condmdi", 0.06, 0.2, 0.06)])
def test_calibrated_ratio_separates_real_from_sliding(real, calibration, preset, real_max, slid_min, amplitude):
    # sliding feet at 0.4 m/s (paper rule: > 0.2 m/s) or 0.8 m/s peak (CondMDI: > 0.5 m/s)
    on_real = contacts.skating_ratio(real, calibration, preset=preset)
    assert on_real.shape == (len(real),)
    assert on_real.mean() < real_max
    standing_clips = [m for m in real if "wave" in m.name or "raise" in m.name]
    assert standing_clips
    slid = contacts.skating_ratio([sway(m, amplitude) for m in standing_clips], calibration, preset=preset)
    assert slid.mean() > slid_min
    assert slid.min() > contacts.skating_ratio(standing_clips, calibration, preset=preset).max()


@needs_bandai
def test_skating_ratio_takes_positions_and_matches_motions(real, calibration):
    m = real[0]
    a = contacts.skating_ratio(m, calibration)
    b = contacts.skating_ratio(m.global_positions()[None], calibration, fps=m.fps, skeleton=m.skeleton)
    np.testing.assert_array_equal(a, b)


# --- thresholds follow the rest height -------------------------------------------------


@pytest.mark.parametrize("lift", [0.0, 0.03, 0.1])
def test_thresholds_follow_rest_height(lift):
    sk = biped()
    base = contacts.calibrate_feet(standing(sk))
    up = contacts.calibrate_feet(standing(sk, lift=lift))
    np.testing.assert_allclose(base.rest_height, [0.05, 0.0, 0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(up.rest_height - base.rest_height, lift, atol=1e-9)
    np.testing.assert_allclose(up.thresholds - base.thresholds, lift, atol=1e-9)


def test_raised_toes_move_only_their_threshold():
    low = contacts.calibrate_feet(standing(biped(0.0)))
    high = contacts.calibrate_feet(standing(biped(0.04)))
    np.testing.assert_allclose(high.rest_height - low.rest_height, [0.0, 0.04, 0.0, 0.04], atol=1e-9)


@pytest.mark.parametrize("lift", [0.0, 0.08])
def test_calibrated_score_does_not_depend_on_lift(lift):
    # sliding at 0.4 m/s peak: calibrated on its own skeleton the score is the same at any lift,
    # while the absolute 5 cm threshold loses every contact once the feet are 8 cm up
    sk = biped()
    m = sway(standing(sk, frames=90, lift=lift))
    cal = contacts.calibrate_feet(standing(sk, lift=lift))
    score = contacts.skating_ratio(m, cal)[0]
    assert score > 0.5
    ref = contacts.skating_ratio(sway(standing(sk, frames=90)), contacts.calibrate_feet(standing(sk)))[0]
    assert score == ref
    toes = [sk.index("Toes_L"), sk.index("Toes_R")]
    fixed = metrics.foot_skating_ratio(m.global_positions()[None], toes, m.fps, preset="paper")[0]
    assert (fixed > 0.5) == (lift == 0.0)


# --- contacts ----------------------------------------------------------------------------


def test_detect_contacts_height_and_speed():
    sk = biped()
    m = standing(sk, frames=40)
    root = m.root_pos.copy()
    root[20:, 0] += np.arange(20) * 0.05  # from frame 20 the body glides at 1.5 m/s
    root[10:15, 1] += 0.1  # and hops 10 cm at frames 10-14
    m2 = Motion(sk, m.local_rot, root, 30.0)
    cal = contacts.calibrate_feet(m)
    c = contacts.detect_contacts(m2, cal, velocity_threshold=0.5)
    assert c.shape == (40, 4)
    assert c[:10].all() and c[15:19].all()
    assert not c[10:15].any()
    assert not c[21:].any()
    g = contacts.grounded(m2, cal)
    assert g[21:].all() and not g[10:15].any()


def test_detect_contacts_min_frames_and_gaps():
    sk = biped()
    m = standing(sk, frames=30)
    root = m.root_pos.copy()
    root[[5, 20, 21], 1] += 0.1
    m2 = Motion(sk, m.local_rot, root, 30.0)
    cal = contacts.calibrate_feet(m)
    filled = contacts.detect_contacts(m2, cal, fill_gaps=2)
    assert filled[:, 0].all()
    short = contacts.detect_contacts(m2, cal, min_frames=16)
    assert not short[:20, 0].any() and not short[22:, 0].any()


def test_calibration_roundtrip_and_margin():
    cal = contacts.calibrate_feet(standing(biped()), margin=0.03)
    back = contacts.FootCalibration.from_dict(cal.to_dict())
    assert back.names == cal.names and back.distal == cal.distal and back.margin == 0.03
    np.testing.assert_array_equal(back.rest_height, cal.rest_height)
    assert cal.with_margin(0.01).thresholds[0] == pytest.approx(cal.rest_height[0] + 0.01)


# --- bad input ---------------------------------------------------------------------------


def test_bad_input():
    sk = biped()
    m = standing(sk)
    with pytest.raises(NinbValueError, match="motions"):
        contacts.calibrate_feet([])
    with pytest.raises(NinbValueError, match="motions"):
        contacts.calibrate_feet("walk.bvh")  # type: ignore[arg-type]
    bad = standing(sk)
    bad.root_pos[3, 0] = np.nan
    with pytest.raises(NinbValueError, match=r"motions\[0\]"):
        contacts.calibrate_feet(bad)
    with pytest.raises(NinbValueError, match="joint"):
        contacts.calibrate_feet(m, joints=["Nope"])
    with pytest.raises(NinbValueError, match="margin"):
        contacts.calibrate_feet(m, margin=-0.01)
    with pytest.raises(NinbValueError, match="quantile"):
        contacts.calibrate_feet(m, quantile=2.0)
    cal = contacts.calibrate_feet(m)
    other = Skeleton(["Hips", "Leg", "Shin", "Ankle"], np.array([-1, 0, 1, 2]), np.zeros((4, 3)))
    om = Motion(other, np.tile([0.0, 0, 0, 1], (5, 4, 1)), np.zeros((5, 3)))
    with pytest.raises(NinbValueError, match="calibration"):
        contacts.detect_contacts(om, cal)
    with pytest.raises(NinbValueError, match="preset"):
        contacts.skating_ratio(m, cal, preset="nope")
    with pytest.raises(NinbValueError, match="overrides"):
        contacts.skating_ratio(m, cal, height_threshold=0.05)
    with pytest.raises(NinbValueError, match="fps, skeleton"):
        contacts.skating_ratio(m.global_positions()[None], cal)
    with pytest.raises(ShapeError, match="motions"):
        contacts.skating_ratio(np.zeros((2, 3)), cal, fps=30.0, skeleton=sk)
    with pytest.raises(NinbValueError, match="velocity_threshold"):
        contacts.detect_contacts(m, cal, velocity_threshold=0.0)
    with pytest.raises(ShapeError, match="rest_height"):
        contacts.FootCalibration(("Toes_L",), np.zeros(2))


@needs_bandai
def test_calibration_from_key_poses_matches_clips(real, calibration):
    walk = [m for m in real if m.name == "dataset-2_walk_normal_003"][0]
    keys = ninb.Keyframes.from_motion(walk, list(range(0, 128, 8)))
    cal = contacts.calibrate_from_poses(keys.as_motion())
    assert cal.names == calibration.names
    np.testing.assert_allclose(cal.rest_height, calibration.rest_height, atol=0.002)
    # with 5 keys the right foot happens to be off the floor in every one: its rest is too high
    few = contacts.calibrate_from_poses(ninb.Keyframes.from_motion(walk, [0, 32, 64, 96, 127]).as_motion())
    assert few.rest_height[3] > calibration.rest_height[3] + 0.005


def test_calibration_from_poses_is_the_lowest_height():
    sk = biped()
    m = standing(sk, frames=3)
    root = m.root_pos.copy()
    root[:, 1] += [0.2, 0.03, 0.1]  # a jump, a pose 3 cm up, another
    cal = contacts.calibrate_from_poses(Motion(sk, m.local_rot, root, 30.0))
    np.testing.assert_allclose(cal.rest_height, np.array([0.05, 0.0, 0.05, 0.0]) + 0.03, atol=1e-9)
