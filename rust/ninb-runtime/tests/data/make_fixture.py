"""Writes the runtime's test fixture: a tiny random-weight model's ONNX export and the torch
samples the runtime must reproduce.

    PYTHONPATH=python:tests python rust/ninb-runtime/tests/data/make_fixture.py   # from the repository root

Writes into ``rust/ninb-runtime/tests/data/``:

* ``tiny/``: the export (``ninb.export.export_onnx``) of a tiny model on the Bandai skeleton
  (the test suite's ``tests/model_fixtures.build_tiny_model``, with a narrower DiT, :data:`DIT`,
  that reads channel-masked tokens like ``bandai-small``'s), sampling with :data:`STEPS` DDIM
  steps at CFG :data:`CFG`;
* ``keys.json``: four full-body keys of the Bandai walk fixture (centimetre file scale);
* ``noise.f32``: the initial latent (little-endian float32);
* ``expected_positions.f64`` / ``expected_exact_positions.f64``: the torch samples' world joint
  positions from that noise (frames x joints x 3, little-endian float64, metres), without and
  with the ``exact`` post-process;
* ``rig_keys.json``: three full-body keys on the Mixamo rig (``tests/rig_files.py``, centimetres,
  ``file_scale`` 1: the unit is inferred), ``rig_map.json`` its joint map
  (``JointMap.detect``), ``model_map.json`` the model skeleton's;
* ``rig_expected_positions.f64`` / ``rig_expected_exact_positions.f64``: the Python pipeline's
  in-between of the rig keys from the same noise (retargeted onto the model's skeleton, sampled,
  carried back onto the rig: :func:`ninb.export.reference.reference_inbetween` with ``rig``),
  world positions on the rig (metres), without and with ``exact``.

Needs the shared data's BVH fixture and the Mixamo file (``NINB_DATA``); the outputs are
committed, so the cargo tests need neither Python nor the data.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from model_fixtures import build_tiny_model, walk_motion
from rig_files import RIGS

import ninb
from ninb.diffusion import NoiseSchedule
from ninb.export.reference import reference_inbetween
from ninb.guidance import key_feature_dim
from ninb.guidance.exact import exact_hits
from ninb.io.bvh import load_bvh
from ninb.keyframes_json import keyframes_to_json
from ninb.kinematics import forward_kinematics
from ninb.models import dit_from_preset
from ninb.models.dit import save_dit
from ninb.rig import JointMap

HERE = Path(__file__).resolve().parent
STEPS = 10
CFG = 1.5
#: the fixture's DiT: the tiny preset, narrower, so that the export stays a few hundred kB
DIT = dict(hidden=32, n_tokens=4, heads=2, depth=2)
FRAMES = [0, 40, 80, 120]
SEED = 7
#: the rig keys: the Mixamo file's frames (source) placed at the window's frames (key)
RIG_SOURCE_FRAMES = [0, 20, 40]
RIG_FRAMES = [0, 60, 120]


def positions(m) -> np.ndarray:
    return forward_kinematics(m.local_rot, m.root_pos, np.ascontiguousarray(m.skeleton.offsets), m.skeleton.parents)[0]


def main() -> None:
    torch.manual_seed(SEED)
    with tempfile.TemporaryDirectory() as tmp:
        d = build_tiny_model(Path(tmp) / "model", seed=SEED)
        shutil.rmtree(d / "condmdi")
        shutil.rmtree(d / "tst")
        pipe = ninb.InBetweener.from_pretrained(d)
        j = pipe.skeleton.n_joints
        dit = dit_from_preset("tiny", pipe.vae.latent_dim, 2 * key_feature_dim(j), **DIT)
        with torch.no_grad():
            layers = [blk.adaLN_modulation[-1] for blk in dit.blocks] + [dit.final.adaLN_modulation[-1], dit.final.linear]
            for lin in layers:
                torch.nn.init.normal_(lin.weight, std=0.05)
                torch.nn.init.normal_(lin.bias, std=0.05)
        save_dit(dit, d / "dit", NoiseSchedule())
        pipe = ninb.InBetweener.from_pretrained(d)
        out = HERE / "tiny"
        pipe.export_onnx(out, steps=STEPS, cfg=CFG, overwrite=True)
    keys = ninb.Keyframes.from_motion(walk_motion(), FRAMES)
    (HERE / "keys.json").write_text(keyframes_to_json(keys, indent=1) + "\n")
    noise = np.random.default_rng(SEED).standard_normal((1, pipe.vae.latent_dim)).astype("<f4")
    noise.tofile(HERE / "noise.f32")
    m = reference_inbetween(pipe, keys, noise, steps=STEPS, cfg=CFG)[0]
    positions(m).astype("<f8").tofile(HERE / "expected_positions.f64")
    positions(exact_hits(m, keys)).astype("<f8").tofile(HERE / "expected_exact_positions.f64")

    src = load_bvh(RIGS / "mixamo.bvh")
    rig_keys = ninb.Keyframes(src.skeleton, np.array(RIG_FRAMES), src.local_rot[RIG_SOURCE_FRAMES],
                              src.root_pos[RIG_SOURCE_FRAMES], pipe.fps, 1.0)
    (HERE / "rig_keys.json").write_text(keyframes_to_json(rig_keys, indent=1) + "\n")
    rig_keys = ninb.Keyframes.from_json(HERE / "rig_keys.json")
    jmap = JointMap.detect(rig_keys.skeleton)
    jmap.to_json(HERE / "rig_map.json")
    JointMap.detect(pipe.skeleton).to_json(HERE / "model_map.json")
    for exact, name in ((False, "rig_expected_positions.f64"), (True, "rig_expected_exact_positions.f64")):
        r = reference_inbetween(pipe, rig_keys, noise, steps=STEPS, cfg=CFG, rig=jmap, exact=exact)[0]
        positions(r).astype("<f8").tofile(HERE / name)
    print("wrote", HERE)


if __name__ == "__main__":
    main()
