"""What the results table marks and on which windows: rows ranked only against rows on the same
windows, closeness to real for the → columns, bold only where the paired interval separates the
best row from the runner-up, negative KID with its spread, no duplicated columns, and ``eval
merge`` refusing an evaluator other than the run's."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from ninb.errors import CheckpointError
from ninb.eval.paired import RowRecords, paired_interval
from ninb.eval.ranking import leaders, marks, rank_key
from ninb.eval.report import render_report


def _cell(m, c=0.01):
    return {"mean": m, "ci95": c}


def _table(text: str, heading: str = None):
    """(column titles, {row title: cells}) of the first table after ``heading`` (the first table without one)."""
    lines = text.splitlines()
    start = lines.index(heading) if heading else 0
    head = next(i for i in range(start, len(lines)) if lines[i].startswith("| Method"))
    cols = [c.strip() for c in lines[head].split("|")[2:-1]]
    rows = {}
    for line in lines[head + 2:]:
        if not line.startswith("| "):
            break
        cells = [c.strip() for c in line.split("|")[1:-1]]
        rows[cells[0]] = dict(zip(cols, cells[1:]))
    return cols, rows


# --- ranking rules ---------------------------------------------------------------------------------
def test_closeness_to_real_ranks_diversity_and_multimodality():
    """A jittery row with the highest diversity or multimodality is not the best: the row closest
    to the real value is; without a real value the column is not ranked at all."""
    vals = {"jittery": 14.0, "calm": 9.5, "flat": 5.0}
    assert leaders(vals, "real", 10.0) == (["calm"], ["jittery"])
    assert leaders(vals, "real", None) == ([], [])
    doc = {"settings": {"startend2": {
        "real": {"fid": _cell(1.0), "diversity": _cell(10.0)},
        "condmdi": {"fid": _cell(9.0), "diversity": _cell(14.0), "multimodality": _cell(16.7)},
        "img": {"fid": _cell(2.0), "diversity": _cell(9.5), "multimodality": _cell(2.4)},
        "dps": {"fid": _cell(3.0), "diversity": _cell(5.0), "multimodality": _cell(4.4)},
    }}, "config": {}}
    _, rows = _table(render_report(doc))
    assert rows["Ours (IMG)"]["Diversity→"].startswith("_9.5")
    assert rows["CondMDI-style"]["Diversity→"].startswith("_14.0")  # the runner-up, |14 - 10| < |5 - 10|
    assert rows["DPS"]["Diversity→"] == "5.000 ± 0.010"
    # Real has no multimodality (one motion per condition): nothing to be close to, no mark
    assert all(not r["MModality→"].startswith(("*", "_")) for r in rows.values())
    doc["settings"]["startend2"]["real"]["multimodality"] = _cell(3.0)
    _, rows = _table(render_report(doc))
    assert rows["Ours (IMG)"]["MModality→"].startswith("_2.4") and rows["DPS"]["MModality→"].startswith("_4.4")
    assert not rows["CondMDI-style"]["MModality→"].startswith(("*", "_"))


def test_kid_below_zero_counts_as_zero_and_shows_its_spread():
    assert rank_key("min0", -9.4) == 0.0 == rank_key("min0", 0.0) and rank_key("min0", 2.0) == 2.0
    assert leaders({"dno": -9.4, "lo": -8.9, "img": 1.4}, "min0") == (["dno", "lo"], ["img"])
    doc = {"settings": {"random5": {
        "real": {"kid": _cell(2.4, 0.0), "kid_std": _cell(2.5, 0.0)},
        "dno": {"kid": _cell(-9.418, 0.0), "kid_std": _cell(14.349, 0.0)},
        "img": {"kid": _cell(1.4), "kid_std": _cell(2.2)},
    }}, "config": {}, "paired": {"random5": {"w": {"kid": {"best": "dno", "runner_up": "img", "diff": 1.4, "lo": 0.5,
                                                           "hi": 2.0, "draws": 200, "windows": 408}}}},
        "windows": {"random5": {"main": "w", "sets": {"w": {"n": 408}}, "rows": {"real": "w", "dno": "w", "img": "w"}}}}
    text = render_report(doc)
    _, rows = _table(text)
    assert rows["DNO"]["KID↓"] == "**-9.418 ± 0.000 (sd 14.349)**"  # never a bare negative number
    assert rows["Ours (IMG)"]["KID↓"] == "_1.400 ± 0.010_"
    assert rows["Real"]["KID↓"] == "2.400 ± 0.000"  # a positive KID needs no annotation
    for line in text.splitlines():  # every marked negative KID carries its spread
        for cell in line.split("|"):
            if cell.strip().startswith(("**-", "_-")) and "±" in cell and "(sd" not in cell:
                assert "KID" not in line.split("|")[0], cell


def test_a_results_file_without_window_records_splits_off_the_subset_rows():
    """The v1 case: DNO (KID -9.4 on 64 windows) beside 408-window rows is not ranked against them."""
    doc = {"settings": {"random5": {
        "real": {"kid": _cell(2.4, 0.0), "kid_std": _cell(2.5, 0.0)},
        "img": {"kid": _cell(1.9), "kid_std": _cell(2.3)}, "dps": {"kid": _cell(3.2), "kid_std": _cell(2.8)},
        "dno": {"kid": _cell(-9.4, 0.0), "kid_std": _cell(14.3, 0.0)},
        "dno+refine": {"kid": _cell(-8.9, 0.0), "kid_std": _cell(13.9, 0.0)},
    }}, "config": {"protocol": "standard", "windows": 408, "params": {"subset_windows": 64}}}
    text = render_report(doc)
    _, main = _table(text)
    assert set(main) == {"Real", "Ours (IMG)", "DPS"} and main["Ours (IMG)"]["KID↓"].startswith("_1.9")
    heading = "### Random K=5 on a seeded subset of 64 windows"
    _, sub = _table(text, heading)
    assert set(sub) == {"DNO", "DNO +refine"}
    assert sub["DNO"]["KID↓"] == "_-9.400 ± 0.000 (sd 14.300)_"  # tied with DNO +refine at 0: not a best
    assert "ranked among themselves only" in text


# --- bold only where the paired interval separates ----------------------------------------------
def _doc_with_paired(lo):
    rows = {"real": {"fid": _cell(1.0)}, "img": {"fid": _cell(2.0), "keyframe_error": _cell(0.02)},
            "dps": {"fid": _cell(2.5), "keyframe_error": _cell(0.05)}, "slerp": {"fid": _cell(9.0)}}
    paired = {"fid": {"best": "img", "runner_up": "dps", "diff": 0.5, "lo": lo, "hi": 0.9, "draws": 200, "windows": 408}}
    return {"settings": {"random5": rows}, "config": {}, "paired": {"random5": {"all": paired}},
            "windows": {"random5": {"main": "all", "sets": {"all": {"n": 408}}, "rows": {m: "all" for m in rows}}}}


def test_bold_only_where_the_paired_interval_excludes_the_runner_up():
    text = render_report(_doc_with_paired(0.1))
    _, rows = _table(text)
    assert rows["Ours (IMG)"]["FID↓"] == "**2.000 ± 0.010**" and rows["DPS"]["FID↓"] == "_2.500 ± 0.010_"
    # keyframe error has no paired interval in the file: the leaders are italic, none bold
    assert rows["Ours (IMG)"]["Keyframe err (m)↓"].startswith("_0.02") and rows["DPS"]["Keyframe err (m)↓"].startswith("_")
    assert "FID↓ Ours (IMG) over DPS 0.5 [0.1, 0.9]." in text
    text = render_report(_doc_with_paired(-0.1))  # the interval includes 0: not separated
    _, rows = _table(text)
    assert rows["Ours (IMG)"]["FID↓"] == "_2.000 ± 0.010_" and rows["DPS"]["FID↓"] == "_2.500 ± 0.010_"
    assert "**" not in "".join(rows["Ours (IMG)"].values()) and "(not separated)" in text
    doc = _doc_with_paired(0.1)
    del doc["paired"]  # a results file without paired intervals: no bold anywhere, and the note says so
    text = render_report(doc)
    assert "**2.000" not in text and "holds no paired intervals" in text
    assert marks({"a": 1.0, "b": 1.0, "c": 2.0}, "min", None, {"best": "a", "lo": 1.0}) == {"a": "italic", "b": "italic"}
    assert marks({"a": 1.0}, "min", None, None) == {}  # one ranked row is nobody's best


def _records(n, rng, shift=0.0, key_err=0.05, noise=0.01):
    return {"windows": np.arange(n), "embedding": (rng.normal(size=(n, 8)) + shift).astype(np.float32),
            "content_logits": rng.normal(size=(n, 3)).astype(np.float32), "jerk": rng.random((n, 20)),
            "valid": np.full(n, 23), "keyframe_error": key_err + noise * rng.random(n), "mpjpe": rng.random(n),
            "skate_paper": rng.random(n), "skate_condmdi": rng.random(n)}


def _ref(rng):
    sample = rng.normal(size=(300, 8))
    return SimpleNamespace(mean=sample.mean(0), cov=np.cov(sample, rowvar=False), kid_sample=sample, reference_jerk=0.5)


def test_paired_interval_separates_a_real_difference_and_not_noise():
    rng = np.random.default_rng(0)
    ref, n = _ref(rng), 80
    row = lambda **kw: RowRecords([_records(n, rng, **kw)], [None], ref, np.full(n, -1), None, 50, 0)  # noqa: E731
    good, bad, same = row(key_err=0.02), row(key_err=0.05), row(key_err=0.02)
    iv = paired_interval("keyframe_error", "min", good, bad, None, draws=100)
    assert iv["lo"] > 0 and iv["diff"] == pytest.approx(0.03, abs=0.005) and iv["windows"] == n
    iv = paired_interval("keyframe_error", "min", good, same, None, draws=100)
    assert iv["lo"] < 0 < iv["hi"]
    near, far = row(), row(shift=1.5)
    iv = paired_interval("fid", "min", near, far, None, draws=50)
    assert iv["lo"] > 0
    real = row()
    iv = paired_interval("diversity", "real", near, far, real, draws=50)  # closeness to the real row on the same half
    assert iv is not None and np.isfinite(iv["lo"])
    assert paired_interval("diversity", "real", near, far, None) is None  # no real row: no interval
    other = RowRecords([{**_records(n, rng), "windows": np.arange(n) + 1}], [None], ref, np.full(n + 1, -1), None, 50, 0)
    assert paired_interval("keyframe_error", "min", good, other, None) is None  # other windows: not paired


# --- columns ------------------------------------------------------------------------------------
def test_spread_interval_is_part_of_its_cell_not_extra_columns():
    spread = {"spread_ratio": _cell(0.6), "spread_ratio_lo": _cell(0.5), "spread_ratio_hi": _cell(0.7)}
    doc = {"settings": {"random5": {"real": {"fid": _cell(1.0)}, "img": {"fid": _cell(2.0), **spread},
                                    "none": {"fid": _cell(3.0), **spread, "extra": _cell(1.0)},
                                    "dps": {"fid": _cell(4.0), **spread, "extra": _cell(2.0)}}}, "config": {}}
    cols, rows = _table(render_report(doc))
    assert len(cols) == len(set(cols)), cols
    assert not any("spread_ratio_" in c for c in cols) and cols.count("extra") == 1
    assert rows["Ours (IMG)"]["Spread→1 [95 % CI]"].strip("_") == "0.600 ± 0.010 [0.50, 0.70]"


# --- through the protocol: window sets, subset tables, paired intervals, the evaluator check ------
PARAMS = {"n_windows": 6, "repeats": 1, "steps": 2, "mm_conditions": 2, "mm_samples": 2, "chunk": 3,
          "subset_windows": 4, "lo_steps": 2}


@pytest.fixture(scope="module")
def runs(small_model, tmp_path_factory):
    """Two runs of the tiny model merged into one table (the second adds a subset baseline), scored
    with a copy of its evaluator."""
    from ninb.eval.protocol import run_protocol

    model, data, (pipe, ev) = small_model
    tmp = tmp_path_factory.mktemp("report_runs")
    ev_dir = tmp / "evaluator"
    shutil.copytree(model / "evaluator", ev_dir)
    out = []
    for name, methods in (("first", ["real", "slerp", "none"]), ("later", ["img", "latent-opt"])):
        run_protocol(pipe, ev, ev_dir, data, tmp / f"{name}.json", settings=["random5"], methods=methods,
                     variants=("paper",), params=PARAMS)
        out.append(tmp / f"{name}.json")
    return tmp, ev_dir, out


def test_subset_rows_are_ranked_beside_every_row_on_the_same_windows(runs):
    from ninb.eval.merge import merge_shards
    from ninb.eval.tasks import ProtocolParams, method_windows

    tmp, _, shards = runs
    doc = merge_shards(shards)
    win = doc["windows"]["random5"]
    subset = method_windows("latent-opt", 6, ProtocolParams(**PARAMS))
    assert win["sets"][win["main"]]["n"] == 6 and win["rows"]["real"] == win["main"] == win["rows"]["img"]
    sub = win["rows"]["latent-opt"]
    assert sub != win["main"] and win["sets"][sub]["indices"] == subset.tolist()
    table = doc["subsets"]["random5"][sub]
    assert set(table) == {"real", "slerp", "none", "img", "latent-opt"}
    assert "multimodality" in table["latent-opt"] and "multimodality" not in table["img"]  # other conditions
    # a full row scored on the subset: its per-window means are those of the subset's windows
    assert table["none"]["keyframe_error"]["mean"] != doc["settings"]["random5"]["none"]["keyframe_error"]["mean"]
    assert "keyframe_error" not in table["real"]  # the floor: the real windows of the subset
    text = render_report(doc)
    _, main = _table(text)
    assert "Latent-opt (NeMF)" not in main and {"Real", "SLERP", "Ours w/o IMG", "Ours (IMG)"} <= set(main)
    heading = "### Random K=5 on a seeded subset of 4 windows"
    _, rows = _table(text, heading)
    assert set(rows) == {"Real", "SLERP", "Ours w/o IMG", "Ours (IMG)", "Latent-opt (NeMF)"}
    cols, _ = _table(text)
    assert len(cols) == len(set(cols)), cols  # merged runs: each column once
    assert "Spread→1 [95 % CI]" in cols and not any("spread_ratio" in c for c in cols)
    # the paired intervals are computed for the leaders of each table, and the marks follow them
    from ninb.eval.report import METRIC_TITLES, _title

    assert doc["paired"]["random5"][win["main"]] and doc["paired"]["random5"][sub]
    for wid, cols_iv in doc["paired"]["random5"].items():
        _, shown = _table(text, None if wid == win["main"] else heading)
        for col, iv in cols_iv.items():
            assert iv["lo"] <= iv["hi"] and iv["draws"] == 200
            assert iv["windows"] == doc["windows"]["random5"]["sets"][wid]["n"]
            best = shown[_title(iv["best"])][METRIC_TITLES[col]]
            assert best.startswith("**") == (iv["lo"] > 0), (col, iv, best)
            assert shown[_title(iv["runner_up"])][METRIC_TITLES[col]].startswith("_")
    # SLERP writes the keys in: 0 on every window, so every half separates it from the runner-up
    assert main["SLERP"]["Keyframe err (m)↓"].startswith("**0.000")


def test_merge_refuses_an_evaluator_other_than_the_runs(runs, tmp_path, capsys):
    from ninb.cli import main
    from ninb.eval.merge import merge_shards

    tmp, ev_dir, shards = runs
    ref_file = ev_dir / "reference_stats.safetensors"
    saved = ref_file.read_bytes()
    recorded = json.loads(shards[0].read_text())["config"]["evaluator_files"]["reference_stats.safetensors"]
    try:
        ref_file.write_bytes(saved[:-1] + bytes([saved[-1] ^ 1]))  # the evaluator folder rebuilt since the run
        with pytest.raises(CheckpointError) as e:
            merge_shards(shards)
        msg = str(e.value)
        assert str(shards[0]) in msg and str(ref_file) in msg and recorded in msg
        # a shard that records only its fingerprint is checked through it
        old = tmp_path / "old.json"
        doc = json.loads(shards[0].read_text())
        del doc["config"]["evaluator_files"]
        old.write_text(json.dumps(doc))
        shutil.copytree(f"{shards[0]}.d", f"{old}.d")
        with pytest.raises(CheckpointError, match=f"{old}.*fingerprint.*{ref_file}"):
            merge_shards([old])
        assert main(["eval", "merge", str(shards[0]), "--out", str(tmp_path / "r.json")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("ninb: error: merge:") and err.count("\n") == 1 and "sha256" in err
        from ninb.eval.paired import main as paired

        assert paired([f"{shards[0]}.d", f"{shards[0]}.d", "--evaluator", str(ev_dir), "--setting", "random5",
                       "--method", "none"]) == 2
        err = capsys.readouterr().err
        assert str(shards[0]) in err and "sha256" in err and str(ref_file) in err
    finally:
        ref_file.write_bytes(saved)
    assert merge_shards(shards)["settings"]["random5"]["real"]  # the run's own evaluator merges


@pytest.mark.parametrize("n", [6, 40, 300])
def test_fid_to_reference_is_the_fid_of_the_scores_module(n):
    """Fewer rows than dimensions (a half of a small table) and more: the same distance as ``fid``."""
    from ninb.eval.paired import fid_to_reference
    from ninb.eval.scores import fid

    rng = np.random.default_rng(n)
    sample = rng.normal(size=(500, 16)) @ rng.normal(size=(16, 16))
    ref = SimpleNamespace(mean=sample.mean(0), cov=np.cov(sample, rowvar=False))
    x = rng.normal(size=(n, 16)) * 2.0 + 0.3
    assert fid_to_reference(x, ref) == pytest.approx(fid(x, (ref.mean, ref.cov)), rel=1e-7)
