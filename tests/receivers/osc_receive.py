#!/usr/bin/env python3
"""A facebridge OSC receiver written only from docs/osc.md, with python-osc (PyPI `python-osc`).

Used by tests/osc_receivers.rs: it binds a UDP socket on 127.0.0.1 (port 0 = ephemeral), prints
`PORT <n>` on the first line, then decodes every datagram with python-osc and prints one JSON
object per *complete* frame on stdout:

    {"frame": F, "points": [[x, y, z], ...], "fp_names": [...],
     "vertices": [[x, y, z], ...], "mask": [...]}

`points` comes from `P/points` (points and mesh modes). In mesh mode a frame is complete when
`P/mesh/end` arrived and its `P/mesh` chunks cover 0 .. total-1 (the rule in docs/osc.md);
`vertices` are then in mask order and `mask` holds the avatar vertex ids from `P/desc/mask`.
Incomplete frames are counted, never printed. It stops after --frames complete frames, or when
nothing arrived for --idle seconds, and prints a last line `{"done": {...counts...}}`.
"""

import argparse
import json
import socket
import struct
import sys

from pythonosc.osc_packet import OscPacket, ParseError


def vec3s(blob, n):
    if len(blob) != 12 * n:
        raise ValueError(f"blob of {len(blob)} bytes for {n} points")
    return [list(struct.unpack_from("<3f", blob, 12 * i)) for i in range(n)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--prefix", default="/facebridge")
    ap.add_argument("--mode", choices=["points", "mesh"], required=True)
    ap.add_argument("--frames", type=int, required=True)
    ap.add_argument("--idle", type=float, default=5.0)
    a = ap.parse_args()
    p = a.prefix

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(a.idle)
    print(f"PORT {sock.getsockname()[1]}", flush=True)

    counts = {"datagrams": 0, "undecodable": 0, "complete": 0, "incomplete": 0}
    fp_names = {}
    mask_chunks = {}  # offset -> list of ids
    mask_total = None
    frames = {}  # frame -> {"points":..., "chunks": {offset: verts}}

    def finish(f, total, nchunks):
        st = frames.pop(f, None)
        if st is None or "points" not in st:
            counts["incomplete"] += 1
            return
        out = {"frame": f, "points": st["points"],
               "fp_names": [fp_names.get(i) for i in range(len(st["points"]))]}
        if a.mode == "mesh":
            covered = 0
            verts = []
            for off in sorted(st["chunks"]):
                if off != covered:
                    break
                verts.extend(st["chunks"][off])
                covered += len(st["chunks"][off])
            if covered != total or len(st["chunks"]) != nchunks:
                counts["incomplete"] += 1
                return
            mask = []
            for off in sorted(mask_chunks):
                mask.extend(mask_chunks[off])
            out["vertices"] = verts
            out["mask"] = mask if len(mask) == total else None
        counts["complete"] += 1
        print(json.dumps(out), flush=True)

    while counts["complete"] < a.frames:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            break
        counts["datagrams"] += 1
        try:
            msgs = [m.message for m in OscPacket(data).messages]
        except ParseError:
            counts["undecodable"] += 1
            continue
        for m in msgs:
            addr, args = m.address, m.params
            if addr == p + "/desc/fp":
                fp_names[args[0]] = args[1]
            elif addr == p + "/desc/mask":
                off, n, blob = args
                mask_chunks[off] = list(struct.unpack(f"<{n}I", blob))
            elif addr == p + "/desc":
                mask_total = args[1]
            elif addr == p + "/points":
                f, n, blob = args
                frames.setdefault(f, {"chunks": {}})["points"] = vec3s(blob, n)
                if a.mode == "points":
                    finish(f, 0, 0)
            elif addr == p + "/mesh":
                f, off, n, blob = args
                frames.setdefault(f, {"chunks": {}})["chunks"][off] = vec3s(blob, n)
            elif addr == p + "/mesh/end":
                f, total, nchunks = args
                finish(f, total, nchunks)
    counts["incomplete"] += len(frames)
    counts["mask_total"] = mask_total
    print(json.dumps({"done": counts}), flush=True)


if __name__ == "__main__":
    sys.exit(main())
