"""``ninb inbetween`` and ``ninb demo`` as a user runs them: a fresh process, a clean working
directory, the tiny model folder (and the shipped ``bandai-small`` default)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model_fixtures import PYTHON_DIR, SCALE, WALK, require_fixture, walk_motion

import ninb

SHIPPED = PYTHON_DIR / "ninb" / "weights" / "bandai-small"


def run_ninb(args, cwd: Path, timeout: float = 180.0) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PYTHON_DIR) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "ninb.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _digest(paths):
    return {p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) for p in paths}


def _gif_frames(path: Path) -> int:
    with Image.open(path) as im:
        assert im.format == "GIF"
        return getattr(im, "n_frames", 1)


def _check_bvh(path: Path, n_frames: int, like: ninb.Motion):
    m = ninb.load_bvh(path, scale=SCALE)
    assert m.n_frames == n_frames
    assert m.skeleton.names == like.skeleton.names
    # written in the data's units: loads back with the data's scale to the same bones
    np.testing.assert_allclose(m.skeleton.offsets, like.skeleton.offsets, atol=1e-4)
    assert np.isfinite(m.local_rot).all() and np.isfinite(m.root_pos).all()
    return m


# --- ninb inbetween -------------------------------------------------------------------------------
def test_inbetween_writes_bvh_and_preview_and_refuses_to_overwrite(tiny_model_dir, tmp_path):
    src = require_fixture(WALK)
    out = tmp_path / "out"
    args = ["inbetween", src, "--scale", str(SCALE), "--frames", "0,20,40", "--samples", "2", "--method", "slerp", "--out", out,
            "--model", tiny_model_dir, "--preview", "--quiet"]
    r = run_ninb(args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    bvhs = sorted(out.glob("*.bvh"))
    gifs = sorted(out.glob("*.gif"))
    # the GIF, the 3-D page, and the MP4 where ffmpeg is installed
    previews = sorted(out.glob("*_preview.*"))
    assert [p.suffix for p in previews] == [".gif", ".html"] + ([".mp4"] if shutil.which("ffmpeg") else [])
    run = out / "run.json"
    assert len(bvhs) == 2 and len(gifs) == 1 and run.is_file(), sorted(p.name for p in out.iterdir())
    printed = [Path(line.strip()) for line in r.stdout.splitlines() if line.strip()]
    assert sorted(printed) == sorted(bvhs + previews + [run])
    assert sorted(out.parent.iterdir()) == [out]  # no staging folder or temporary file left beside it
    walk = walk_motion()
    for p in bvhs:
        m = _check_bvh(p, 41, walk)
        # slerp through the file's own frames: the keyframes come back
        np.testing.assert_allclose(m.global_positions()[[0, 20, 40]], walk.global_positions()[[0, 20, 40]], atol=1e-4)
    assert _gif_frames(gifs[0]) > 1

    before = _digest(bvhs + previews + [run])
    again = run_ninb(args, cwd=tmp_path)
    assert again.returncode == 2
    assert "ninb: error:" in again.stderr and "exists" in again.stderr
    assert "overwrite" in again.stderr
    assert "Traceback" not in again.stderr
    assert _digest(bvhs + previews + [run]) == before
    assert sorted(out.iterdir()) == sorted(bvhs + previews + [run])

    from ninb.cli import main

    assert main([str(a) for a in args] + ["--overwrite", "--seed", "3"]) == 0
    assert sorted(out.iterdir()) == sorted(bvhs + previews + [run])
    assert json.loads(run.read_text())["seed"] == 3
    assert sorted(out.parent.iterdir()) == [out]


def test_inbetween_refuses_before_sampling_and_writes_nothing(tiny_model_dir, tmp_path, capsys, monkeypatch):
    """An existing output is reported before any sampling (which can take minutes), and a
    refused run writes none of its files, not even the ones that did not exist yet."""
    from ninb.cli import main
    from ninb.pipeline import InBetweener

    src = require_fixture(WALK)
    out = tmp_path / "out"
    args = ["inbetween", str(src), "--scale", str(SCALE), "--frames", "0,10", "--samples", "2", "--method", "slerp", "--out", str(out),
            "--model", str(tiny_model_dir), "--preview", "--quiet"]
    assert main(args) == 0
    first, second, gif = sorted(out.glob("*_00.bvh")) + sorted(out.glob("*_01.bvh")) + sorted(out.glob("*.gif"))
    first.unlink()
    kept = _digest([second, gif])

    def no_sampling(*a, **k):
        raise AssertionError("sampled although the outputs exist")

    monkeypatch.setattr(InBetweener, "inbetween", no_sampling)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--overwrite" in err and second.name in err and gif.name in err
    assert not first.exists()
    assert _digest([second, gif]) == kept


def test_inbetween_bad_keyframes_exit_2_with_a_message(tiny_model_dir, tmp_path, capsys):
    from ninb.cli import main

    src = require_fixture(WALK)
    base = ["inbetween", str(src), "--scale", str(SCALE), "--samples", "1", "--method", "slerp", "--model", str(tiny_model_dir), "--quiet",
            "--out", str(tmp_path / "o")]
    cases = ((["--frames", "0,20,20"], "duplicated"), (["--frames", "0,9999"], "out of range"),
             (["--frames", "0,x"], "not a frame index"), (["--frames", "0,20", "--length", "5000"], "at most 4096"),
             (["--frames", "0,20", "--steps", "0"], "--steps"))
    for extra, words in cases:
        assert main(base + extra) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("ninb") and "error:" in err and words in err, (extra, err)
        assert "Traceback" not in err
    out = tmp_path / "o"
    assert not out.exists() or not any(out.iterdir())  # nothing written on an error


# --- ninb demo -----------------------------------------------------------------------------------
_WROTE = re.compile(r"wrote (\d+) files into (.+)$", re.M)


def _demo_folder(r: subprocess.CompletedProcess) -> Path:
    assert r.returncode == 0, r.stderr
    m = _WROTE.search(r.stdout)
    assert m, r.stdout
    return Path(m.group(2).strip())


def _check_demo_folder(folder: Path, n_samples: int, pipe_skeleton_like: ninb.Motion, n_frames: int):
    assert folder.is_dir()
    bvhs = sorted(folder.glob("*.bvh"))
    assert len(bvhs) == n_samples
    for p in bvhs:
        _check_bvh(p, n_frames, pipe_skeleton_like)
    assert (folder / "preview.gif").is_file() and _gif_frames(folder / "preview.gif") > 1
    doc = json.loads((folder / "run.json").read_text())
    assert doc["command"] == "demo" and doc["seed"] == 0 and doc["n_samples"] == n_samples
    assert isinstance(doc["cfg"], float)  # the scale it sampled at (the model card's for the method)
    assert set(doc["files"]) == {p.name for p in folder.iterdir()} - {"run.json"}


def test_demo_from_a_clean_directory_never_overwrites(tiny_model_dir, tmp_path):
    cwd = tmp_path / "clean"
    cwd.mkdir()
    walk = walk_motion()
    args = ["demo", "--model", tiny_model_dir, "--samples", "2", "--steps", "5", "--quiet"]
    first = _demo_folder(run_ninb(args + ["--out", "demo_out"], cwd=cwd))
    assert first == (cwd / "demo_out").resolve()
    _check_demo_folder(first, 2, walk, 41)  # the tiny card puts its keyframes at frames 0 and 40
    before = _digest(sorted(first.iterdir()))

    second = _demo_folder(run_ninb(args + ["--out", "demo_out"], cwd=cwd))
    assert second != first and second.parent == first.parent
    _check_demo_folder(second, 2, walk, 41)
    assert _digest(sorted(first.iterdir())) == before

    # without --out: ./ninb-demo in the working directory
    d1 = _demo_folder(run_ninb(args, cwd=cwd))
    assert d1 == (cwd / "ninb-demo").resolve()
    _check_demo_folder(d1, 2, walk, 41)
    assert sorted(p.name for p in cwd.iterdir()) == ["demo_out", "demo_out-1", "ninb-demo"]


def test_demo_keyframes_come_from_the_card(tiny_model_dir):
    from ninb.demo import demo_keyframes
    from ninb.pipeline import InBetweener

    pipe = InBetweener.from_pretrained(tiny_model_dir)
    keys = demo_keyframes(pipe)
    assert keys.frames.tolist() == [0, 40]
    assert keys.fps == pipe.fps and keys.scale == pipe.vae.file_scale
    moved = keys.root_pos[1, [0, 2]] - keys.root_pos[0, [0, 2]]
    np.testing.assert_allclose(moved, [0.0, 2.0])


def test_demo_without_poses_is_a_clear_error(tiny_model_dir, tmp_path, capsys, monkeypatch):
    import shutil

    from ninb.cli import main

    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    (d / "model.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--model", str(d), "--samples", "1", "--steps", "2", "--quiet"]) == 2
    assert "no demo poses" in capsys.readouterr().err
    assert not (tmp_path / "ninb-demo").exists()


def test_demo_with_the_shipped_model(tmp_path):
    assert (SHIPPED / "model.json").is_file() and (SHIPPED / "vae").is_dir() and (SHIPPED / "dit").is_dir(), (
        f"the shipped default model is missing: expected {SHIPPED} with vae/, dit/ and model.json "
        "(bandai-small committed with the package)"
    )
    r = run_ninb(["demo", "--steps", "10", "--samples", "1", "--quiet"], cwd=tmp_path, timeout=300)
    folder = _demo_folder(r)
    assert folder.parent == tmp_path.resolve()
    assert len(list(folder.glob("*.bvh"))) == 1 and _gif_frames(folder / "preview.gif") > 1


# --- the parser, defaults and help ----------------------------------------------------------------
@pytest.mark.parametrize("text, frames", [
    ("0,40,80,127", [0, 40, 80, 127]), (" 0 , 40 ", [0, 40]), ("7", [7]), ("0-120:40", [0, 40, 80, 120]),
    ("0-120:40,127", [0, 40, 80, 120, 127]), ("0-3", [0, 1, 2, 3]), ("0-10:4,11", [0, 4, 8, 11]),
    ("0,5-7", [0, 5, 6, 7]), ("0009", [9]),
])
def test_frame_list_parses_lists_and_ranges(text, frames):
    from ninb.cli import frame_list

    assert frame_list(text) == frames


def _subparsers(parser):
    import argparse

    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, child in act.choices.items():
                yield name, child
                for sub_name, grandchild in _subparsers(child):
                    yield f"{name} {sub_name}", grandchild


def test_cli_training_defaults_are_the_config_defaults():
    """`ninb train ldm` trained with the VAE's lr and minutes."""
    import dataclasses

    from ninb.cli import build_parser
    from ninb.train.distill import DistillConfig
    from ninb.train.ldm import LDMTrainConfig
    from ninb.train.vae import VAETrainConfig

    from ninb.eval.train_evaluator import EvaluatorTrainConfig

    parsers = dict(_subparsers(build_parser()))
    checked = 0
    for name, cls in (("train vae", VAETrainConfig), ("train ldm", LDMTrainConfig),
                      ("train evaluator", EvaluatorTrainConfig), ("train distill", DistillConfig)):
        fields = {f.name: f.default for f in dataclasses.fields(cls)}
        for act in parsers[name]._actions:
            if act.dest in fields:
                assert act.default == fields[act.dest], (name, act.dest, act.default, fields[act.dest])
                checked += 1
        assert {"lr", "minutes", "batch", "seed", "threads"} <= {a.dest for a in parsers[name]._actions}
    assert checked >= 27
    a = parsers["train distill"].parse_args(["--data", "d", "--out", "o", "--steps", "6", "--cfg", "1.5"])
    assert (_train_config_of(a).steps, _train_config_of(a).cfg, a.model) == (6, 1.5, "bandai-small")
    assert parsers["train ldm"].parse_args(["--data", "d", "--out", "o", "--vae", "v"]).lr == LDMTrainConfig.lr
    from ninb.train_commands import _train_config

    a = parsers["train ldm"].parse_args(["--data", "d", "--out", "o", "--vae", "v", "--p-bernoulli", "0.35",
                                         "--max-startend-keys", "8", "--p-late", "0.2", "--p-partial", "0.1",
                                         "--lambda-geo", "0.3"])
    cfg = _train_config(a, LDMTrainConfig)
    assert (cfg.p_bernoulli, cfg.max_startend_keys, cfg.p_late, cfg.p_partial, cfg.lambda_geo) == (0.35, 8, 0.2, 0.1, 0.3)


def _train_config_of(a):
    from ninb.train.distill import DistillConfig
    from ninb.train_commands import _train_config

    return _train_config(a, DistillConfig)


def test_every_option_has_help_and_no_command_is_missing():
    from ninb.cli import COMMANDS, build_parser

    p = build_parser()
    parsers = dict(_subparsers(p))
    assert set(COMMANDS) <= set(parsers) and "bench" not in parsers
    import argparse

    for name, sp in parsers.items():
        for act in sp._actions:
            if not isinstance(act, argparse._SubParsersAction):  # options and positionals
                assert act.help, f"ninb {name}: {act.option_strings or act.dest} has no help text"


def test_help_and_version_import_no_torch(tmp_path):
    code = ("import sys, io, contextlib\nfrom ninb.cli import main\n"
            "for argv in (['--help'], ['--version']):\n"
            "    with contextlib.redirect_stdout(io.StringIO()) as f:\n"
            "        assert main(argv) == 0\n"
            "    print(f.getvalue().strip().splitlines()[0])\n"
            "print('torch' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("usage: ninb") and lines[1] == f"ninb {ninb.__version__}" and lines[2] == "False"


def test_run_json_records_seed_options_model_and_input(tiny_model_dir, tmp_path):
    from ninb.cli import DEFAULT_SEED, main

    src = require_fixture(WALK)
    out = tmp_path / "o"
    assert main(["inbetween", str(src), "--scale", str(SCALE), "--frames", "0-20:10", "--samples", "1", "--method", "slerp",
                 "--out", str(out), "--model", str(tiny_model_dir), "--quiet"]) == 0
    doc = json.loads((out / "run.json").read_text())
    assert doc["seed"] == DEFAULT_SEED == 0 and doc["ninb"] == ninb.__version__
    assert doc["options"]["frames"] == [0, 10, 20] and doc["options"]["n_samples"] == 1 and doc["length"] == 21
    assert doc["options"]["cfg"] == 1.2  # no --cfg: the model's scale for the method, recorded as sampled
    assert doc["input"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert doc["model"]["folder"] == str(Path(tiny_model_dir).resolve()) and len(doc["model"]["sha256"]) == 64
    assert doc["scale"] == SCALE and abs(doc["fps"] - 30.0) < 1e-3
    assert set(doc["files"]) == {p.name for p in out.iterdir()} - {"run.json"}


def test_inbetween_without_scale_reads_metres_and_names_the_scale_to_use(tiny_model_dir, tmp_path, capsys):
    """``ninb.load_bvh`` reads file units as metres (one default); ``ninb inbetween`` without
    ``--scale`` infers a rig's unit from its height, prints it and records it in run.json; with
    ``--rig none`` (the model's skeleton only, nothing inferred) a centimetre file is refused
    before sampling with the scale that fits."""
    from ninb.cli import main
    from ninb.io.bvh import DEFAULT_SCALE, load_bvh
    import inspect

    assert inspect.signature(load_bvh).parameters["scale"].default == DEFAULT_SCALE == 1.0
    src = require_fixture(WALK)
    out = tmp_path / "o"
    assert main(["inbetween", str(src), "--frames", "0,20", "--samples", "1", "--method", "slerp",
                 "--model", str(tiny_model_dir), "--quiet", "--out", str(out)]) == 0
    assert "units: cm (0.01 m), inferred from the rig's height" in capsys.readouterr().err
    rec = json.loads((out / "run.json").read_text())["rig"]
    assert rec["unit"] == "cm" and rec["metres_per_unit"] == 0.01 and rec["inferred"] is True
    out = tmp_path / "o2"
    assert main(["inbetween", str(src), "--frames", "0,20", "--samples", "1", "--method", "slerp", "--rig", "none",
                 "--model", str(tiny_model_dir), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "scale" in err and "0.01" in err and "Traceback" not in err
    assert not out.exists()
