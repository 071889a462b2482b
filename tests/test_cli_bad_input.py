"""The command line's bad-input corpus: every case exits nonzero with one clean message that
names the option (or file) at fault, no traceback, and writes nothing.

Cases run in-process through ``ninb.cli.main``; all but a few fail before any model loads
(argument types, the ``--frames`` parser, the ``--out`` check), so the file is fast.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from data_paths import BANDAI_FIXTURES

from ninb.cli import main

WALK = BANDAI_FIXTURES / "dataset-2_walk_normal_003.bvh"
LONG = "a" * 300  # longer than a file name may be
LONGISH = "b" * 240  # a valid name, too long to stage beside (the staging name adds ~40 bytes)


def _ib(*extra: str) -> list:
    """``ninb inbetween WALK --out {out}`` plus ``extra`` (``{out}`` and ``{tmp}`` are filled in)."""
    return ["inbetween", "{walk}", "--scale", "0.01", "--out", "{out}", "--method", "slerp", "--samples", "1", "--quiet", *extra]


# (argv, words the message must hold). {tmp}: a fresh folder; {out}: {tmp}/out (absent); {file}: a file in {tmp}
CASES = [
    # --frames
    (_ib("--frames", "0 40"), ["--frames", "'0 40'", "commas"]),
    (_ib("--frames", "1 2 3,4"), ["--frames", "'1 2 3'"]),
    (_ib("--frames", "0_0,1_0"), ["--frames", "'0_0'"]),
    (_ib("--frames", "0,,3"), ["--frames", "entry 2", "empty"]),
    (_ib("--frames", "0,40,"), ["--frames", "entry 3", "empty"]),
    (_ib("--frames", ""), ["--frames", "at least one"]),
    (_ib("--frames", " , "), ["--frames", "empty"]),
    (_ib("--frames=-5,3"), ["--frames", "no sign"]),
    (_ib("--frames", "+5"), ["--frames", "no sign"]),
    (_ib("--frames", "40,0"), ["--frames", "increase", "0 comes after 40"]),
    (_ib("--frames", "0,20,20"), ["--frames", "20", "duplicated"]),
    (_ib("--frames", "0-40:20,40"), ["--frames", "40", "duplicated"]),
    (_ib("--frames", "99999999999"), ["--frames", "too large"]),
    (_ib("--frames", "10000000"), ["--frames", "too large"]),
    (_ib("--frames", "0x10"), ["--frames", "'0x10'"]),
    (_ib("--frames", "1.5"), ["--frames", "'1.5'"]),
    (_ib("--frames", "0,1e3"), ["--frames", "'1e3'"]),
    (_ib("--frames", "٣"), ["--frames", "'٣'"]),  # a non-ASCII digit int() would take
    (_ib("--frames", "5-2"), ["--frames", "'5-2'", "a < b"]),
    (_ib("--frames", "3-3"), ["--frames", "a < b"]),
    (_ib("--frames", "0-10:0"), ["--frames", "step"]),
    (_ib("--frames", "0-:3"), ["--frames", "'0-:3'"]),
    (_ib("--frames", "0-10-20"), ["--frames", "'0-10-20'"]),
    (_ib("--frames", "0:3"), ["--frames", "'0:3'"]),
    # numbers
    (_ib("--frames", "0,20", "--samples", "0"), ["--samples", "in [1, 4096]"]),
    (_ib("--frames", "0,20", "--samples", "-1"), ["--samples"]),
    (_ib("--frames", "0,20", "--samples", "two"), ["--samples", "integer"]),
    (_ib("--frames", "0,20", "--steps", "0"), ["--steps", "in [1, "]),
    (_ib("--frames", "0,20", "--steps", "1.5"), ["--steps", "integer"]),
    (_ib("--frames", "0,20", "--length", "0"), ["--length"]),
    (_ib("--frames", "0,20", "--seed", "-1"), ["--seed"]),
    (_ib("--frames", "0,20", "--seed", str(2**70)), ["--seed"]),
    (_ib("--frames", "0,20", "--seed", "abc"), ["--seed", "integer"]),
    (_ib("--frames", "0,20", "--cfg", "nan"), ["--cfg", "finite"]),
    (_ib("--frames", "0,20", "--cfg", "inf"), ["--cfg", "finite"]),
    (_ib("--frames", "0,20", "--cfg", "x"), ["--cfg", "number"]),
    (_ib("--frames", "0,20", "--scale", "0"), ["--scale", "> 0"]),
    (_ib("--frames", "0,20", "--scale", "-0.01"), ["--scale", "> 0"]),
    (_ib("--frames", "0,20", "--scale", "nan"), ["--scale", "finite"]),
    (_ib("--frames", "0,20", "--method", "bogus"), ["--method", "bogus"]),
    # --out: all before any model loads
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{file}"], ["--out", "is a file"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{file}/sub"], ["--out", "is a file"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{tmp}/" + LONG], ["--out", "too long"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{tmp}/" + LONGISH], ["--out", "too long"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", ""], ["--out", "empty"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "/proc/ninb/out"], ["--out", "cannot create"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{tmp}/full"], ["--out", "exists", "--overwrite"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{tmp}/full", "--overwrite"], ["--out", "not an earlier"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{tmp}/dangling"], ["--out", "broken symbolic link"]),
    # the input file
    (["inbetween", "{tmp}/missing.bvh", "--frames", "0,20", "--out", "{out}"], ["input", "missing.bvh", "not found"]),
    (["inbetween", "{tmp}", "--frames", "0,20", "--out", "{out}"], ["input", "is a folder"]),
    (["inbetween", "{walk}", "--out", "{out}"], ["--frames", "required"]),
    (["inbetween", "--frames", "0,20", "--out", "{out}"], ["input", "required"]),
    (["inbetween", "{walk}", "--frames", "0,20", "--out", "{out}", "--model", "{tmp}/nomodel"],
     ["nomodel", "neither a folder nor a shipped model"]),
    # demo
    (["demo", "--samples", "0", "--out", "{out}"], ["--samples"]),
    (["demo", "--steps", "many", "--out", "{out}"], ["--steps", "integer"]),
    (["demo", "--out", "{file}/sub"], ["--out", "is a file"]),
    (["demo", "--out", "{tmp}/" + LONG], ["--out", "too long"]),
    # data prepare
    (["data", "prepare", "{walk}", "--out", "{out}", "--stride", "0"], ["--stride", ">= 1"]),
    (["data", "prepare", "{walk}", "--out", "{out}", "--eval-stride", "-4"], ["--eval-stride"]),
    (["data", "prepare", "{walk}", "--out", "{out}", "--min-frames", "x"], ["--min-frames", "integer"]),
    (["data", "prepare", "{walk}", "--out", "{out}", "--scale", "0"], ["--scale", "> 0"]),
    (["data", "prepare", "{walk}", "--out", "{file}"], ["--out", "is a file"]),
    (["data", "prepare", "{walk}", "--out", "{file}/sub"], ["--out", "is a file"]),
    (["data", "prepare", "{tmp}/missing.tar.xz", "--out", "{out}"], ["src", "missing.tar.xz", "not found"]),
    (["data"], ["required"]),
    # train (defaults: test_cli.py)
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--threads", "0"], ["--threads", ">= 1"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--batch", "0"], ["--batch", ">= 1"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--lr", "0"], ["--lr", "> 0"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--lr", "nan"], ["--lr", "finite"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--minutes", "-1"], ["--minutes", "> 0"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--max-steps", "0"], ["--max-steps", ">= 1"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{file}"], ["--out", "is a file"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--preset", "huge"], ["--preset", "huge"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--decoder-only"], ["--decoder-only", "--init"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--w-acc", "-1"], ["--w-acc", ">= 0"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--crop", "2"], ["--crop", ">= 3"]),
    (["train", "vae", "--data", "{tmp}", "--out", "{out}", "--source-weights", "1,0"], ["--source-weights", "positive"]),
    (["train", "ldm", "--data", "{tmp}", "--vae", "x", "--out", "{out}", "--source-weights", "1,x"],
     ["--source-weights", "comma-separated"]),
    (["train", "ldm", "--data", "{tmp}", "--vae", "x", "--out", "{out}", "--threads", "0"], ["--threads", ">= 1"]),
    (["train", "ldm", "--data", "{tmp}", "--out", "{out}"], ["--vae", "required"]),
    (["train", "distill", "--data", "{tmp}", "--out", "{out}", "--steps", "0"], ["--steps", "[1, 500]"]),
    (["train", "distill", "--data", "{tmp}", "--out", "{out}", "--cfg", "nan"], ["--cfg", "finite"]),
    (["train", "distill", "--data", "{tmp}", "--out", "{out}", "--model", "{tmp}"], ["no dit/ folder"]),
    (["train", "evaluator", "--data", "{tmp}", "--out", "{out}", "--threads", "0"], ["--threads", ">= 1"]),
    (["train", "evaluator", "--data", "{tmp}", "--out", "{out}", "--lr", "-1"], ["--lr", "> 0"]),
    (["train", "evaluator", "--data", "{tmp}", "--out", "{out}", "--max-epochs", "0"], ["--max-epochs"]),
    # eval / report / the command itself
    (["eval", "--data", "{tmp}", "--threads", "0"], ["--threads", ">= 1"]),
    (["eval", "--data", "{tmp}", "--windows", "0"], ["--windows", ">= 2", "got 0"]),
    (["eval", "--data", "{tmp}", "--split", "bogus"], ["--split", "bogus"]),
    (["report", "{tmp}/results.json", "--digits", "-1"], ["--digits"]),
    (["report", "{tmp}/results.json"], ["results.json"]),
    (["report", "{tmp}"], ["Is a directory"]),  # an OSError: one line, no traceback
    (["bench"], ["bench", "invalid choice"]),
    ([], ["COMMAND", "required"]),
    (["--frames", "0,1"], ["COMMAND"]),
]


@pytest.fixture
def world(tmp_path):
    (tmp_path / "a_file").write_text("not a folder\n")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "mine.txt").write_text("a user's file\n")
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    return tmp_path


def _fill(argv, tmp: Path):
    sub = {"{walk}": str(WALK), "{out}": str(tmp / "out"), "{file}": str(tmp / "a_file"), "{tmp}": str(tmp)}
    out = []
    for a in argv:
        for k, v in sub.items():
            a = a.replace(k, v)
        out.append(a)
    return out


def _listing(tmp: Path):
    return sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*"))


def test_corpus_size():
    assert len(CASES) >= 30


@pytest.mark.parametrize("argv, words", CASES, ids=[" ".join(c[0][:6])[:60] for c in CASES])
def test_bad_input_is_a_clean_error(argv, words, world, capsys, monkeypatch):
    assert WALK.is_file(), f"BVH fixture {WALK} not found (set NINB_DATA)"
    monkeypatch.chdir(world)
    before = _listing(world)
    rc = main(_fill(argv, world))
    cap = capsys.readouterr()
    assert rc != 0, (argv, cap.out, cap.err)
    err = cap.err
    assert "Traceback" not in err, err
    last = [line for line in err.splitlines() if "error:" in line]
    assert len(last) == 1 and last[0].startswith("ninb"), err
    for w in words:
        assert w in last[0], (w, last[0])
    assert cap.out == ""
    assert _listing(world) == before  # nothing written, no staging folder left
