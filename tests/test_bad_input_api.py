"""Bad input to the library API (``InBetweener``, ``Keyframes``, model folders): every case
is a typed ninb error whose message names the argument or field, raised before sampling.

Each case is (id, call, error class, text the message must contain). The calls run on the
tiny test model; none of them may reach the sampler (a spy on ``run_method`` checks it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest
import torch

from model_fixtures import STEPS, walk_motion

import ninb.pipeline as pipeline_mod
from ninb.guidance import GuidanceConfig
from ninb.errors import CheckpointError, KeyframeError, NinbError, NinbValueError
from ninb.keyframes import Keyframes
from ninb.pipeline import MAX_ROWS, InBetweener


@pytest.fixture(scope="module")
def walk():
    return walk_motion()


@pytest.fixture(scope="module")
def keys(walk):
    return Keyframes.from_motion(walk, [0, 20, 40])


def _scaled_keys(walk, factor):
    """The walk's keys as if its file were in other units and loaded at scale 1."""
    sk = dataclasses.replace(walk.skeleton, offsets=walk.skeleton.offsets * factor)
    return Keyframes(sk, np.array([0, 20, 40]), walk.local_rot[[0, 20, 40]], walk.root_pos[[0, 20, 40]] * factor,
                     30.0, 1.0)


def _renamed(walk, j, new):
    names = list(walk.skeleton.names)
    names[j] = new
    sk = dataclasses.replace(walk.skeleton, names=names)
    return Keyframes(sk, np.array([0, 40]), walk.local_rot[[0, 40]], walk.root_pos[[0, 40]], 30.0, walk.scale)


def _keys_fps(walk, fps):
    k = Keyframes.from_motion(walk, [0, 20, 40])
    k.fps = fps  # a dataclass: a caller can set it after construction
    return k


# (id, kwargs for pipe.inbetween on `keys`, error class, text in the message)
CALL_CASES = [
    ("steps-bool", dict(steps=True), NinbValueError, "steps"),
    ("steps-float", dict(steps=1.5), NinbValueError, "steps"),
    ("steps-zero", dict(steps=0), NinbValueError, "steps"),
    ("steps-huge", dict(steps=10**9), NinbValueError, "steps"),
    ("steps-str", dict(steps="10"), NinbValueError, "steps"),
    ("n_samples-bool", dict(n_samples=True), NinbValueError, "n_samples"),
    ("n_samples-zero", dict(n_samples=0), NinbValueError, "n_samples"),
    ("n_samples-float", dict(n_samples=2.0), NinbValueError, "n_samples"),
    ("n_samples-10000", dict(n_samples=10000), NinbValueError, "n_samples"),
    ("seed-2**70", dict(seed=2**70), NinbValueError, "seed"),
    ("seed-str", dict(seed="abc"), NinbValueError, "seed"),
    ("seed-float", dict(seed=1.5), NinbValueError, "seed"),
    ("seed-negative", dict(seed=-1), NinbValueError, "seed"),
    ("seed-bool", dict(seed=True), NinbValueError, "seed"),
    ("cfg-str", dict(cfg="1.2"), NinbValueError, "cfg"),
    ("cfg-list", dict(cfg=[1.2]), NinbValueError, "cfg"),
    ("cfg-nan", dict(cfg=float("nan")), NinbValueError, "cfg"),
    ("cfg-inf", dict(cfg=math.inf), NinbValueError, "cfg"),
    ("cfg-negative", dict(cfg=-1.0), NinbValueError, "cfg"),
    ("cfg-huge-int", dict(cfg=10**400), NinbValueError, "cfg"),
    ("method-bogus", dict(method="bogus"), NinbValueError, "method"),
    ("method-none", dict(method=None), NinbValueError, "method"),
    ("progress-str", dict(progress="yes"), NinbValueError, "progress"),
    ("length-zero", dict(length=0), KeyframeError, "length"),
    ("length-bool", dict(length=True), KeyframeError, "length"),
    ("length-float", dict(length=41.0), KeyframeError, "length"),
    ("length-over-limit", dict(length=4097), KeyframeError, "length"),
    ("length-before-last-key", dict(length=30), KeyframeError, "frames"),
    ("lo_steps-huge", dict(method="latent-opt", lo_steps=10**6), NinbValueError, "lo_steps"),
    ("lo_steps-float", dict(method="latent-opt", lo_steps=3.5), NinbValueError, "lo_steps"),
    ("dno_steps-huge", dict(method="dno", dno_steps=10**7), NinbValueError, "dno_steps"),
    ("dno_ode_steps-over-schedule", dict(method="dno", dno_ode_steps=5000), NinbValueError, "dno_ode_steps"),
    ("inner_steps-huge", dict(inner_steps=10**6), NinbValueError, "inner_steps"),
    ("final_inner_steps-huge", dict(final_inner_steps=10**5), NinbValueError, "final_inner_steps"),
    ("window-over-model", dict(window=1000), NinbValueError, "window"),
    ("unknown-option", dict(bogus_option=1), NinbValueError, "bogus_option"),
    ("threads-zero", dict(threads=0), NinbValueError, "threads"),
    ("threads-word", dict(threads="many"), NinbValueError, "threads"),
    ("threads-bool", dict(threads=True), NinbValueError, "threads"),
    ("threads-float", dict(threads=2.0), NinbValueError, "threads"),
    ("snap_keys-str", dict(snap_keys="no"), NinbValueError, "snap_keys"),
]


@pytest.fixture
def no_sampling(monkeypatch):
    """Fails the test if a call reaches the sampler (validation must come first)."""
    def spy(*a, **k):
        raise AssertionError("reached run_method: the bad input was not caught up front")

    monkeypatch.setattr(pipeline_mod, "run_method", spy)


@pytest.mark.parametrize("kwargs, cls, text", [c[1:] for c in CALL_CASES], ids=[c[0] for c in CALL_CASES])
def test_bad_call_arguments(tiny_pipe, keys, no_sampling, kwargs, cls, text):
    fields = {f.name for f in dataclasses.fields(GuidanceConfig)} | {"bogus_option"}
    guidance = {k: v for k, v in kwargs.items() if k in fields}
    kw = {"length": 41, "steps": STEPS, "seed": 0, **{k: v for k, v in kwargs.items() if k not in fields}}
    with pytest.raises(cls) as e:
        tiny_pipe.inbetween(keys, **kw, guidance=guidance or None)
    assert isinstance(e.value, NinbError)
    assert text in str(e.value), str(e.value)


# (id, function of the walk -> keyframes, error class, text in the message)
KEY_CASES = [
    ("not-keyframes", lambda w: w, KeyframeError, "keyframes"),
    ("fps-zero", lambda w: _keys_fps(w, 0.0), KeyframeError, "fps"),
    ("fps-nan", lambda w: _keys_fps(w, float("nan")), KeyframeError, "fps"),
    ("fps-negative", lambda w: _keys_fps(w, -30.0), KeyframeError, "fps"),
    ("fps-str", lambda w: _keys_fps(w, "30"), KeyframeError, "fps"),
    ("centimetres", lambda w: _scaled_keys(w, 100.0), KeyframeError, "scale=0.01"),
    ("millimetres", lambda w: _scaled_keys(w, 1000.0), KeyframeError, "scale=0.001"),
    ("inches", lambda w: _scaled_keys(w, 1 / 0.0254), KeyframeError, "scale=0.0254"),
    ("tiny-units", lambda w: _scaled_keys(w, 0.01), KeyframeError, "scale=100"),
    ("renamed-joint", lambda w: _renamed(w, 5, "Spine_renamed"), KeyframeError, "Spine_renamed"),
    ("off-grid-120fps", lambda w: Keyframes.from_motion(w.resample(120.0), [0, 41, 80]), KeyframeError, "snap_keys"),
    ("off-grid-60fps", lambda w: Keyframes.from_motion(w.resample(60.0), [0, 21, 40]), KeyframeError, "[21]"),
]


@pytest.mark.parametrize("make, cls, text", [c[1:] for c in KEY_CASES], ids=[c[0] for c in KEY_CASES])
def test_bad_keyframes(tiny_pipe, walk, no_sampling, make, cls, text):
    """Keys meant for the model's own skeleton (``rig=None``: no retargeting of a renamed joint)."""
    with pytest.raises(cls) as e:
        tiny_pipe.inbetween(make(walk), length=81, steps=STEPS, seed=0, rig=None)
    assert text in str(e.value), str(e.value)


def test_fewer_joints_names_the_missing_ones(tiny_pipe, walk, no_sampling):
    sk = walk.skeleton
    keep = list(range(sk.n_joints - 1))
    small = dataclasses.replace(sk, names=sk.names[:-1], parents=sk.parents[:-1], offsets=sk.offsets[:-1],
                                end_sites=sk.end_sites[:-1], channels=sk.channels[:-1])
    k = Keyframes(small, np.array([0, 40]), walk.local_rot[[0, 40]][:, keep], walk.root_pos[[0, 40]], 30.0, walk.scale)
    with pytest.raises(KeyframeError, match=sk.names[-1]):
        tiny_pipe.inbetween(k, length=41, rig=None)


def test_changed_parent_names_the_joint(tiny_pipe, walk, no_sampling):
    sk = walk.skeleton
    j = sk.n_joints - 1
    parents = sk.parents.copy()
    parents[j] = 0
    k = Keyframes(dataclasses.replace(sk, parents=parents), np.array([0, 40]), walk.local_rot[[0, 40]],
                  walk.root_pos[[0, 40]], 30.0, walk.scale)
    with pytest.raises(KeyframeError, match=sk.names[j]):
        tiny_pipe.inbetween(k, length=41, rig=None)


def test_off_grid_keys_with_snap_keys_run(tiny_pipe, walk):
    """The opt-in keeps the old behaviour: nearest model frame."""
    k = Keyframes.from_motion(walk.resample(120.0), [0, 41, 80])
    (m,) = tiny_pipe.inbetween(k, length=81, method="slerp", snap_keys=True)
    assert m.n_frames == 81 and m.fps == 120.0


def test_batch_errors_name_the_set(tiny_pipe, walk, keys, no_sampling):
    with pytest.raises(KeyframeError, match="keysets"):
        tiny_pipe.inbetween_batch([], length=41)
    with pytest.raises(KeyframeError, match="keysets"):
        tiny_pipe.inbetween_batch(keys, length=41)
    with pytest.raises(KeyframeError, match=r"keysets\[1\].*scale=0.01"):
        tiny_pipe.inbetween_batch([keys, _scaled_keys(walk, 100.0)], length=41)
    with pytest.raises(NinbValueError, match=f"n_samples.*{MAX_ROWS}"):
        tiny_pipe.inbetween_batch([keys] * 3, length=41, n_samples=MAX_ROWS // 2)


def test_sample_windows_bad_tensors(tiny_pipe, no_sampling):
    j = tiny_pipe.skeleton.n_joints
    rot = torch.zeros(1, 16, j, 4)
    rot[..., 3] = 1
    root = torch.zeros(1, 16, 3)
    mask = torch.zeros(1, 16, dtype=torch.bool)
    mask[0, 0] = True
    with pytest.raises(KeyframeError, match="key_mask"):
        tiny_pipe.sample_windows(rot, root, mask.numpy())
    with pytest.raises(KeyframeError, match="key_mask"):
        tiny_pipe.sample_windows(rot, root, mask[None])
    with pytest.raises(KeyframeError, match="length"):
        big = torch.zeros(1, 200, dtype=torch.bool)
        tiny_pipe.sample_windows(torch.zeros(1, 200, j, 4), torch.zeros(1, 200, 3), big)
    with pytest.raises(NinbValueError, match="steps"):
        tiny_pipe.sample_windows(rot, root, mask, steps=-3)
    with pytest.raises(NinbValueError, match="seed"):
        tiny_pipe.sample_windows(rot, root, mask, seed=2**64)


def test_bad_construction(tiny_pipe, tiny_model_dir):
    with pytest.raises(NinbValueError, match="memory_budget"):
        InBetweener(tiny_pipe.vae, tiny_pipe.dit, tiny_pipe.schedule, memory_budget=0)
    with pytest.raises(NinbValueError, match="threads"):
        InBetweener.from_pretrained(tiny_model_dir, threads=-1)


def test_bad_env_threads(tiny_pipe, keys, no_sampling, monkeypatch):
    monkeypatch.setenv("NINB_THREADS", "lots")
    with pytest.raises(NinbValueError, match="NINB_THREADS"):
        tiny_pipe.inbetween(keys, length=41)


# (id, change to model.json, text in the message)
CARD_CASES = [
    ("not-an-object", lambda c: [1, 2], "JSON object"),
    ("fps-string", lambda c: {**c, "fps": "30"}, "fps"),
    ("fps-disagrees", lambda c: {**c, "fps": 60}, "fps"),
    ("window-disagrees", lambda c: {**c, "window": 64}, "window"),
    ("window-float", lambda c: {**c, "window": 128.5}, "window"),
    ("name-number", lambda c: {**c, "name": 3}, "name"),
    ("guidance-list", lambda c: {**c, "guidance": [1]}, "guidance"),
    ("cfg-number", lambda c: {**c, "cfg": 1.2}, "cfg"),
    ("cfg-unknown-method", lambda c: {**c, "cfg": {"imgg": 1.0}}, "cfg.imgg"),
    ("cfg-string-scale", lambda c: {**c, "cfg": {"img": "0.8"}}, "cfg.img"),
    ("cfg-negative-scale", lambda c: {**c, "cfg": {"img": -1}}, "cfg.img"),
    ("cfg-nan-scale", lambda c: {**c, "cfg": {"none": float("nan")}}, "cfg.none"),
    ("demo-pose-shape", lambda c: {**c, "demo": {**c["demo"], "poses": [{"local_rot": [[0, 0, 0, 1]], "root_pos": [0, 0, 0]}]}},
     "demo.poses[0].local_rot"),
    ("demo-pose-nan", lambda c: {**c, "demo": {**c["demo"], "poses": [{**c["demo"]["poses"][0], "root_pos": [0, float("nan"), 0]},
                                                                        c["demo"]["poses"][1]]}}, "demo.poses[0].root_pos"),
    ("demo-frames-decreasing", lambda c: {**c, "demo": {**c["demo"], "frames": [40, 0]}}, "demo.frames"),
    ("demo-frames-bool", lambda c: {**c, "demo": {**c["demo"], "frames": [0, True]}}, "demo.frames[1]"),
    ("demo-offset-short", lambda c: {**c, "demo": {**c["demo"], "offset": [1, 2]}}, "demo.offset"),
]


@pytest.mark.parametrize("change, text", [c[1:] for c in CARD_CASES], ids=[c[0] for c in CARD_CASES])
def test_bad_model_card(tiny_model_dir, tmp_path, change, text):
    d = tmp_path / "m"
    shutil.copytree(tiny_model_dir, d)
    card = json.loads((d / "model.json").read_text())
    (d / "model.json").write_text(json.dumps(change(card)))
    with pytest.raises(CheckpointError) as e:
        InBetweener.from_pretrained(d)
    assert "model.json" in str(e.value) and text in str(e.value), str(e.value)



# --- keyframe values at the edges of their types ------------------------------------------------
@pytest.mark.parametrize("frames", [[0, 2**63], [0, 2**70], [0, 1e300], [0, 10_000_001]])
def test_huge_frame_index_is_named_not_wrapped_negative(keys, frames):
    k = Keyframes(frames=[0, 1], local_rot=keys.local_rot[:2], root_pos=keys.root_pos[:2], skeleton=keys.skeleton, fps=keys.fps)
    with pytest.raises(KeyframeError) as e:
        Keyframes(frames=frames, local_rot=k.local_rot, root_pos=k.root_pos, skeleton=k.skeleton, fps=k.fps)
    msg = str(e.value)
    assert msg.startswith("frames:") and "negative" not in msg


def test_string_frames_are_a_keyframe_error(keys):
    with pytest.raises(KeyframeError, match="^frames: expected integer"):
        Keyframes(frames=["0", "1"], local_rot=keys.local_rot[:2], root_pos=keys.root_pos[:2], skeleton=keys.skeleton, fps=keys.fps)


def test_huge_quaternion_is_normalised_not_zeroed(keys):
    rot = keys.local_rot[:2].copy()
    rot[1, 3] = rot[1, 3] * 1e300 / np.linalg.norm(rot[1, 3])
    k = Keyframes(frames=[0, 1], local_rot=rot, root_pos=keys.root_pos[:2], skeleton=keys.skeleton, fps=keys.fps)
    np.testing.assert_allclose(np.linalg.norm(k.local_rot, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(k.local_rot[1, 3], keys.local_rot[1, 3] / np.linalg.norm(keys.local_rot[1, 3]), atol=1e-12)
    assert np.isfinite(rot).all() and np.abs(rot[1, 3]).max() > 1e299  # the caller's array is untouched


def test_guidance_takes_a_mapping_or_a_config_and_nothing_else(tiny_pipe, keys):
    kw = dict(length=41, steps=STEPS, seed=0, method="img")
    as_map = tiny_pipe.inbetween(keys, **kw, guidance={"inner_steps": 1})[0]
    as_config = tiny_pipe.inbetween(keys, **kw, guidance=tiny_pipe.guidance.replace(inner_steps=1))[0]
    default = tiny_pipe.inbetween(keys, **kw)[0]
    np.testing.assert_array_equal(as_map.local_rot, as_config.local_rot)
    assert not np.array_equal(as_map.local_rot, default.local_rot)
    for bad in (5, "inner_steps=1", [("inner_steps", 1)]):
        with pytest.raises(NinbValueError, match="^guidance: expected a mapping"):
            tiny_pipe.inbetween(keys, **kw, guidance=bad)
