"""Keyframes <-> JSON (schema ninb-keyframes v1, read and written for full-body keys; v2 in
test_partial_keys.py): exact round trips, JSON-path errors, masks."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from model_fixtures import walk_motion

import ninb
from ninb.keyframes_json import schema


@pytest.fixture(scope="module")
def motion():
    return walk_motion()


@pytest.fixture(scope="module")
def keys(motion):
    return ninb.Keyframes.from_motion(motion, [0, 17, 40, 99])


def _err(doc, skeleton=None) -> str:
    with pytest.raises(ninb.KeyframeError) as e:
        ninb.Keyframes.from_json(doc, skeleton=skeleton)
    return str(e.value)


def test_round_trip_is_exact(keys, tmp_path):
    text = keys.to_json()
    for src in (text, json.loads(text), text.encode(), tmp_path / "k.json"):
        if isinstance(src, Path):
            src.write_text(text)
        back = ninb.Keyframes.from_json(src)
        assert np.array_equal(back.frames, keys.frames)
        assert np.array_equal(back.local_rot, keys.local_rot)
        assert np.array_equal(back.root_pos, keys.root_pos)
        assert back.fps == keys.fps and back.scale == keys.scale
        assert back.skeleton.names == keys.skeleton.names
        assert np.array_equal(back.skeleton.parents, keys.skeleton.parents)
        assert np.array_equal(back.skeleton.offsets, keys.skeleton.offsets)
        assert back.skeleton.channels == keys.skeleton.channels
        assert back.to_json() == text


def test_document_matches_shipped_schema(keys):
    jsonschema = pytest.importorskip("jsonschema")
    s = schema()
    jsonschema.Draft7Validator.check_schema(s)
    jsonschema.validate(json.loads(keys.to_json()), s)
    jsonschema.validate(json.loads(keys.to_json(rotation="euler", length_unit="cm")), s)


def test_euler_and_units(keys, motion):
    back = ninb.Keyframes.from_json(keys.to_json(rotation="euler", length_unit="cm"), skeleton=motion.skeleton)
    dots = np.abs((back.local_rot * keys.local_rot).sum(-1))
    assert np.allclose(dots, 1.0, atol=1e-9)
    assert np.allclose(back.root_pos, keys.root_pos, atol=1e-12)
    doc = json.loads(keys.to_json(length_unit="mm"))
    assert doc["keys"][0]["root_position"][1] == pytest.approx(1000 * keys.root_pos[0, 1])
    for bad in ({"length_unit": ["m"]}, {"rotation": ["euler"]}):
        with pytest.raises(ninb.KeyframeError, match=next(iter(bad))):
            keys.to_json(**bad)


@pytest.mark.parametrize("big", [1.34e154, 1e300])
def test_huge_json_quaternion_is_normalised_without_overflow(keys, big):
    """A quaternion component past ~1e154 overflows a plain norm (the HTTP fuzzer found one at 1.34e154):
    the key reads as the same rotation, no warning; tiny and zero ones are still refused by path."""
    import warnings

    doc = json.loads(keys.to_json())
    name = keys.skeleton.names[3]
    q = np.array(doc["keys"][1]["rotations"][name], dtype=np.float64)
    doc["keys"][1]["rotations"][name] = [float(x) for x in q / np.abs(q).max() * big]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = ninb.Keyframes.from_json(doc)
    want = q / np.linalg.norm(q)
    got = back.local_rot[1, 3]
    assert np.isfinite(got).all() and abs(abs(float(got @ want)) - 1.0) < 1e-12
    doc["keys"][1]["rotations"][name] = [1e-9, 0.0, -1e-9, 0.0]
    assert f"rotations.{name}" in _err(copy.deepcopy(doc)) and "zero quaternion" in _err(doc)


def test_errors_name_the_json_path(keys, motion):
    good = json.loads(keys.to_json())
    cases = [
        (lambda d: d["keys"][2]["rotations"].__setitem__("Hips", [1, 2, 3]), "$.keys[2].rotations.Hips:"),
        (lambda d: d["keys"][1]["rotations"].pop("Head"), "$.keys[1].rotations.Head:"),
        (lambda d: d["keys"][1]["rotations"].__setitem__("Tail", [0, 0, 0, 1]), "$.keys[1].rotations.Tail:"),
        (lambda d: d["keys"][1]["rotations"].__setitem__("Hips", [0, 0, 0, 0]), "$.keys[1].rotations.Hips:"),
        (lambda d: d["keys"][0]["rotations"]["Spine"].__setitem__(1, "x"), "$.keys[0].rotations.Spine[1]:"),
        (lambda d: d["keys"][3].__setitem__("frame", 5), "$.keys[3].frame:"),
        (lambda d: d["keys"][3].__setitem__("frame", 2.5), "$.keys[3].frame:"),
        (lambda d: d["keys"][3].__setitem__("frame", True), "$.keys[3].frame:"),
        (lambda d: d["keys"][0].pop("root_position"), "$.keys[0].root_position:"),
        (lambda d: d["keys"][0]["root_position"].__setitem__(0, float("nan")), "$.keys[0].root_position[0]:"),
        (lambda d: d["keys"][0].__setitem__("joints", ["Hips", "Nope"]), "$.keys[0].joints[1]:"),
        (lambda d: d["keys"][0].__setitem__("extra", 1), "$.keys[0].extra:"),
        (lambda d: d.__setitem__("version", 3), "$.version:"),
        (lambda d: d.__setitem__("format", "bvh"), "$.format:"),
        (lambda d: d.__setitem__("fps", -1), "$.fps:"),
        (lambda d: d.__setitem__("keys", []), "$.keys:"),
        (lambda d: d["units"].__setitem__("length", "ft"), "$.units.length:"),
        (lambda d: d["skeleton"]["parents"].__setitem__(3, 7), "$.skeleton.parents[3]:"),
        (lambda d: d["skeleton"]["joints"].__setitem__(1, "Hips"), "$.skeleton.joints:"),
        (lambda d: d["skeleton"].pop("offsets"), "$.skeleton.offsets:"),
        (lambda d: d["skeleton"]["channels"][2].__setitem__(0, "Wrotation"), "$.skeleton.channels[2][0]:"),
        # a list or object where a name is expected: a typed error, not TypeError from `in` on a dict/set
        (lambda d: d["units"].__setitem__("length", ["m"]), "$.units.length:"),
        (lambda d: d["units"].__setitem__("rotation", {"q": 1}), "$.units.rotation:"),
        (lambda d: d["skeleton"]["channels"][2].__setitem__(0, ["Xrotation"]), "$.skeleton.channels[2][0]:"),
        (lambda d: d.__setitem__("version", [1]), "$.version:"),
    ]
    for mutate, where in cases:
        d = copy.deepcopy(good)
        mutate(d)
        msg = _err(d)
        assert msg.startswith(where), (where, msg)
    d = copy.deepcopy(good)
    d["skeleton"]["joints"] = d["skeleton"]["joints"][::-1]
    assert _err(d, skeleton=motion.skeleton).startswith("$.skeleton.joints:")
    assert _err("{not json").startswith("$: not valid JSON")
    assert _err('{"fps": NaN}').startswith("$: NaN")
    assert "cannot read" in _err("/nonexistent/keys.json")


def test_v1_rotation_masks_are_refused_and_v2_partial_keys_are_sampled(keys, motion, tiny_pipe):
    # version 1's `joints` masked rotations, which no sampler honoured: refused, naming the path
    d = json.loads(keys.to_json())
    assert d["version"] == 1  # full-body keys are still written as version 1
    d["keys"][1] = {"frame": 17, "joints": ["Hips", "Foot_L", "Foot_R"],
                    "rotations": {n: d["keys"][1]["rotations"][n] for n in ("Hips", "Foot_L", "Foot_R")}}
    msg = _err(d)
    assert msg.startswith("$.keys[1].joints:") and "joint_mask" in msg and "version-2" in msg
    # version 2: the same joints as world positions (partial keys), round trip and sampling
    part = ninb.Keyframes.from_motion(motion, [0, 17, 40, 99], joints=["Hips", "Foot_L", "Foot_R"])
    doc = json.loads(part.to_json())
    assert doc["version"] == 2 and set(doc["keys"][1]) == {"frame", "root_position", "facing", "positions"}
    back = ninb.Keyframes.from_json(doc)
    assert back.is_partial and np.array_equal(back.joint_mask, part.joint_mask)
    assert back.to_json() == part.to_json()
    out = tiny_pipe.inbetween(ninb.Keyframes.from_json(doc, skeleton=tiny_pipe.skeleton), length=100, steps=2, guidance=dict(refine_steps=2))
    assert out[0].n_frames == 100


def test_from_poses_does_not_modify_callers_array(motion):
    rot = motion.local_rot[:2].copy() * 2.0
    before = rot.copy()
    k = ninb.Keyframes.from_poses(motion.skeleton, [0, 5], rot, motion.root_pos[:2])
    assert np.array_equal(rot, before) and np.allclose(np.linalg.norm(k.local_rot, axis=-1), 1.0)


