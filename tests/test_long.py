"""Outputs longer than the model's window (:mod:`ninb.chaining`): the window layout and order,
seams against a synthetic window sampler, and long requests through the pipeline, the methods
and the CLI on the tiny model."""

from __future__ import annotations


import numpy as np
import pytest

from model_fixtures import FAST, SCALE, STEPS, WALK, require_fixture, walk_motion

import ninb
from ninb.chaining import MAX_LENGTH, OVERLAP, chain, plan_windows, schedule_passes
from ninb.errors import KeyframeError, NinbValueError
from ninb.guidance import METHODS
from ninb.metrics import jerk

W = 128
# IMG with one gradient step per sampling step and no final refinement: a fraction of a second
LIGHT = dict(steps=STEPS, guidance=dict(inner_steps=1, final_inner_steps=1))


def _spaced_keys(length: int, lo: int, hi: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = [0]
    while out[-1] + hi < length:
        out.append(out[-1] + int(rng.integers(lo, hi + 1)))
    return np.array(out)


# --- layout and order -----------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_windows_tile_the_request_with_one_seam_zone_between_neighbours(seed):
    rng = np.random.default_rng(seed)
    length = int(rng.integers(W + 1, 3000))
    keys = np.unique(rng.integers(0, length, int(rng.integers(1, 40))))
    st = plan_windows(keys, length, W)
    assert st[0][0] == 0 and st[-1][1] == length
    for (a, b), (c, d) in zip(st, st[1:]):
        assert b - c == OVERLAP and c > a and d > b  # exactly one seam zone, moving forward
    inner = st[1:-1]
    assert all(2 * OVERLAP + 1 <= b - a <= W for a, b in inner)
    assert all(OVERLAP + 1 <= b - a <= W for a, b in (st[0], st[-1]))
    # coverage: every frame lies in one window, or two inside a seam zone
    count = np.zeros(length, int)
    for a, b in st:
        count[a:b] += 1
    assert count.min() == 1 and count.max() == 2 and (count == 2).sum() == OVERLAP * (len(st) - 1)


def test_seams_sit_on_keys_and_gaps_wider_than_a_window_get_a_short_window_then_a_full_one():
    keys = np.arange(0, 1000, 100)
    st = plan_windows(keys, 1000, W)
    for (_, b), (c, _) in zip(st, st[1:]):
        assert ((keys >= c) & (keys < b)).sum() == 1  # a key in every seam zone
    st = plan_windows(np.array([0, 137, 300]), 301, W)
    # no window can hold both 0 and 137: a short one around 0, then one across the gap that
    # ends with its seam zone on 137
    assert st[0][1] - st[0][0] <= 2 * OVERLAP + 1
    assert any(b - c == OVERLAP and c <= 137 < b and b - a == W for (a, b), (c, _) in zip(st[1:], st[2:]))


@pytest.mark.parametrize("seed", range(8))
def test_passes_never_hold_two_neighbours_and_start_from_keyed_windows(seed):
    rng = np.random.default_rng(seed)
    has = (rng.random(int(rng.integers(1, 30))) < 0.5).tolist()
    has[int(rng.integers(len(has)))] = True
    passes = schedule_passes(has)
    when = {}
    for p, ws in enumerate(passes):
        for w in ws:
            assert w not in when
            when[w] = p
    assert sorted(when) == list(range(len(has)))
    for w, p in when.items():
        assert when.get(w + 1) != p and when.get(w - 1) != p
        # a window goes once it holds keys or a neighbour is finished
        assert has[w] or any(when.get(n, p) < p for n in (w - 1, w + 1))
    if all(has):
        assert len(passes) == min(2, len(has))
    with pytest.raises(KeyframeError):
        schedule_passes([False, False])


@pytest.mark.parametrize("seed", range(8))
def test_a_short_window_is_never_sampled_after_both_its_neighbours(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 30))
    has = (rng.random(n) < 0.7).tolist()
    short = [bool(i % 2 == 1 and rng.random() < 0.5) for i in range(n)]  # never two side by side
    when = {w: p for p, ws in enumerate(schedule_passes(has, short)) for w in ws}
    for i in range(1, n - 1):
        if short[i]:
            assert when[i] < max(when[i - 1], when[i + 1])


def test_sampler_calls_do_not_grow_with_the_length_and_windows_grow_linearly():
    counts = {}
    drawn = _spaced_keys(2048, 60, 150, seed=3)
    for length in (1024, 2048):
        keys = drawn[drawn < length]
        st = plan_windows(keys, length, W)
        has = [bool(((keys >= a) & (keys < b)).any()) for a, b in st]
        counts[length] = (len(st), len(schedule_passes(has)))
    assert counts[1024][1] == counts[2048][1] == 2
    assert counts[2048][0] <= 2.2 * counts[1024][0]
    assert counts[1024][0] <= 2 * 1024 / (W - OVERLAP)  # at most twice the fixed-stride count


# --- seams, against a synthetic window sampler -------------------------------------------------
def _truth(length: int):
    """A smooth long motion: a constant pose turning slowly, its root on a gentle wave."""
    sk = walk_motion().skeleton
    t = np.arange(length, dtype=np.float64)
    rot = np.tile(walk_motion().local_rot[0], (length, 1, 1))
    half = 0.004 * t / 2
    rot[:, 0] = np.stack([np.zeros_like(t), np.sin(half), np.zeros_like(t), np.cos(half)], -1)
    root = np.stack([0.02 * t, 0.9 + 0.05 * np.sin(2 * np.pi * t / 90), 0.01 * t], -1)
    return sk, rot, root


def _synthetic_sampler(keys_frames, length, rot, root, honour_context=True, offsets=True):
    """Windows of the true motion, each off by its own constant root offset (0.3 m scale)
    unless finished neighbours' poses are among its keys: then it takes their offset on that
    side (a smootherstep between two sides), as a model guided to its context would."""
    st = plan_windows(keys_frames, length, W)
    user = set(np.asarray(keys_frames).tolist())
    rng = np.random.default_rng(0)
    own = rng.normal(0, 0.3, (len(st), 3)) if offsets else np.zeros((len(st), 3))
    calls = []

    def sample(jobs):
        calls.append(len(jobs))
        out = []
        for j in jobs:
            a, b = st[j.window]
            t = np.arange(W)
            g = np.minimum(a + t, length - 1)
            ctx = [f for f in j.keys.frames.tolist() if a + f not in user] if honour_context else []
            res = {f: j.keys.root_pos[list(j.keys.frames).index(f)] - root[a + f] for f in ctx}
            left = [res[f] for f in res if f < OVERLAP]
            right = [res[f] for f in res if f >= b - a - OVERLAP]
            if left and right:
                x = np.clip((t - (OVERLAP - 1)) / max(1, b - a - 2 * OVERLAP + 1), 0, 1)[:, None]
                off = np.mean(left, 0) + (np.mean(right, 0) - np.mean(left, 0)) * x ** 3 * (x * (6 * x - 15) + 10)
            elif left or right:
                off = np.broadcast_to(np.mean(left or right, 0), (W, 3))
            else:
                off = np.broadcast_to(own[j.window], (W, 3))
            out.append((rot[g], root[g] + off))
        return out

    return sample, st, calls


def _seam_ratio(pos_root: np.ndarray, st) -> float:
    jk = jerk(pos_root[None, :, None, :])[0]
    mask = np.zeros(len(jk), bool)
    for a, _ in st[1:]:
        mask[max(0, a - 3):a + OVERLAP] = True
    return float(jk[mask].mean() / jk[~mask].mean())


def test_stitching_reproduces_windows_that_agree():
    length = 700
    sk, rot, root = _truth(length)
    frames = _spaced_keys(length, 60, 150, seed=1)
    keys = ninb.Keyframes(sk, frames, rot[frames], root[frames])
    sample, st, calls = _synthetic_sampler(frames, length, rot, root, offsets=False)
    q, r = chain([keys], length, W, sample)
    assert q.shape == (1, length, sk.n_joints, 4) and r.shape == (1, length, 3)
    np.testing.assert_allclose(r[0], root, atol=1e-12)
    np.testing.assert_allclose(np.abs((q[0] * rot).sum(-1)), 1.0, atol=1e-12)  # same rotations
    assert calls == [len(ws) for ws in schedule_passes([True] * len(st))]


def test_seams_are_as_smooth_as_the_windows_when_the_later_window_follows_its_context():
    length = 900
    sk, rot, root = _truth(length)
    frames = _spaced_keys(length, 60, 150, seed=2)
    keys = ninb.Keyframes(sk, frames, rot[frames], root[frames])
    sample, st, _ = _synthetic_sampler(frames, length, rot, root)
    r = chain([keys], length, W, sample)[1][0]
    assert _seam_ratio(r, st) <= 1.2
    step = np.linalg.norm(np.diff(r - root, axis=0), axis=-1)  # per-frame change of the windows' offsets
    seam = np.zeros(len(step), bool)
    for a, _ in st[1:]:
        seam[a - 1:a + OVERLAP] = True
    assert step[seam].max() <= step[~seam].max() + 1e-12
    # the control: windows that ignore their context leave jumps the cross-fade only smears
    sample, st, _ = _synthetic_sampler(frames, length, rot, root, honour_context=False)
    assert _seam_ratio(chain([keys], length, W, sample)[1][0], st) > 5


def test_chain_checks_its_sampler_and_arguments():
    length = 300
    sk, rot, root = _truth(length)
    keys = ninb.Keyframes(sk, [0, 150], rot[[0, 150]], root[[0, 150]])
    with pytest.raises(NinbValueError, match="sample"):
        chain([keys], length, W, lambda jobs: [])
    with pytest.raises(KeyframeError, match="length"):
        chain([keys], MAX_LENGTH + 1, W, lambda jobs: [])
    with pytest.raises(NinbValueError, match="context"):
        chain([keys], length, W, lambda jobs: [], context=0)
    with pytest.raises(NinbValueError, match="overlap"):
        plan_windows(np.array([0]), 300, W, overlap=64)


# --- through the pipeline (tiny model) ----------------------------------------------------------
@pytest.fixture(scope="module")
def walk():
    return walk_motion()


def test_long_outputs_have_the_length_and_pass_through_the_keys(tiny_pipe, walk):
    for length, frames in ((129, [0, 40, 128]), (2048, [0, 40, 100, 190, 279])):
        keys = ninb.Keyframes.from_motion(walk, frames)
        out = tiny_pipe.inbetween(keys, length=length, method="slerp", seed=0)[0]
        assert out.n_frames == length and out.fps == walk.fps and out.skeleton.names == walk.skeleton.names
        np.testing.assert_allclose(out.global_positions()[keys.frames], walk.global_positions()[keys.frames], atol=1e-5)
    keys = ninb.Keyframes.from_motion(walk, [0, 40, 100, 190, 279])
    out = tiny_pipe.inbetween(keys, length=400, method="img", seed=0, n_samples=2, exact=True, **LIGHT)
    assert [m.n_frames for m in out] == [400, 400]
    for m in out:  # the tiny model misses keys by far more; exact=True meets them on long outputs too
        err = np.linalg.norm(m.global_positions()[keys.frames] - walk.global_positions()[keys.frames], axis=-1)
        assert err.max() < 1e-3
        assert np.isfinite(m.local_rot).all()


def test_long_outputs_at_another_frame_rate(tiny_pipe, walk):
    m60 = walk.resample(60.0)
    keys = ninb.Keyframes.from_motion(m60, [0, 200, 400, 558])
    out = tiny_pipe.inbetween(keys, length=700, method="slerp", seed=0)[0]  # 350 model frames
    assert out.n_frames == 700 and out.fps == pytest.approx(60.0)
    np.testing.assert_allclose(out.global_positions()[keys.frames], m60.global_positions()[keys.frames], atol=1e-5)


def test_each_sample_of_a_long_request_is_its_own_and_does_not_depend_on_the_call(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 100, 250])
    other = ninb.Keyframes.from_motion(walk, [10, 150, 260])
    kw = dict(length=270, method="img", **LIGHT)
    one = tiny_pipe.inbetween(keys, n_samples=1, seed=5, **kw)[0]
    three = tiny_pipe.inbetween(keys, n_samples=3, seed=5, **kw)
    assert np.array_equal(one.local_rot, three[0].local_rot) and np.array_equal(one.root_pos, three[0].root_pos)
    assert not np.allclose(three[0].root_pos, three[1].root_pos, atol=1e-3)
    assert not np.allclose(three[1].root_pos, three[2].root_pos, atol=1e-3)
    both = tiny_pipe.inbetween_batch([other, keys], seeds=[9, 5], **kw)
    assert np.array_equal(both[1][0].root_pos, one.root_pos)  # set 1 alone with its seed
    again = tiny_pipe.inbetween(other, seed=9, **kw)[0]
    assert np.array_equal(both[0][0].local_rot, again.local_rot)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_and_the_feet_cleanup_run_on_long_requests(tiny_pipe, walk, method):
    keys = ninb.Keyframes.from_motion(walk, [0, 60, 150])
    out = tiny_pipe.inbetween(keys, length=160, method=method, seed=1, cleanup="feet", steps=STEPS, guidance=dict(FAST, inner_steps=1, final_inner_steps=1))[0]
    assert out.n_frames == 160
    assert np.isfinite(out.local_rot).all() and np.isfinite(out.root_pos).all()


def test_a_stretch_without_keys_continues_as_free_motion(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 10])
    out = tiny_pipe.inbetween(keys, length=500, method="img", seed=0, **LIGHT)[0]
    assert out.n_frames == 500 and np.isfinite(out.root_pos).all()


def test_partial_keys_and_root_paths_chain_too(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 90, 200, 279], joints=["Hips", "Foot_L", "Foot_R"])
    out = tiny_pipe.inbetween(keys, length=320, method="img", seed=0, **LIGHT)[0]
    assert out.n_frames == 320 and np.isfinite(out.root_pos).all()
    path = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[:260])
    out = tiny_pipe.inbetween(path, length=260, method="img", seed=0, exact=True, **LIGHT)[0]
    np.testing.assert_allclose(out.root_pos, walk.root_pos[:260], atol=1e-6)


def test_bad_lengths_raise_typed_errors_naming_length(tiny_pipe, walk):
    keys = ninb.Keyframes.from_motion(walk, [0, 20])
    for bad in (MAX_LENGTH + 1, 10**30):
        with pytest.raises(KeyframeError, match=r"length.*at most 4096"):
            tiny_pipe.inbetween(keys, length=bad, method="slerp")
    m60 = walk.resample(60.0)
    with pytest.raises(KeyframeError, match=r"length: 8193 frames at 60 fps is 4,097"):
        tiny_pipe.inbetween(ninb.Keyframes.from_motion(m60, [0, 20]), length=8193, method="slerp")
    tiny_pipe.inbetween(keys, length=MAX_LENGTH, method="slerp")  # the limit itself is fine
    with pytest.raises(NinbValueError, match="n_samples"):
        tiny_pipe.inbetween(keys, length=MAX_LENGTH, n_samples=200, method="slerp")
    for bad in (0, -5, 1.5, True):
        with pytest.raises(KeyframeError, match="length"):
            tiny_pipe.inbetween(keys, length=bad, method="slerp")


def test_cli_writes_long_outputs_and_refuses_lengths_beyond_the_limit(tiny_model_dir, tmp_path, capsys):
    from ninb.cli import main

    src = require_fixture(WALK)
    base = ["inbetween", str(src), "--scale", str(SCALE), "--frames", "0,100,279", "--samples", "1",
            "--method", "slerp", "--model", str(tiny_model_dir), "--quiet"]
    assert main(base + ["--length", "900", "--out", str(tmp_path / "o")]) == 0
    files = sorted((tmp_path / "o").glob("*.bvh"))
    assert len(files) == 1 and ninb.load_bvh(files[0], scale=SCALE).n_frames == 900
    capsys.readouterr()
    for length, words in (("5000", "at most 4096"), ("0", "--length")):
        assert main(base + ["--length", length, "--out", str(tmp_path / f"bad{length}")]) == 2
        err = capsys.readouterr().err
        assert "error:" in err and words in err and "Traceback" not in err, err
