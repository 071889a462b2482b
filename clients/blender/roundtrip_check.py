"""Headless round trip of the add-on (run inside Blender; tests/test_blender.py drives it).

    blender -b --factory-startup --python-exit-code 1 --python clients/blender/roundtrip_check.py -- \
        --zip dist/ninb_blender-0.1.0.zip --server http://127.0.0.1:8000 --bvh walk.bvh --out result.json

Imports the BVH, keys its pose at a few frames into a new action, runs "Generate in-betweens"
against the server, and writes, per generated action, the largest distance between the keyed
and the generated bone heads/tails (metres, armature space) at the keyed frames.
"""

import argparse
import builtins
import json
import sys

import bpy

_open = builtins.open


def _open_no_u(f, mode="r", *a, **k):  # Debian's Blender 3.4 BVH importer passes 'rU', gone in Python 3.11
    return _open(f, mode.replace("U", ""), *a, **k)


builtins.open = _open_no_u


def _joints(arm, names):
    out = {}
    for n in names:
        pb = arm.pose.bones[n]
        out[n] = (tuple(pb.head), tuple(pb.tail))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--zip", required=True)
    ap.add_argument("--server", required=True, help="URL, or 'local' to let the add-on start one")
    ap.add_argument("--python", default="", help="with --server local: interpreter that has ninb[serve]")
    ap.add_argument("--model", default="bandai-small", help="with --server local: model to load")
    ap.add_argument("--bvh", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", default="1,31,61")
    ap.add_argument("--method", default="slerp")
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--no-exact", action="store_true", help="leave the exact-keys post-process off")
    ap.add_argument("--scale", type=float, default=0.01, help="the BVH importer's global scale (file units to metres)")
    a = ap.parse_args(sys.argv[sys.argv.index("--") + 1:])

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_install(filepath=a.zip, overwrite=True)
    bpy.ops.preferences.addon_enable(module="ninb_blender")
    prefs = bpy.context.preferences.addons["ninb_blender"].preferences
    prefs.server_url = "" if a.server == "local" else a.server
    prefs.python, prefs.model = a.python, a.model

    report = {}
    bpy.ops.import_anim.bvh(filepath=a.bvh, global_scale=a.scale, update_scene_fps=True, update_scene_duration=True)
    arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
    bpy.context.view_layer.objects.active = arm
    scene = bpy.context.scene
    src = arm.animation_data.action
    frames = [int(f) for f in a.frames.split(",")]

    # key the imported pose at a few frames only, as an animator would
    poses = {}
    for f in frames:
        scene.frame_set(f)
        poses[f] = {pb.name: (pb.location.copy(), pb.rotation_euler.copy(), pb.rotation_quaternion.copy())
                    for pb in arm.pose.bones}
    keyed = bpy.data.actions.new("keyed")
    arm.animation_data.action = keyed
    for f in frames:
        for pb in arm.pose.bones:
            loc, eul, quat = poses[f][pb.name]
            pb.location, pb.rotation_euler, pb.rotation_quaternion = loc, eul, quat
            pb.keyframe_insert("location", frame=f)
            pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == "QUATERNION" else "rotation_euler", frame=f)

    from ninb_blender import client

    url = client.local_server(prefs.python, prefs.model) if a.server == "local" else a.server
    names = client.get(url, "/v1/model")["skeleton"]["joints"]
    if not all(n in arm.pose.bones for n in names):  # another rig: every bone of its own
        names = [pb.name for pb in arm.pose.bones]
    report["joints"] = len(names)
    ref = {}
    for f in frames:
        scene.frame_set(f)
        ref[f] = _joints(arm, names)

    before = set(bpy.data.actions.keys())
    res = bpy.ops.ninb.generate_inbetweens(n_samples=a.samples, method=a.method, steps=a.steps, seed=0,
                                           exact=not a.no_exact)
    new = sorted(set(bpy.data.actions.keys()) - before)
    report.update({"operator": sorted(res), "actions": {}, "frames": frames, "src_action": src.name})
    for name in new:
        act = bpy.data.actions[name]
        arm.animation_data.action = act
        worst = heads = 0.0
        for f in frames:
            scene.frame_set(f)
            got = _joints(arm, names)
            for n in names:
                for k, (p, q) in enumerate(zip(got[n], ref[f][n])):
                    d = sum((x - y) ** 2 for x, y in zip(p, q)) ** 0.5
                    worst = max(worst, d)
                    heads = max(heads, d) if k == 0 else heads
        report["actions"][name] = {"max_error_m": worst, "max_head_error_m": heads, "frame_range": list(act.frame_range),
                                   "fcurves": len(act.fcurves)}
    report["local_server_pid"] = client._LOCAL["proc"].pid if client._LOCAL["proc"] is not None else None
    bpy.ops.preferences.addon_disable(module="ninb_blender")  # unregister stops a local server
    with open(a.out, "w") as fh:
        json.dump(report, fh, indent=1)
    print("NINB_BLENDER_ROUNDTRIP", json.dumps(report), flush=True)


main()
