"""The model card's default sampler (``model.json`` ``sampler``, :mod:`ninb.sampling`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from model_fixtures import serving, walk_motion

import ninb.pipeline as pipeline_module
from ninb.errors import CheckpointError, NinbValueError
from ninb.guidance.config import GuidanceConfig
from ninb.keyframes import Keyframes
from ninb.pipeline import InBetweener
from ninb.sampling import REFERENCE_STEPS

SAMPLER = {"steps": 3, "guidance": {"final_inner_steps": 9, "guide_frac": 1.0}}


def _with_card(src: Path, dst: Path, **fields) -> Path:
    shutil.copytree(src, dst)
    card = json.loads((dst / "model.json").read_text())
    card.update(fields)
    (dst / "model.json").write_text(json.dumps(card))
    return dst


@pytest.fixture(scope="module")
def fast_dir(tiny_model_dir, tmp_path_factory) -> Path:
    return _with_card(tiny_model_dir, tmp_path_factory.mktemp("fast") / "m", sampler=SAMPLER)


@pytest.fixture(scope="module")
def fast_pipe(fast_dir):
    return InBetweener.from_pretrained(fast_dir)


@pytest.fixture(scope="module")
def keys():
    return Keyframes.from_motion(walk_motion(), [0, 20, 40])


def _bits(ms):
    return np.stack([m.local_rot for m in ms]), np.stack([m.root_pos for m in ms])


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_bits(a), _bits(b)))


def test_default_call_samples_the_cards_sampler(fast_pipe, tiny_pipe, keys):
    assert fast_pipe.default_steps == 3 and tiny_pipe.default_steps == REFERENCE_STEPS
    default = fast_pipe.inbetween(keys, length=41, n_samples=2, seed=0)
    assert _same(default, fast_pipe.inbetween(keys, length=41, n_samples=2, seed=0, steps=3))
    # the card's sampler.guidance applies at its steps: without it (the card's guidance alone) the samples differ
    plain = tiny_pipe.inbetween(keys, length=41, n_samples=2, seed=0, steps=3)
    assert not _same(default, plain)
    base = tiny_pipe.guidance
    again = tiny_pipe.inbetween(keys, length=41, n_samples=2, seed=0, steps=3, guidance=SAMPLER["guidance"])
    assert _same(default, again) and base.final_inner_steps != 9
    # a call's own guidance option wins over the sampler's
    own = fast_pipe.inbetween(keys, length=41, n_samples=2, seed=0, guidance=dict(final_inner_steps=base.final_inner_steps, guide_frac=base.guide_frac))
    assert _same(own, plain)


def test_reference_steps_are_bit_for_bit_the_cards_guidance_alone(fast_pipe, tiny_pipe, keys):
    """``steps=100`` samples as a card without ``sampler`` does (today's 100-step IMG), for every row."""
    a = fast_pipe.inbetween(keys, length=41, n_samples=2, seed=5, steps=100)
    b = tiny_pipe.inbetween(keys, length=41, n_samples=2, seed=5, steps=100)
    c = tiny_pipe.inbetween(keys, length=41, n_samples=2, seed=5)  # no sampler field: 100 steps by default
    assert _same(a, b) and _same(b, c)
    assert not _same(a, fast_pipe.inbetween(keys, length=41, n_samples=2, seed=5))


def test_reference_steps_sample_with_the_cards_guidance_alone(fast_pipe, tiny_pipe, keys):
    """What ``steps=100`` hands the sampler is the card's guidance, the configuration of a card
    without ``sampler``; the default steps get the sampler's fields on top."""
    card = GuidanceConfig.from_dict(fast_pipe.card["guidance"]) if "guidance" in fast_pipe.card else fast_pipe.guidance
    ref = fast_pipe._options("img", REFERENCE_STEPS, None, 0, False, None, {})
    old = tiny_pipe._options("img", REFERENCE_STEPS, None, 0, False, None, {})
    assert ref.gcfg == old.gcfg == card and ref.steps == old.steps == REFERENCE_STEPS
    fast = fast_pipe._options("img", None, None, 0, False, None, {})
    assert fast.steps == SAMPLER["steps"]
    assert fast.gcfg == GuidanceConfig.from_dict({**card.to_dict(), **SAMPLER["guidance"]})


def test_optimisers_keep_their_iteration_count(fast_pipe):
    """``steps=None`` picks the few-step DDIM sampler for the DDIM methods only: DNO and latent-opt,
    whose ``steps`` counts iterations, keep the reference count."""
    assert fast_pipe._options("dno", None, None, 0, False, None, {}).gcfg.dno_steps == REFERENCE_STEPS
    assert fast_pipe._options("latent-opt", None, None, 0, False, None, {}).gcfg.lo_steps == REFERENCE_STEPS
    assert fast_pipe._options("none", None, None, 0, False, None, {}).steps == SAMPLER["steps"]


@pytest.mark.parametrize("steps", [0, -1, 1001, 10**9, 2.5, "6", True, float("nan")])
def test_unsupported_step_count_is_refused_before_any_work(fast_pipe, keys, monkeypatch, steps):
    def no_sampling(*a, **k):
        raise AssertionError("sampled with a bad step count")

    monkeypatch.setattr(pipeline_module, "run_method", no_sampling)
    for call in (lambda: fast_pipe.inbetween(keys, length=41, steps=steps),
                 lambda: fast_pipe.inbetween_batch([keys], length=41, steps=steps)):
        with pytest.raises(NinbValueError) as e:
            call()
        assert "steps" in str(e.value), str(e.value)


def test_demo_records_the_default_steps(fast_dir, tmp_path):
    from ninb.demo import run_demo

    paths = run_demo(str(fast_dir), tmp_path / "demo", n_samples=1, progress=False)
    assert json.loads(paths[-1].read_text())["steps"] == 3


BAD = [
    ("not-object", 8, "sampler: expected an object"),
    ("unknown", {"steps": 8, "teacher": "x"}, "sampler: unknown fields ['teacher']"),
    ("student-path", {"steps": 8, "student": "../x"}, "sampler.student: expected the name of a folder"),
    ("student-type", {"steps": 8, "student": 3}, "sampler.student: expected the name of a folder"),
    ("missing", {"guidance": {}}, "sampler.steps: missing"),
    ("zero", {"steps": 0}, "sampler.steps"),
    ("string", {"steps": "8"}, "sampler.steps"),
    ("float", {"steps": 8.0}, "sampler.steps"),
    ("beyond-schedule", {"steps": 100_000}, "sampler.steps"),
    ("guidance-type", {"steps": 8, "guidance": [1]}, "sampler.guidance: expected an object"),
    ("guidance-field", {"steps": 8, "guidance": {"final_steps": 3}}, "sampler.guidance"),
    ("guidance-value", {"steps": 8, "guidance": {"guide_frac": 2.0}}, "sampler.guidance"),
]


@pytest.mark.parametrize("value, text", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_sampler_field_names_the_card_and_field(tiny_model_dir, tmp_path, value, text):
    d = _with_card(tiny_model_dir, tmp_path / "m", sampler=value)
    with pytest.raises(CheckpointError) as e:
        InBetweener.from_pretrained(d)
    assert str(d / "model.json") in str(e.value) and text in str(e.value), str(e.value)


def test_shipped_card_names_a_few_step_default():
    pipe = InBetweener.from_pretrained("bandai-small")
    assert pipe.default_steps < REFERENCE_STEPS
    assert pipe.sampler.overrides(REFERENCE_STEPS) == {}
    # its student samples the default call, and only it
    assert pipe.student is not None and pipe.student.steps == pipe.default_steps
    assert pipe.student.applies("img", pipe.default_steps, pipe.default_cfg("img"))
    assert not pipe.student.applies("img", REFERENCE_STEPS, pipe.default_cfg("img"))


def test_service_samples_the_default_sampler_when_a_request_names_no_steps(fast_pipe, fast_dir, keys):
    pytest.importorskip("fastapi", reason="the serve extra is not installed")
    pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")
    from ninb.serve import ServeConfig, create_app

    app = create_app(ServeConfig(model=str(fast_dir), max_frames=128, max_samples=2), pipe=fast_pipe)
    with serving(app) as c:
        assert c.get("/v1/model").json()["limits"]["default_steps"] == SAMPLER["steps"]
        r = c.post("/v1/inbetween", json={"keyframes": keys.to_dict(), "length": 41, "seed": 1})
        assert r.status_code == 200, r.text
        assert r.json()["steps"] == SAMPLER["steps"]
        assert c.post("/v1/inbetween", json={"keyframes": keys.to_dict(), "steps": 0}).status_code == 422
