"""Keyframe settings, the evaluation protocol end to end (fake pipeline, tiny evaluator) and the report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from eval_fixtures import CONTENT, STYLE, FakeInBetweener, make_dataset, skeleton  # noqa: E402

from ninb.errors import NinbError, NinbValueError  # noqa: E402
from ninb.eval.protocol import METHODS, METRICS, PROTOCOLS, protocol_params, run_protocol  # noqa: E402

NO_FRAMES = [m for m in METHODS if m not in ("condmdi", "tst")]  # pipelines built without a model folder
from ninb.eval.report import render_report  # noqa: E402
from ninb.eval.settings import SETTING_NAMES, keyframe_mask  # noqa: E402
from ninb.models.evaluator import Evaluator, EvaluatorConfig  # noqa: E402
from ninb.data.windows import WindowDataset  # noqa: E402

SMALL = {"n_windows": 6, "repeats": 2, "mm_conditions": 2, "mm_repeats": 3, "batch_size": 4, "steps": 3}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    data = make_dataset(root / "data", n_train=6, n_val=3, n_test=9)
    ds = WindowDataset(data, "test")
    torch.manual_seed(0)
    ev = Evaluator(EvaluatorConfig(n_joints=7, n_content=3, n_style=2, widths=[16, 16, 16, 16], embed_dim=16),
                   skeleton(), content_labels=CONTENT, style_labels=STYLE)
    ev.fit_normalisation(ds.local_rot, ds.root_pos)
    return root, data, ds, ev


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


def test_protocol_parameters():
    q, p = PROTOCOLS["quick"], PROTOCOLS["paper"]
    assert (p.n_windows, p.repeats, p.steps, p.mm_repeats) == (None, 10, 1000, 10)
    assert q.n_windows == 16 and q.steps < p.steps and q.repeats >= 2
    assert protocol_params("quick", {"repeats": 3}).repeats == 3
    with pytest.raises(NinbValueError):
        protocol_params("fast")
    with pytest.raises(NinbValueError):
        protocol_params("quick", {"bogus": 1})


# --- protocol end to end --------------------------------------------------------------
def _check_shape(doc, settings, methods):
    assert set(doc) == {"settings", "config"}
    assert list(doc["settings"]) == settings
    for s in settings:
        assert list(doc["settings"][s]) == methods
        for m in methods:
            entry = doc["settings"][s][m]
            assert set(entry) <= set(METRICS)
            for cell in entry.values():
                assert set(cell) == {"mean", "ci95"}
                assert np.isfinite(cell["mean"]) and cell["ci95"] >= 0


def test_protocol_end_to_end_and_resume(setup, tmp_path):
    root, data, ds, ev = setup
    pipe = FakeInBetweener(ds.local_rot, ds.root_pos)
    out = tmp_path / "results.json"
    settings, methods = ["random5", "startend2"], ["real", "slerp", "img", "none"]
    doc = run_protocol(pipe, ev, data, protocol="quick", settings=settings, methods=methods, out_path=out,
                       progress=False, params=SMALL, model_name="fake")
    _check_shape(doc, settings, methods)
    assert json.loads(out.read_text()) == doc
    cfg = doc["config"]
    assert cfg["params"]["repeats"] == 2 and cfg["windows_evaluated"] == 6 and cfg["embedding_size"] == 16
    assert cfg["reference_jerk"] > 0
    real, slerp, img, none = (doc["settings"]["random5"][m] for m in methods)
    # real: no keyframe error / MPJPE / multimodality; generated methods have all metrics
    assert set(real) == set(METRICS) - {"keyframe_error", "mpjpe", "multimodality"}
    assert set(img) == set(METRICS) and "multimodality" not in slerp
    assert real["fid"]["mean"] >= 0
    # the fake returns ground truth + method noise: more noise -> larger error, FID and jerk
    assert slerp["mpjpe"]["mean"] < 1e-6 and slerp["fid"]["mean"] == pytest.approx(real["fid"]["mean"], abs=1e-6)
    assert img["mpjpe"]["mean"] < none["mpjpe"]["mean"]
    assert img["fid"]["mean"] < none["fid"]["mean"]
    assert real["peak_jerk"]["mean"] < img["peak_jerk"]["mean"] < none["peak_jerk"]["mean"]
    assert none["multimodality"]["mean"] > img["multimodality"]["mean"] > 0
    # keyframes pinned by the fake -> zero keyframe error, while MPJPE is not
    assert img["keyframe_error"]["mean"] < 1e-6 < img["mpjpe"]["mean"]
    # per setting and repeat: windows (6) in batches of 4 -> 2 calls, multimodality 2 x 3 = 6 -> 2 more
    calls = [c for c in pipe.calls if c[0] == "img"]
    assert len(calls) == 2 * 2 * (2 + 2) and [c[1] for c in calls[:4]] == [4, 2, 4, 2]
    assert all(c[2] == 3 for c in calls) and len({c[3] for c in calls}) == len(calls)  # steps, distinct seeds

    # resume: everything done -> no sampling at all, same numbers
    pipe2 = FakeInBetweener(ds.local_rot, ds.root_pos)
    doc2 = run_protocol(pipe2, ev, data, protocol="quick", settings=settings, methods=methods, out_path=out,
                        progress=False, params=SMALL)
    assert pipe2.calls == [] and doc2["settings"] == doc["settings"]
    # a partial file: drop one entry, only that one is recomputed, and identically (seeded)
    partial = json.loads(out.read_text())
    del partial["settings"]["startend2"]["img"]
    out.write_text(json.dumps(partial))
    pipe3 = FakeInBetweener(ds.local_rot, ds.root_pos)
    doc3 = run_protocol(pipe3, ev, data, protocol="quick", settings=settings, methods=methods, out_path=out,
                        progress=False, params=SMALL)
    assert {c[0] for c in pipe3.calls} == {"img"}
    assert doc3["settings"]["startend2"]["img"] == doc["settings"]["startend2"]["img"]
    # other parameters -> refuse to mix results, unless resume is off
    with pytest.raises(NinbError, match="no-resume"):
        run_protocol(pipe3, ev, data, settings=settings, methods=methods, out_path=out, progress=False,
                     params={**SMALL, "repeats": 3})
    doc4 = run_protocol(pipe3, ev, data, settings=["random1"], methods=["real"], out_path=out, progress=False,
                        params={**SMALL, "repeats": 3}, resume=False)
    assert list(doc4["settings"]) == ["random1"] and doc4["config"]["params"]["repeats"] == 3


def test_protocol_default_runs_all_settings_and_methods(setup, tmp_path):
    root, data, ds, ev = setup
    pipe = FakeInBetweener(ds.local_rot, ds.root_pos)
    doc = run_protocol(pipe, ev, data, out_path=tmp_path / "r.json", progress=False,
                       params={**SMALL, "repeats": 1, "mm_conditions": 0})
    # a pipeline without condmdi/tst checkpoints runs every other method
    _check_shape(doc, SETTING_NAMES, [m for m in METHODS if m not in ("condmdi", "tst")])
    assert doc["config"]["method_kwargs"]["dno"] == {"dno_steps": 5, "dno_ode_steps": 4}  # quick cut-downs
    # repeats=1 -> ci95 0; no multimodality when mm_conditions=0
    assert all(c["ci95"] == 0 for s in doc["settings"].values() for m in s.values() for c in m.values())
    assert all("multimodality" not in m for s in doc["settings"].values() for m in s.values())


def test_protocol_rejects_bad_input(setup, tmp_path):
    root, data, ds, ev = setup
    pipe = FakeInBetweener(ds.local_rot, ds.root_pos)
    with pytest.raises(NinbValueError):
        run_protocol(pipe, ev, data, methods=["ours"], out_path=tmp_path / "r.json", progress=False)
    with pytest.raises(NinbValueError):
        run_protocol(pipe, ev, data, settings=["random7"], out_path=tmp_path / "r.json", progress=False)

    class OtherSkeleton(FakeInBetweener):
        pass

    other = OtherSkeleton(ds.local_rot, ds.root_pos)
    other.skeleton = type(other.skeleton)(["a", "b"], np.array([-1, 0]), np.zeros((2, 3)))
    with pytest.raises(NinbError, match="skeleton"):
        run_protocol(other, ev, data, out_path=tmp_path / "r.json", progress=False, params=SMALL)

    class Broken(FakeInBetweener):
        def sample_windows(self, key_rot, key_root, key_mask, method, **kw):
            r, t = super().sample_windows(key_rot, key_root, key_mask, method, **kw)
            return r[:, :64], t[:, :64]

    with pytest.raises(NinbError, match="sample_windows returned"):
        run_protocol(Broken(ds.local_rot, ds.root_pos), ev, data, settings=["random1"], methods=["img"],
                     out_path=tmp_path / "r.json", progress=False, params=SMALL, resume=False)


def test_keyframes_are_the_only_ground_truth_given(setup, tmp_path):
    root, data, ds, ev = setup
    seen = {}

    class Spy(FakeInBetweener):
        def sample_windows(self, key_rot, key_root, key_mask, method, **kw):
            seen["rot"], seen["root"], seen["mask"] = key_rot.clone(), key_root.clone(), key_mask.clone()
            return super().sample_windows(key_rot, key_root, key_mask, method, **kw)

    run_protocol(Spy(ds.local_rot, ds.root_pos), ev, data, settings=["random5"], methods=["dps"],
                 out_path=tmp_path / "r.json", progress=False, params={**SMALL, "mm_conditions": 0, "repeats": 1})
    m = seen["mask"]
    assert (m.sum(1) == 5).all()
    off = ~m
    assert torch.all(seen["root"][off] == 0)
    assert torch.all(seen["rot"][off] == torch.tensor([0.0, 0.0, 0.0, 1.0]))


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


def test_report_marks_best_and_second():
    text = render_report(_doc())
    assert "## Start/End K=2 (`startend2`)" in text
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "Method" not in line}
    header = [line for line in text.splitlines() if line.startswith("| Method")][0]
    cols = [c.strip() for c in header.split("|")[2:-1]]
    col = {name: cols.index(t) for name, t in (("fid", "FID↓"), ("div", "Diversity→"), ("pj", "Peak jerk→"),
                                              ("top3", "Top-3↑"), ("kf", "Keyframe err (m)↓"), ("mm", "MModality↑"))}
    ours, dno, slerp, real = rows["Ours (IMG)"], rows["DNO"], rows["SLERP"], rows["Real"]
    assert ours[col["fid"]] == "**0.500 ± 0.010**" and dno[col["fid"]] == "_6.300 ± 0.010_"
    assert not real[col["fid"]].startswith("**")  # the reference row is never ranked
    assert slerp[col["fid"]] == "8.600 ± 0.010"
    # diversity and peak jerk: closest to real (10.0 / 0.033), not highest / lowest
    assert ours[col["div"]].startswith("**") and slerp[col["div"]].startswith("_")
    assert ours[col["pj"]].startswith("**") and dno[col["pj"]].startswith("_") and not slerp[col["pj"]].startswith("*")
    assert ours[col["top3"]].startswith("**") and dno[col["top3"]].startswith("_")
    assert slerp[col["kf"]].startswith("**") and dno[col["kf"]].startswith("_")
    assert ours[col["mm"]].startswith("**") and dno[col["mm"]].startswith("_") and slerp[col["mm"]] == "-"
    assert "closest to Real" in text and "lowest for FID" in text


def test_report_command(setup, tmp_path, capsys):
    from ninb.cli import main

    p = tmp_path / "results.json"
    p.write_text(json.dumps(_doc()))
    assert main(["report", str(p)]) == 0
    out = capsys.readouterr().out
    assert "| Method |" in out and "**0.500 ± 0.010**" in out
    assert main(["report", str(tmp_path / "missing.json")]) == 2


def test_eval_command_with_a_stand_in_pipeline(setup, tmp_path, monkeypatch, capsys):
    """`ninb eval` wiring: model loading, overrides, results file, printed report."""
    import types

    from ninb.cli import main

    root, data, ds, ev = setup
    ev.save(tmp_path / "ev")
    loaded = {}

    class Stub:
        @staticmethod
        def from_pretrained(name, device="cpu"):
            loaded["name"] = name
            return FakeInBetweener(ds.local_rot, ds.root_pos)

    monkeypatch.setitem(sys.modules, "ninb.pipeline", types.SimpleNamespace(InBetweener=Stub))
    out = tmp_path / "res.json"
    rc = main(["eval", "--model", "stand-in", "--data", str(data), "--out", str(out), "--evaluator", str(tmp_path / "ev"),
               "--settings", "startend8", "--methods", "real", "img", "--windows", "4", "--repeats", "2",
               "--steps", "2", "--mm-conditions", "2", "--mm-repeats", "2", "--threads", "1", "--quiet"])
    assert rc == 0 and loaded["name"] == "stand-in"
    doc = json.loads(out.read_text())
    _check_shape(doc, ["startend8"], ["real", "img"])
    assert doc["config"]["params"]["n_windows"] == 4 and doc["config"]["params"]["steps"] == 2
    assert doc["config"]["model"] == "stand-in"
    assert "## Start/End K=8 (`startend8`)" in capsys.readouterr().out


def test_labels_are_matched_by_name():
    from ninb.eval.protocol import _accuracy, _label_map

    lab = _label_map(["run", "walk", "jump"], ["walk", "run"], np.array([0, 1, 2, 1]))
    assert lab.tolist() == [1, 0, -1, 0]
    logits = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert _accuracy(logits, lab, 1) == pytest.approx(2 / 3)  # the unknown label is left out
    assert _accuracy(logits, np.full(4, -1), 1) is None


def test_protocol_on_a_tiny_real_model(setup, tmp_path):
    """The protocol drives the real InBetweener (untrained tiny VAE + DiT): every method runs."""
    from ninb.diffusion import NoiseSchedule
    from ninb.guidance.conditioning import key_feature_dim
    from ninb.models.dit import dit_from_preset
    from ninb.pipeline import InBetweener
    from ninb.models.vae import MotionVAE

    root, data, ds, ev = setup
    torch.manual_seed(0)
    vae = MotionVAE.from_preset("tiny", ds.skeleton, ds.stats)
    dit = dit_from_preset("tiny", vae.latent_dim, key_feature_dim(ds.skeleton.n_joints))
    pipe = InBetweener(vae, dit, NoiseSchedule())
    kw = {"latent-opt": {"lo_steps": 2}, "dno": {"dno_steps": 2, "dno_ode_steps": 2}, "dps": {"dps_scale": 0.01}}
    doc = run_protocol(pipe, ev, data, settings=["random5"], methods=NO_FRAMES, out_path=tmp_path / "r.json",
                       progress=False, params={"n_windows": 3, "repeats": 1, "steps": 2, "mm_conditions": 2,
                                               "mm_repeats": 2, "batch_size": 4},
                       method_kwargs=kw, data_override_normalisation_from_model=False)
    _check_shape(doc, ["random5"], NO_FRAMES)
    res = doc["settings"]["random5"]
    assert set(res["img"]) == set(METRICS) and set(res["dno"]) == set(METRICS)
    assert doc["config"]["method_kwargs"] == kw
    # SLERP passes through its keyframes (up to FK of the reference), the untrained model does not
    assert res["slerp"]["keyframe_error"]["mean"] < 1e-3
    # the strict mode refuses data whose statistics are not the model's
    with torch.no_grad():
        pipe.vae.local_mean += 1.0
    with pytest.raises(NinbError, match="differs from the model"):
        run_protocol(pipe, ev, data, settings=["random5"], methods=["real"], out_path=tmp_path / "r2.json",
                     progress=False, params={"n_windows": 3, "repeats": 1}, data_override_normalisation_from_model=False)


def test_skating_joints_are_the_distal_foot_joints():
    from ninb.eval.protocol import skating_joints

    # hips 0; left: upper leg 1, foot 2, toes 3; right: 4, 5, 6
    parents = [-1, 0, 1, 2, 0, 4, 5]
    assert skating_joints(parents, [2, 3, 5, 6]) == [3, 6]
    assert skating_joints(parents, [2, 5]) == [2, 5]


def test_resume_results_reads_only_a_matching_run(tmp_path):
    """The one resume check of both protocols: no file, a broken file, another run, this run."""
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
