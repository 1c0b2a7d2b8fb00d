"""facebridge receiver: live facebridge OSC (docs/osc.md) onto avatars in Blender.

View3D > Sidebar (N) > facebridge. One UDP port, any number of faces told apart by OSC
prefix. The socket is non-blocking and polled from a ``bpy.app.timers`` callback (every 4 ms,
at most 20 ms of work per call), so the UI never waits for the network.
"""

bl_info = {
    "name": "facebridge receiver",
    "author": "facebridge",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > facebridge",
    "description": "Receive facebridge OSC (mesh or points mode) and drive avatars live; "
                   "bake takes to keyframes",
    "category": "Animation",
}

import time

if "bpy" in locals():  # re-load during development (F3 > Reload Scripts)
    import importlib
    from . import osc, receiver, avatar
    importlib.reload(osc)
    importlib.reload(receiver)
    importlib.reload(avatar)

import bpy
from bpy.props import (BoolProperty, CollectionProperty, IntProperty, PointerProperty,
                       StringProperty)
from bpy_extras.io_utils import ImportHelper

from . import avatar as fb_avatar
from .receiver import Receiver

POLL_INTERVAL_S = 0.004


class _Runtime:
    """What lives only while receiving (never saved in the .blend)."""

    receiver = None
    targets = {}  # prefix -> avatar.Target
    error = ""
    last_redraw = 0.0


RT = _Runtime()


class FacebridgeFace(bpy.types.PropertyGroup):
    prefix: StringProperty(name="OSC prefix", default="/facebridge",
                           description="The bridge's OSC prefix for this face (osc.prefix)")
    target: PointerProperty(name="Avatar", type=bpy.types.Object,
                            description="The avatar's mesh or armature (facebridge export .glb)")


class FacebridgeSettings(bpy.types.PropertyGroup):
    port: IntProperty(name="Port", default=9000, min=0, max=65535,
                      description="UDP port to listen on (the bridge's --osc HOST:PORT=MODE; "
                                  "0: any free port, shown below once started)")
    host: StringProperty(name="Address", default="127.0.0.1",
                         description="Local address to bind (0.0.0.0: every interface)")
    record: BoolProperty(name="Record take", default=False,
                         description="Keep the received frames; bake them to keys on Stop")
    head_translation: BoolProperty(name="Head translation", default=True,
                                   description="Move the avatar with the actor's head, relative to the first frame "
                                               "(rotation is always applied)")
    faces: CollectionProperty(type=FacebridgeFace)
    active: IntProperty(default=0)


def _settings(context):
    return context.scene.facebridge


def _tick():
    rx = RT.receiver
    if rx is None:
        return None
    try:
        scene = bpy.context.scene
        s = scene.facebridge
        latest = {}
        # Live, the view shows each face's newest frame however slow Blender is (frames passed
        # over are counted as skipped); while recording every frame is decoded, in order.
        for stream, frame in rx.poll(latest_only=not s.record):
            t = RT.targets.get(stream.prefix)
            if t is None or not t.bind(stream):
                continue
            latest[stream.prefix] = frame
            if s.record:
                t.record(frame)
        for prefix, frame in latest.items():
            RT.targets[prefix].apply(frame)
    except Exception as e:  # never let the timer die silently
        RT.error = "%s: %s" % (type(e).__name__, e)
        _stop(bake=False)
        return None
    now = time.monotonic()
    if now - RT.last_redraw > 0.25:
        RT.last_redraw = now
        for window in bpy.context.window_manager.windows:
            for area in window.screen.areas:
                if area.type == "VIEW_3D":
                    area.tag_redraw()
    return POLL_INTERVAL_S


def _stop(bake):
    rx, RT.receiver = RT.receiver, None
    if rx is not None:
        rx.close()
    if bake:
        for t in RT.targets.values():
            t.bake(bpy.context.scene)
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)


def _add_face(settings, target):
    """A new face driving `target`, with the first free prefix of /facebridge, /facebridge2, …"""
    used = {f.prefix for f in settings.faces}
    prefix = next(p for p in ("/facebridge%s" % (i or "") for i in range(0, 1000)
                              if i != 1) if p not in used)
    face = settings.faces.add()
    face.prefix, face.target = prefix, target


class FACEBRIDGE_OT_start(bpy.types.Operator):
    bl_idname = "facebridge.start"
    bl_label = "Start"
    bl_description = "Listen for facebridge OSC and drive the faces below"

    def execute(self, context):
        s = _settings(context)
        if not s.faces:
            self.report({"ERROR"}, "Add a face first (Import avatar or +)")
            return {"CANCELLED"}
        prefixes = [f.prefix for f in s.faces]
        if len(set(prefixes)) != len(prefixes):
            self.report({"ERROR"}, "Two faces share the prefix %r" % prefixes)
            return {"CANCELLED"}
        _stop(bake=False)
        try:
            RT.receiver = Receiver(s.port, s.host, prefixes=prefixes)
        except OSError as e:
            self.report({"ERROR"}, "Cannot listen on %s:%d: %s" % (s.host, s.port, e))
            return {"CANCELLED"}
        RT.targets = {}
        for f, stream in ((f, st) for f in s.faces for st in RT.receiver.streams
                          if st.prefix == "/" + f.prefix.strip("/")):
            mesh, arm = fb_avatar.resolve(f.target)  # no target: a vertex-only mesh
            RT.targets[stream.prefix] = fb_avatar.Target(mesh, arm, s.head_translation)
        RT.error = ""
        bpy.app.timers.register(_tick, first_interval=POLL_INTERVAL_S)
        return {"FINISHED"}


class FACEBRIDGE_OT_stop(bpy.types.Operator):
    bl_idname = "facebridge.stop"
    bl_label = "Stop"
    bl_description = "Stop listening (and bake the recorded take, when recording)"

    def execute(self, context):
        _stop(bake=_settings(context).record)
        return {"FINISHED"}


class FACEBRIDGE_OT_import_avatar(bpy.types.Operator, ImportHelper):
    bl_idname = "facebridge.import_avatar"
    bl_label = "Import avatar (.glb)"
    bl_description = "Import a facebridge export .glb and add it as a face"
    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.gltf", options={"HIDDEN"})

    def execute(self, context):
        try:
            mesh = fb_avatar.import_avatar(self.filepath)
        except Exception as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        _add_face(_settings(context), mesh.parent or mesh)
        return {"FINISHED"}


class FACEBRIDGE_OT_add_face(bpy.types.Operator):
    bl_idname = "facebridge.add_face"
    bl_label = "Add face"
    bl_description = "Add a face (an OSC prefix and the avatar it drives)"

    def execute(self, context):
        _add_face(_settings(context), context.active_object)
        return {"FINISHED"}


class FACEBRIDGE_OT_remove_face(bpy.types.Operator):
    bl_idname = "facebridge.remove_face"
    bl_label = "Remove face"
    index: IntProperty()

    def execute(self, context):
        _settings(context).faces.remove(self.index)
        return {"FINISHED"}


class FACEBRIDGE_PT_panel(bpy.types.Panel):
    bl_label = "facebridge"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "facebridge"

    def draw(self, context):
        s = _settings(context)
        lay = self.layout
        running = RT.receiver is not None
        col = lay.column()
        col.enabled = not running
        col.prop(s, "host")
        col.prop(s, "port")
        row = lay.row(align=True)
        if running:
            row.operator("facebridge.stop", icon="PAUSE")
        else:
            row.operator("facebridge.start", icon="PLAY")
        lay.prop(s, "record")
        lay.prop(s, "head_translation")
        if RT.error:
            lay.label(text=RT.error, icon="ERROR")
        if running:
            rx = RT.receiver
            lay.label(text="Listening on port %d" % rx.port)
            lay.label(text="%d datagrams, %d malformed" % (rx.datagrams, rx.malformed))
        for i, f in enumerate(s.faces):
            box = lay.box()
            row = box.row()
            row.prop(f, "prefix", text="")
            row.operator("facebridge.remove_face", text="", icon="X").index = i
            box.prop(f, "target")
            stream = None
            if running:
                stream = next((st for st in RT.receiver.streams
                               if st.prefix == "/" + f.prefix.strip("/")), None)
            if stream is None:
                box.label(text="State: stopped")
                continue
            t = RT.targets.get(stream.prefix)
            st = stream.stats
            if t is not None and t.error:
                box.label(text=t.error, icon="ERROR")
            state = "receiving" if stream.last_frame is not None else (
                "waiting for description" if not stream.described else "waiting for frames")
            box.label(text="State: %s" % state)
            last = stream.last_frame
            box.label(text="Mode %s, frame %s" % (stream.mode or "?", last.number if last else "-"))
            box.label(text="%.1f Hz, latency %s" % (
                stream.rate_hz(), "%.1f ms" % (last.latency_s() * 1e3) if last else "-"))
            col = box.column(align=True)
            col.label(text="Complete %d" % st["complete"])
            col.label(text="Skipped %d (behind)" % st["skipped"])
            col.label(text="Incomplete %d, malformed %d" % (st["incomplete"], st["malformed"]))
            col.label(text="Before the description %d" % st["no_description"])
            if t is not None and t.take:
                box.label(text="Recorded %d frames" % len(t.take))
                box.label(text="(baked on Stop)")
        row = lay.row(align=True)
        row.operator("facebridge.import_avatar", icon="IMPORT")
        row.operator("facebridge.add_face", icon="ADD", text="")


CLASSES = (FacebridgeFace, FacebridgeSettings, FACEBRIDGE_OT_start, FACEBRIDGE_OT_stop,
           FACEBRIDGE_OT_import_avatar, FACEBRIDGE_OT_add_face, FACEBRIDGE_OT_remove_face,
           FACEBRIDGE_PT_panel)


@bpy.app.handlers.persistent
def _on_load(_dummy):
    _stop(bake=False)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.facebridge = PointerProperty(type=FacebridgeSettings)
    bpy.app.handlers.load_pre.append(_on_load)


def unregister():
    _stop(bake=False)
    if _on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_on_load)
    del bpy.types.Scene.facebridge
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
