"""The add-on's live view when Blender is slower than the stream (tests/renderer_blender.rs):
the receiver is polled the way the add-on's timer polls it when not recording
(``latest_only=True``), but only once the whole take has arrived, as if one Blender redraw had
taken the whole take's time. Writes a JSON report of what it decoded.

    blender -b --factory-startup --python-exit-code 1 --python latest_check.py -- \
        ADDON_DIR GO_FILE REPORT.json
"""

import json
import os
import sys
import time

addon_dir, go, report = sys.argv[sys.argv.index("--") + 1:]
sys.path.insert(0, addon_dir)
from facebridge_blender.receiver import Receiver  # noqa: E402

rx = Receiver(0)
print("facebridge_receive: listening on 127.0.0.1:%d" % rx.port, flush=True)
deadline = time.monotonic() + 60
while not os.path.exists(go):
    if time.monotonic() > deadline:
        raise SystemExit("latest_check: never told to go")
    time.sleep(0.01)
shown = []
quiet_since = time.monotonic()
while time.monotonic() - quiet_since < 0.3:
    before = rx.datagrams
    shown += [f.number for _, f in rx.poll(latest_only=True)]
    if rx.datagrams != before:
        quiet_since = time.monotonic()
    time.sleep(0.004)
stream = rx.streams[0]
with open(report, "w") as f:
    json.dump({"shown": shown, "stats": stream.stats, "mode": stream.mode,
               "datagrams": rx.datagrams}, f)
print("latest_check: ok", flush=True)
