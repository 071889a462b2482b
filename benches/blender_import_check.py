"""Check that BVH files written by ninb import in Blender (run inside Blender, not by pytest).

    blender -b --factory-startup --python benches/blender_import_check.py -- a.bvh b.bvh ...

Prints "BLENDER_OK <file> bones <n> frames (<first>, <last>)" per file. Checked on 2026-12-13 with
Debian's Blender 3.4.1 on a round-tripped Bandai fixture (22 bones, 280 frames), the CMU 01_01
file resampled to 30 fps (31 bones, 688 frames) and a `ninb demo` output (22 bones, 101 frames).
"""
import sys
import builtins

import bpy  # noqa: E402  (Blender's module)
_open = builtins.open
def _open_no_u(f, mode="r", *a, **k):  # Debian's Blender 3.4 importer passes 'rU', gone in Python 3.11
    return _open(f, mode.replace("U", ""), *a, **k)
builtins.open = _open_no_u
paths = sys.argv[sys.argv.index("--") + 1:]
for p in paths:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=p, global_scale=0.01)
    arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
    act = arm.animation_data.action
    print("BLENDER_OK", p, "bones", len(arm.data.bones), "frames", act.frame_range[:], flush=True)
