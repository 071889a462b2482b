"""``InBetweener`` on a tiny model: every method, exact SLERP keyframes (also far from the
origin and rotated), seeding, lengths, frame rates, the batch form and model loading."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from model_fixtures import FAST, STEPS, key_error, walk_motion

from ninb.errors import CheckpointError
from ninb.guidance import METHODS, GuidanceConfig
from ninb.keyframes import Keyframes
from ninb.motion import Motion
from ninb.pipeline import DEFAULT_CFG, InBetweener

FRAMES = [0, 20, 40]
STOCHASTIC = ["none", "dps", "img-geo", "img-slerp", "img", "dno", "condmdi"]


@pytest.fixture(scope="module")
def walk():
    return walk_motion()


@pytest.fixture(scope="module")
def keys(walk):
    return Keyframes.from_motion(walk, FRAMES)


def _check_motions(ms, keys, length, n):
    assert isinstance(ms, list) and len(ms) == n
    for m in ms:
        assert isinstance(m, Motion)
        sk = m.skeleton
        assert sk.names == keys.skeleton.names and np.array_equal(sk.parents, keys.skeleton.parents)
        assert np.array_equal(sk.offsets, keys.skeleton.offsets) and sk.channels == keys.skeleton.channels
        assert m.scale == keys.scale
        assert m.fps == keys.fps
        assert m.n_frames == length
        assert m.local_rot.shape == (length, keys.skeleton.n_joints, 4)
        assert np.isfinite(m.local_rot).all() and np.isfinite(m.root_pos).all()
        np.testing.assert_allclose(np.linalg.norm(m.local_rot, axis=-1), 1.0, atol=1e-4)
        assert np.isfinite(m.global_positions()).all()


def test_methods_are_the_documented_ones():
    assert set(METHODS) == {"slerp", "latent-opt", "dno", "condmdi", "tst", "mmm", "dps", "none", "img", "img-geo",
                            "img-slerp"}


@pytest.mark.parametrize("method", METHODS)
def test_every_method_runs(tiny_pipe, keys, method):
    ms = tiny_pipe.inbetween(keys, length=41, n_samples=2, method=method, steps=STEPS, seed=0, guidance=FAST)
    _check_motions(ms, keys, 41, 2)
    assert ms[0].name != ms[1].name


@pytest.mark.parametrize("method", ["img", "dps"])
def test_guided_methods_work_inside_and_after_inference_mode(tiny_pipe, keys, method):
    """Serving code often wraps calls in ``torch.inference_mode``; guidance differentiates
    through the decoder, and caches first filled under inference_mode must not poison it."""
    import torch

    kw = dict(length=41, n_samples=1, method=method, steps=STEPS, seed=3, guidance=FAST)
    from ninb.models.vae import _chain_tables

    ref = tiny_pipe.inbetween(keys, **kw)
    tiny_pipe.vae.net.__dict__.pop("_skip_cache", None)
    tiny_pipe.dit.__dict__.pop("_cast_cache", None)
    _chain_tables.cache_clear()
    with torch.inference_mode():
        tiny_pipe.vae.decode(torch.randn(2, tiny_pipe.vae.latent_dim))  # refills the caches here
        tiny_pipe.dit.cast_copy(torch.bfloat16)
        inside = tiny_pipe.inbetween(keys, **kw)
    after = tiny_pipe.inbetween(keys, **kw)
    for ms in (inside, after):
        np.testing.assert_allclose(ms[0].local_rot, ref[0].local_rot, atol=1e-5)


# --- SLERP hits its keyframes -----------------------------------------------------------------
@pytest.mark.parametrize("frames, length", [([0, 20, 40], 41), ([0, 64, 127], 128), ([5, 50], 90), ([10], 32)])
def test_slerp_hits_keyframes_exactly(tiny_pipe, walk, frames, length):
    keys = Keyframes.from_motion(walk, frames)
    (m,) = tiny_pipe.inbetween(keys, length=length, method="slerp")
    assert m.n_frames == length
    assert key_error([m], walk, frames) < 1e-5
    np.testing.assert_allclose(m.root_pos[frames], walk.root_pos[frames], atol=1e-5)


@pytest.mark.parametrize("yaw, shift", [(2.0, [40.0, 0.3, -25.0]), (-2.9, [-120.0, 0.0, 75.0]), (np.pi, [0.0, 0.0, 0.0])])
def test_slerp_hits_keyframes_far_from_origin_and_rotated(tiny_pipe, walk, yaw, shift):
    moved = walk.transformed(yaw, np.asarray(shift))
    frames = [3, 50, 110]
    keys = Keyframes.from_motion(moved, frames)
    (m,) = tiny_pipe.inbetween(keys, length=120, method="slerp")
    assert key_error([m], moved, frames) < 1e-5
    # the in-betweens stay where the keyframes are (not at the canonical origin)
    mid = m.root_pos[25]
    assert np.linalg.norm(mid[[0, 2]] - moved.root_pos[25, [0, 2]]) < 1.0


def test_slerp_in_between_is_the_interpolation(tiny_pipe, walk):
    """Halfway between two keyframes the root lies halfway between theirs."""
    keys = Keyframes.from_motion(walk, [0, 40])
    (m,) = tiny_pipe.inbetween(keys, length=41, method="slerp")
    np.testing.assert_allclose(m.root_pos[20], 0.5 * (walk.root_pos[0] + walk.root_pos[40]), atol=1e-5)


# --- seeding --------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_same_seed_same_motions(tiny_pipe, keys, method):
    a = tiny_pipe.inbetween(keys, length=41, n_samples=2, method=method, steps=STEPS, seed=123, guidance=FAST)
    b = tiny_pipe.inbetween(keys, length=41, n_samples=2, method=method, steps=STEPS, seed=123, guidance=FAST)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.local_rot, y.local_rot)
        np.testing.assert_array_equal(x.root_pos, y.root_pos)


@pytest.mark.parametrize("method", STOCHASTIC)
def test_different_seeds_differ(tiny_pipe, keys, method):
    a = tiny_pipe.inbetween(keys, length=41, n_samples=2, method=method, steps=STEPS, seed=0, guidance=FAST)
    b = tiny_pipe.inbetween(keys, length=41, n_samples=2, method=method, steps=STEPS, seed=1, guidance=FAST)
    assert np.abs(a[0].root_pos - b[0].root_pos).max() > 1e-4
    # and the samples of one call differ from each other
    assert np.abs(a[0].local_rot - a[1].local_rot).max() > 1e-4


def test_seed_none_still_runs_and_varies(tiny_pipe, keys):
    a = tiny_pipe.inbetween(keys, length=41, method="none", steps=STEPS, seed=None)
    b = tiny_pipe.inbetween(keys, length=41, method="none", steps=STEPS, seed=None)
    assert np.abs(a[0].root_pos - b[0].root_pos).max() > 1e-6


def test_seeding_does_not_touch_the_global_rng(tiny_pipe, keys):
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    tiny_pipe.inbetween(keys, length=41, method="none", steps=STEPS, seed=5)
    torch.testing.assert_close(torch.rand(3), expected)


# --- lengths and frame rates --------------------------------------------------------------------
@pytest.mark.parametrize("length", [1, 17, 41, 127, 128])
def test_lengths_up_to_the_window(tiny_pipe, walk, length):
    keys = Keyframes.from_motion(walk, [0])
    for method in ("slerp", "none"):
        ms = tiny_pipe.inbetween(keys, length=length, method=method, steps=2, seed=0)
        _check_motions(ms, keys, length, 1)


def test_keyframe_at_the_last_frame_of_a_short_length(tiny_pipe, walk):
    keys = Keyframes.from_motion(walk, [0, 63])
    (m,) = tiny_pipe.inbetween(keys, length=64, method="img", steps=STEPS, seed=0)
    assert m.n_frames == 64


@pytest.mark.parametrize("length, frames", [(100, [0, 40, 98]), (101, [0, 100]), (102, [0, 40, 100]), (200, [0, 60, 199])])
def test_60fps_input_gives_60fps_output_of_the_requested_length(tiny_pipe, walk, length, frames):
    m60 = walk.resample(60.0)
    keys = Keyframes.from_motion(m60, frames)
    for method in ("slerp", "none"):
        ms = tiny_pipe.inbetween(keys, length=length, n_samples=2, method=method, steps=STEPS, seed=0, snap_keys=True)
        _check_motions(ms, keys, length, 2)
        assert ms[0].fps == 60.0
    (s,) = tiny_pipe.inbetween(keys, length=length, method="slerp", snap_keys=True)
    even = [f for f in frames if f % 2 == 0]  # on the model's 30 fps grid
    assert key_error([s], m60, even) < 1e-5


@pytest.mark.parametrize("length", [10, 11, 40])
def test_24fps_input_gives_the_requested_length(tiny_pipe, walk, length):
    m24 = walk.resample(24.0)
    keys = Keyframes.from_motion(m24, [0, length - 1])
    (m,) = tiny_pipe.inbetween(keys, length=length, method="slerp", snap_keys=True)
    assert m.fps == 24.0 and m.n_frames == length


def test_60fps_length_limit_is_in_model_frames(tiny_pipe, walk):
    from ninb.errors import KeyframeError
    from ninb.pipeline import MAX_LENGTH

    m60 = walk.resample(60.0)
    keys = Keyframes.from_motion(m60, [0, 100])
    tiny_pipe.inbetween(keys, length=255, method="slerp")  # 254 / 2 + 1 = 128 model frames
    with pytest.raises(KeyframeError, match=f"at most {MAX_LENGTH}"):
        tiny_pipe.inbetween(keys, length=2 * MAX_LENGTH + 1, method="slerp")  # MAX_LENGTH + 1 model frames


# --- batch form ---------------------------------------------------------------------------------
def test_batch_of_two_sets_two_samples(tiny_pipe, walk):
    sets = [Keyframes.from_motion(walk, [0, 20, 40]), Keyframes.from_motion(walk.transformed(1.0, np.array([5.0, 0, 2.0])), [10, 45])]
    for method in ("slerp", "img"):
        out = tiny_pipe.inbetween_batch(sets, length=50, n_samples=2, method=method, steps=STEPS, seed=0)
        assert isinstance(out, list) and len(out) == 2
        for ms, k in zip(out, sets):
            _check_motions(ms, k, 50, 2)
        assert len({m.name for ms in out for m in ms}) == 4
    out = tiny_pipe.inbetween_batch(sets, length=50, n_samples=2, method="slerp")
    assert key_error(out[0], walk, [0, 20, 40]) < 1e-5
    g = out[1][0].global_positions()[[10, 45]]
    np.testing.assert_allclose(g, sets[1].as_motion().global_positions(), atol=1e-5)


def test_batch_matches_single_for_slerp(tiny_pipe, walk):
    k1 = Keyframes.from_motion(walk, [0, 30])
    k2 = Keyframes.from_motion(walk, [5, 25, 39])
    batch = tiny_pipe.inbetween_batch([k1, k2], length=40, method="slerp")
    single = tiny_pipe.inbetween(k2, length=40, method="slerp")
    np.testing.assert_allclose(batch[1][0].root_pos, single[0].root_pos, atol=1e-6)


# --- sample_windows -------------------------------------------------------------------------------
def test_sample_windows_shapes(tiny_pipe, walk):
    t, j = 64, walk.n_joints
    c = walk.canonicalize()
    rot = torch.tensor(c.local_rot[None, :t], dtype=torch.float32).repeat(2, 1, 1, 1)
    root = torch.tensor(c.root_pos[None, :t], dtype=torch.float32).repeat(2, 1, 1)
    mask = torch.zeros(2, t, dtype=torch.bool)
    mask[:, [0, 63]] = True
    mask[1, 30] = True
    q, r = tiny_pipe.sample_windows(rot, root, mask, method="img-geo", steps=STEPS, seed=0)
    assert q.shape == (2, t, j, 4) and r.shape == (2, t, 3)
    assert torch.isfinite(q).all() and torch.isfinite(r).all()
    q, r = tiny_pipe.sample_windows(rot, root, mask, method="slerp")
    torch.testing.assert_close(r[mask], root[mask], atol=1e-5, rtol=0)


# --- loading -------------------------------------------------------------------------------------
def test_from_pretrained_reads_the_card(tiny_pipe, tiny_model_dir):
    assert tiny_pipe.card["name"] == "tiny-test"
    assert tiny_pipe.directory == tiny_model_dir
    assert tiny_pipe.window == 128 and tiny_pipe.fps == 30.0
    assert tiny_pipe.skeleton.n_joints == walk_motion().n_joints
    assert all(not p.requires_grad for p in tiny_pipe.vae.parameters())
    assert all(not p.requires_grad for p in tiny_pipe.dit.parameters())


def test_card_guidance_defaults_are_used(tiny_model_dir, tmp_path, keys):
    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    card = json.loads((d / "model.json").read_text())
    card["guidance"] = {"geo_scale": 0.7, "guide_frac": 0.5}
    (d / "model.json").write_text(json.dumps(card))
    pipe = InBetweener.from_pretrained(d)
    assert pipe.guidance.geo_scale == 0.7 and pipe.guidance.guide_frac == 0.5
    assert pipe.guidance.window == GuidanceConfig().window
    pipe.inbetween(keys, length=41, method="img", steps=STEPS, seed=0)
    # one strict config policy: a misspelt field in the card is an error naming it, not dropped
    card["guidance"]["not_a_field"] = 1
    (d / "model.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="model.json: guidance.*not_a_field"):
        InBetweener.from_pretrained(d)


def test_card_cfg_is_each_methods_scale_when_a_call_gives_none(tiny_model_dir, tmp_path, keys):
    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    card = json.loads((d / "model.json").read_text())
    card["cfg"] = {"img": 0.5}
    (d / "model.json").write_text(json.dumps(card))
    pipe = InBetweener.from_pretrained(d)
    assert pipe.default_cfg("img") == 0.5 and pipe.default_cfg("none") == DEFAULT_CFG == 1.2
    run = lambda method, cfg: pipe.inbetween(keys, length=41, method=method, steps=STEPS, seed=3, cfg=cfg)[0]  # noqa: E731
    assert _same(run("img", None), run("img", 0.5))
    assert not _same(run("img", None), run("img", DEFAULT_CFG))
    assert _same(run("none", None), run("none", DEFAULT_CFG))
    assert not _same(run("none", None), run("none", 0.5))


def test_missing_parts_raise_checkpoint_errors(tiny_model_dir, tmp_path):
    d = tmp_path / "no_dit"
    shutil.copytree(tiny_model_dir, d)
    shutil.rmtree(d / "dit")
    with pytest.raises(CheckpointError, match="no dit/"):
        InBetweener.from_pretrained(d)
    d2 = tmp_path / "bad_json"
    shutil.copytree(tiny_model_dir, d2)
    (d2 / "model.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        InBetweener.from_pretrained(d2)
    with pytest.raises(CheckpointError, match="neither a folder nor a shipped model"):
        InBetweener.from_pretrained("no-such-model-xyz")


# --- reproducibility (docs/reproducibility.md) ---------------------------------------------------
def _same(a, b):
    return np.array_equal(a.local_rot, b.local_rot) and np.array_equal(a.root_pos, b.root_pos)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("method", ["img", "dps"])
def test_batch_invariant_sample_k_is_bit_identical_for_any_n_samples(tiny_pipe, keys, method, precision):
    kw = dict(length=41, method=method, steps=STEPS, seed=11, batch_invariant=True,
              guidance=dict(denoiser_precision=precision, eta=0.5))
    one = tiny_pipe.inbetween(keys, n_samples=1, **kw)
    four = tiny_pipe.inbetween(keys, n_samples=4, **kw)
    six = tiny_pipe.inbetween(keys, n_samples=6, **kw)
    assert _same(one[0], four[0]) and _same(four[0], six[0])
    assert all(_same(four[k], six[k]) for k in range(4))
    assert not _same(six[0], six[5])


def test_default_options_give_sample_0_bit_identical_for_1_and_4_samples(tiny_pipe, keys):
    """docs/reproducibility.md: same seed, same options, sample 0 the same bits for any n_samples."""
    kw = dict(length=41, method="img", steps=STEPS, seed=5)
    one, four = tiny_pipe.inbetween(keys, n_samples=1, **kw), tiny_pipe.inbetween(keys, n_samples=4, **kw)
    assert _same(one[0], four[0])
    assert not _same(four[0], four[1])


def test_blocks_side_by_side_give_the_bits_of_blocks_in_turn(tiny_pipe, keys, monkeypatch):
    """The default policy runs the 2-row blocks on one Python thread per core; one thread
    running them in turn (threads=1) gives the same bits, and so does a single-core machine."""
    import ninb.threads as th

    kw = dict(length=41, n_samples=5, method="img", steps=STEPS, seed=8)
    used = []
    real = th.run_parallel
    monkeypatch.setattr(th, "run_parallel", lambda tasks, workers: used.append(workers) or real(tasks, workers))
    monkeypatch.setattr(th, "usable_cores", lambda: 2)
    side = tiny_pipe.inbetween(keys, **kw)
    turn = tiny_pipe.inbetween(keys, threads=1, **kw)
    monkeypatch.setattr(th, "usable_cores", lambda: 1)
    single = tiny_pipe.inbetween(keys, **kw)
    assert used == [2, 1, 1]
    assert all(_same(a, b) and _same(a, c) for a, b, c in zip(side, turn, single))


def test_sample_k_draws_the_same_noise_for_any_n_samples(tiny_pipe, keys):
    """Without batch_invariant the noise is the same; only float rounding of the batched
    matrix kernels differs (the old shared generator gave a different sample)."""
    kw = dict(length=41, method="img", steps=STEPS, seed=11, batch_invariant=False)
    one = tiny_pipe.inbetween(keys, n_samples=1, **kw)
    four = tiny_pipe.inbetween(keys, n_samples=4, **kw)
    np.testing.assert_allclose(one[0].root_pos, four[0].root_pos, atol=1e-4)
    np.testing.assert_allclose(one[0].global_positions(), four[0].global_positions(), atol=1e-4)
    assert np.abs(four[0].root_pos - four[1].root_pos).max() > 1e-3


def test_same_thread_count_fp32_is_bit_identical(tiny_pipe, keys):
    kw = dict(length=41, n_samples=3, method="img", steps=STEPS, seed=2, guidance=dict(denoiser_precision="fp32"))
    a = tiny_pipe.inbetween(keys, threads=1, **kw)
    b = tiny_pipe.inbetween(keys, **kw)  # the policy also picks one thread for 3 rows
    assert all(_same(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("method", ["img", "dps"])
def test_sets_packed_into_shared_blocks_give_the_bits_of_each_set_alone(tiny_pipe, walk, method, monkeypatch):
    """One-sample sets with as many keys share blocks of ROW_BLOCK rows; each set's samples are
    still the bits it gets alone, whatever the other sets' key counts."""
    frames = [[0, 40], [5, 30, 45], [2, 41], [0, 20, 49], [7, 44], [1, 25, 48], [3, 39]]
    sets = [Keyframes.from_motion(walk, f) for f in frames]
    kw = dict(length=50, method=method, steps=STEPS)
    blocks = []
    real = tiny_pipe._sample_chunk
    monkeypatch.setattr(tiny_pipe, "_sample_chunk",
                        lambda kr, *a: blocks.append(int(kr.shape[0])) or real(kr, *a))
    together = tiny_pipe.inbetween_batch(sets, seeds=list(range(20, 27)), **kw)
    assert blocks == [4, 4]  # the four 2-key sets in one block, the three 3-key sets (padded) in another
    for i, k in enumerate(sets):
        assert _same(together[i][0], tiny_pipe.inbetween(k, seed=20 + i, **kw)[0]), i
    assert not _same(together[0][0], together[2][0])


def test_plan_runs_packs_rows_with_equal_token_counts():
    from ninb.scheduler import ROW_BLOCK, plan_runs

    rows = [(0, i, 0) for i in range(7)]
    runs = plan_runs(rows, True, 64, [2, 3, 2, 3, 2, 3, 2])
    assert runs == [[0, 2, 4, 6], [1, 3, 5]] and ROW_BLOCK == 4
    assert plan_runs(rows, True, 64) == [[0, 1, 2, 3], [4, 5, 6]]
    assert plan_runs(rows, False, 3) == [[0, 1, 2], [3, 4, 5], [6]]


def test_seeds_per_set_match_the_set_alone(tiny_pipe, walk):
    k1, k2 = Keyframes.from_motion(walk, [0, 40]), Keyframes.from_motion(walk, [5, 30, 45])
    kw = dict(length=50, n_samples=2, method="img", steps=STEPS, batch_invariant=True)
    both = tiny_pipe.inbetween_batch([k1, k2], seeds=[7, 9], **kw)
    alone = tiny_pipe.inbetween(k2, seed=9, **kw)
    assert all(_same(x, y) for x, y in zip(both[1], alone))
    from ninb.errors import NinbValueError

    with pytest.raises(NinbValueError, match="seeds"):
        tiny_pipe.inbetween_batch([k1, k2], seed=1, seeds=[7, 9], **kw)
    with pytest.raises(NinbValueError, match="seeds"):
        tiny_pipe.inbetween_batch([k1, k2], seeds=[7], **kw)
    with pytest.raises(NinbValueError, match=r"seeds\[1\]"):
        tiny_pipe.inbetween_batch([k1, k2], seeds=[7, "x"], **kw)


# --- bounds -------------------------------------------------------------------------------------
def test_large_requests_run_in_chunks_under_the_memory_budget(tiny_model_dir, keys, monkeypatch):
    import ninb.pipeline as pm

    pipe = InBetweener.from_pretrained(tiny_model_dir)
    pipe.memory_budget = 5 << 20  # 2 rows of the img estimate
    calls = []
    real = pm.run_method

    def spy(method, vae, dit, schedule, kb, **k):
        calls.append(kb.batch)
        return real(method, vae, dit, schedule, kb, **k)

    monkeypatch.setattr(pm, "run_method", spy)
    kw = dict(length=41, n_samples=5, method="img", steps=STEPS, seed=4, batch_invariant=False)
    chunked = pipe.inbetween(keys, **kw)
    assert calls == [2, 2, 1]
    pipe.memory_budget = pm.DEFAULT_MEMORY_BUDGET
    whole = pipe.inbetween(keys, **kw)
    assert calls[3:] == [5]
    for a, b in zip(chunked, whole):
        np.testing.assert_allclose(a.global_positions(), b.global_positions(), atol=1e-4)
    with pytest.raises(pm.NinbValueError, match=f"at most|{pm.MAX_ROWS}"):
        pipe.inbetween(keys, length=41, n_samples=10000)


def test_centimetre_keys_need_the_right_scale(tiny_pipe):
    """A centimetre file loaded at the default scale 1 is refused with the scale to use;
    loaded at that scale it runs."""
    from model_fixtures import WALK
    from ninb.errors import KeyframeError
    from ninb.io.bvh import load_bvh

    raw = load_bvh(WALK)
    with pytest.raises(KeyframeError, match="scale=0.01"):
        tiny_pipe.inbetween(Keyframes.from_motion(raw, [0, 40]), length=41, method="slerp")
    ok = load_bvh(WALK, scale=0.01)
    (m,) = tiny_pipe.inbetween(Keyframes.from_motion(ok, [0, 40]), length=41, method="slerp")
    assert m.n_frames == 41


def test_exact_post_process_hits_the_keys_and_cleanup_keeps_them(tiny_pipe, keys, walk):
    """``exact=True`` and ``cleanup="feet"`` are post-processes of any method's output."""
    plain = tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0)
    hit = tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0, exact=True)
    both = tiny_pipe.inbetween(keys, length=41, n_samples=2, method="none", steps=STEPS, seed=0, exact=True,
                               cleanup="feet")
    f = list(keys.frames)
    target = walk.global_positions()[f]
    err = lambda ms: max(np.abs(m.global_positions()[f] - target).max() for m in ms)  # noqa: E731
    assert err(plain) > 1e-3  # the tiny model alone misses them, so the test can fail
    assert err(hit) < 1e-3 and err(both) < 1e-3
    from ninb.errors import NinbValueError

    with pytest.raises(NinbValueError, match="^cleanup"):
        tiny_pipe.inbetween(keys, length=41, cleanup="hands")
    with pytest.raises(NinbValueError, match="exact"):
        tiny_pipe.inbetween(keys, length=41, exact="yes")
