"""`ninb serve` on the client's own rig: keyframes JSON with a skeleton of its own, or a BVH upload
of any humanoid rig, answered on that rig; a rig the pipeline refuses is a 422 naming it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model_fixtures import serving
from rig_files import RIGS, needs_rigs

pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")
from ninb.io.bvh import load_bvh, load_bvh_bytes
from ninb.keyframes import Keyframes
from ninb.keyframes_json import keyframes_to_dict
from ninb.serve import ServeConfig, create_app

from test_rig import BAD_RIGS, _bvh

pytestmark = needs_rigs
LIMITS = dict(max_steps=8, default_steps=2, max_samples=2, max_frames=256, max_queue=4, max_body_bytes=4 * 1024 * 1024,
              batch_window_ms=5.0, request_timeout_s=60.0)


@pytest.fixture(scope="module")
def client(tiny_model_dir, tiny_pipe):
    app = create_app(ServeConfig(model=str(tiny_model_dir), **LIMITS), pipe=tiny_pipe)
    with serving(app) as c:
        yield c


def _mixamo_doc(frames=(0, 20, 40)):
    m = load_bvh(RIGS / "mixamo.bvh", scale=0.01)
    return m, keyframes_to_dict(Keyframes.from_motion(m, list(frames)))


def test_json_keys_on_their_own_rig(client):
    m, doc = _mixamo_doc()
    assert len(doc["skeleton"]["joints"]) == 55
    r = client.post("/v1/inbetween", json={"keyframes": doc, "n_samples": 1, "steps": 2, "seed": 0, "exact": True})
    assert r.status_code == 200, r.text
    out = Keyframes.from_json(r.json()["motions"][0])
    assert out.skeleton.names == m.skeleton.names and len(out.frames) == 41
    np.testing.assert_allclose(out.skeleton.offsets, m.skeleton.offsets, atol=1e-6)
    # exact=True: the answer meets the keys on the client's rig within 1 mm
    from ninb.motion import Motion

    got = Motion(out.skeleton, out.local_rot, out.root_pos, out.fps).global_positions()
    err = np.linalg.norm(got[[0, 20, 40]] - m.global_positions()[[0, 20, 40]], axis=-1).max()
    assert err < 1e-3


def test_bvh_upload_of_any_rig_answers_on_it(client):
    data = (RIGS / "cmu_01_01.bvh").read_bytes()
    r = client.post("/v1/inbetween", files={"bvh": ("cmu.bvh", data)}, data={"frames": "0,60,120", "steps": "2"})
    assert r.status_code == 200, r.text
    got = load_bvh_bytes(r.json()["bvh"][0].encode(), "answer.bvh")
    src = load_bvh(RIGS / "cmu_01_01.bvh")
    assert got.skeleton.names == src.skeleton.names and got.n_frames == 121
    np.testing.assert_allclose(got.skeleton.offsets, src.skeleton.offsets, atol=1e-4)  # the file's own units


@pytest.mark.parametrize("case", sorted(BAD_RIGS))
def test_bad_rig_is_a_422(client, case):
    tree, words = BAD_RIGS[case]
    r = client.post("/v1/inbetween", files={"bvh": (f"{case}.bvh", _bvh(tree))}, data={"frames": "0,1"})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == "bvh" and words[0] in json.dumps(body)
    m = load_bvh_bytes(_bvh(tree), "x.bvh", scale=0.01)
    doc = keyframes_to_dict(Keyframes.from_motion(m, [0, 1]))
    r = client.post("/v1/inbetween", json={"keyframes": doc, "steps": 2})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "keyframes.skeleton"


def test_two_roots_upload_is_a_422(client):
    from test_rig import TWO_ROOTS, TWO_ROOTS_WORDS

    r = client.post("/v1/inbetween", files={"bvh": ("two.bvh", _bvh(TWO_ROOTS))}, data={"frames": "0,1"})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == "bvh" and TWO_ROOTS_WORDS in json.dumps(body), body
    # a keys document on its own rig whose skeleton has a second root
    m = load_bvh_bytes(_bvh(TWO_ROOTS[:-1]), "one.bvh", scale=0.01)
    doc = keyframes_to_dict(Keyframes.from_motion(m, [0, 1]))
    doc["skeleton"]["parents"][5] = -1
    r = client.post("/v1/inbetween", json={"keyframes": doc, "steps": 2})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "$.keyframes.skeleton.parents" and "2 roots" in r.text, r.text
