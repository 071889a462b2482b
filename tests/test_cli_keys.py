"""``ninb inbetween`` with ``--joints`` and ``--keys``: partial keys from a BVH
file, keys as a JSON document without an input BVH, and their bad input as one clean message
naming the option, no traceback, nothing written. In-process (``ninb.cli.main``), tiny model."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from model_fixtures import SCALE, WALK, require_fixture, walk_motion

import ninb
from ninb.cli import main

FRAMES = [0, 20, 40]


def _listing(tmp: Path):
    return sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*"))


@pytest.fixture
def docs(tmp_path):
    walk = walk_motion()
    partial = ninb.Keyframes.from_motion(walk, FRAMES, joints=["Hips", "Foot_L", "Foot_R"])
    path = ninb.Keyframes.root_path(walk.skeleton, walk.root_pos[:60])
    (tmp_path / "partial.json").write_text(partial.to_json())
    (tmp_path / "path.json").write_text(path.to_json())
    bad = json.loads(partial.to_json())
    bad["keys"][1]["positions"]["Tail"] = [0, 0, 0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    (tmp_path / "a_file").write_text("x")
    return tmp_path


def test_joints_from_a_bvh_are_hit_with_exact(tiny_model_dir, tmp_path):
    src = require_fixture(WALK)
    out = tmp_path / "out"
    rc = main(["inbetween", str(src), "--scale", str(SCALE), "--frames", ",".join(map(str, FRAMES)), "--joints",
               "Hips,Foot_L,Foot_R", "--exact", "--samples", "1", "--steps", "3", "--model", str(tiny_model_dir),
               "--out", str(out), "--quiet"])
    assert rc == 0
    (bvh,) = sorted(out.glob("*.bvh"))
    m = ninb.load_bvh(bvh, scale=SCALE)
    walk = walk_motion()
    idx = [walk.skeleton.index(n) for n in ("Hips", "Foot_L", "Foot_R")]
    err = np.linalg.norm(m.global_positions()[FRAMES][:, idx] - walk.global_positions()[FRAMES][:, idx], axis=-1)
    assert err.max() < 1e-3  # exact hits (BVH text keeps 6 decimals of centimetres)
    record = json.loads((out / "run.json").read_text())
    assert record["options"]["joints"] == ["Hips", "Foot_L", "Foot_R"] and record["input"]["path"] == str(src.resolve())


def test_keys_json_without_an_input_bvh(tiny_model_dir, docs, capsys):
    out = docs / "out"
    rc = main(["inbetween", "--keys", str(docs / "path.json"), "--out", str(out), "--samples", "2", "--steps", "3",
               "--exact", "--model", str(tiny_model_dir), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    bvhs = sorted(out.glob("path_img_*.bvh"))
    assert len(bvhs) == 2
    walk = walk_motion()
    for p in bvhs:
        m = ninb.load_bvh(p, scale=1.0)  # the document's file_scale (1: metres; root_path's default)
        assert m.n_frames == 60 and m.skeleton.names == walk.skeleton.names
        np.testing.assert_allclose(m.root_pos, walk.root_pos[:60], atol=1e-6)  # the path, exactly (BVH precision)
    record = json.loads((out / "run.json").read_text())
    assert record["keys"]["path"] == str((docs / "path.json").resolve()) and "input" not in record


def _ib(*extra):
    return ["inbetween", "--out", "{out}", "--samples", "1", "--steps", "2", "--quiet", *extra]


# (argv, words the one error line must hold); {walk}, {tmp}, {out}, {model} are filled in
CASES = [
    (_ib("{walk}", "--frames", "0,20", "--joints", ""), ["--joints", "at least one"]),
    (_ib("{walk}", "--frames", "0,20", "--joints", "Hips,,Foot_L"), ["--joints", "entry 2", "empty"]),
    (_ib("{walk}", "--frames", "0,20", "--joints", "Hips Foot_L"), ["--joints", "commas"]),
    (_ib("{walk}", "--frames", "0,20", "--joints", "Hips,Hips"), ["--joints", "twice"]),
    (_ib("--keys", "{tmp}/partial.json", "{walk}"), ["input", "not used with --keys"]),
    (_ib("--keys", "{tmp}/partial.json", "--frames", "0,20"), ["--frames", "not used with --keys"]),
    (_ib("--keys", "{tmp}/partial.json", "--joints", "Hips"), ["--joints", "not used with --keys"]),
    (_ib(), ["input", "required", "--keys"]),
    (_ib("{walk}"), ["--frames", "required"]),
    (_ib("--keys", "{tmp}/missing.json"), ["--keys", "missing.json", "not found"]),
    (_ib("--keys", "{tmp}"), ["--keys", "is a folder"]),
    # these load the (tiny) model first
    (_ib("{walk}", "--scale", "0.01", "--frames", "0,20", "--joints", "Hips,Tail", "--model", "{model}"),
     ["--joints", "'Tail'", "not a joint"]),
    (_ib("--keys", "{tmp}/bad.json", "--model", "{model}"), ["--keys", "bad.json", "$.keys[1].positions.Tail"]),
    (_ib("--keys", "{tmp}/a_file", "--model", "{model}"), ["--keys", "not valid JSON"]),
    (_ib("--keys", "{tmp}/partial.json", "--method", "slerp", "--model", "{model}"), ["slerp", "partial"]),
    (_ib("--keys", "{tmp}/partial.json", "--length", "10", "--model", "{model}"), ["frames", "out of range"]),
]


@pytest.mark.parametrize("argv, words", CASES, ids=[" ".join(c[0][8:12])[:60] for c in CASES])
def test_bad_input_is_a_clean_error(argv, words, docs, tiny_model_dir, capsys, monkeypatch):
    monkeypatch.chdir(docs)
    sub = {"{walk}": str(require_fixture(WALK)), "{out}": str(docs / "out"), "{tmp}": str(docs),
           "{model}": str(tiny_model_dir)}
    args = []
    for a in argv:
        for k, v in sub.items():
            a = a.replace(k, v)
        args.append(a)
    before = _listing(docs)
    rc = main(args)
    cap = capsys.readouterr()
    assert rc != 0, (args, cap.err)
    assert "Traceback" not in cap.err
    lines = [line for line in cap.err.splitlines() if "error:" in line]
    assert len(lines) == 1 and lines[0].startswith("ninb"), cap.err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert cap.out == ""
    assert _listing(docs) == before
    assert not os.path.exists(docs / "out")
