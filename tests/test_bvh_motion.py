"""BVH <-> Motion (ninb.io.bvh) on the shared fixtures, against an independent numpy FK."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import ninb
from data_paths import (
    BANDAI_FIXTURES,
    all_fixtures,
    bandai_fixtures,
    cmu_fairmotion,
    fixture,
    needs_data,
    scale_for,
)
from ninb.errors import BvhError, NinbError
from ninb.io.bvh import load_bvh, load_bvh_bytes, motion_from_raw, motion_to_raw, save_bvh
from ninb.io.raw import RawBvh, read_raw, write_raw

pytestmark = needs_data

BANDAI_JOINTS = [
    "Hips", "Spine", "Chest", "Neck", "Head",
    "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
    "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
    "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R",
]


def _ids(paths):
    return [Path(p).name for p in paths]


# --- an independent reference: BVH semantics written out in numpy + scipy --------------
def reference_fk(raw: RawBvh) -> np.ndarray:
    """Global node positions (T, N, 3) in file units.

    Each node's local transform is T(t) R where t is its OFFSET with any position
    channel replacing the matching component, and R is the product of its rotation
    channels in the order written (intrinsic, degrees). Global = parent global o local.
    """
    t_len = raw.frames.shape[0]
    n = len(raw.names)
    starts = np.concatenate([[0], np.cumsum([len(c) for c in raw.channels])])
    g_rot = np.zeros((n, t_len, 3, 3))
    g_pos = np.zeros((n, t_len, 3))
    for j in range(n):
        chans = raw.channels[j]
        trans = np.tile(np.asarray(raw.offsets[j], dtype=np.float64), (t_len, 1))
        axes, cols = "", []
        for k, c in enumerate(chans):
            col = raw.frames[:, starts[j] + k]
            if c.endswith("position"):
                trans[:, "XYZ".index(c[0])] = col
            else:
                axes += c[0]
                cols.append(col)
        if axes:
            rot = Rotation.from_euler(axes.upper(), np.stack(cols, 1), degrees=True).as_matrix()
        else:
            rot = np.tile(np.eye(3), (t_len, 1, 1))
        p = int(raw.parents[j])
        if p < 0:
            g_rot[j], g_pos[j] = rot, trans
        else:
            g_rot[j] = g_rot[p] @ rot
            g_pos[j] = g_pos[p] + np.einsum("tij,tj->ti", g_rot[p], trans)
    return g_pos.transpose(1, 0, 2)


def _motion_rows(raw: RawBvh, motion) -> list:
    return [raw.names.index(n) for n in motion.skeleton.names]


def _channel_diff(a: RawBvh, b: RawBvh) -> np.ndarray:
    """|a - b| per channel, rotation channels modulo 360."""
    d = np.asarray(b.frames) - np.asarray(a.frames)
    is_rot = np.concatenate([[c.endswith("rotation") for c in ch] for ch in a.channels])
    d[:, is_rot] = (d[:, is_rot] + 180.0) % 360.0 - 180.0
    return np.abs(d)


# --- FK against the reference ---------------------------------------------------------------
@pytest.mark.parametrize("path", all_fixtures(), ids=_ids(all_fixtures()))
def test_global_positions_match_reference_fk(path):
    raw = read_raw(path)
    s = scale_for(path)
    m = load_bvh(path, scale=s)
    ref = reference_fk(raw)[:, _motion_rows(raw, m)] * s
    got = m.global_positions()
    assert got.shape == ref.shape == (raw.n_frames, m.n_joints, 3)
    span = np.abs(ref).max()
    np.testing.assert_allclose(got, ref, atol=1e-7 * max(1.0, span))


def _with_moving_root(raw: RawBvh) -> RawBvh:
    """A Bandai file whose joint_Root translates and turns (as 4 dataset-1 clips do)."""
    out = raw.copy()
    t = np.arange(raw.n_frames, dtype=np.float64)
    c0 = raw.channel_offsets()[0]
    cols = {c: c0 + k for k, c in enumerate(raw.channels[0])}
    out.frames[:, cols["Xposition"]] = 30.0 + 0.5 * t
    out.frames[:, cols["Yposition"]] = 2.0 * np.sin(t / 7.0)
    out.frames[:, cols["Zposition"]] = -12.0
    out.frames[:, cols["Yrotation"]] = 40.0 + 0.8 * t
    out.frames[:, cols["Xrotation"]] = 5.0 * np.sin(t / 5.0)
    out.frames[:, cols["Zrotation"]] = -3.0
    return out


def test_moving_joint_root_is_composed_with_hips(tmp_path):
    src = fixture("dataset-2_walk_normal_003.bvh")
    raw = _with_moving_root(read_raw(src))
    path = tmp_path / "moving_root.bvh"
    write_raw(raw, path)
    raw = read_raw(path)  # exactly what the file says
    m = load_bvh(path, scale=0.01)
    assert m.skeleton.names[0] == "Hips" and [n.name for n in m.skeleton.bvh_prefix] == ["joint_Root"]
    ref = reference_fk(raw)[:, _motion_rows(raw, m)] * 0.01
    np.testing.assert_allclose(m.global_positions(), ref, atol=1e-7)
    # dropping joint_Root instead would be far off
    plain = load_bvh(src, scale=0.01)
    assert np.abs(plain.global_positions() - ref).max() > 0.2
    # saved back (joint_Root as an identity node), the poses survive
    out = tmp_path / "moving_root_saved.bvh"
    save_bvh(m, out)
    again = read_raw(out)
    assert again.names == raw.names
    np.testing.assert_allclose(reference_fk(again)[:, 1:], reference_fk(raw)[:, 1:], atol=2e-4)
    np.testing.assert_allclose(load_bvh(out, 0.01).global_positions(), m.global_positions(), atol=2e-6)


# --- round trips ------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", all_fixtures(), ids=_ids(all_fixtures()))
def test_load_save_load_is_exact(path, tmp_path):
    raw = read_raw(path)
    m = load_bvh(path, scale=scale_for(path))
    out = tmp_path / Path(path).name
    save_bvh(m, out)
    back = read_raw(out)
    assert back.names == raw.names
    np.testing.assert_array_equal(back.parents, raw.parents)
    assert back.channels == raw.channels
    np.testing.assert_allclose(back.offsets, raw.offsets, atol=1e-4)
    assert [e is None for e in back.end_sites] == [e is None for e in raw.end_sites]
    for e1, e2 in zip(back.end_sites, raw.end_sites):
        if e1 is not None:
            np.testing.assert_allclose(e1, e2, atol=1e-4)
    assert abs(back.frame_time - raw.frame_time) < 1e-6
    assert back.frames.shape == raw.frames.shape
    assert _channel_diff(raw, back).max() < 1e-4
    # and the second load equals the first Motion
    m2 = load_bvh(out, scale=scale_for(path))
    np.testing.assert_allclose(m2.global_positions(), m.global_positions(), atol=1e-5)


def test_round_trip_keeps_cmu_euler_branch(tmp_path):
    # this take has Hips frames with the middle (Y) angle beyond -90 degrees
    raw = read_raw(cmu_fairmotion())
    mid = raw.frames[:, raw.rotation_channels("Hips")[1]]
    assert (np.abs(mid) > 90).any()
    m = load_bvh(cmu_fairmotion())
    save_bvh(m, tmp_path / "a.bvh")
    back = read_raw(tmp_path / "a.bvh")
    cols = raw.rotation_channels("Hips")
    d = (back.frames[:, cols] - raw.frames[:, cols] + 180.0) % 360.0 - 180.0
    assert np.abs(d).max() < 1e-4
    # a new motion (no record of the file's branch) is written on the principal branch, same poses
    fresh = m.with_arrays(m.local_rot, m.root_pos)
    save_bvh(fresh, tmp_path / "b.bvh")
    b = read_raw(tmp_path / "b.bvh")
    assert np.abs(b.frames[:, raw.rotation_channels("Hips")[1]]).max() <= 90.0 + 1e-6
    np.testing.assert_allclose(load_bvh(tmp_path / "b.bvh").global_positions(), m.global_positions(), atol=1e-3)


def test_slice_save_keeps_branch(tmp_path):
    m = load_bvh(cmu_fairmotion())
    part = m[1990:2100]
    save_bvh(part, tmp_path / "part.bvh")
    raw = read_raw(cmu_fairmotion())
    back = read_raw(tmp_path / "part.bvh")
    sub = raw.copy()
    sub.frames = raw.frames[1990:2100]
    assert _channel_diff(sub, back).max() < 1e-4


# --- the Bandai facts -----------------------------------------------------------------------------
@pytest.mark.parametrize("path", bandai_fixtures(), ids=_ids(bandai_fixtures()))
def test_bandai_facts(path):
    raw = read_raw(path)
    assert raw.n_joints == 22 and raw.names[0] == "joint_Root" and raw.names[1] == "Hips"
    assert raw.names[1:] == BANDAI_JOINTS
    ends = [e for e in raw.end_sites if e is not None]
    assert len(ends) == 5 and np.allclose(ends, 0.0)
    six = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert all(c == six for c in raw.channels)
    assert abs(raw.fps - 30.0) < 1e-3
    m = load_bvh(path, scale=0.01)
    assert m.n_joints == 21 and m.skeleton.names == BANDAI_JOINTS
    assert m.skeleton.parents[0] == -1 and (m.skeleton.parents[1:] >= 0).all()
    assert abs(m.fps - 30.0) < 1e-3 and m.units == "m" and m.scale == 0.01
    pos = m.global_positions()
    names = m.skeleton.names
    hips = pos[:, names.index("Hips"), 1]
    head = pos[:, names.index("Head"), 1]
    toes = pos[:, [names.index("Toes_L"), names.index("Toes_R")], 1].min(1)
    # Y is up: head above hips above the toes, standing hips near 0.9 m
    assert (head > hips).mean() > 0.95 and (hips > toes).all()
    assert 0.75 < np.median(hips) < 1.0
    assert abs(toes.min()) < 0.1  # feet on the ground plane y = 0
    # bones in metres: the thigh is ~0.4 m
    thigh = np.linalg.norm(m.skeleton.offsets[names.index("LowerLeg_L")])
    assert 0.3 < thigh < 0.55


def test_bandai_offsets_repeat_position_channels():
    raw = read_raw(fixture("dataset-2_run_normal_001.bvh"))
    for j in range(2, raw.n_joints):  # every joint below Hips: channels == OFFSET
        np.testing.assert_allclose(raw.frames[:, raw.position_channels(j)], np.tile(raw.offsets[j], (raw.n_frames, 1)), atol=1e-4)
    m = load_bvh(fixture("dataset-2_run_normal_001.bvh"), 0.01)
    np.testing.assert_allclose(m.skeleton.offsets[1:], raw.offsets[2:] * 0.01, atol=1e-6)
    np.testing.assert_allclose(m.skeleton.offsets[0], 0.0)


def test_moving_non_root_position_channels_raise(tmp_path):
    raw = read_raw(fixture("dataset-2_run_normal_001.bvh"))
    bad = raw.copy()
    col = bad.position_channels("Spine")[0]
    bad.frames[:, col] += np.linspace(0, 5, bad.n_frames)
    path = tmp_path / "moving_spine.bvh"
    write_raw(bad, path)
    with pytest.raises(BvhError, match="Spine"):
        load_bvh(path)


# --- the CMU file -------------------------------------------------------------------------------------
def test_cmu_loads_resamples_and_saves(tmp_path):
    path = cmu_fairmotion()
    raw = read_raw(path)
    assert raw.n_joints == 31 and raw.n_frames == 2752 and abs(raw.fps - 120.0) < 1e-2
    assert len(raw.channels[0]) == 6 and all(len(c) == 3 for c in raw.channels[1:])
    assert all(raw.euler_order(j) == "ZYX" for j in range(raw.n_joints))
    m = load_bvh(path)
    assert m.n_joints == 31 and m.n_frames == 2752 and m.skeleton.bvh_prefix == []
    r = m.resample(30.0)
    dur = (m.n_frames - 1) / m.fps
    assert r.fps == 30.0
    assert r.n_frames == int(np.floor(dur * 30.0 + 1e-6)) + 1 == 688
    assert abs((r.n_frames - 1) / r.fps - dur) < 1.0 / 30.0
    # every resampled frame lies on (or between) source frames 4 apart
    p0, p1 = m.global_positions(), r.global_positions()
    src = np.arange(r.n_frames) * (m.fps / 30.0)
    near = np.rint(src).astype(int)
    assert np.abs(src - near).max() < 0.05
    step = np.abs(np.diff(p0, axis=0)).max()
    assert np.abs(p1 - p0[near]).max() < step
    out = tmp_path / "cmu_30fps.bvh"
    save_bvh(r, out)
    back_raw = read_raw(out)
    assert back_raw.n_frames == 688 and abs(back_raw.fps - 30.0) < 1e-3
    assert back_raw.channels == raw.channels and back_raw.names == raw.names
    back = load_bvh(out)
    assert back.n_frames == 688 and abs(back.fps - 30.0) < 1e-3
    np.testing.assert_allclose(back.global_positions(), p1, atol=1e-3)


def test_scale_multiplies_every_length():
    path = fixture("dataset-1_bow_happy_001.bvh")
    cm, m = load_bvh(path), load_bvh(path, scale=0.01)
    np.testing.assert_allclose(m.global_positions(), cm.global_positions() * 0.01, atol=1e-9)
    assert cm.units == "file" and m.units == "m"
    with pytest.raises(NinbError):
        load_bvh(path, scale=0.0)
    with pytest.raises(NinbError):
        load_bvh(path, scale=float("nan"))


def test_load_bvh_bytes_equals_load_bvh():
    path = fixture("dataset-2_walk-turn-left_normal_001.bvh")
    a = load_bvh(path, 0.01)
    b = load_bvh_bytes(path.read_bytes(), path.name, 0.01)
    np.testing.assert_array_equal(a.local_rot, b.local_rot)
    np.testing.assert_array_equal(a.root_pos, b.root_pos)
    assert a.name == b.name == path.stem


def test_top_level_names():
    assert ninb.load_bvh is load_bvh and ninb.save_bvh is save_bvh
    assert issubclass(ninb.BvhError, ninb.NinbError)


def test_motion_to_raw_from_raw_inverse():
    raw = read_raw(fixture("dataset-1_kick_normal_001.bvh"))
    m = motion_from_raw(raw, scale=0.01)
    back = motion_to_raw(m)
    assert _channel_diff(raw, back).max() < 1e-6


# --- saving never overwrites unasked; loading never modifies ------------------------------------
def test_save_refuses_to_overwrite(tmp_path):
    m = load_bvh(fixture("dataset-2_run_normal_001.bvh"), 0.01)
    out = tmp_path / "a.bvh"
    save_bvh(m, out)
    before = out.read_bytes()
    with pytest.raises(BvhError) as e:
        save_bvh(m[:10], out)
    assert str(out) in str(e.value)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh"]  # no temporaries left
    save_bvh(m[:10], out, overwrite=True)
    assert read_raw(out).n_frames == 10


def test_loading_does_not_modify_the_file():
    path = fixture("dataset-1_slash_normal_001.bvh")
    h = hashlib.sha256(path.read_bytes()).hexdigest()
    st = path.stat()
    load_bvh(path, 0.01)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == h
    assert path.stat().st_mtime_ns == st.st_mtime_ns


# --- bad input ------------------------------------------------------------------------------------------
def test_directory_raises_bvh_error_with_path():
    with pytest.raises(BvhError) as e:
        load_bvh(BANDAI_FIXTURES)
    assert e.value.path == str(BANDAI_FIXTURES)
    assert str(BANDAI_FIXTURES) in str(e.value)


def test_missing_file_raises_bvh_error_with_path(tmp_path):
    p = tmp_path / "nope.bvh"
    with pytest.raises(BvhError) as e:
        load_bvh(p)
    assert e.value.path == str(p) and str(p) in str(e.value)


def test_truncated_file_raises(tmp_path):
    data = fixture("dataset-2_run_normal_001.bvh").read_bytes()
    p = tmp_path / "cut.bvh"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(BvhError) as e:
        load_bvh(p)
    assert e.value.path == str(p)
    with pytest.raises(BvhError):
        load_bvh_bytes(data[: len(data) // 3], "cut.bvh")
