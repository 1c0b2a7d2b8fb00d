"""The add-on as a user gets it (tests/renderer_blender.rs): installed from the zip, enabled,
avatar imported and receiver started through its operators, the timer callback polled until N
frames arrived, then Stop (recording on: bakes the take). Writes a JSON report.

    blender -b --factory-startup --python-exit-code 1 --python addon_check.py -- \
        ZIP AVATAR.glb FRAMES REPORT.json
"""

import json
import sys
import time

import bpy

zip_path, glb, frames, report = sys.argv[sys.argv.index("--") + 1:]
frames = int(frames)
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o)
bpy.ops.preferences.addon_install(filepath=zip_path)
bpy.ops.preferences.addon_enable(module="facebridge_blender")
import facebridge_blender as fb  # noqa: E402

assert bpy.ops.facebridge.import_avatar(filepath=glb) == {"FINISHED"}
s = bpy.context.scene.facebridge
s.port = 0
s.record = True
assert bpy.ops.facebridge.start() == {"FINISHED"}, fb.RT.error
rx = fb.RT.receiver
print("facebridge_receive: listening on 127.0.0.1:%d" % rx.port, flush=True)
stream = rx.streams[0]
deadline = time.monotonic() + 60
# Headless Blender runs no timers once the script is busy: call the registered callback the
# way the timer would, at its interval.
assert bpy.app.timers.is_registered(fb._tick)
while stream.stats["complete"] < frames:
    if time.monotonic() > deadline:
        raise SystemExit("addon_check: timed out, %s" % stream.stats)
    interval = fb._tick()
    assert interval is not None, fb.RT.error
    time.sleep(interval)


class Layout:
    """Stands in for a UI layout (headless Blender draws no panels): records the labels."""

    labels = []

    def __getattr__(self, name):
        def call(*args, **kwargs):
            if name == "label":
                Layout.labels.append(kwargs.get("text", ""))
            return Layout()
        return call


class Panel:
    layout = Layout()


def draw():
    Layout.labels = []
    fb.FACEBRIDGE_PT_panel.draw(Panel(), bpy.context)
    return Layout.labels


running_labels = draw()
assert "State: receiving" in running_labels, running_labels
assert any(l.startswith("Mode points, frame ") for l in running_labels), running_labels
assert any(l.startswith("Skipped ") for l in running_labels), running_labels
assert any("Hz, latency" in l for l in running_labels), running_labels
target = fb.RT.targets[stream.prefix]
recorded = len(target.take)
last = stream.last_frame
assert bpy.ops.facebridge.stop() == {"FINISHED"}
assert fb.RT.receiver is None and not bpy.app.timers.is_registered(fb._tick)
assert "State: stopped" in draw()
arm = target.armature
action = arm.animation_data.action if arm.animation_data else None
scene = bpy.context.scene
verts = target.evaluated_vertices()  # at the take's last scene frame (bake leaves it there)
with open(report, "w") as f:
    json.dump({
        "frame": last.number,
        "mode": stream.mode,
        "stats": stream.stats,
        "recorded": recorded,
        "action": action.name if action else None,
        "fcurves": len(action.fcurves) if action else 0,
        "scene_frames": [scene.frame_start, scene.frame_end],
        "panel": running_labels,
        "vertices": [[float(c) for c in v] for v in verts],
    }, f)
bpy.ops.preferences.addon_disable(module="facebridge_blender")
print("addon_check: ok", flush=True)
