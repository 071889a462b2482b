"""Armature poses <-> ninb keyframes (parent-relative joint rotations, root position).

An armature imported from BVH has its rest pose at the file's zero rotations, so a bone's
armature-space rotation is ``G @ R_rest`` with ``G`` the joint's BVH global rotation. Reading
takes ``G = pose_rot @ R_rest^-1`` for every joint of the model's skeleton and the local
rotation ``G_parent^-1 @ G``; bones the model does not know (e.g. a BVH's ``joint_Root`` above
``Hips``) are composed into the joints below them, as ninb does when it loads such a file.
Writing inverts this bone by bone down the armature's own hierarchy.

Blender's BVH importer bakes its axis conversion (BVH -Z forward / Y up to Blender's Y / Z)
into the bones, so armature space is Z-up while ninb's models are trained Y-up: ``conv`` (the
importer's ``axis_conversion``, BVH -> armature) maps between the two; every rotation is
conjugated by it and positions are multiplied by it.
"""

from bpy_extras.io_utils import axis_conversion
from mathutils import Matrix, Quaternion, Vector  # Blender's math module


def bvh_axes(forward="-Z", up="Y"):
    """BVH -> armature rotation of an armature imported with these axis settings (the importer's defaults)."""
    return axis_conversion(from_forward=forward, from_up=up).to_3x3()


def armature_skeleton(arm, conv, to_metres=1.0):
    """(joints, parents, offsets) of the armature's own hierarchy in BVH axes and metres: the
    bones parents first, each offset its rest head from its parent's (the root's is zero). A
    rig other than the model's is sent with them, and the server retargets it."""
    bones = list(arm.data.bones)  # parents before children
    index = {b.name: i for i, b in enumerate(bones)}
    inv = conv.inverted()
    joints, parents, offsets = [], [], []
    for b in bones:
        joints.append(b.name)
        parents.append(-1 if b.parent is None else index[b.parent.name])
        if b.parent is None:
            offsets.append([0.0, 0.0, 0.0])
        else:
            v = inv @ (b.head_local - b.parent.head_local)
            offsets.append([v.x * to_metres, v.y * to_metres, v.z * to_metres])
    return joints, parents, offsets


def keyed_frames(action):
    """Sorted integer frames holding a keyframe point in any F-curve of ``action``."""
    frames = set()
    for fc in action.fcurves:
        for kp in fc.keyframe_points:
            frames.add(int(round(kp.co[0])))
    return sorted(frames)


def read_pose(arm, joints, parents, conv, to_metres=1.0):
    """The armature's current pose as (rotations {joint: [x, y, z, w]}, root position [x, y, z] m),
    in the BVH axes that ``conv`` (BVH -> armature, 3x3) converts from."""
    inv = conv.inverted()
    glob = {}
    for name in joints:
        pb = arm.pose.bones.get(name)
        if pb is None:
            raise KeyError(name)
        rest = pb.bone.matrix_local.to_3x3()
        glob[name] = inv @ (pb.matrix.to_3x3().normalized() @ rest.inverted()) @ conv
    rots = {}
    for j, name in enumerate(joints):
        p = parents[j]
        local = glob[name] if p < 0 else glob[joints[p]].inverted() @ glob[name]
        q = local.to_quaternion().normalized()
        rots[name] = [q.x, q.y, q.z, q.w]
    root = inv @ arm.pose.bones[joints[0]].head
    return rots, [root.x * to_metres, root.y * to_metres, root.z * to_metres]


def _fcurves(action, pb, length):
    """F-curves for ``pb``'s location and rotation (in the bone's own rotation mode)."""
    mode = pb.rotation_mode
    kind = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}.get(mode, ("rotation_euler", 3))
    base = 'pose.bones["%s"].' % pb.name.replace('"', '\\"')
    out = {}
    for prop, n in (("location", 3), kind):
        curves = []
        for i in range(n):
            fc = action.fcurves.new(base + prop, index=i, action_group=pb.name)
            fc.keyframe_points.add(length)
            curves.append(fc)
        out[prop] = curves
    return out


def write_action(arm, action, motion, joints, start_frame, conv, from_metres=1.0):
    """Key the frames of ``motion`` (a ninb-keyframes document keyed at every frame, BVH axes)
    into ``action``; ``conv`` maps BVH axes to armature space."""
    inv = conv.inverted()
    keys = motion["keys"]
    index = {n: i for i, n in enumerate(joints)}
    parents = motion["skeleton"]["parents"]
    bones = [pb for pb in arm.pose.bones]  # parents before children
    curves = {pb.name: _fcurves(action, pb, len(keys)) for pb in bones}
    prev = {}
    for t, key in enumerate(keys):
        frame = float(start_frame + key["frame"])
        glob = {}
        for j, name in enumerate(joints):
            w = key["rotations"][name]
            local = Quaternion((w[3], w[0], w[1], w[2])).to_matrix()
            glob[name] = local if parents[j] < 0 else glob[joints[parents[j]]] @ local
        glob = {n: conv @ g @ inv for n, g in glob.items()}
        pose = {}
        for pb in bones:
            rest = pb.bone.matrix_local
            if pb.parent is None:
                frame_m = rest.copy()
            else:
                frame_m = pose[pb.parent.name] @ pb.parent.bone.matrix_local.inverted() @ rest
            if pb.name in index:
                rot = glob[pb.name] @ rest.to_3x3()
                if index[pb.name] == 0:
                    head = conv @ Vector([c * from_metres for c in key.get("root_position", [0.0, 0.0, 0.0])])
                    target = Matrix.Translation(head) @ rot.to_4x4()
                else:
                    target = Matrix.Translation(frame_m.translation) @ rot.to_4x4()
            else:
                target = frame_m
            pose[pb.name] = target
            basis = frame_m.inverted() @ target
            loc = basis.to_translation() if pb.name in index and index[pb.name] == 0 else (0.0, 0.0, 0.0)
            q = basis.to_quaternion()
            if pb.rotation_mode == "QUATERNION":
                if pb.name in prev:
                    q.make_compatible(prev[pb.name])
                prev[pb.name] = q
                rv = (q.w, q.x, q.y, q.z)
            elif pb.rotation_mode == "AXIS_ANGLE":
                axis, angle = q.to_axis_angle()
                rv = (angle, axis.x, axis.y, axis.z)
            else:
                e = basis.to_euler(pb.rotation_mode, prev[pb.name]) if pb.name in prev else basis.to_euler(pb.rotation_mode)
                prev[pb.name] = e
                rv = (e.x, e.y, e.z)
            c = curves[pb.name]
            for i in range(3):
                c["location"][i].keyframe_points[t].co = (frame, loc[i])
            rot_curves = c.get("rotation_quaternion") or c.get("rotation_axis_angle") or c["rotation_euler"]
            for i, fc in enumerate(rot_curves):
                fc.keyframe_points[t].co = (frame, rv[i])
    for group in curves.values():
        for cl in group.values():
            for fc in cl:
                for kp in fc.keyframe_points:
                    kp.interpolation = "LINEAR"
                fc.update()
