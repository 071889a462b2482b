"""Any humanoid rig: joint maps detected on real files, presets, map files, retargeting, units,
in-betweening on the user's rig and every bad rig the API, the CLI and the loaders meet.

The real rigs are those of ``tests/rig_files.py`` (the shared data's CMU and Mixamo files, cut, and
the hierarchies of ``tests/rig_hierarchies.py``; sources and licences in ``tests/data/rigs/LICENSES.md``);
the Bandai fixture comes from the shared data and its cases skip without it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from data_paths import BANDAI_FIXTURES
from rig_files import RIGS, needs_rigs

from ninb.cli import main
from ninb.errors import KeyframeError
from ninb.io.bvh import load_bvh, load_bvh_bytes
from ninb.keyframes import Keyframes
from ninb.motion import Skeleton
from ninb.rig import JointMap, retarget
from ninb.rig.presets import PRESETS
from ninb.rig.roles import AIMS, OPTIONAL, REQUIRED, ROLES
from ninb.rig.units import UNITS, infer_units, rig_height

pytestmark = needs_rigs
WALK = BANDAI_FIXTURES / "dataset-2_walk_normal_003.bvh"
needs_bandai = pytest.mark.skipif(not WALK.is_file(), reason=f"Bandai fixture {WALK} not found")

# file -> (joints, preset detected, metres per file unit inferred, roles it lacks)
REAL: Dict[str, Tuple[int, Optional[str], float, Tuple[str, ...]]] = {
    "cmu_01_01.bvh": (31, "cmu", UNITS["cmu"], ("spine2",)),
    "cmu_131_01.bvh": (31, "cmu-asf", UNITS["cmu"], ("spine2",)),
    "mixamo.bvh": (55, "mixamo", 0.01, ("spine2",)),
    "pirouette.bvh": (20, None, 0.01, ("spine1", "spine2", "neck", "toe_l", "toe_r")),
    "mocapbank.bvh": (19, None, 0.01, ("spine1", "spine2", "toe_l", "toe_r")),
    "momask_template.bvh": (22, "lafan1", 1.0, ("spine2",)),
    "boxing_toes.bvh": (21, None, 0.01, ("spine1", "spine2")),
    "biovision_example.bvh": (18, None, UNITS["in"], ("spine", "spine1", "spine2", "toe_l", "toe_r")),
}


def rig(name: str, scale: float = 1.0):
    return load_bvh(RIGS / name, scale=scale)


def in_metres(name: str):
    return rig(name, REAL[name][2])


# --- detection on real files ------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(REAL))
def test_detect_real_rigs(name):
    joints, preset, per, lacks = REAL[name]
    sk = rig(name).skeleton
    assert sk.n_joints == joints
    jm = JointMap.detect(sk)
    assert jm.preset == preset
    assert tuple(jm.missing()) == lacks
    assert set(REQUIRED) <= set(jm.roles)
    idx = jm.indices(sk)
    # the sides are the body's: the left hand and foot sit on the rig's +x side at rest, as the
    # left thigh does (every file here has its left on +x in its rest pose)
    pos = _rest_positions(sk)
    for part in ("upper_arm", "hand", "thigh", "foot"):
        assert pos[idx[f"{part}_l"], 0] > pos[idx[f"{part}_r"], 0], (name, part)
    # the feet are the lowest mapped joints, the head the highest
    ys = {r: pos[i, 1] for r, i in idx.items()}
    assert max(ys, key=ys.get) == "head"
    assert min(ys, key=ys.get) in ("foot_l", "foot_r", "toe_l", "toe_r")


def _rest_positions(sk: Skeleton) -> np.ndarray:
    pos = np.zeros((sk.n_joints, 3))
    for j, p in enumerate(sk.parents):
        if p >= 0:
            pos[j] = pos[p] + sk.offsets[j]
    return pos


def test_detect_mixamo_fingers_left_over():
    sk = rig("mixamo.bvh").skeleton
    jm = JointMap.detect(sk)
    assert jm.roles["hand_l"] == "mixamorig:LeftHand" and jm.roles["toe_r"] == "mixamorig:RightToeBase"
    left = jm.unmapped(sk)
    assert len(left) == 55 - len(jm.roles) == 33
    assert "mixamorig:LeftHandIndex1" in left and "mixamorig:HeadTop_End" in left


def test_detect_cmu_hip_joints_are_not_thighs():
    """CMU's zero-length LHipJoint/RHipJoint sit between the hips and the thighs: the thigh is
    the named UpLeg, the hip joints are left over."""
    jm = JointMap.detect(rig("cmu_01_01.bvh").skeleton)
    assert jm.roles["hips"] == "Hips" and jm.roles["thigh_l"] == "LeftUpLeg"
    assert jm.roles["spine"] == "LowerBack" and jm.roles["chest"] == "Spine1"
    assert "LHipJoint" in jm.unmapped(rig("cmu_01_01.bvh").skeleton)


def test_detect_mocapbank_19_joints_without_toes():
    """A 19-joint rig with no toes and ASF-style arms (LeftCollar, then LeftShoulder as the upper
    arm): the shoulder is not taken for the clavicle and the ankles are the feet."""
    sk = rig("mocapbank.bvh").skeleton
    jm = JointMap.detect(sk)
    assert sk.n_joints == 19 and "toe_l" not in jm.roles and "toe_r" not in jm.roles
    assert (jm.roles["clavicle_l"], jm.roles["upper_arm_l"], jm.roles["forearm_l"], jm.roles["hand_l"]) == (
        "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist")
    assert (jm.roles["thigh_r"], jm.roles["shin_r"], jm.roles["foot_r"]) == ("RightHip", "RightKnee", "RightAnkle")
    assert (jm.roles["spine"], jm.roles["chest"]) == ("Chest", "Chest2") and jm.unmapped(sk) == []


def _smpl_named(sk: Skeleton, preset: str) -> Skeleton:
    """The momask template (the SMPL body's 22 joints under LaFAN1 names) under ``preset``'s names."""
    by_joint = {j: r for r, j in JointMap.detect(sk).roles.items()}
    return Skeleton([PRESETS[preset][by_joint[n]] for n in sk.names], sk.parents, sk.offsets, sk.end_sites)


@pytest.mark.parametrize("preset", ["smpl", "smplx"])
def test_smpl_presets_on_the_smpl_skeleton(preset):
    """The SMPL skeleton of a real file, its joints named as an SMPL / SMPL-X export names them."""
    sk = _smpl_named(rig("momask_template.bvh").skeleton, preset)
    jm = JointMap.detect(sk)
    assert jm.preset == preset and JointMap.from_preset(preset, sk).roles == jm.roles
    assert len(jm.roles) == 22 and jm.unmapped(sk) == []
    assert infer_units(sk, jm.indices(sk))[0] == "m"


@needs_bandai
def test_detect_bandai_fixture():
    m = load_bvh(WALK, scale=0.01)
    jm = JointMap.detect(m.skeleton)
    assert jm.preset == "bandai" and jm.roles["toe_l"] == "Toes_L"
    assert JointMap.from_preset("bandai", m.skeleton).roles == jm.roles


# --- presets ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["cmu_01_01.bvh", "cmu_131_01.bvh", "mixamo.bvh", "momask_template.bvh"])
def test_preset_on_its_real_file(name):
    sk = rig(name).skeleton
    preset = REAL[name][1]
    assert JointMap.from_preset(preset, sk).roles == JointMap.detect(sk).roles


def _renamed(sk: Skeleton, names: Dict[str, str], jm: JointMap, prefix: str = "") -> Skeleton:
    """``sk`` with each mapped joint renamed to ``names[role]`` (a preset's), others prefixed."""
    by_joint = {j: r for r, j in jm.roles.items()}
    new = [prefix + names[by_joint[n]] if n in by_joint and by_joint[n] in names else f"{prefix}extra_{i}"
           for i, n in enumerate(sk.names)]
    return Skeleton(new, sk.parents, sk.offsets, sk.end_sites)


# presets without a real file here are tried on a real hierarchy (the Mixamo file's, which has
# every role) renamed to the preset's names, with the namespace or prefix its tool writes
PREFIX = {"mixamo": "mixamorig:", "biped": "Bip01 ", "rigify": "DEF-", "unreal": "", "lafan1": "", "smpl": "",
          "smplx": "", "cmu": "", "cmu-asf": "", "bandai": ""}


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_detected_on_a_renamed_real_rig(preset):
    sk = rig("mixamo.bvh").skeleton
    src = JointMap.detect(sk)
    names = PRESETS[preset]
    mapped = {r: j for r, j in src.roles.items() if r in names}
    renamed = _renamed(sk, names, JointMap(mapped) if set(REQUIRED) <= set(mapped) else src, PREFIX[preset])
    by_name = JointMap.from_preset(preset, renamed)
    detected = JointMap.detect(renamed)
    # the preset and the detection agree on every role the preset names
    for role in names:
        if role in by_name.roles:
            assert detected.roles.get(role) == by_name.roles[role], (preset, role)
    assert detected.preset == preset


def test_unknown_preset():
    with pytest.raises(KeyframeError, match="unknown preset 'maya'.*mixamo"):
        JointMap.from_preset("maya", rig("mixamo.bvh").skeleton)


def test_preset_that_does_not_fit():
    with pytest.raises(KeyframeError, match="preset 'unreal' does not fit.*'pelvis' \\(hips\\)"):
        JointMap.from_preset("unreal", rig("mixamo.bvh").skeleton)


# --- joint map JSON ---------------------------------------------------------------------------

def test_json_round_trip(tmp_path):
    jm = JointMap.detect(rig("mixamo.bvh").skeleton)
    path = tmp_path / "map.json"
    text = jm.to_json(path)
    assert path.read_text() == text
    assert json.loads(text)["format"] == "ninb-joint-map"
    for back in (JointMap.from_json(path), JointMap.from_json(text), JointMap.from_dict(json.loads(text))):
        assert back == jm and list(back.roles) == list(jm.roles)


def test_json_map_edited_by_hand_is_used(tmp_path):
    """A map file overrides detection: here the CMU spine chain with LowerBack left out."""
    sk = rig("cmu_01_01.bvh").skeleton
    roles = dict(JointMap.detect(sk).roles)
    del roles["spine"]
    path = tmp_path / "cmu.json"
    path.write_text(json.dumps({"format": "ninb-joint-map", "roles": roles}))
    from ninb.rig.adapter import resolve_rig

    jm = resolve_rig(str(path), sk)
    assert "spine" not in jm.roles and jm.roles["spine1"] == "Spine"


@pytest.mark.parametrize("doc, words", [
    ("[1, 2]", ["expected a JSON object", "list"]),
    ('{"format": "other", "roles": {}}', ["format", "'other'"]),
    ('{"roles": {"hips": "Hips"}}', ["no joint for the roles", "chest"]),
    ('{"roles": {"tail": "Tail"}}', ["unknown role 'tail'"]),
    ('{"roles": {"hips": 3}}', ["role 'hips'", "expected a joint name"]),
    ("{not json", ["not JSON"]),
])
def test_bad_map_documents(tmp_path, doc, words):
    path = tmp_path / "bad.json"
    path.write_text(doc)
    with pytest.raises(KeyframeError) as e:
        JointMap.from_json(path)
    assert str(path) in str(e.value)
    for w in words:
        assert w in str(e.value)


def test_map_file_not_found(tmp_path):
    with pytest.raises(KeyframeError, match="cannot read the joint map"):
        JointMap.from_json(tmp_path / "none.json")


# --- bad rigs ---------------------------------------------------------------------------------

def _bvh(tree: Sequence[Tuple[str, Optional[str], Tuple[float, float, float]]], frames: int = 2) -> bytes:
    """A BVH document of joints ``(name, parent name, offset)``, parents first, zero motion."""
    kids: Dict[Optional[str], List[str]] = {}
    off = {}
    for name, parent, o in tree:
        kids.setdefault(parent, []).append(name)
        off[name] = o
    lines = ["HIERARCHY"]

    def node(name: str, depth: int, root: bool) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[name][0]} {off[name][1]} {off[name][2]}")
        ch = "6 Xposition Yposition Zposition" if root else "3"
        lines.append(f"{pad}  CHANNELS {ch} Zrotation Xrotation Yrotation")
        if name in kids:
            for k in kids[name]:
                node(k, depth + 1, False)
        else:
            lines.extend([pad + "  End Site", pad + "  {", pad + "    OFFSET 0 1 0", pad + "  }"])
        lines.append(pad + "}")

    for r in kids[None]:
        node(r, 0, True)
    n = 3 * len(off) + 3 * len(kids[None])
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    lines += [" ".join(["0"] * n)] * frames
    return ("\n".join(lines) + "\n").encode()


def _arms(top: str, y: float) -> list:
    out = []
    for s, x in (("Left", 1.0), ("Right", -1.0)):
        out += [(f"{s}Shoulder", top, (x * 3, y, 0)), (f"{s}Arm", f"{s}Shoulder", (x * 12, 0, 0)),
                (f"{s}ForeArm", f"{s}Arm", (x * 28, 0, 0)), (f"{s}Hand", f"{s}ForeArm", (x * 25, 0, 0))]
    return out


def _legs(top: str) -> list:
    out = []
    for s, x in (("Left", 1.0), ("Right", -1.0)):
        out += [(f"{s}UpLeg", top, (x * 9, -5, 0)), (f"{s}Leg", f"{s}UpLeg", (0, -42, 0)),
                (f"{s}Foot", f"{s}Leg", (0, -42, 0)), (f"{s}ToeBase", f"{s}Foot", (0, -6, 12))]
    return out


TORSO = [("Hips", None, (0, 95, 0)), ("Spine", "Hips", (0, 10, 0)), ("Chest", "Spine", (0, 25, 0)),
         ("Neck", "Chest", (0, 20, 0)), ("Head", "Neck", (0, 10, 0))]
HUMAN = TORSO + _arms("Chest", 18) + _legs("Hips")
NO_LEGS = TORSO + _arms("Chest", 18)
QUADRUPED = [("Hips", None, (0, 60, 0)), ("Spine", "Hips", (0, 0, 30)), ("Chest", "Spine", (0, 0, 30)),
             ("Neck", "Chest", (0, 10, 15)), ("Head", "Neck", (0, 5, 15)), ("Tail", "Hips", (0, 0, -20))] + [
    (f"{s}{end}{part}", {"Front": "Chest", "Hind": "Hips"}[end] if part == "UpLeg" else f"{s}{end}{prev}", o)
    for s, x in (("Left", 1.0), ("Right", -1.0)) for end in ("Front", "Hind")
    for part, prev, o in (("UpLeg", None, (x * 8, -5, 0)), ("Leg", "UpLeg", (0, -25, 0)), ("Foot", "Leg", (0, -25, 0)))]


def test_synthetic_human_is_fine():
    """The builder makes a rig detection accepts, so the bad cases below fail for their own reason."""
    m = load_bvh_bytes(_bvh(HUMAN), "human.bvh")
    jm = JointMap.detect(m.skeleton)
    assert jm.roles["chest"] == "Chest" and jm.roles["toe_l"] == "LeftToeBase"
    assert infer_units(m.skeleton, jm.indices(m.skeleton))[0] == "cm"


BAD_RIGS = {
    "no_legs": (NO_LEGS, ["no left foot or ankle joint found", "Hips", "LeftHand"]),
    "quadruped": (QUADRUPED, ["no left hand or wrist joint found", "LeftFrontFoot", "LeftHindFoot"]),
    "one_sided": (TORSO + _arms("Chest", 18) + _legs("Hips")[:4] + [("RightUpLeg", "Hips", (-9, -5, 0)),
                                                                     ("RightFoot", "RightUpLeg", (0, -84, 0))],
                  ["the legs are not two branches", "RightUpLeg"]),
    "giant": ([(n, p, tuple(1000.0 * v for v in o)) for n, p, o in HUMAN], ["implausible height", "1.79e+05"]),
    "tiny": ([(n, p, tuple(1e-4 * v for v in o)) for n, p, o in HUMAN], ["implausible height"]),
}


def _detect_and_units(sk: Skeleton) -> None:
    jm = JointMap.detect(sk)
    infer_units(sk, jm.indices(sk))


@pytest.mark.parametrize("case", sorted(BAD_RIGS))
def test_bad_rig_api(case):
    tree, words = BAD_RIGS[case]
    m = load_bvh_bytes(_bvh(tree), f"{case}.bvh")
    with pytest.raises(KeyframeError) as e:
        _detect_and_units(m.skeleton)
    for w in words:
        assert w in str(e.value), (case, str(e.value))


@pytest.mark.parametrize("case", sorted(BAD_RIGS))
def test_bad_rig_inbetween_api(case, tiny_pipe):
    tree, words = BAD_RIGS[case]
    m = load_bvh_bytes(_bvh(tree), f"{case}.bvh")
    with pytest.raises(KeyframeError, match="^keyframes: ") as e:
        tiny_pipe.inbetween(Keyframes.from_motion(m, [0, 1]), length=10, method="slerp")
    assert words[0] in str(e.value)


TWO_ROOTS = HUMAN + [("Prop", None, (50, 0, 0))]
TWO_ROOTS_WORDS = "the skeleton has 2 roots ('Hips', 'Prop' have no parent joint)"


def _prop_line(text: str) -> int:
    return 1 + text.splitlines().index("ROOT Prop")


def test_two_roots_bvh_api(tmp_path):
    """A BVH file with a second ROOT (a prop): every loader raises the rig check's KeyframeError
    naming both roots, also a BvhError at the second root's line."""
    data = _bvh(TWO_ROOTS)
    path = tmp_path / "two.bvh"
    path.write_bytes(data)
    from ninb.errors import BvhError
    from ninb.io.bvh import load_bvh_many, motion_from_raw
    from ninb.io.raw import read_raw

    line = _prop_line(data.decode())
    for call, where in ((lambda: load_bvh_bytes(data, "two.bvh"), "two.bvh"), (lambda: load_bvh(path), str(path)),
                        (lambda: load_bvh_many([RIGS / "mixamo.bvh", path], threads=1), str(path))):
        with pytest.raises(KeyframeError) as e:
            call()
        assert isinstance(e.value, BvhError) and (e.value.path, e.value.line) == (where, line)
        assert str(e.value).startswith(f"{where}:{line}: {TWO_ROOTS_WORDS}"), str(e.value)
    with pytest.raises(KeyframeError, match=f"^two: {re.escape(TWO_ROOTS_WORDS)}"):
        motion_from_raw(read_raw(path), path="two")
    # the same check on a Skeleton built with two parent -1 joints
    sk = load_bvh_bytes(_bvh(HUMAN), "human.bvh").skeleton
    parents = sk.parents.copy()
    parents[5] = -1
    with pytest.raises(KeyframeError, match=re.escape(f"2 roots ('Hips', '{sk.names[5]}' have no parent joint)")):
        Skeleton(sk.names, parents, sk.offsets)
    # many roots (a scene of props): the first six named, the count of the others
    with pytest.raises(KeyframeError, match=re.escape("9 roots ('r0', 'r1', 'r2', 'r3', 'r4', 'r5' and 3 more have")):
        Skeleton([f"r{i}" for i in range(9)], [-1] * 9, np.zeros((9, 3)))


def test_cli_two_roots_exit_2_nothing_written(tmp_path, tiny_model_dir, capsys):
    bad = tmp_path / "two.bvh"
    bad.write_bytes(_bvh(TWO_ROOTS))
    line = _prop_line(bad.read_text())
    for argv in (
        ["inbetween", str(bad), "--frames", "0,1", "--model", str(tiny_model_dir), "--out", str(tmp_path / "ib"),
         "--quiet"],
        ["inbetween", str(bad), "--frames", "0,1", "--scale", "0.01", "--model", str(tiny_model_dir),
         "--out", str(tmp_path / "ib"), "--quiet"],
        ["rig", "detect", str(bad)],
        ["rig", "retarget", str(bad), "--to", str(RIGS / "mixamo.bvh"), "--out", str(tmp_path / "rt.bvh")],
        ["rig", "retarget", str(RIGS / "mixamo.bvh"), "--to", str(bad), "--out", str(tmp_path / "rt.bvh")],
    ):
        before = sorted(p.name for p in tmp_path.iterdir())
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, argv
        assert len(err) == 1 and err[0] == f"ninb: error: {bad}:{line}: {TWO_ROOTS_WORDS}; a rig is one hierarchy " \
            "under a single root joint: export the character without the other ROOT", err
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no staging left


def test_two_roots_keys_json():
    """Keys JSON on a rig of its own whose skeleton has a second root: a KeyframeError at the field."""
    from ninb.keyframes_json import keyframes_to_dict

    m = load_bvh_bytes(_bvh(HUMAN), "human.bvh", scale=0.01)
    doc = keyframes_to_dict(Keyframes.from_motion(m, [0]))
    doc["skeleton"]["parents"][5] = -1
    with pytest.raises(KeyframeError, match=re.escape(f"skeleton.parents: the skeleton has 2 roots ('Hips', "
                                                      f"'{m.skeleton.names[5]}' have no parent joint)")):
        Keyframes.from_json(json.dumps(doc))


def test_map_naming_a_missing_joint():
    sk = rig("mixamo.bvh").skeleton
    roles = dict(JointMap.detect(sk).roles, hand_l="mixamorig:LeftPaw")
    with pytest.raises(KeyframeError, match="role hand_l names joint 'mixamorig:LeftPaw', which the skeleton does "
                                            "not have \\(55 joints: mixamorig:Hips"):
        JointMap(roles).indices(sk)


def test_map_with_two_roles_on_one_joint():
    sk = rig("mixamo.bvh").skeleton
    roles = dict(JointMap.detect(sk).roles, forearm_l="mixamorig:LeftHand")
    with pytest.raises(KeyframeError, match="joint 'mixamorig:LeftHand' is mapped to two roles, forearm_l and hand_l"):
        JointMap(roles)


def test_map_against_the_hierarchy():
    sk = rig("mixamo.bvh").skeleton
    roles = JointMap.detect(sk).roles
    swapped = dict(roles, forearm_l=roles["hand_l"], hand_l=roles["forearm_l"])
    with pytest.raises(KeyframeError, match="forearm_l \\(mixamorig:LeftHand\\) is not above hand_l"):
        JointMap(swapped).indices(sk)


# --- units ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(REAL))
def test_units_inferred(name):
    sk = rig(name).skeleton
    unit, per, metres = infer_units(sk, JointMap.detect(sk).indices(sk))
    assert per == pytest.approx(REAL[name][2])
    assert 1.4 < metres < 2.0


def test_units_of_a_metre_copy():
    """The same rig in metres infers metres, and the height in metres does not change."""
    cm = rig("mixamo.bvh").skeleton
    m = rig("mixamo.bvh", 0.01).skeleton
    idx = JointMap.detect(cm).indices(cm)
    a, b = infer_units(cm, idx), infer_units(m, idx)
    assert (a[0], b[0]) == ("cm", "m")
    assert a[2] == pytest.approx(b[2]) == pytest.approx(rig_height(m, idx))


def test_units_override_with_scale(tmp_path, tiny_model_dir):
    """--scale wins over the inferred unit and run.json records which it was."""
    out = tmp_path / "out"
    code = main(["inbetween", str(RIGS / "mixamo.bvh"), "--frames", "0,20", "--scale", "0.01", "--method", "slerp",
                 "--samples", "1", "--model", str(tiny_model_dir), "--out", str(out), "--quiet"])
    assert code == 0
    rec = json.loads((out / "run.json").read_text())["rig"]
    assert rec["inferred"] is False and rec["metres_per_unit"] == 0.01


# --- retargeting ------------------------------------------------------------------------------

def _directions(m, jm: JointMap, other: JointMap) -> Dict[str, np.ndarray]:
    """(T, 3) world directions of the bones both maps have: per role, to the first aim both have."""
    idx = jm.indices(m.skeleton)
    pos = m.global_positions()
    out = {}
    for role, aims in AIMS.items():
        if role in jm.roles and role in other.roles:
            aim = next((a for a in aims if a in jm.roles and a in other.roles), None)
            if aim is not None:
                v = pos[:, idx[aim]] - pos[:, idx[role]]
                out[role] = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))).max())


PAIRS = [("cmu_01_01.bvh", "mixamo.bvh"), ("mixamo.bvh", "cmu_131_01.bvh"), ("cmu_131_01.bvh", "cmu_01_01.bvh"),
         ("pirouette.bvh", "mixamo.bvh"), ("cmu_131_01.bvh", "pirouette.bvh"), ("momask_template.bvh", "mocapbank.bvh"),
         ("mocapbank.bvh", "mixamo.bvh"), ("boxing_toes.bvh", "momask_template.bvh"),
         ("biovision_example.bvh", "cmu_01_01.bvh")]


@pytest.mark.parametrize("a, b", PAIRS)
def test_round_trip_bone_directions(a, b):
    """A -> B -> A keeps every bone both rigs map within 0.5 degrees at every frame, and B's
    bones point where A's do."""
    src, tgt = in_metres(a), in_metres(b)
    ja, jb = JointMap.detect(src.skeleton), JointMap.detect(tgt.skeleton)
    there = retarget(src, tgt.skeleton, ja, jb)
    back = retarget(there, src.skeleton, jb, ja)
    d0, d1, dt = _directions(src, ja, jb), _directions(back, ja, jb), _directions(there, jb, ja)
    assert set(d0) == set(dt) and len(d0) >= 10
    for role in d0:
        assert _angle(d0[role], d1[role]) < 0.5, role
        assert _angle(d0[role], dt[role]) < 0.5, role


def test_retarget_keeps_the_target_hierarchy_fps_and_units():
    src, tgt = in_metres("cmu_01_01.bvh"), in_metres("mixamo.bvh")
    out = retarget(src, tgt)
    assert out.skeleton is tgt.skeleton and out.fps == tgt.fps and out.scale == tgt.scale
    assert out.n_frames == int(round((src.n_frames - 1) * tgt.fps / src.fps)) + 1
    # the root path scaled by the legs' ratio: the hips travel as far, in leg lengths
    from ninb.rig.retarget import leg_length

    ja, jb = JointMap.detect(src.skeleton), JointMap.detect(tgt.skeleton)
    ratio = leg_length(tgt.skeleton, jb.indices(tgt.skeleton)) / leg_length(src.skeleton, ja.indices(src.skeleton))
    hs = src.resample(tgt.fps).global_positions()[:, ja.indices(src.skeleton)["hips"]]
    ht = out.global_positions()[:, jb.indices(tgt.skeleton)["hips"]]
    np.testing.assert_allclose((ht - ht[0])[:, [0, 2]], ratio * (hs - hs[0])[:, [0, 2]], atol=1e-9)
    # joints the source has no role for (fingers) stay at the target's rest
    fingers = [i for i, n in enumerate(tgt.skeleton.names) if "HandIndex" in n]
    np.testing.assert_array_equal(np.abs(out.local_rot[:, fingers, 3]), 1.0)


@pytest.mark.parametrize("name", sorted(REAL))
def test_retarget_onto_itself_bit_for_bit(name):
    m = rig(name)
    out = retarget(m, m.skeleton)
    assert np.array_equal(out.local_rot, m.local_rot) and np.array_equal(out.root_pos, m.root_pos)
    out = retarget(m, m)
    assert np.array_equal(out.local_rot, m.local_rot) and out.fps == m.fps


def test_retarget_bad_arguments():
    m = rig("mixamo.bvh")
    with pytest.raises(KeyframeError, match="motion: expected a ninb.Motion"):
        retarget("walk.bvh", m.skeleton)
    with pytest.raises(KeyframeError, match="target: expected a ninb.Skeleton or ninb.Motion"):
        retarget(m, "cmu")
    with pytest.raises(KeyframeError, match="source_map: expected a ninb.JointMap or None"):
        retarget(m, m.skeleton, source_map={"hips": "Hips"})
    with pytest.raises(KeyframeError, match="hold: expected shape"):
        retarget(m, rig("cmu_01_01.bvh").skeleton, hold=np.zeros((2, 31, 4)))


# --- in-betweening on the user's rig ----------------------------------------------------------

def _grid_keys(m, model_fps: float) -> List[int]:
    """The first, middle and last of the motion's frames that fall on the model's frames."""
    on = [f for f in range(m.n_frames) if abs(f * model_fps / m.fps - round(f * model_fps / m.fps)) < 1e-3]
    return sorted({on[0], on[len(on) // 2], on[-1]})


@pytest.mark.parametrize("name", sorted(REAL))
def test_inbetween_on_the_users_rig_exact(name, tiny_pipe):
    """Outputs are on the keys' skeleton, fps and units, and with exact=True every joint of the
    user's rig is within 1 mm of its key at every key."""
    m = in_metres(name)
    frames = _grid_keys(m, tiny_pipe.fps)
    keys = Keyframes.from_motion(m, frames)
    length = max(frames[-1] + 1, 20)
    out = tiny_pipe.inbetween(keys, length=length, steps=5, seed=0, exact=True)
    assert len(out) == 1
    o = out[0]
    assert o.skeleton.names == m.skeleton.names and np.array_equal(o.skeleton.parents, m.skeleton.parents)
    np.testing.assert_allclose(o.skeleton.offsets, m.skeleton.offsets, rtol=1e-12, atol=1e-12)
    assert o.fps == m.fps and o.n_frames == length
    err = np.linalg.norm(o.global_positions()[frames] - m.global_positions()[frames], axis=-1)
    assert err.max() < 1e-3, err.max()


def test_inbetween_fingers_follow_their_keys(tiny_pipe):
    """Joints the model does not have keep the keys' rotations at the keys, interpolated between."""
    m = in_metres("mixamo.bvh")
    keys = Keyframes.from_motion(m, [0, 40])
    o = tiny_pipe.inbetween(keys, length=41, steps=5, seed=0)[0]
    finger = m.skeleton.names.index("mixamorig:LeftHandIndex2")
    for f in (0, 40):
        assert abs(abs(float(np.dot(o.local_rot[f, finger], m.local_rot[f, finger]))) - 1.0) < 1e-9


def test_inbetween_cleanup_feet_on_the_users_rig(tiny_pipe):
    m = in_metres("cmu_01_01.bvh")
    keys = Keyframes.from_motion(m, [0, 60, 120])
    o = tiny_pipe.inbetween(keys, length=121, steps=5, seed=0, cleanup="feet")[0]
    assert o.skeleton.names == m.skeleton.names and np.isfinite(o.local_rot).all()


def test_inbetween_rig_options(tiny_pipe, tmp_path):
    m = in_metres("mixamo.bvh")
    keys = Keyframes.from_motion(m, [0, 40])
    base = tiny_pipe.inbetween(keys, length=41, steps=5, seed=3)[0]
    path = tmp_path / "map.json"
    JointMap.detect(m.skeleton).to_json(path)
    for option in ("mixamo", JointMap.detect(m.skeleton), str(path)):
        other = tiny_pipe.inbetween(keys, length=41, steps=5, seed=3, rig=option)[0]
        assert np.array_equal(other.local_rot, base.local_rot)
    with pytest.raises(KeyframeError, match="skeleton of 55 joints"):
        tiny_pipe.inbetween(keys, length=41, steps=5, rig=None)
    with pytest.raises(KeyframeError, match="neither 'auto', a preset"):
        tiny_pipe.inbetween(keys, length=41, steps=5, rig="maya")


def test_inbetween_batch_mixed_rigs(tiny_pipe):
    sets = [Keyframes.from_motion(in_metres("mixamo.bvh"), [0, 30]),
            Keyframes.from_motion(in_metres("cmu_131_01.bvh").resample(30.0), [0, 30])]
    outs = tiny_pipe.inbetween_batch(sets, length=31, steps=5, seed=0)
    assert [o[0].skeleton.n_joints for o in outs] == [55, 31]
    assert outs[1][0].fps == 30.0


# --- the command line -------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(REAL))
def test_cli_inbetween_writes_bvh_on_the_input_hierarchy(name, tiny_model_dir, tmp_path, capsys):
    m = rig(name)
    frames = f"0,{m.n_frames - 1}"  # the last frame: on a 30 fps model frame in every file here
    out = tmp_path / "out"
    code = main(["inbetween", str(RIGS / name), "--frames", frames, "--length", str(max(m.n_frames, 30)),
                 "--samples", "1", "--steps", "3", "--model", str(tiny_model_dir),
                 "--out", str(out), "--quiet"])
    assert code == 0
    err = capsys.readouterr().err
    assert "units:" in err and "inferred from the rig's height" in err
    files = sorted(out.glob("*.bvh"))
    assert len(files) == 1
    got = load_bvh(files[0])
    assert got.skeleton.names == m.skeleton.names and np.array_equal(got.skeleton.parents, m.skeleton.parents)
    np.testing.assert_allclose(got.skeleton.offsets, m.skeleton.offsets, atol=1e-4)
    assert got.skeleton.channels == m.skeleton.channels
    assert abs(got.fps - m.fps) < 1e-3 * m.fps
    rec = json.loads((out / "run.json").read_text())["rig"]
    assert rec["inferred"] is True and rec["metres_per_unit"] == pytest.approx(REAL[name][2])


def test_cli_rig_detect(capsys):
    assert main(["rig", "detect", str(RIGS / "cmu_01_01.bvh")]) == 0
    text = capsys.readouterr().out
    assert "31 joints, preset cmu" in text and "roles not found: spine2" in text
    assert "joints left over: 9 (LHipJoint, RHipJoint" in text and "if the unit is cmu" in text
    assert main(["rig", "detect", str(RIGS / "pirouette.bvh"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["unit"] == "cm" and doc["joints"] == 20 and "toe_l" in doc["missing"]
    assert JointMap.from_dict({k: doc[k] for k in ("format", "roles")}).roles == doc["roles"]


def test_cli_rig_retarget(tmp_path):
    out = tmp_path / "cmu_on_mixamo.bvh"
    assert main(["rig", "retarget", str(RIGS / "cmu_01_01.bvh"), "--to", str(RIGS / "mixamo.bvh"),
                 "--out", str(out)]) == 0
    got, tgt = load_bvh(out), rig("mixamo.bvh")
    assert got.skeleton.names == tgt.skeleton.names and abs(got.fps - 30.0) < 1e-3
    assert main(["rig", "retarget", str(RIGS / "cmu_01_01.bvh"), "--to", str(RIGS / "mixamo.bvh"),
                 "--out", str(out)]) == 2  # not replaced unasked


def _write_bad(tmp_path: Path, case: str) -> Path:
    p = tmp_path / f"{case}.bvh"
    p.write_bytes(_bvh(BAD_RIGS[case][0]))
    return p


@pytest.mark.parametrize("case", sorted(BAD_RIGS))
def test_cli_bad_rig_exit_2_nothing_written(case, tmp_path, tiny_model_dir, capsys):
    bad = _write_bad(tmp_path, case)
    words = BAD_RIGS[case][1]
    for argv, out in (
        (["inbetween", str(bad), "--frames", "0,1", "--model", str(tiny_model_dir), "--out", "{out}", "--quiet"],
         tmp_path / "ib"),
        (["rig", "detect", str(bad)], None),
        (["rig", "retarget", str(bad), "--to", str(RIGS / "mixamo.bvh"), "--out", "{out}"], tmp_path / "rt.bvh"),
        (["rig", "retarget", str(RIGS / "mixamo.bvh"), "--to", str(bad), "--out", "{out}"], tmp_path / "rt2.bvh"),
    ):
        before = sorted(p.name for p in tmp_path.iterdir())
        code = main([a.replace("{out}", str(out)) for a in argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, argv
        assert len(err) == 1 and err[0].startswith("ninb: error: "), err
        assert str(bad) in err[0] and words[0] in err[0], err[0]
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no staging left


def test_cli_bad_map_file(tmp_path, capsys):
    bad = tmp_path / "map.json"
    bad.write_text('{"roles": {"hips": "mixamorig:Hips"}}')
    assert main(["rig", "detect", str(RIGS / "mixamo.bvh"), "--rig", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "no joint for the roles" in err and str(bad) in err
    assert main(["rig", "detect", str(RIGS / "mixamo.bvh"), "--rig", str(tmp_path / "none.json")]) == 2
    assert "--rig" in capsys.readouterr().err


def test_roles_are_consistent():
    assert set(REQUIRED) | set(OPTIONAL) == set(ROLES) and not set(REQUIRED) & set(OPTIONAL)
    for role, aims in AIMS.items():
        assert all(ROLES.index(a) > ROLES.index(role) for a in aims)
    for preset, names in PRESETS.items():
        assert set(REQUIRED) <= set(names), preset


def test_cli_rig_option(tiny_model_dir, tmp_path, capsys):
    """--rig auto, a preset and a map file give the same in-between; --rig none refuses another rig."""
    mapfile = tmp_path / "map.json"
    JointMap.detect(rig("mixamo.bvh").skeleton).to_json(mapfile)
    outs = []
    for i, option in enumerate(("auto", "mixamo", str(mapfile))):
        out = tmp_path / f"out{i}"
        assert main(["inbetween", str(RIGS / "mixamo.bvh"), "--frames", "0,40", "--rig", option, "--samples", "1",
                     "--steps", "3", "--model", str(tiny_model_dir), "--out", str(out), "--quiet"]) == 0
        outs.append(next(out.glob("*.bvh")).read_bytes())
    assert outs[0] == outs[1] == outs[2]
    capsys.readouterr()
    assert main(["inbetween", str(RIGS / "mixamo.bvh"), "--frames", "0,40", "--rig", "none", "--scale", "0.01",
                 "--model", str(tiny_model_dir), "--out", str(tmp_path / "none"), "--quiet"]) == 2
    assert "55 joints" in capsys.readouterr().err and not (tmp_path / "none").exists()


@pytest.mark.parametrize("change, words", [
    ({"hand_l": "mixamorig:LeftPaw"}, ["role hand_l names joint 'mixamorig:LeftPaw'", "does not have"]),
    ({"forearm_l": "mixamorig:LeftHand"}, ["'mixamorig:LeftHand' is mapped to two roles"]),
])
def test_cli_inbetween_bad_map_exit_2_nothing_written(change, words, tiny_model_dir, tmp_path, capsys):
    roles = dict(JointMap.detect(rig("mixamo.bvh").skeleton).roles, **change)
    mapfile = tmp_path / "map.json"
    mapfile.write_text(json.dumps({"format": "ninb-joint-map", "roles": roles}))
    out = tmp_path / "out"
    assert main(["inbetween", str(RIGS / "mixamo.bvh"), "--frames", "0,40", "--rig", str(mapfile),
                 "--model", str(tiny_model_dir), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ninb: error: ") and all(w in err[0] for w in words), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.json"]
