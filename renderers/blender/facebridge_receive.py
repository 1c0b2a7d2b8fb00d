"""Headless facebridge receiver for Blender (render farms, tests).

    blender -b --factory-startup --python-exit-code 1 --python facebridge_receive.py -- \\
        --port P --frames N [--avatar FILE.glb] [--prefix /facebridge] \\
        [--dump-vertices FILE.json] [--save FILE.blend] [--timeout S]

Listens on 127.0.0.1:P (``--port 0``: an ephemeral port; the line
``facebridge_receive: listening on 127.0.0.1:PORT`` on stdout says which), applies every
complete frame to the avatar (``--avatar``: a ``facebridge export`` .glb imported with Blender's
glTF importer; mesh mode without it drives a vertex-only mesh) until N complete frames arrived,
then writes ``{"frame": <last frame number>, "vertices": [[x, y, z], …], …}`` — the whole avatar
mesh as Blender evaluates it (after the armature), metres, Y-up, without the head pose — and/or
bakes the received frames and saves the .blend. Exits non-zero (an exception) on a timeout or
any failure.

    blender -b FILE.blend --python facebridge_receive.py -- --baked --dump-vertices FILE.json

opens a saved take instead, goes to its last frame and dumps the avatar the same way.
"""

import argparse
import json
import os
import select
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy  # noqa: E402

from facebridge_blender.avatar import (  # noqa: E402
    AVATAR_TAG, Target, import_avatar, resolve)
from facebridge_blender.receiver import Receiver  # noqa: E402


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser(prog="facebridge_receive.py")
    p.add_argument("--port", type=int, default=9000)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--frames", type=int, default=1, help="complete frames to receive")
    p.add_argument("--avatar", help="facebridge export .glb to drive")
    p.add_argument("--prefix", default="/facebridge")
    p.add_argument("--dump-vertices", help="write the evaluated mesh here (JSON)")
    p.add_argument("--save", help="bake the received frames and save this .blend")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="give up (exit 1) after this many seconds")
    p.add_argument("--no-head-translation", action="store_true",
                   help="apply the head rotation only")
    p.add_argument("--baked", action="store_true",
                   help="no receiving: dump the avatar of the open .blend at its last frame")
    a = p.parse_args(argv)
    if a.frames < 1:
        p.error("--frames: expected at least 1")
    return a


def dump(path, target, frame_number, extra):
    verts = target.evaluated_vertices()
    doc = {"frame": frame_number, "vertices": [[float(c) for c in v] for v in verts]}
    doc.update(extra)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def baked(args):
    objs = [o for o in bpy.data.objects if AVATAR_TAG in o]
    if len(objs) != 1:
        raise SystemExit("facebridge_receive: %d facebridge avatars in the file" % len(objs))
    scene = bpy.context.scene
    scene.frame_set(scene.frame_end)
    mesh, arm = resolve(objs[0])
    t = Target(mesh, arm)
    if args.dump_vertices:
        dump(args.dump_vertices, t, None, {"scene_frame": scene.frame_end,
                                           "shape_keys": len(mesh.data.shape_keys.key_blocks)
                                           if mesh.data.shape_keys else 0})
    print("facebridge_receive: dumped %s at scene frame %d" % (objs[0].name, scene.frame_end))


def main():
    args = parse_args()
    if args.baked:
        return baked(args)
    mesh_obj = arm = None
    if args.avatar:
        # The factory scene's cube would only be in the way.
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o)
        mesh_obj, arm = resolve(import_avatar(args.avatar))
    rx = Receiver(args.port, args.host, prefixes=(args.prefix,))
    print("facebridge_receive: listening on %s:%d" % (args.host, rx.port), flush=True)
    stream = rx.streams[0]
    target = None
    got = 0
    last = None
    latency = []
    deadline = time.monotonic() + args.timeout
    try:
        while got < args.frames:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SystemExit(
                    "facebridge_receive: timed out after %.0f s with %d of %d frames (%s; "
                    "datagrams %d, malformed %d)" % (args.timeout, got, args.frames,
                                                     stream.stats, rx.datagrams, rx.malformed))
            select.select([rx], [], [], min(left, 0.1))
            frames = rx.poll()
            if not frames:
                continue
            if target is None:
                target = Target(mesh_obj, arm, head_translation=not args.no_head_translation)
            if not target.bind(stream):
                raise SystemExit("facebridge_receive: " + target.error)
            for _, f in frames:
                got += 1
                latency.append(f.latency_s())
                if args.save:
                    target.record(f)
                last = f
                if got >= args.frames:
                    break
            target.apply(last)
    finally:
        rx.close()
    extra = {
        "mode": stream.mode,
        "stats": stream.stats,
        "datagrams": rx.datagrams,
        "malformed_datagrams": rx.malformed,
        "head": {"valid": last.head_valid, "translation": list(last.translation),
                 "rotation": list(last.rotation)},
        "latency_s_median": sorted(latency)[len(latency) // 2],
        # The head pose as applied: the top object's world matrix (Blender axes, rows) and the
        # first frame's head translation it is relative to (Y-up).
        "object_matrix_world": [list(r) for r in target.top.matrix_world],
        "head_origin": list(target.head_origin) if target.head_origin else None,
    }
    if args.dump_vertices:
        dump(args.dump_vertices, target, last.number, extra)
    if args.save:
        span = target.bake(bpy.context.scene)
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.save))
        print("facebridge_receive: baked scene frames %s into %s" % (span, args.save))
    print("facebridge_receive: %d frames, last %d, %s" % (got, last.number, stream.stats),
          flush=True)


main()
