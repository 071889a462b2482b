"""Partial keys (joint positions, root paths, facings) on another humanoid rig: the constrained
joints go to the model by role, positions scaled like the retargeted root path, and the
in-betweens come back on the keys' own hierarchy."""

from __future__ import annotations

import numpy as np
import pytest

from ninb import Keyframes
from ninb.errors import KeyframeError
from ninb.rig.adapter import check_rig
from ninb.io.bvh import load_bvh
from model_fixtures import serving
from rig_files import RIGS, needs_rigs

pytestmark = needs_rigs

FEET = ("mixamorig:LeftFoot", "mixamorig:RightHand")


def in_metres(name: str):
    return load_bvh(RIGS / name, scale=0.01)  # the Mixamo file is in centimetres


def _keys(m, joints=FEET):
    """A full-body key at 0, a ground waypoint at 20, two joints' positions and the facing at 40,
    the targets taken from the file's own motion."""
    frames = np.array([0, 20, 40])
    jm = np.zeros((3, m.skeleton.n_joints), bool)
    jm[0] = True
    for name in joints:
        jm[2, m.skeleton.names.index(name)] = True
    jm[2, 0] = True  # the root joint of a partial key: its facing
    return Keyframes(m.skeleton, frames, m.local_rot[frames], m.root_pos[frames], m.fps, m.scale,
                     joint_mask=jm, root_mask=np.array([True, True, False]), ground_only=np.array([False, True, False]))


def test_partial_keys_on_the_mixamo_rig_come_back_on_it_and_exact_hits_them(tiny_pipe):
    m = in_metres("mixamo.bvh")
    keys = _keys(m)
    assert keys.is_partial
    out = tiny_pipe.inbetween(keys, length=41, steps=5, seed=0, exact=True)[0]
    assert out.skeleton.names == m.skeleton.names and np.array_equal(out.skeleton.parents, m.skeleton.parents)
    g, real = out.global_positions(), m.global_positions()
    assert np.linalg.norm(g[0] - real[0], axis=-1).max() < 1e-3  # the full-body key, every joint
    assert np.linalg.norm(g[20, 0, [0, 2]] - real[20, 0, [0, 2]]) < 1e-3  # the ground waypoint (x, z)
    for name in FEET:
        j = m.skeleton.names.index(name)
        assert np.linalg.norm(g[40, j] - real[40, j]) < 1e-3, name


def test_the_shipped_model_follows_partial_keys_on_another_rig():
    """Without ``exact``, the model itself moves the constrained joints towards their targets on
    the user's rig: nearer than the same keys without those position targets (measured, 4 samples:
    the foot 11 cm against 93 cm, the hand 17 cm against 70 cm; what is left comes from the rigs'
    other arm and leg proportions, which ``exact=True`` removes)."""
    import ninb

    pipe = ninb.InBetweener.from_pretrained("bandai-small")
    m = in_metres("mixamo.bvh")
    real = m.global_positions()[40]
    idx = [m.skeleton.names.index(n) for n in FEET]

    def miss(keys):
        out = pipe.inbetween(keys, length=41, n_samples=4, seed=0)
        return np.mean([np.linalg.norm(o.global_positions()[40, idx] - real[idx], axis=-1) for o in out], axis=0)

    with_targets, without = miss(_keys(m)), miss(_keys(m, joints=()))
    assert (with_targets < 0.5 * without).all(), (with_targets, without)


def test_a_joint_the_model_has_no_role_for_is_named():
    m = in_metres("mixamo.bvh")
    keys = _keys(m, joints=("mixamorig:LeftHandIndex2",))
    import ninb

    with pytest.raises(KeyframeError, match="mixamorig:LeftHandIndex2.*plays no role"):
        check_rig(keys, ninb.InBetweener.from_pretrained("bandai-small").skeleton)


def test_the_service_answers_partial_keys_on_the_clients_rig(tiny_model_dir, tiny_pipe):
    pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
    pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")
    from ninb.serve import ServeConfig, create_app

    m = in_metres("mixamo.bvh")
    doc = _keys(m).to_dict()
    assert "rotations" not in doc["keys"][2]  # the document carries a partial key
    cfg = ServeConfig(model=str(tiny_model_dir), max_steps=8, default_steps=2, max_samples=2, max_frames=256)
    with serving(create_app(cfg, pipe=tiny_pipe)) as c:
        r = c.post("/v1/inbetween", json={"keyframes": doc, "n_samples": 1, "steps": 2, "seed": 0, "exact": True})
        assert r.status_code == 200, r.text
        out = Keyframes.from_json(r.json()["motions"][0])
        assert out.skeleton.names == m.skeleton.names and len(out.frames) == 41
        bad = _keys(m, joints=("mixamorig:LeftHandIndex2",)).to_dict()
        r = c.post("/v1/inbetween", json={"keyframes": bad, "n_samples": 1, "steps": 2, "seed": 0})
        assert r.status_code == 422 and "mixamorig:LeftHandIndex2" in r.text, r.text


def test_the_service_refuses_slerp_for_partial_keys(tiny_model_dir, tiny_pipe):
    pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
    pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")
    from ninb.serve import ServeConfig, create_app

    doc = _keys(in_metres("mixamo.bvh")).to_dict()
    cfg = ServeConfig(model=str(tiny_model_dir), max_steps=8, default_steps=2, max_samples=2, max_frames=256)
    with serving(create_app(cfg, pipe=tiny_pipe)) as c:
        r = c.post("/v1/inbetween", json={"keyframes": doc, "method": "slerp", "seed": 0})
        assert r.status_code == 422 and r.json()["field"] == "method", r.text


def test_partial_and_full_body_requests_never_share_a_sampling_call():
    pytest.importorskip("fastapi", reason="the serve extra is not installed (pip install 'ninb[serve]')")
    from ninb.serve.engine import Work

    m = in_metres("mixamo.bvh")
    full, partial = Keyframes.from_motion(m, [0, 40]), _keys(m)
    a, b = (Work(k, 41, 1, "img", 4, 1.2, 0) for k in (full, partial))
    assert a.batch_key() != b.batch_key()
    assert a.batch_key() == Work(Keyframes.from_motion(m, [0, 20]), 41, 1, "img", 4, 1.2, 1).batch_key()
