"""Training on another skeleton: a tiny model on the CMU rig, prepare -> train vae -> train ldm
-> package -> inbetween, each through the command line, ending in a BVH on the CMU hierarchy.

The CMU take (the first 121 frames at 120 fps of the shared data's, ``tests/rig_files.py``) is cut into three clips
(one per split), prepared at its own frame rate with windows padded from the clips, and each
model trains two steps: what is shown is that every stage runs on the rig and records it, not
that the model is any good.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig_files import RIGS, needs_rigs

from ninb.cli import main
from ninb.data.prepare import PrepareConfig, prepare_dataset
from ninb.io.bvh import load_bvh, save_bvh
from ninb.rig import JointMap

CMU = RIGS / "cmu_01_01.bvh"
pytestmark = needs_rigs


@pytest.fixture(scope="module")
def cmu_data(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("cmu")
    m = load_bvh(CMU)
    (tmp / "clips").mkdir()
    for i in range(3):
        save_bvh(m.slice(40 * i, 40 * i + 41), tmp / "clips" / f"cmu_{i}.bvh")
    cfg = PrepareConfig(window=128, fps=120.0, stride=8, eval_stride=8, min_frames=32, split=(0.34, 0.33, 0.33))
    prepare_dataset(tmp / "clips", tmp / "data", cfg, progress=False)
    return tmp / "data"


def test_prepare_places_the_cmu_rig_from_its_roles(cmu_data):
    man = json.loads((cmu_data / "manifest.json").read_text())
    assert man["units"]["unit"] == "cmu" and man["units"]["inferred"] is True
    assert man["joint_map"]["preset"] == "cmu" and man["joint_map"]["roles"]["thigh_l"] == "LeftUpLeg"
    names = man["skeleton"]["names"]
    # facing from the thighs (CMU's first left/right pair, LHipJoint/RHipJoint, has zero length)
    assert [names[j] for j in man["skeleton"]["body"]["hips"]] == ["LeftUpLeg", "RightUpLeg"]
    assert [names[j] for j in man["feet"]] == ["LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"]
    assert {s: man["counts"][s]["windows"] > 0 for s in ("train", "val", "test")} == dict.fromkeys(
        ("train", "val", "test"), True)
    from ninb.motion import Skeleton

    sk = Skeleton.from_dict(man["skeleton"])
    assert sk.hip_pair() == (names.index("LeftUpLeg"), names.index("RightUpLeg"))
    # the placed windows face +Z at frame 0: the thighs' axis is along x there
    from safetensors.numpy import load_file
    from ninb.motion import Motion

    w = load_file(str(cmu_data / "train.safetensors"))
    pos = Motion(sk, w["local_rot"][0].astype(np.float64), w["root_pos"][0].astype(np.float64), 120.0).global_positions()
    across = pos[0, sk.hip_pair()[0]] - pos[0, sk.hip_pair()[1]]
    assert abs(across[2]) < 1e-4 * np.linalg.norm(across) and across[0] > 0


def test_train_and_inbetween_on_the_cmu_rig(cmu_data, tmp_path):
    run = tmp_path / "runs"
    common = ["--preset", "tiny", "--max-steps", "2", "--batch", "2", "--threads", "1"]
    assert main(["train", "vae", "--data", str(cmu_data), "--out", str(run / "vae"), *common]) == 0
    assert main(["train", "ldm", "--data", str(cmu_data), "--vae", str(run / "vae" / "best"),
                 "--out", str(run / "ldm"), *common]) == 0
    model = run / "model"
    assert main(["package", "--vae", str(run / "vae" / "best"), "--dit", str(run / "ldm" / "best"), "--data", str(cmu_data),
             "--out", str(model)]) == 0
    meta = json.loads((model / "vae" / "config.json").read_text())["meta"]
    assert meta["skeleton"]["names"][:3] == ["Hips", "LHipJoint", "LeftUpLeg"]
    assert JointMap.from_dict(meta["joint_map"]).roles["chest"] == "Spine1"

    out = tmp_path / "out"
    assert main(["inbetween", str(CMU), "--frames", "0,60,120", "--model", str(model), "--samples", "1",
                 "--steps", "3", "--out", str(out), "--quiet"]) == 0
    got = load_bvh(next(out.glob("*.bvh")))
    src = load_bvh(CMU)
    assert got.skeleton.names == src.skeleton.names and np.array_equal(got.skeleton.parents, src.skeleton.parents)
    np.testing.assert_allclose(got.skeleton.offsets, src.skeleton.offsets, atol=1e-4)
    assert got.n_frames == 121 and abs(got.fps - src.fps) < 1e-3 * src.fps
    assert np.isfinite(got.local_rot).all() and np.isfinite(got.root_pos).all()
    # a Mixamo file on the CMU model: retargeted onto it and back
    out2 = tmp_path / "out2"
    mixamo = CMU.parent / "mixamo.bvh"
    assert main(["inbetween", str(mixamo), "--frames", "0,40", "--model", str(model), "--samples", "1",
                 "--steps", "3", "--out", str(out2), "--quiet"]) == 0
    assert load_bvh(next(out2.glob("*.bvh"))).skeleton.n_joints == 55


# Mixamo's rig is symmetric; CMU's bones differ by up to 2 mm between the sides, which a mirrored
# motion (on the same skeleton) carries to about 3 cm at the ends; a joint paired wrongly is off
# by its distance to the body's midline (tens of centimetres for a hand)
MIRROR_TOL = {"mixamo.bvh": 2e-4, "cmu_131_01.bvh": 0.04}


@pytest.mark.parametrize("name", sorted(MIRROR_TOL))
def test_prepare_mirrors_by_the_roles(name, tmp_path):
    """Mirrored training windows are the original reflected (x -> -x) with every joint on its
    counterpart, on rigs whose names pair their sides only once read for a side and a base word
    (Mixamo's namespace, CMU's ``lhand``/``rhand``)."""
    from safetensors.numpy import load_file

    from ninb.motion import Motion, Skeleton

    src = CMU.parent / name
    cfg = PrepareConfig(window=128, fps=load_bvh(src).fps, min_frames=32, split=(1.0, 0.0, 0.0))
    prepare_dataset(src, tmp_path / "data", cfg, progress=False)
    man = json.loads((tmp_path / "data" / "manifest.json").read_text())
    sk = Skeleton.from_dict(man["skeleton"])
    swap = sk.mirror_map()
    names = sk.names
    from ninb.rig.body import body_of

    # the sides the names give (ninb.joint_names) are the ones the roles give: no mirror is recorded
    assert "mirror" not in body_of(sk, JointMap.from_dict(man["joint_map"]))
    jm = JointMap.from_dict(man["joint_map"])
    assert names[swap[names.index(jm.roles["hand_l"])]] == jm.roles["hand_r"]
    w = load_file(str(tmp_path / "data" / "train.safetensors"))
    orig, mirr = int(np.flatnonzero(w["mirrored"] == 0)[0]), int(np.flatnonzero(w["mirrored"] == 1)[0])
    assert w["start"][orig] == w["start"][mirr]
    pos = [Motion(sk, w["local_rot"][i].astype(np.float64), w["root_pos"][i].astype(np.float64), cfg.fps)
           .global_positions()[: int(w["valid"][i])] for i in (orig, mirr)]
    np.testing.assert_allclose(pos[1][:, swap], pos[0] * np.array([-1.0, 1.0, 1.0]), atol=MIRROR_TOL[name])
    hand = names.index(jm.roles["hand_l"])
    assert np.abs(pos[1][:, hand] - pos[0][:, hand] * np.array([-1.0, 1.0, 1.0])).max() > 0.2  # unswapped: far off


def test_cli_prepare_the_whole_cmu_take(tmp_path, capsys):
    """`ninb data prepare` on the full CMU take of the shared data (2,752 frames at 120 fps), as a
    user runs it: the facing from the thighs, the unit inferred."""
    from data_paths import cmu_fairmotion

    src = cmu_fairmotion()
    if not src.is_file():
        pytest.skip(f"{src} not found")
    assert main(["data", "prepare", str(src), "--out", str(tmp_path / "data"), "--quiet"]) == 0
    man = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert man["units"]["unit"] == "cmu" and man["counts"]["train"]["windows"] > 0
    assert man["config"]["fps"] == 30.0
