"""The Blender side: an avatar in the scene driven by one facebridge stream.

Axes: the bridge sends metres, Y-up (glTF's frame, docs/osc.md); Blender is Z-up. Blender's
glTF importer turns ``(x, y, z)`` into ``(x, −z, y)``; so does everything here (`to_blender`),
and `from_blender` undoes it for dumps, so dumped vertices are in the bridge's own frame.

* **Points mode** drives an armature imported from ``facebridge export``'s ``.glb``: the pose
  bone named after feature point *i* is moved so that its head sits at the received point
  (a translation in the bone's rest frame; rotations stay at rest), and the armature modifier
  skins the mesh — the bridge's LBS, evaluated by Blender.
* **Mesh mode** writes the received mask vertices into the mesh (every other vertex keeps its
  rest position), avatar vertex *i* = Blender vertex *i*.
* The **head pose** (actor neutral → current) goes onto the top object (the armature, or the
  mesh when it has no parent): ``matrix_world = rest @ [R | t − t_first]`` — the translation
  relative to the first frame's (the actor's head stands ~1.6 m up in the capture volume; the
  avatar stays where it was put and moves as the head moves).
* **Takes**: frames recorded while the receiver runs are baked on request — points mode into a
  new Action (pose-bone location keys), mesh mode into one shape key per scene frame with value
  keys (0 → 1 → 0) — plus the head pose as object keys.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

AVATAR_TAG = "facebridge_prefix"


def to_blender(a):
    """(n, 3) Y-up → Blender Z-up: (x, y, z) → (x, −z, y)."""
    a = np.asarray(a, dtype=np.float32)
    return np.stack((a[..., 0], -a[..., 2], a[..., 1]), axis=-1)


def from_blender(a):
    a = np.asarray(a, dtype=np.float64)
    return np.stack((a[..., 0], a[..., 2], -a[..., 1]), axis=-1)


def import_avatar(path):
    """Imports a ``facebridge export`` .glb with Blender's glTF importer; returns the mesh
    object (skinned by an armature, its parent)."""
    before = set(bpy.data.objects)
    # "SMOOTH": smooth polygons with normals Blender recomputes as the face deforms (the file's
    # rest normals as custom normals would not follow the skin). It also avoids the importer's
    # "NORMALS" path, which fails with numpy >= 1.24 in Blender 3.4 (np.bool).
    bpy.ops.import_scene.gltf(filepath=str(path), import_shading="SMOOTH")
    new = [o for o in bpy.data.objects if o not in before]
    meshes = [o for o in new if o.type == "MESH"]
    if len(meshes) != 1:
        raise RuntimeError("%s: expected one mesh in the file, found %d" % (path, len(meshes)))
    return meshes[0]


def resolve(obj):
    """(mesh object, armature object or None) for a target picked as mesh or armature."""
    if obj is None:
        return None, None
    if obj.type == "ARMATURE":
        for child in obj.children:
            if child.type == "MESH":
                return child, obj
        return None, obj
    if obj.type == "MESH":
        for m in obj.modifiers:
            if m.type == "ARMATURE" and m.object is not None:
                return obj, m.object
        return obj, None
    return None, None


def new_point_mesh(name, vertex_count):
    """A vertex-only mesh (mesh mode without an avatar: non-mask vertices stay at 0)."""
    me = bpy.data.meshes.new(name)
    me.vertices.add(vertex_count)
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


class Target:
    """One stream's avatar: binds to the stream's description, applies frames, bakes takes."""

    def __init__(self, mesh_obj, armature_obj=None, head_translation=True):
        self.mesh_obj = mesh_obj
        self.armature = armature_obj
        self._set_top()
        self.head_translation = head_translation
        self.head_origin = None  # the first frame's head translation (Y-up)
        self.bound = None  # (mode, vertex_count, fp names) bound to
        self.error = None
        self.take = []  # (time s, frame)

    def _set_top(self):
        m = self.mesh_obj
        self.top = m.parent if m is not None and m.parent else (self.armature or m)

    # -- binding -----------------------------------------------------------------------------

    def bind(self, stream):
        key = (stream.mode, stream.vertex_count, tuple(stream.fp_names))
        if self.bound == key:
            return self.error is None
        self.bound, self.error = key, None
        try:
            self._bind(stream)
        except RuntimeError as e:
            self.error = str(e)
        return self.error is None

    def _bind(self, stream):
        if self.mesh_obj is None:
            if stream.mode == "points":
                raise RuntimeError("points mode drives an armature: import facebridge "
                                   "export's .glb and pick its mesh or armature")
            self.mesh_obj = new_point_mesh("facebridge %s" % stream.prefix, stream.vertex_count)
            self._set_top()
        self.mesh_obj[AVATAR_TAG] = stream.prefix
        self.top.rotation_mode = "QUATERNION"
        self.rest_matrix = self.top.matrix_world.copy()
        me = self.mesh_obj.data
        self.mode = "points" if stream.mode == "points" else "mesh"  # mesh16 decodes to mesh
        if self.mode == "mesh":
            if len(me.vertices) != stream.vertex_count:
                raise RuntimeError(
                    "%s has %d vertices, the stream's avatar %d (import the avatar the bridge "
                    "drives, e.g. facebridge export's .glb)"
                    % (self.mesh_obj.name, len(me.vertices), stream.vertex_count))
            if me.shape_keys is not None:
                raise RuntimeError("%s has shape keys (a baked take?): mesh mode writes the "
                                   "vertices; duplicate the object without them"
                                   % self.mesh_obj.name)
            co = np.empty(len(me.vertices) * 3, dtype=np.float32)
            me.vertices.foreach_get("co", co)
            self.rest = co.reshape(-1, 3)
            self.mask = np.asarray(stream.mask, dtype=np.int64)
        else:
            if self.armature is None:
                raise RuntimeError("points mode drives an armature: import facebridge export's "
                                   ".glb and pick its mesh or armature")
            if self.armature.animation_data is not None:
                self.armature.animation_data.action = None  # a baked take stays in bpy.data
            bones = self.armature.pose.bones
            self.joints = []  # (feature point index, pose bone, R^T, rest head)
            missing = []
            for i, name in enumerate(stream.fp_names):
                pb = bones.get(name)
                if pb is None:
                    missing.append(name)
                    continue
                m = pb.bone.matrix_local
                r = np.array(m.to_3x3(), dtype=np.float64)
                self.joints.append((i, pb, r.T, np.array(m.translation, dtype=np.float64)))
            if missing:
                raise RuntimeError("armature %s lacks bones %s" % (
                    self.armature.name, ", ".join(missing[:5])))

    # -- frames ------------------------------------------------------------------------------

    def _head_matrix(self, frame):
        x, y, z, w = frame.rotation
        q = Quaternion((w, x, -z, y))
        if not all(math.isfinite(c) for c in q) or q.magnitude < 1e-6:
            return self.rest_matrix
        q.normalize()
        m = q.to_matrix().to_4x4()
        t = frame.translation
        if self.head_translation and all(math.isfinite(c) for c in t):
            if self.head_origin is None:
                self.head_origin = t
            tx, ty, tz = (a - b for a, b in zip(t, self.head_origin))
            m.translation = Vector((tx, -tz, ty))
        return self.rest_matrix @ m

    def apply(self, frame):
        """Shows one frame (points: pose bones; mesh: vertices; both: head pose)."""
        if self.mode == "mesh":
            co = self.rest.copy()
            co[self.mask] = to_blender(frame.mask_vertices)
            me = self.mesh_obj.data
            me.vertices.foreach_set("co", co.ravel())
            me.update()
        else:
            pts = to_blender(frame.points).astype(np.float64)
            for i, pb, rt, head in self.joints:
                pb.location = rt @ (pts[i] - head)
        self.top.matrix_world = self._head_matrix(frame)

    def record(self, frame):
        t = frame.source_s
        if not (isinstance(t, float) and math.isfinite(t)):
            t = frame.sent_unix_ns * 1e-9
        self.take.append((t, frame))

    # -- dumps and takes ---------------------------------------------------------------------

    def evaluated_vertices(self):
        """Every avatar vertex as Blender evaluates it (after the armature), in the bridge's
        frame: relative to the top object (so without the head pose), Y-up."""
        bpy.context.view_layer.update()
        dg = bpy.context.evaluated_depsgraph_get()
        ev = self.mesh_obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            co = np.empty(len(me.vertices) * 3, dtype=np.float32)
            me.vertices.foreach_get("co", co)
        finally:
            ev.to_mesh_clear()
        co = co.reshape(-1, 3).astype(np.float64)
        m = np.array(self.top.matrix_world.inverted() @ self.mesh_obj.matrix_world)
        co = co @ m[:3, :3].T + m[:3, 3]
        return from_blender(co)

    def bake(self, scene):
        """Writes the recorded take as keys (see the module docs); returns the scene frame range
        baked, or None when nothing was recorded."""
        if not self.take or self.bound is None or self.error is not None:
            return None
        fps = scene.render.fps / scene.render.fps_base
        t0 = self.take[0][0]
        by_frame = {}
        for t, f in self.take:
            by_frame[scene.frame_start + int(round((t - t0) * fps))] = f  # last one wins
        frames = sorted(by_frame)
        self.take = []
        name = "facebridge take %s" % self.mesh_obj.name
        top = self.top
        if top.animation_data is None:
            top.animation_data_create()
        if self.mode == "points":
            action = bpy.data.actions.new(name)
            action.use_fake_user = True
            if self.armature.animation_data is None:
                self.armature.animation_data_create()
            self.armature.animation_data.action = action
            if top is not self.armature:
                top.animation_data.action = bpy.data.actions.new(name + " head")
            for sf in frames:
                self.apply(by_frame[sf])
                for _, pb, _, _ in self.joints:
                    pb.keyframe_insert("location", frame=sf, group=pb.name)
                top.keyframe_insert("location", frame=sf)
                top.keyframe_insert("rotation_quaternion", frame=sf)
        else:
            obj = self.mesh_obj
            me = obj.data
            me.vertices.foreach_set("co", self.rest.ravel())
            me.update()
            obj.shape_key_add(name="Basis", from_mix=False)
            top.animation_data.action = bpy.data.actions.new(name + " head")
            for j, sf in enumerate(frames):
                f = by_frame[sf]
                co = self.rest.copy()
                co[self.mask] = to_blender(f.mask_vertices)
                key = obj.shape_key_add(name="frame %d" % f.number, from_mix=False)
                key.data.foreach_set("co", co.ravel())
                for k, value in ((frames[j - 1] if j else None, 0.0), (sf, 1.0),
                                 (frames[j + 1] if j + 1 < len(frames) else None, 0.0)):
                    if k is not None:
                        key.value = value
                        key.keyframe_insert("value", frame=k)
                top.matrix_world = self._head_matrix(f)
                top.keyframe_insert("location", frame=sf)
                top.keyframe_insert("rotation_quaternion", frame=sf)
        scene.frame_start, scene.frame_end = frames[0], frames[-1]
        scene.frame_set(frames[-1])
        return frames[0], frames[-1]
