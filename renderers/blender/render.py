"""Renders the facebridge avatar of the open .blend (a take saved by facebridge_receive.py
--save) with Blender's workbench engine, from the front:

    blender -b take.blend --python renderers/blender/render.py -- --out face.png [--size 720] \
        [--frames most-moved:3 | --frames 12,80,200]

One picture per chosen scene frame, side by side in one PNG (default: the take's last frame).
``most-moved:K`` picks the K baked frames whose mesh is furthest from the rest mesh (largest
mean vertex displacement), at least a second apart.
"""

import argparse
import math
import os
import sys

import bpy
import numpy as np
from mathutils import Vector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from facebridge_blender.avatar import AVATAR_TAG  # noqa: E402


def main():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser(prog="render.py")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=int, default=720)
    p.add_argument("--frames", default=None)
    a = p.parse_args(argv)
    scene = bpy.context.scene
    objs = [o for o in scene.objects if AVATAR_TAG in o]
    if not objs:
        raise SystemExit("render.py: no facebridge avatar in this file")
    face = objs[0]
    frames = choose_frames(scene, face, a.frames)
    scene.frame_set(frames[-1])
    pts = world_vertices(face)
    lo, hi = Vector(pts.min(axis=0)), Vector(pts.max(axis=0))
    centre, size = (lo + hi) / 2, max(hi - lo)

    cam_data = bpy.data.cameras.new("facebridge camera")
    cam_data.lens = 85
    cam = bpy.data.objects.new("facebridge camera", cam_data)
    scene.collection.objects.link(cam)
    # The face looks along glTF +Z = Blender −Y: the camera stands in front, slightly above.
    fov = 2 * math.atan(cam_data.sensor_width / (2 * cam_data.lens))
    dist = 0.62 * size / math.tan(fov / 2)
    cam.location = centre + Vector((0.35 * dist, -dist, 0.15 * dist))
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam

    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "SINGLE"
    shading.single_color = (0.8, 0.62, 0.52)
    shading.show_cavity = True
    shading.show_specular_highlight = True
    scene.display.render_aa = "8"
    scene.render.resolution_x = scene.render.resolution_y = a.size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    world = scene.world or bpy.data.worlds.new("facebridge")
    scene.world = world
    world.color = (0.09, 0.1, 0.12)
    scene.render.image_settings.file_format = "PNG"
    strips = []
    for i, f in enumerate(frames):
        scene.frame_set(f)
        scene.render.filepath = os.path.abspath(a.out) + ".%d.png" % i
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(scene.render.filepath)
        px = np.empty(img.size[0] * img.size[1] * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        strips.append(px.reshape(img.size[1], img.size[0], 4))
        bpy.data.images.remove(img)
        os.remove(scene.render.filepath)
    row = np.concatenate(strips, axis=1)
    out = bpy.data.images.new("facebridge strip", row.shape[1], row.shape[0], alpha=True)
    out.pixels.foreach_set(row.ravel())
    out.filepath_raw = os.path.abspath(a.out)
    out.file_format = "PNG"
    out.save()
    print("render.py: wrote %s (scene frames %s)" % (a.out, frames))


def world_vertices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    m = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def local_vertices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    me = obj.evaluated_get(dg).to_mesh()
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    obj.evaluated_get(dg).to_mesh_clear()
    return co.reshape(-1, 3)


def choose_frames(scene, face, spec):
    if not spec:
        return [scene.frame_end]
    if not spec.startswith("most-moved:"):
        return [int(f) for f in spec.split(",")]
    k = int(spec.split(":", 1)[1])
    rest = np.array([v.co for v in face.data.vertices], dtype=np.float32)
    moved = []
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        moved.append((float(np.linalg.norm(local_vertices(face) - rest, axis=1).mean()), f))
    fps = scene.render.fps / scene.render.fps_base
    chosen = []
    for _, f in sorted(moved, reverse=True):
        if all(abs(f - c) >= fps for c in chosen):
            chosen.append(f)
        if len(chosen) == k:
            break
    return sorted(chosen)


main()
