"""The Blender add-on on an armature imported from the Mixamo file (55 bones, fingers; not the
model's skeleton): its own hierarchy goes to `ninb serve`, which retargets the keys onto the
model and the in-betweens back, and the generated actions key every bone of the armature.
Headless, as tests/test_blender.py; skipped where Blender is not installed."""

from pathlib import Path

import pytest

from rig_files import RIGS, needs_rigs

from test_blender import _blender, addon_zip, server  # noqa: F401  (fixtures; the module skips without Blender)

pytestmark = [pytest.mark.blender, needs_rigs]
MIXAMO = RIGS / "mixamo.bvh"


def test_mixamo_armature_round_trip(tmp_path, addon_zip, server):  # noqa: F811
    rep = _blender(tmp_path, addon_zip, server, "--bvh", str(MIXAMO), "--frames", "1,21,41", "--method", "slerp",
                   "--samples", "1")
    assert rep["operator"] == ["FINISHED"]
    assert rep["joints"] == 55
    assert len(rep["actions"]) == 1
    for name, a in rep["actions"].items():
        assert a["frame_range"] == [1.0, 41.0], name
        assert a["fcurves"] >= 55 * 6, (name, a)  # every bone keyed (location + rotation)
        # exact=True (the add-on's default): every bone's head and tail at the keyed frames
        assert a["max_error_m"] < 0.02, (name, a)
