"""ninb in-betweening for Blender: send an armature's keyed poses to ``ninb serve`` and get
each generated sample back as a new action.

Install the zip built by ``python clients/blender/build_zip.py`` (Edit > Preferences > Add-ons >
Install), then in the 3D view's sidebar (N) open the "ninb" tab.
"""

bl_info = {
    "name": "ninb in-betweening",
    "author": "ninb",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > ninb",
    "description": "Generate in-betweens for an armature's keyframes with a ninb model (ninb serve)",
    "category": "Animation",
}

import bpy  # noqa: E402
from bpy.props import EnumProperty, IntProperty, StringProperty  # noqa: E402

from . import client, rig  # noqa: E402

AXES = ("X", "Y", "Z", "-X", "-Y", "-Z")
METHODS = ("img", "img-geo", "img-slerp", "dps", "dno", "latent-opt", "slerp", "none")


class NINB_Preferences(bpy.types.AddonPreferences):
    bl_idname = __name__

    server_url: StringProperty(name="Server URL", default="",
                               description="ninb serve address, e.g. http://127.0.0.1:8000 (empty: start one locally)")
    api_key: StringProperty(name="API key", default="", subtype="PASSWORD")
    python: StringProperty(name="Python with ninb[serve]", default="", subtype="FILE_PATH",
                           description="interpreter used to start a local server (empty: $NINB_PYTHON or python3)")
    model: StringProperty(name="Model", default="bandai-small", description="model a local server loads")

    def draw(self, context):
        for p in ("server_url", "api_key", "python", "model"):
            self.layout.prop(self, p)


def _prefs(context):
    return context.preferences.addons[__name__].preferences


class NINB_OT_generate(bpy.types.Operator):
    """Send the active armature's keyed poses to ninb and write each sample as a new action"""

    bl_idname = "ninb.generate_inbetweens"
    bl_label = "Generate in-betweens"
    bl_options = {"REGISTER", "UNDO"}

    frames: StringProperty(name="Frames", default="",
                           description="keyed frames to send, e.g. 1,41,81 (empty: every frame with a keyframe)")
    n_samples: IntProperty(name="Samples", default=2, min=1, max=64)
    method: EnumProperty(name="Method", items=[(m, m, "") for m in METHODS], default="img")
    steps: IntProperty(name="Steps", default=0, min=0, max=1000,
                       description="sampler steps (0: the server's default, the model's default sampler)")
    seed: IntProperty(name="Seed", default=-1, min=-1, description="-1: a new random seed")
    exact: bpy.props.BoolProperty(name="Hit keys exactly", default=True,
                                  description="post-process the samples so the keyed poses are met exactly")
    to_metres: bpy.props.FloatProperty(name="Scene units to metres", default=1.0, min=1e-6)
    axis_forward: EnumProperty(name="BVH forward", items=[(a, a, "") for a in AXES], default="-Z",
                               description="the Forward axis the armature was imported with (BVH importer default -Z)")
    axis_up: EnumProperty(name="BVH up", items=[(a, a, "") for a in AXES], default="Y",
                          description="the Up axis the armature was imported with (BVH importer default Y)")

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        return ob is not None and ob.type == "ARMATURE" and ob.animation_data is not None and ob.animation_data.action is not None

    def execute(self, context):
        try:
            names = self._run(context)
        except (client.ServiceError, ValueError, KeyError) as e:
            msg = "ninb: missing bone %s in the armature" % e if isinstance(e, KeyError) else "ninb: %s" % e
            self.report({"ERROR"}, msg)
            return {"CANCELLED"}
        self.report({"INFO"}, "ninb: wrote %s" % ", ".join(names))
        return {"FINISHED"}

    def _run(self, context):
        prefs = _prefs(context)
        arm = context.active_object
        action = arm.animation_data.action
        url = prefs.server_url.strip() or client.local_server(prefs.python, prefs.model)
        info = client.get(url, "/v1/model", prefs.api_key)
        joints, parents = info["skeleton"]["joints"], info["skeleton"]["parents"]
        if self.axis_forward.strip("-") == self.axis_up.strip("-"):
            raise ValueError("BVH forward and up must be different axes")
        conv = rig.bvh_axes(self.axis_forward, self.axis_up)
        skeleton = {"joints": joints, "parents": parents}
        if not all(n in arm.pose.bones for n in joints):
            # another rig (Mixamo, a studio skeleton): its own hierarchy goes with the keys and the
            # answer comes back on it
            joints, parents, offsets = rig.armature_skeleton(arm, conv, self.to_metres)
            skeleton = {"joints": joints, "parents": parents, "offsets": offsets}
        if self.frames.strip():
            try:
                frames = sorted({int(x) for x in self.frames.replace(" ", "").split(",") if x})
            except ValueError:
                raise ValueError("Frames: expected comma-separated integers, got %r" % self.frames) from None
        else:
            frames = rig.keyed_frames(action)
        if len(frames) < 1:
            raise ValueError("the action has no keyframes")
        scene = context.scene
        start = frames[0]
        here = scene.frame_current
        keys = []
        try:
            for f in frames:
                scene.frame_set(f)
                rots, root = rig.read_pose(arm, joints, parents, conv, self.to_metres)
                keys.append({"frame": f - start, "root_position": root, "rotations": rots})
        finally:
            scene.frame_set(here)
        fps = scene.render.fps / scene.render.fps_base
        doc = {"format": "ninb-keyframes", "version": 1, "fps": fps, "units": {"length": "m", "rotation": "quaternion"},
               "skeleton": skeleton, "keys": keys}
        body = {"keyframes": doc, "n_samples": self.n_samples, "method": self.method,
                "length": frames[-1] - start + 1, "format": "json", "exact": bool(self.exact)}
        if self.steps > 0:
            body["steps"] = self.steps
        if self.seed >= 0:
            body["seed"] = self.seed
        answer = client.post(url, "/v1/inbetween", body, prefs.api_key)
        names = []
        for i, motion in enumerate(answer["motions"]):
            new = bpy.data.actions.new("%s_ninb_%s_%02d" % (action.name, self.method, i))
            new.use_fake_user = True
            rig.write_action(arm, new, motion, joints, start, conv, 1.0 / self.to_metres)
            names.append(new.name)
        return names


class NINB_PT_panel(bpy.types.Panel):
    bl_label = "ninb in-betweening"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ninb"

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        if ob is None or ob.type != "ARMATURE":
            layout.label(text="Select an armature with keyframes")
            return
        op = layout.operator(NINB_OT_generate.bl_idname)
        layout.label(text="Server: " + (_prefs(context).server_url or "local (started on demand)"))
        del op


_CLASSES = (NINB_Preferences, NINB_OT_generate, NINB_PT_panel)


def register():
    for c in _CLASSES:
        bpy.utils.register_class(c)


def unregister():
    client.stop_local_server()
    for c in reversed(_CLASSES):
        bpy.utils.unregister_class(c)
