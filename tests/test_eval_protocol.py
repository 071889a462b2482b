"""Keyframe settings, the protocol's presets through its one runner (tiny model), the command's
flags and the report."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ninb.errors import NinbError, NinbValueError
from ninb.eval.merge import merge_shards
from ninb.eval.protocol import run_protocol
from ninb.eval.report import render_report
from ninb.eval.settings import SETTING_NAMES, keyframe_mask
from ninb.eval.tasks import PROTOCOLS, ProtocolParams, protocol_params


# --- settings -------------------------------------------------------------------------
@pytest.mark.parametrize("name,k", [("random1", 1), ("random5", 5), ("random20", 20)])
def test_random_masks(name, k):
    m = keyframe_mask(name, 50, 128, seed=3)
    assert m.shape == (50, 128) and m.dtype == bool
    assert (m.sum(1) == k).all()
    assert np.array_equal(m, keyframe_mask(name, 50, 128, seed=3))  # deterministic
    assert not np.array_equal(m, keyframe_mask(name, 50, 128, seed=4))
    if k > 1:  # rows differ from each other
        assert len({r.tobytes() for r in m}) > 40
    # frames spread over the whole window
    assert m[:, :64].any() and m[:, 64:].any()


def test_startend_masks():
    m2 = keyframe_mask("startend2", 4, 128, seed=0)
    assert (m2.sum(1) == 2).all() and m2[:, 0].all() and m2[:, 127].all()
    m8 = keyframe_mask("startend8", 4, 128, seed=9)
    want = np.zeros(128, bool)
    want[:4] = want[124:] = True
    assert (m8 == want).all()
    assert np.array_equal(m8, keyframe_mask("startend8", 4, 128, seed=1))
    with pytest.raises(NinbValueError):
        keyframe_mask("random3", 1)
    assert SETTING_NAMES == ["random1", "random5", "random20", "startend2", "startend8", "late5"]


def test_keys_fall_on_the_real_frames_of_padded_windows():
    """A window cut from a short clip ends in a padded tail (its last frame repeated): the end keys
    are the clip's last frames and random keys are drawn among its frames only."""
    from ninb.eval.settings import get_setting

    valid = np.array([128, 70, 64, 100, 128])
    se = get_setting("startend8").mask(5, 128, seed=0, valid=valid)
    for b, v in enumerate(valid):
        assert np.flatnonzero(se[b]).tolist() == [0, 1, 2, 3, v - 4, v - 3, v - 2, v - 1]
    for name in ("random1", "random5", "random20", "late5"):
        m = get_setting(name).mask(5, 128, seed=3, valid=valid)
        assert (m.sum(1) == get_setting(name).k).all()
        assert not (m & (np.arange(128)[None] >= valid[:, None])).any(), name
    # full windows: the masks of before (same seed, same draws)
    full = np.full(50, 128)
    for name in SETTING_NAMES:
        assert np.array_equal(get_setting(name).mask(50, 128, seed=3, valid=full), keyframe_mask(name, 50, 128, seed=3))
    with pytest.raises(NinbValueError, match="late5.*window"):
        get_setting("late5").mask(2, 128, seed=0, valid=np.array([128, 36]))  # 4 real frames after the lead
    with pytest.raises(NinbValueError, match="valid"):
        get_setting("random5").mask(2, 128, seed=0, valid=np.array([128, 129]))


def test_late_setting_leaves_the_start_free():
    m = keyframe_mask("late5", 50, 128, seed=3)
    assert (m.sum(1) == 5).all() and not m[:, :32].any() and m[:, 32:].any(0).sum() > 40
    assert np.array_equal(m, keyframe_mask("late5", 50, 128, seed=3))


def test_protocol_presets_are_parameters_of_one_class():
    q, p, s = PROTOCOLS["quick"], PROTOCOLS["paper"], PROTOCOLS["standard"]
    assert all(isinstance(x, ProtocolParams) for x in (q, p, s)) and s == ProtocolParams()
    assert (p.n_windows, p.repeats, p.steps, p.cfg, p.mm_conditions, p.mm_samples) == (None, 10, 1000, 1.2, 100, 10)
    assert p.subset_windows > 10**5 and p.dno_repeats >= p.repeats  # the paper runs every method on every window
    assert (q.n_windows, q.repeats, q.steps, q.lo_steps, q.dno_steps) == (16, 2, 20, 50, 5)
    assert (s.n_windows, s.repeats, s.steps, s.cfg) == (None, 3, 100, None)
    assert protocol_params("quick", {"repeats": 3, "steps": None}) == replace(q, repeats=3)
    with pytest.raises(NinbValueError, match="--protocol"):
        protocol_params("fast")
    with pytest.raises(NinbValueError, match="unknown option 'bogus'"):
        protocol_params("quick", {"bogus": 1})
    with pytest.raises(NinbValueError, match="repeats"):
        protocol_params("paper", {"repeats": 0})


# --- one runner for every preset ---------------------------------------------------------------
SMALL = {"n_windows": 5, "repeats": 1, "steps": 2, "mm_conditions": 2, "mm_samples": 2, "chunk": 3}


class Counting:
    """The local engine, recording the tasks it is given."""

    name = "local"

    def __init__(self, pipe, ev) -> None:
        from ninb.eval.engines import LocalEngine

        self.inner, self.ran = LocalEngine(pipe, ev), []

    def run(self, spec, tasks, on_result, workdir=None) -> None:
        self.ran += [t.id for t in tasks]
        self.inner.run(spec, tasks, on_result, workdir)


def test_presets_run_through_one_runner_and_resume(small_model, tmp_path):
    """``quick`` and ``standard`` are the same runner with other parameters: the preset's values
    reach the samples (quick refines for 10 steps, standard for 100, so the refine rows differ
    while the paper rows, sampled alike, do not); a finished run resumes without sampling and a
    run of other parameters is refused."""
    model, data, (pipe, ev) = small_model
    kw = dict(settings=["random5"], methods=["real", "slerp", "none"], params=SMALL)
    docs = {}
    for name in ("quick", "standard"):
        engine = Counting(pipe, ev)
        shard = run_protocol(pipe, ev, model / "evaluator", data, tmp_path / f"{name}.json", protocol=name,
                             engine=engine, **kw)
        assert shard["config"]["protocol"] == name and len(engine.ran) == shard["config"]["sampling_runs_in_shard"] > 0
        docs[name] = merge_shards([tmp_path / f"{name}.json"])
    q, s = (docs[n]["settings"]["random5"] for n in ("quick", "standard"))
    assert docs["quick"]["config"]["params"]["refine_steps"] == 10 and docs["standard"]["config"]["params"]["refine_steps"] == 100
    assert list(q) == ["real", "slerp", "slerp+refine", "none", "none+refine", "none (default)"]
    assert q["none"]["fid"] == s["none"]["fid"]  # the same samples
    for col in ("fid", "keyframe_error", "mean_jerk"):  # a user's call: no preset reaches its samples
        assert q["none (default)"][col] == s["none (default)"][col]
    assert q["none+refine"]["keyframe_error"] != s["none+refine"]["keyframe_error"]  # other refinement budgets
    assert "Smoke test only" in render_report(docs["quick"]) and "Smoke test" not in render_report(docs["standard"])
    # resume: everything done, nothing sampled again; other parameters are refused
    again = Counting(pipe, ev)
    run_protocol(pipe, ev, model / "evaluator", data, tmp_path / "quick.json", protocol="quick", engine=again, **kw)
    assert again.ran == []
    with pytest.raises(NinbError, match="no-resume"):
        run_protocol(pipe, ev, model / "evaluator", data, tmp_path / "quick.json", protocol="standard", **kw)


def test_protocol_rejects_bad_input(small_model, tmp_path):
    model, data, (pipe, ev) = small_model
    args = (pipe, ev, model / "evaluator", data, tmp_path / "r.json")
    with pytest.raises(NinbValueError, match="ours"):
        run_protocol(*args, methods=["ours"], params=SMALL)
    with pytest.raises(NinbValueError, match="random7"):
        run_protocol(*args, settings=["random7"], params=SMALL)
    with pytest.raises(NinbValueError, match="--protocol"):
        run_protocol(*args, protocol="fast", params=SMALL)

    class OtherSkeleton:
        skeleton = type(pipe.skeleton)(["a", "b"], np.array([-1, 0]), np.zeros((2, 3)))
        fps = 30.0

        def default_cfg(self, method):
            return 1.0

    with pytest.raises(NinbError, match="skeleton"):
        run_protocol(OtherSkeleton(), ev, model / "evaluator", data, tmp_path / "r.json", methods=["real"], params=SMALL)
    assert not (tmp_path / "r.json").exists()


def test_eval_command_runs_a_preset_and_refuses_flags_that_do_not_apply(small_model, tmp_path, capsys):
    from ninb.cli import main

    model, data, _ = small_model
    out = tmp_path / "q.json"
    args = ["eval", "--model", str(model), "--data", str(data), "--out", str(out), "--protocol", "quick",
            "--settings", "startend2", "--methods", "real", "slerp", "--variants", "paper", "--windows", "4",
            "--repeats", "1", "--steps", "2", "--mm-conditions", "2", "--mm-repeats", "2", "--threads", "1", "--quiet"]
    assert main(args) == 0
    cap = capsys.readouterr()
    table = json.loads(out.with_suffix(".results.json").read_text())
    assert list(table["settings"]["startend2"]) == ["real", "slerp"] and table["config"]["protocol"] == "quick"
    assert table["config"]["params"]["n_windows"] == 4 and "## Start/End K=2 (`startend2`)" in cap.out
    assert "smoke test" in cap.err
    for bad, why in ((["eval", "merge", str(out), "--steps", "3"], "--steps: not an option of ninb eval merge"),
                     (args + ["--partial"], "--partial: not an option of ninb eval"),
                     (args + ["--workers", "2"], "--workers: not an option of ninb eval --engine local")):
        assert main(bad) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"ninb: error: {why}") and err.count("\n") == 1, err


# --- report ---------------------------------------------------------------------------
def _doc():
    cell = lambda m, c=0.01: {"mean": m, "ci95": c}  # noqa: E731
    return {"settings": {"startend2": {
        "real": {"fid": cell(0.01), "diversity": cell(10.0), "peak_jerk": cell(0.033), "accuracy_top3": cell(0.7)},
        "slerp": {"fid": cell(8.6), "diversity": cell(7.7), "peak_jerk": cell(0.002), "accuracy_top3": cell(0.4),
                  "keyframe_error": cell(0.0)},
        "dno": {"fid": cell(6.3), "diversity": cell(12.5), "peak_jerk": cell(0.050), "accuracy_top3": cell(0.5),
                "keyframe_error": cell(0.02), "multimodality": cell(0.5)},
        "img": {"fid": cell(0.5), "diversity": cell(9.7), "peak_jerk": cell(0.032), "accuracy_top3": cell(0.6),
                "keyframe_error": cell(0.08), "multimodality": cell(2.2)},
    }}, "config": {"protocol": "quick", "params": {"repeats": 2, "steps": 50}, "reference_jerk": 0.01}}


def test_report_marks_the_leaders_and_bolds_only_a_separated_best():
    doc = _doc()
    doc["paired"] = {"startend2": {"all": {"fid": {"best": "img", "runner_up": "dno", "diff": 5.8, "lo": 4.0, "hi": 7.0,
                                                   "draws": 200, "windows": 16}}}}
    text = render_report(doc)
    assert "## Start/End K=2 (`startend2`)" in text
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "Method" not in line}
    header = [line for line in text.splitlines() if line.startswith("| Method")][0]
    cols = [c.strip() for c in header.split("|")[2:-1]]
    col = {name: cols.index(t) for name, t in (("fid", "FID↓"), ("div", "Diversity→"), ("pj", "Peak jerk→"),
                                              ("top3", "Top-3↑"), ("kf", "Keyframe err (m)↓"), ("mm", "MModality→"))}
    ours, dno, slerp, real = rows["Ours (IMG)"], rows["DNO"], rows["SLERP"], rows["Real"]
    # FID: the paired interval excludes the runner-up, so the best is bold
    assert ours[col["fid"]] == "**0.500 ± 0.010**" and dno[col["fid"]] == "_6.300 ± 0.010_"
    assert not real[col["fid"]].startswith(("*", "_"))  # the reference row is never ranked
    assert slerp[col["fid"]] == "8.600 ± 0.010"
    # no paired interval for the others: the two leaders italic, none bold
    # diversity and peak jerk: closest to real (10.0 / 0.033), not highest / lowest
    assert ours[col["div"]].startswith("_9.7") and slerp[col["div"]].startswith("_7.7")
    assert ours[col["pj"]].startswith("_") and dno[col["pj"]].startswith("_") and not slerp[col["pj"]].startswith("_")
    assert ours[col["top3"]].startswith("_") and dno[col["top3"]].startswith("_")
    assert slerp[col["kf"]].startswith("_") and dno[col["kf"]].startswith("_")
    # multimodality: Real has none, so it is not ranked (the highest is not the best)
    assert not ours[col["mm"]].startswith(("*", "_")) and slerp[col["mm"]] == "-"
    assert "closest to Real" in text and "lowest for FID" in text


def test_report_command(tmp_path, capsys):
    from ninb.cli import main

    p = tmp_path / "results.json"
    p.write_text(json.dumps(_doc()))
    assert main(["report", str(p)]) == 0
    out = capsys.readouterr().out
    assert "| Method |" in out and "_0.500 ± 0.010_" in out and "holds no paired intervals" in out
    assert main(["report", str(tmp_path / "missing.json")]) == 2


def test_labels_are_matched_by_name():
    from ninb.eval.windows import accuracy, label_map

    lab = label_map(["run", "walk", "jump"], ["walk", "run"], np.array([0, 1, 2, 1]))
    assert lab.tolist() == [1, 0, -1, 0]
    logits = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert accuracy(logits, lab, 1) == pytest.approx(2 / 3)  # the unknown label is left out
    assert accuracy(logits, np.full(4, -1), 1) is None


def test_skating_joints_are_the_distal_foot_joints():
    from ninb.eval.windows import skating_joints

    # hips 0; left: upper leg 1, foot 2, toes 3; right: 4, 5, 6
    parents = [-1, 0, 1, 2, 0, 4, 5]
    assert skating_joints(parents, [2, 3, 5, 6]) == [3, 6]
    assert skating_joints(parents, [2, 5]) == [2, 5]


def test_resume_results_reads_only_a_matching_run(tmp_path):
    """The one resume check of a shard: no file, a broken file, another run, this run."""
    import json as _json

    from ninb.errors import NinbError as _NinbError
    from ninb.eval.report import resume_results

    out = tmp_path / "r.json"
    assert resume_results(out, {"fingerprint": "a"}, "another run") is None
    out.write_text("{broken")
    with pytest.raises(_NinbError, match="not valid JSON"):
        resume_results(out, {"fingerprint": "a"}, "another run")
    out.write_text(_json.dumps({"config": {"fingerprint": "b", "shard": [1, 2]}, "tasks": {"t": 1}}))
    with pytest.raises(_NinbError, match="holds another run.*--no-resume"):
        resume_results(out, {"fingerprint": "a"}, "another run")
    with pytest.raises(_NinbError, match="holds another run"):
        resume_results(out, {"fingerprint": "b", "shard": [2, 2]}, "another run")
    assert resume_results(out, {"fingerprint": "b", "shard": [1, 2]}, "another run")["tasks"] == {"t": 1}
