"""Hostile and malformed input on every surface (API, CLI, service, model folder): each case is a
typed error, a one-line CLI error with exit status 2, or a JSON 4xx; never a silently wrong
result, a traceback, a 5xx or a hang. One test (or group) per way such input got through."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from model_fixtures import PYTHON_DIR, WALK, walk_motion

import ninb
from ninb import cancellation
from ninb.cli import main
from ninb.errors import BvhError, CheckpointError, KeyframeError, NinbValueError, SamplingCancelled
from ninb.io.bvh import load_bvh_bytes
from ninb.json_text import MAX_INT_DIGITS


@pytest.fixture(scope="module")
def keys():
    return ninb.Keyframes.from_motion(walk_motion(), [0, 30, 60])


def _cli(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if "error:" in ln]
    assert "Traceback" not in cap.err, cap.err
    return rc, lines


def _cli_error(argv, capsys, *words):
    rc, lines = _cli(argv, capsys)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ninb"), (rc, lines)
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# --- 1. a keys document whose units.length does not match its values -----------------------------
def test_keys_document_units_checked_against_its_offsets(keys, tiny_pipe, tiny_model_dir, tmp_path, capsys):
    sk = tiny_pipe.skeleton
    good_cm = keys.to_dict(length_unit="cm")
    back = ninb.Keyframes.from_json(good_cm, skeleton=sk)  # right label: loads, same motion
    np.testing.assert_allclose(back.root_pos, keys.root_pos, atol=1e-9)

    metres_as_cm = keys.to_dict(length_unit="m")
    metres_as_cm["units"]["length"] = "cm"
    with pytest.raises(KeyframeError, match=r"\$\.units\.length: .*look like 'm'"):
        ninb.Keyframes.from_json(metres_as_cm, skeleton=sk)
    cm_as_metres = keys.to_dict(length_unit="cm")
    cm_as_metres["units"]["length"] = "m"
    with pytest.raises(KeyframeError, match=r"\$\.units\.length: .*look like 'cm'"):
        ninb.Keyframes.from_json(cm_as_metres, skeleton=sk)
    # without a skeleton to load onto, the document's own offsets are the skeleton: nothing to compare
    assert ninb.Keyframes.from_json(cm_as_metres).skeleton.offsets[1:].any()

    path = tmp_path / "k.json"
    path.write_text(json.dumps(metres_as_cm))
    _cli_error(["inbetween", "--keys", path, "--model", tiny_model_dir, "--out", tmp_path / "out", "--method", "slerp",
                "--quiet"], capsys, "--keys", "units.length")
    assert not (tmp_path / "out").exists()


# --- 2. every method's work bounded by `steps`, and by a time budget ------------------------------
def test_steps_drive_dno_and_latent_opt_iterations(keys, tiny_pipe):
    for method, option in (("dno", "dno_steps"), ("latent-opt", "lo_steps")):
        one = tiny_pipe.inbetween(keys, length=61, method=method, steps=1, seed=3)[0]
        two = tiny_pipe.inbetween(keys, length=61, method=method, steps=2, seed=3)[0]
        assert not np.allclose(one.local_rot, two.local_rot), method  # steps changes the output
        # an explicit iteration count wins over steps: the same bits as steps=2
        same = tiny_pipe.inbetween(keys, length=61, method=method, steps=7, seed=3, guidance={option: 2})[0]
        np.testing.assert_array_equal(same.local_rot, two.local_rot)
    t = time.monotonic()
    tiny_pipe.inbetween(keys, length=61, method="dno", steps=1, seed=0)
    assert time.monotonic() - t < 5.0  # was 300 iterations x 10 ODE steps whatever steps said


def test_time_budget_stops_sampling_at_its_next_step(keys, tiny_pipe):
    for method in ("img", "dno", "latent-opt", "dps", "condmdi"):
        t = time.monotonic()
        with pytest.raises(SamplingCancelled, match="time_budget_s") as e:
            with cancellation.budget(0.0):
                tiny_pipe.inbetween(keys, length=61, n_samples=5, method=method, steps=1000, seed=0)
        assert e.value.reason == "time" and time.monotonic() - t < 5.0, method
    stop = {"now": False}
    with cancellation.budget(stop=lambda: stop["now"]):
        tiny_pipe.inbetween(keys, length=61, method="img", steps=2, seed=0)  # runs while stop() is False
        stop["now"] = True
        with pytest.raises(SamplingCancelled, match="cancelled"):
            tiny_pipe.inbetween(keys, length=61, method="img", steps=2, seed=0)
    tiny_pipe.inbetween(keys, length=61, method="img", steps=2, seed=0)  # outside the block: no budget


# --- 3. numbers of unbounded size in JSON ---------------------------------------------------------
def test_huge_json_integers_are_typed_errors(keys, tiny_model_dir, tmp_path, capsys):
    text = json.dumps(keys.to_dict()).replace('"frame": 0', '"frame": ' + "9" * 4400, 1)
    with pytest.raises(KeyframeError, match="4,400 digits"):
        ninb.Keyframes.from_json(text)
    path = tmp_path / "k.json"
    path.write_text(text)
    with pytest.raises(KeyframeError, match=f"k.json: an integer of 4,400 digits \\(at most {MAX_INT_DIGITS}\\)"):
        ninb.Keyframes.from_json(path)
    _cli_error(["inbetween", "--keys", path, "--model", tiny_model_dir, "--out", tmp_path / "out", "--quiet"],
               capsys, "--keys", "digits")


# --- 5. the unit check for any finite scale; undecodable keys files ---------------------------------
@pytest.mark.parametrize("scale, rig, words", [
    ("1e300", "none", ["centimetres", "--scale 0.01"]), ("1e-300", "none", ["centimetres"]),
    ("1e305", "none", ["scale=1e+305"]), ("1e308", "none", ["root_pos", "NaN or inf"]),
    # with a rig (the default), its height is checked first, in file units (no overflow)
    ("1e300", "auto", ["implausible height 1.53e+302 m", "scale 1e+300"]), ("1e-300", "auto", ["1.53e-298 m"])])
def test_unit_check_safe_for_any_finite_scale(scale, rig, words, tiny_model_dir, tmp_path, capsys):
    _cli_error(["inbetween", WALK, "--frames", "0,30", "--scale", scale, "--rig", rig, "--model", tiny_model_dir,
                "--method", "slerp", "--out", tmp_path / "out", "--quiet"], capsys, *words)


def test_a_bad_byte_in_a_keys_file_is_a_typed_error(keys, tiny_model_dir, tmp_path, capsys):
    path = tmp_path / "k.json"
    path.write_bytes(keys.to_json().encode()[:40] + b"\xff" + keys.to_json().encode()[40:])
    with pytest.raises(KeyframeError, match="not UTF-8 text .byte 0xff at offset 40"):
        ninb.Keyframes.from_json(path)
    with pytest.raises(KeyframeError, match="byte 0xff"):
        ninb.Keyframes.from_json(path.read_bytes())
    line = _cli_error(["inbetween", "--keys", path, "--model", tiny_model_dir, "--out", tmp_path / "out", "--quiet"],
                      capsys, "--keys", "0xff")
    assert line.count("k.json") == 1, line  # the file is named once


# --- 6. the model folder: finite weights, every sub-model's checksums, errors naming the file ------
def _copy_model(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _rehash(folder: Path) -> None:
    from ninb.checkpoint import sha256_file

    cfg = folder / "config.json"
    doc = json.loads(cfg.read_text())
    doc["files"] = {name: sha256_file(folder / name) for name in doc["files"]}
    cfg.write_text(json.dumps(doc))


def test_nan_weights_with_matching_checksums_refused_at_load(tiny_model_dir, tmp_path):
    from safetensors.torch import load_file, save_file

    for sub in ("dit", "condmdi", "tst", "vae"):
        d = _copy_model(tiny_model_dir, tmp_path / sub)
        weights = sorted((d / sub).glob("*.safetensors"))[0]
        state = load_file(str(weights))
        name = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
        state[name] = torch.full_like(state[name], float("nan"))
        save_file(state, str(weights))
        _rehash(d / sub)
        with pytest.raises(CheckpointError, match=f"{sub}/{weights.name}: tensor '{name}' holds NaN"):
            ninb.InBetweener.from_pretrained(d)


@pytest.mark.parametrize("sub", ["condmdi", "tst"])
def test_a_flipped_byte_in_a_baseline_is_found_at_load(sub, tiny_model_dir, tmp_path):
    d = _copy_model(tiny_model_dir, tmp_path / "m")
    weights = sorted((d / sub).glob("*.safetensors"))[0]
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=f"{sub}/{weights.name}: checksum mismatch"):
        ninb.InBetweener.from_pretrained(d)


def test_a_bad_schedule_names_its_file(tiny_model_dir, tmp_path):
    d = _copy_model(tiny_model_dir, tmp_path / "m")
    cfg = d / "dit" / "config.json"
    doc = json.loads(cfg.read_text())
    doc["config"]["schedule"]["beta_end"] = 2.0
    cfg.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match=r"dit/config\.json: config\.schedule: .*beta_end"):
        ninb.InBetweener.from_pretrained(d)


# --- 7. one seed rule on every surface ---------------------------------------------------------------
def test_seed_range_is_the_same_on_api_and_cli(keys, tiny_pipe, tiny_model_dir, tmp_path, capsys):
    top = 2**64 - 1
    a = tiny_pipe.inbetween(keys, length=61, method="img", steps=2, seed=top)[0]
    b = tiny_pipe.inbetween(keys, length=61, method="img", steps=2, seed=top)[0]
    np.testing.assert_array_equal(a.local_rot, b.local_rot)
    for bad in (2**64, -1, True, 3.0, "3"):
        with pytest.raises(NinbValueError, match=r"seed: expected an integer in \[0, 18446744073709551615\]"):
            tiny_pipe.inbetween(keys, length=61, method="slerp", seed=bad)
    rc, lines = _cli(["inbetween", WALK, "--frames", "0,30", "--scale", "0.01", "--model", tiny_model_dir, "--method",
                      "slerp", "--samples", "1", "--seed", str(top), "--out", tmp_path / "ok", "--quiet"], capsys)
    assert rc == 0 and json.loads((tmp_path / "ok" / "run.json").read_text())["seed"] == top
    rc, lines = _cli(["inbetween", WALK, "--frames", "0,30", "--seed", str(2**64), "--out", tmp_path / "x"], capsys)
    assert rc == 2 and "--seed: expected an integer in [0, 18446744073709551615]" in lines[0], lines


# --- 8. clear messages ----------------------------------------------------------------------------------
def test_far_positions_refused_before_sampling(keys, tiny_pipe, monkeypatch):
    import ninb.pipeline as pipeline

    monkeypatch.setattr(pipeline, "run_method", lambda *a, **k: pytest.fail("sampled keys it should have refused"))
    far = ninb.Keyframes(keys.skeleton, keys.frames, keys.local_rot, keys.root_pos + [0.0, 0.0, 1e30], keys.fps, keys.scale)
    with pytest.raises(KeyframeError, match=r"keyframes\.root_pos: 1e\+30 m is beyond 100000 m"):
        tiny_pipe.inbetween(far, length=61, method="img", steps=2)
    path = ninb.Keyframes.root_path(tiny_pipe.skeleton, [[0.0, 0.0], [3e6, 0.0]], frames=[0, 30])
    with pytest.raises(KeyframeError, match="root_pos: 3e\\+06 m is beyond"):
        tiny_pipe.inbetween(path, length=31, method="img", steps=2)


def test_messages_say_what_is_wrong(keys, tiny_pipe, capsys, tmp_path):
    with pytest.raises(KeyframeError, match="empty string: expected JSON text"):
        ninb.Keyframes.from_json("")
    empty = tmp_path / "empty.json"
    empty.write_text("\n")
    with pytest.raises(KeyframeError, match="empty.json: empty: expected a JSON document"):
        ninb.Keyframes.from_json(empty)
    with pytest.raises(KeyframeError, match="flat list of frame indices"):
        ninb.Keyframes.from_motion(walk_motion(), [[0, 30]])
    slow = ninb.Keyframes(keys.skeleton, keys.frames, keys.local_rot, keys.root_pos, 1e-300, keys.scale)
    with pytest.raises(KeyframeError) as e:
        tiny_pipe.inbetween(slow, length=61, method="slerp")
    assert "fps" in str(e.value) and len(str(e.value)) < 200 and "0" * 30 not in str(e.value), str(e.value)
    slow.fps = 0.002  # allowed, but far too long for the model: the frame count reads as a number
    with pytest.raises(KeyframeError, match=r"is 900,001 frames at the model's 30 fps; at most"):
        tiny_pipe.inbetween(slow, length=61, method="slerp")
    _cli_error(["inbetween", WALK, "--frames", "-1,30", "--out", tmp_path / "o"], capsys, "--frames", "no sign")
    _cli_error(["inbetween", WALK, "--frames", "0,30", "--cfg", "-1e999", "--out", tmp_path / "o"], capsys, "--cfg", "finite")


# --- 9. duplicate joint names ------------------------------------------------------------------------------
def test_duplicate_joint_names_refused_naming_the_line():
    text = WALK.read_text()
    lines = text.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip().startswith(("ROOT", "JOINT")))
    name = lines[first].split()[1]
    second = next(i for i, ln in enumerate(lines) if ln.strip().startswith("JOINT") and i > first)
    lines[second] = lines[second].replace(lines[second].split()[1], name)
    with pytest.raises(BvhError, match=f"dup.bvh:{second + 1}: joint name '{name}' is used twice .*line {first + 1}") as e:
        load_bvh_bytes("\n".join(lines).encode(), "dup.bvh")
    assert e.value.line == second + 1
