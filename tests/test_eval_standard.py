"""The evaluation protocol's scoring and tasks: FID/KID behave as their closed forms say, skating follows the
rest height, padded frames are masked, conditions go through inbetween_batch's canonicalisation,
tasks shard into a partition whose seeds do not depend on the shard."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from model_fixtures import STEPS, walk_motion

from ninb.contacts import FootCalibration, skating_ratio
from ninb.errors import NinbValueError
from ninb.eval.merge import _jerk_curve
from ninb.eval.reference import load_reference, valid_jerk_mean
from ninb.eval.scores import fid, kid
from ninb.eval.protocol import _arrays, _refine, _sample, build_conditions, score_windows, spread_records
from ninb.eval.tasks import (ProtocolParams, build_tasks, chunk_windows, parse_shard, sampling_task,
                             sampling_tasks, shard_tasks, task_cost, window_seeds)
from ninb.models.hub import resolve_model_dir


# --- FID / KID -----------------------------------------------------------------------------------
def test_fid_matches_the_closed_form_of_two_gaussians():
    rng = np.random.default_rng(0)
    mu, s1, s2 = np.array([1.0, -2.0, 0.5]), np.array([1.0, 2.0, 0.5]), np.array([0.5, 1.0, 1.5])
    a = rng.normal(size=(40_000, 3)) * s1
    b = mu + rng.normal(size=(40_000, 3)) * s2
    want = float(mu @ mu + ((s1 - s2) ** 2).sum())  # diagonal covariances: |mu|^2 + sum (s1 - s2)^2
    assert fid(a, b) == pytest.approx(want, rel=0.03)


def test_real_vs_real_fid_is_biased_by_the_sample_size_and_kid_is_not():
    rng = np.random.default_rng(1)
    e = 16
    ref = rng.normal(size=(4000, e))
    stats = (np.zeros(e), np.eye(e))
    f = {n: np.mean([fid(rng.normal(size=(n, e)), stats) for _ in range(10)]) for n in (32, 512)}
    k = {n: np.mean([kid(rng.normal(size=(n, e)), ref, 10, 1000, seed=i)[0] for i in range(10)]) for n in (32, 512)}
    assert f[32] > 4 * f[512] > 0  # FID of same-distribution sets falls with N
    # KID is unbiased: ~0 for the same distribution at either size (its scale: a 0.5-sigma shift)
    shifted = kid(rng.normal(size=(512, e)) + 0.5, ref, 10, 1000)[0]
    assert abs(k[32]) < 0.1 * shifted and abs(k[512]) < 0.1 * shifted


def test_kid_subset_sums_match_mmd_of_each_subset(monkeypatch):
    """The indicator-vector kernel sums give each subset's own unbiased MMD² (the slow path)."""
    from ninb.eval import scores

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 8)), rng.normal(size=(70, 8)) + 0.3
    fast = kid(a, b, n_subsets=7, subset_size=20, seed=5)
    picks = np.random.default_rng(5)
    draws = [(picks.choice(50, 20, replace=False), picks.choice(70, 20, replace=False)) for _ in range(7)]
    each = [scores.mmd2_unbiased(a[i], b[j]) for i, j in draws]
    np.testing.assert_allclose(fast, (np.mean(each), np.std(each)), rtol=1e-10)
    monkeypatch.setattr(scores, "KERNEL_CACHE_ENTRIES", 0)  # too large for the full kernels
    np.testing.assert_allclose(kid(a, b, n_subsets=7, subset_size=20, seed=5), fast, rtol=1e-10)


def test_kid_rejects_bad_input():
    with pytest.raises(NinbValueError, match="n_subsets"):
        kid(np.zeros((4, 2)), np.zeros((4, 2)), n_subsets=0)
    with pytest.raises(NinbValueError, match="at least 2"):
        kid(np.zeros((1, 2)), np.zeros((4, 2)))


# --- shipped reference statistics and calibrated metrics ------------------------------------------
@pytest.fixture(scope="module")
def ref():
    return load_reference(resolve_model_dir("bandai-small", "evaluator"))


def test_shipped_reference_is_the_training_split(ref):
    assert ref.meta["split"] == "train" and ref.meta["windows"] > 1000
    assert ref.mean.shape == (256,) and ref.cov.shape == (256, 256) and ref.kid_sample.shape[1] == 256
    toes = [ref.calibration.names.index(n) for n in ref.calibration.distal]
    assert np.allclose(ref.calibration.rest_height[toes], 0.0425, atol=0.003)  # toes rest ~4.25 cm up


def _sliding_toes(skeleton, height: float, speed: float = 1.0, t: int = 40) -> np.ndarray:
    pos = np.zeros((1, t, skeleton.n_joints, 3))
    pos[..., 1] = 1.0
    for n in ("Toes_L", "Toes_R"):
        j = skeleton.names.index(n)
        pos[0, :, j, 1] = height
        pos[0, :, j, 0] = np.arange(t) * speed / 30.0
    return pos


def test_skating_thresholds_follow_the_rest_height(ref):
    from ninb.motion import Skeleton
    from ninb.models.evaluator import Evaluator

    sk = Evaluator.from_pretrained(resolve_model_dir("bandai-small", "evaluator")).skeleton
    assert isinstance(sk, Skeleton)
    cal = ref.calibration
    rest = float(cal.rest_height[cal.names.index("Toes_L")])
    kw = dict(preset="paper", fps=30.0, skeleton=sk)
    assert skating_ratio(_sliding_toes(sk, rest + 0.01), cal, **kw)[0] > 0.9  # 1 cm above rest: grounded, sliding
    assert skating_ratio(_sliding_toes(sk, rest + 0.05), cal, **kw)[0] == 0.0  # 5 cm above rest: in the air
    raised = FootCalibration(cal.names, cal.rest_height + 0.10, cal.margin, cal.up_axis, cal.distal)
    assert skating_ratio(_sliding_toes(sk, rest + 0.11), raised, **kw)[0] > 0.9  # the threshold moved with it
    assert skating_ratio(_sliding_toes(sk, rest + 0.01, speed=0.0), cal, **kw)[0] == 0.0  # planted, not sliding


def test_padded_frames_are_masked(ref, tiny_pipe):
    """Frames past ``valid`` change neither jerk, MPJPE, skating nor the jerk curve."""
    rng = np.random.default_rng(0)
    sk = tiny_pipe.skeleton
    m = walk_motion().slice(0, 64)
    rot = np.repeat(m.local_rot[None].astype(np.float32), 2, 0)
    root = np.repeat(m.root_pos[None].astype(np.float32), 2, 0)
    from ninb.eval.windows import window_positions

    gt = window_positions(rot, root, torch.tensor(sk.offsets, dtype=torch.float32), sk.parents).astype(np.float64)
    mask = np.zeros((2, 64), bool)
    mask[:, [0, 30]] = True
    valid = np.array([40, 40])
    a = score_windows(tiny_pipe_evaluator(sk), ref, sk, rot, root, gt, mask, valid)
    rot2, root2 = rot.copy(), root.copy()
    root2[:, 40:] += rng.normal(size=(2, 24, 3)).astype(np.float32)  # garbage in the padded tail
    b = score_windows(tiny_pipe_evaluator(sk), ref, sk, rot2, root2, gt, mask, valid)
    for k in ("mpjpe", "keyframe_error", "skate_paper", "skate_condmdi"):
        np.testing.assert_allclose(a[k], b[k], atol=1e-9, err_msg=k)
    np.testing.assert_allclose(_jerk_curve(a["jerk"], valid)[:37], _jerk_curve(b["jerk"], valid)[:37], atol=1e-6)
    assert np.isnan(_jerk_curve(a["jerk"], valid)[37:]).all()
    s1, c1 = valid_jerk_mean(gt, valid)
    assert c1 == 2 * 37 and s1 > 0


def test_pad_tails_repeats_the_last_real_frame_as_the_data_does():
    from ninb.eval.protocol import pad_tails

    rng = np.random.default_rng(0)
    rot, root = rng.normal(size=(3, 10, 2, 4)), rng.normal(size=(3, 10, 3))
    q, r = pad_tails(rot, root, np.array([10, 4, 1]))
    np.testing.assert_array_equal(q[0], rot[0])  # a full window is untouched
    np.testing.assert_array_equal(q[1, :4], rot[1, :4])
    assert (q[1, 4:] == rot[1, 3]).all() and (r[1, 4:] == root[1, 3]).all()
    assert (r[2] == root[2, 0]).all()
    assert not np.array_equal(rot[1, 4:], q[1, 4:])  # the input is not changed in place


_EVAL = {}


def tiny_pipe_evaluator(sk):
    """An untrained evaluator of the tiny model's skeleton (the masking test needs only its shapes)."""
    from ninb.models.evaluator import Evaluator, EvaluatorConfig

    if "e" not in _EVAL:
        torch.manual_seed(0)
        _EVAL["e"] = Evaluator(EvaluatorConfig(n_joints=sk.n_joints, n_content=2, n_style=2, widths=[8], strides=[2], embed_dim=4,
                                               window=64), sk).eval()
    return _EVAL["e"]


def test_spread_ratio_is_one_for_samples_as_spread_as_their_error():
    rng = np.random.default_rng(0)
    c, s, t = 3, 4, 10
    gt = np.zeros((c, t, 2, 3))
    pos = rng.normal(size=(c * s, t, 2, 3)) * 0.1
    mask = np.zeros((c, t), bool)
    mask[:, 0] = True
    pair, to_gt = spread_records(pos, gt, mask, np.full(c, t), s)
    # two iid samples are sqrt(2) further apart than either is from the mean (= gt here)
    assert pair.mean() / to_gt.mean() == pytest.approx(np.sqrt(2), rel=0.1)
    collapsed = np.repeat(pos[::s], s, 0)
    pair, to_gt = spread_records(collapsed, gt, mask, np.full(c, t), s)
    assert pair.mean() == 0.0 and to_gt.mean() > 0  # over-confident: spread ratio 0


# --- conditions posed the user's way ---------------------------------------------------------------
def _windows(n=3, t=128):
    walk = walk_motion()
    starts = [0, 40, 90][:n]
    rot = np.stack([walk.slice(s, s + t).canonicalize().local_rot for s in starts]).astype(np.float32)
    root = np.stack([walk.slice(s, s + t).canonicalize().root_pos for s in starts]).astype(np.float32)
    mask = np.zeros((n, t), bool)
    for i, fr in enumerate(([60, 80, 100], [5, 64, 127], [0, 127])[:n]):
        mask[i, fr] = True
    return rot, root, mask


def test_conditions_go_through_inbetween_batch_canonicalisation(tiny_pipe):
    rot, root, mask = _windows()
    keys = build_conditions(rot, root, mask, tiny_pipe.skeleton)
    grids = [np.flatnonzero(m) for m in mask]
    crot, croot, cmask, _ = tiny_pipe._canonical_batch(keys, grids)
    for i, k in enumerate(keys):
        first = int(grids[i][0])
        assert np.allclose(croot[i, first, [0, 2]].numpy(), 0.0, atol=1e-5)  # first key at the origin
        want = k.as_motion().transformed(*k.as_motion().canonical_transform(0))
        np.testing.assert_allclose(croot[i, grids[i]].numpy(), want.root_pos, atol=1e-5)
        np.testing.assert_allclose(np.abs(crot[i, grids[i]].numpy()), np.abs(want.local_rot), atol=1e-5)
        assert bool(cmask[i, grids[i]].all()) and int(cmask[i].sum()) == len(grids[i])
    # the old frame-0 placement told the model where frame 0 was: window 0's first key (frame 60) is away
    assert np.linalg.norm(root[0, 60, [0, 2]]) > 0.3


def test_protocol_samples_are_inbetween_batch_samples(tiny_pipe):
    rot, root, mask = _windows(2)
    p = ProtocolParams(steps=STEPS, refine_steps=2)
    keys = build_conditions(rot, root, mask, tiny_pipe.skeleton)
    seeds = window_seeds([4, 9], "random5", 0, p)
    outs = _sample(tiny_pipe, keys, 1, "img", p, seeds, 128)
    q, r = _arrays(outs)
    ms = tiny_pipe.inbetween_batch(keys, length=128, method="img", steps=STEPS, seeds=seeds, batch_invariant=False, guidance=dict(final_inner_steps=None, refine_steps=0, denoiser_precision="fp32"))
    np.testing.assert_array_equal(q[1], ms[1][0].local_rot.astype(np.float32))
    np.testing.assert_array_equal(r[0], ms[0][0].root_pos.astype(np.float32))
    # the refine rows are the public post-process of these very samples
    ref = _refine(tiny_pipe, keys, outs, p)
    direct = tiny_pipe.refine_batch(keys, ms, steps=2)
    np.testing.assert_array_equal(ref[1][0].root_pos, direct[1][0].root_pos)
    assert not np.array_equal(ref[1][0].root_pos, outs[1][0].root_pos)
    # world-space outputs pass near the world-space keys (not the canonical ones)
    assert np.linalg.norm(r[0, 80, [0, 2]] - root[0, 80, [0, 2]]) < np.linalg.norm(root[0, 80, [0, 2]]) + 0.5
    # the default variant is a user's call with the model's defaults: its own samples, the same seeds
    user = tiny_pipe.inbetween_batch(keys, length=128, seeds=seeds, batch_invariant=False)
    default = _sample(tiny_pipe, keys, 1, "img", p, seeds, 128, "default")
    np.testing.assert_array_equal(default[1][0].local_rot, user[1][0].local_rot)
    assert not np.array_equal(default[1][0].local_rot, outs[1][0].local_rot)


# --- tasks and shards ------------------------------------------------------------------------------
def test_shards_partition_the_tasks_and_seeds_do_not_depend_on_chunks():
    p = ProtocolParams(repeats=2, chunk=5, subset_windows=7, mm_conditions=3)
    tasks = build_tasks(["random5", "startend2"], ["real", "slerp", "dno", "img"], 23, p)
    ids = [t.id for t in tasks]
    assert len(set(ids)) == len(ids)
    shards = [shard_tasks(tasks, (i, 3)) for i in (1, 2, 3)]
    assert sorted(t.id for s in shards for t in s) == sorted(ids)
    balanced = [shard_tasks(tasks, (i, 3), 23, p) for i in (1, 2, 3)]  # by estimated cost
    assert sorted(t.id for s in balanced for t in s) == sorted(ids)
    loads = [sum(task_cost(t, 23, p) for t in s) for s in balanced]
    assert max(loads) - min(loads) <= max(task_cost(t, 23, p) for t in tasks)  # within one task of even
    dno = sorted({int(w) for t in tasks if t.method == "dno" and t.part != "mm" for w in chunk_windows(t, 23, p)})
    assert len(dno) == 7  # the stated subset
    img = np.concatenate([chunk_windows(t, 23, p) for t in tasks
                          if (t.method, t.variant, t.repeat, t.setting) == ("img", "paper", 0, "random5") and t.part != "mm"])
    assert img.tolist() == list(range(23))
    assert window_seeds([3, 4], "random5", 0, p) == window_seeds([0, 1, 2, 3, 4], "random5", 0, p)[3:]
    assert not any(t.method == "real" and t.variant == "refine" for t in tasks)
    assert not any(t.part == "mm" and t.method in ("real", "slerp") for t in tasks)
    # DNO: dno_repeats repeats, no multimodality by default
    assert {t.repeat for t in tasks if t.method == "dno"} == {0} and not any(t.method == "dno" and t.part == "mm" for t in tasks)
    # a shard samples each paper and default task once; a refine sibling is scored from its paper samples
    runs = sampling_tasks(tasks)
    assert {t.variant for t in runs} == {"paper", "default"}
    assert len(runs) == sum(t.variant != "refine" for t in tasks)
    assert {sampling_task(t).id for t in tasks} == {t.id for t in runs}
    # the default variant: every method with options, not the real windows or slerp
    assert {t.method for t in tasks if t.variant == "default"} == {"dno", "img"}


@pytest.mark.parametrize("bad", ["0/2", "3/2", "1-2", "a/b"])
def test_bad_shard_is_refused(bad):
    with pytest.raises(NinbValueError, match="--shard"):
        parse_shard(bad)


def test_locomotion_keyframe_error_is_the_mean_over_that_subset(ref):
    from ninb.eval.merge import aggregate_cell

    rng = np.random.default_rng(0)
    n, t = 12, 128
    rec = {"windows": np.arange(n), "embedding": rng.normal(size=(n, 256)).astype(np.float32),
           "content_logits": rng.normal(size=(n, 5)).astype(np.float32), "jerk": rng.random((n, t - 3)),
           "valid": np.full(n, t), "keyframe_error": np.arange(n, dtype=float), "mpjpe": np.ones(n),
           "skate_paper": np.zeros(n), "skate_condmdi": np.zeros(n)}
    loco = np.zeros(n, bool)
    loco[[1, 4, 9]] = True
    p = ProtocolParams(kid_subsets=2, kid_subset_size=8, diversity_pairs=4)
    out = aggregate_cell([rec], None, ref, np.full(n, -1), p, None, seed=0, locomotion=loco)
    assert out["keyframe_error_locomotion"] == pytest.approx((1 + 4 + 9) / 3)
    assert out["keyframe_error"] == pytest.approx(np.arange(n).mean())
    assert "keyframe_error_locomotion" not in aggregate_cell([rec], None, ref, np.full(n, -1), p, None, seed=0)


# --- merging runs ------------------------------------------------------------------------------


MERGE_PARAMS = {"n_windows": 5, "repeats": 1, "steps": 2, "mm_conditions": 2, "mm_samples": 2, "chunk": 3}


def test_a_later_run_with_other_methods_merges_into_the_same_table(small_model, tmp_path):
    """A baseline added later (a second run, other methods, same conditions) gives the rows it
    would have given in one run, and may run fewer or more repeats; a run that differs in
    anything else is refused."""
    from ninb.errors import NinbError
    from ninb.eval.merge import merge_shards
    from ninb.eval.protocol import run_protocol

    model, data, (pipe, ev) = small_model

    def run(name, methods, settings=("random5",), **params):
        run_protocol(pipe, ev, model / "evaluator", data, tmp_path / f"{name}.json", settings=list(settings),
                     methods=methods, variants=("paper",), params={**MERGE_PARAMS, **params})
        return tmp_path / f"{name}.json"

    one = merge_shards([run("all", ["real", "slerp", "none"])])["settings"]["random5"]
    first, later = run("first", ["real", "slerp"]), run("later", ["slerp", "none"])
    both = merge_shards([first, later])
    assert list(both["settings"]["random5"]) == ["real", "slerp", "none"]
    assert both["settings"]["random5"] == one  # the same seeds and conditions, so the same scores
    cell = one["none"]  # the spread ratio comes with its bootstrap interval over the conditions
    assert cell["spread_ratio_lo"]["mean"] <= cell["spread_ratio"]["mean"] <= cell["spread_ratio_hi"]["mean"]
    assert both["config"]["methods"] == ["real", "slerp", "none"] and len(both["config"]["fingerprints"]) == 2
    assert both["repeats"]["random5"] == {"real": 1, "slerp": 1, "none": 1}
    # no protocol cfg: each method sampled at the model's scale, recorded per method and in the table
    assert both["config"]["cfg_by_method"] == {"slerp": pipe.default_cfg("slerp"), "none": pipe.default_cfg("none")}
    twice = merge_shards([first, run("twice", ["none"], repeats=2)])  # a costly row may run fewer repeats
    assert twice["repeats"]["random5"]["none"] == 2 and twice["repeats"]["random5"]["slerp"] == 1
    from ninb.eval.report import render_report
    table = render_report(twice)
    assert "| Method | R |" in table and "| 2 |" in table  # the table says each row's repeats
    assert f"cfg the model's per method (slerp {pipe.default_cfg('slerp'):g}, none" in table
    with pytest.raises(NinbError, match="method none sampled at cfg"):  # the card's scale changed between runs
        pipe.cfg_defaults["none"] = 0.5
        try:
            merge_shards([later, run("rescaled", ["none"])])
        finally:
            del pipe.cfg_defaults["none"]
    with pytest.raises(NinbError, match="differ in more than their methods"):
        merge_shards([first, run("other", ["none"], settings=("startend2",))])
    with pytest.raises(NinbError, match="differ in more than their methods"):
        merge_shards([first, run("steps", ["none"], steps=3)])


def test_default_rows_are_the_users_call_beside_the_paper_rows(small_model, tmp_path):
    """``--variants default`` adds a row per method as a user runs it (the model card's sampler,
    scale and guidance) beside the protocol's row, on the same windows, keys and seeds."""
    from ninb.eval.merge import merge_shards
    from ninb.eval.protocol import run_protocol
    from ninb.eval.report import render_report

    model, data, (pipe, ev) = small_model
    out = tmp_path / "default.json"
    run_protocol(pipe, ev, model / "evaluator", data, out, settings=["random5"], methods=["real", "slerp", "none"],
                 variants=("paper", "default"), params=MERGE_PARAMS)
    doc = merge_shards([out])
    rows = doc["settings"]["random5"]
    assert list(rows) == ["real", "slerp", "none", "none (default)"]
    # 2 protocol steps against the card's sampler: other samples, so other scores
    assert rows["none (default)"]["keyframe_error"] != rows["none"]["keyframe_error"]
    table = render_report(doc)
    assert "| Ours w/o IMG, the model's defaults |" in table and "the method as a user calls it" in table


def test_padded_test_windows_get_keys_on_real_frames_only(small_model, tmp_path):
    """Through ``run_protocol``: the Start/End end keys of a window cut from a short clip are its
    last real frames (not the repeated pose of its padded tail); ``keys_on_real_frames=False``
    gives the frame-127 keys of before."""
    import shutil

    from safetensors.torch import load_file, save_file

    from ninb.eval.protocol import run_protocol, split_windows

    model, data, (pipe, ev) = small_model
    padded = tmp_path / "data"
    shutil.copytree(data, padded)
    arr = load_file(str(padded / "test.safetensors"))
    valid = arr["valid"].clone()
    sel = split_windows(len(valid), MERGE_PARAMS["n_windows"], ProtocolParams())
    valid[sel[1]], valid[sel[3]] = 70, 90
    for b in (sel[1], sel[3]):  # as `ninb data prepare` pads a short clip
        for k in ("local_rot", "root_pos"):
            arr[k][b, int(valid[b]):] = arr[k][b, int(valid[b]) - 1]
    arr["valid"] = valid
    save_file(arr, str(padded / "test.safetensors"))

    def masks(name, **params):
        out = tmp_path / f"{name}.json"
        run_protocol(pipe, ev, model / "evaluator", padded, out, settings=["startend2"], methods=["slerp"],
                     variants=("paper",), params={**MERGE_PARAMS, **params})
        recs = [np.load(f) for f in sorted((tmp_path / f"{name}.json.d").glob("*__w*.npz"))]
        return np.concatenate([r["windows"] for r in recs]), np.concatenate([r["mask"] for r in recs])

    idx, m = masks("real_frames")
    v = valid.numpy()[sel][idx]  # task window indices are positions in the evaluated subset
    assert sorted(set(v.tolist())) == [70, 90, 128]
    assert (m.sum(1) == 2).all() and m[:, 0].all()
    assert all(m[i, v[i] - 1] for i in range(len(idx))) and not (m & (np.arange(128)[None] >= v[:, None])).any()
    idx0, m0 = masks("frame127", keys_on_real_frames=False)
    assert m0[:, 127].all()
