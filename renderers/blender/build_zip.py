#!/usr/bin/env python3
"""Builds the installable add-on: python3 renderers/blender/build_zip.py [OUT.zip]

Default output: target/facebridge_blender.zip (beside cargo's build output). In Blender:
Edit > Preferences > Add-ons > Install… > pick the zip > tick "facebridge receiver".
The zip holds the package folder facebridge_blender/ (what Blender's installer expects);
files are stored in sorted order with a fixed timestamp, so the same sources give the same
bytes.
"""

import os
import sys
import zipfile

HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE = "facebridge_blender"


def build(out):
    src = os.path.join(HERE, PACKAGE)
    names = sorted(n for n in os.listdir(src) if n.endswith(".py"))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for n in names:
            info = zipfile.ZipInfo("%s/%s" % (PACKAGE, n), date_time=(2020, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with open(os.path.join(src, n), "rb") as f:
                z.writestr(info, f.read())
    return names


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        HERE, "..", "..", "target", "facebridge_blender.zip")
    names = build(out)
    print("wrote %s (%s)" % (os.path.normpath(out), ", ".join(names)))
