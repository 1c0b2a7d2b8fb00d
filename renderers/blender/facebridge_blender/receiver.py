"""facebridge OSC receiver: a non-blocking UDP socket and one frame assembler per OSC prefix.

No bpy here (the add-on and the headless script drive it; it also runs in plain Python with
numpy). The schema is docs/osc.md:

* ``P/desc``, ``P/desc/fp``, ``P/desc/mask``, ``P/desc/end`` describe the stream: avatar vertex
  count, mask vertex count M (0 in points mode) and the feature-point names. Nothing is applied
  before a complete description (frames before it are counted as ``no_description``).
* A frame starts with ``P/frame``, then ``P/head``, ``P/points`` and, in mesh mode, ``P/mesh``
  chunks and ``P/mesh/end``. A mesh frame is **complete** when ``P/mesh/end`` arrives and the
  chunks received for its frame number cover ``0 … M−1``; a frame that is not complete by then,
  or is superseded by the next frame number before its end, is dropped and counted
  (``incomplete``). A points-mode frame is complete at ``P/points``.
* ``mesh16`` (16-bit offsets from rest): ``P/desc/mesh16`` gives the quantisation step and
  ``P/desc/rest`` the rest positions of the vertices sent; ``P/mesh16`` chunks decode to
  ``rest + q · step`` and a frame completes at ``P/mesh16/end`` like a mesh frame.
* Every value from the wire is checked (counts against the description, blob lengths against
  counts, offsets against M); a violation is counted as ``malformed`` and never raises.
"""

import socket
import time

import numpy as np

from .osc import OscError, parse_datagram

__all__ = ["Frame", "FaceStream", "Receiver"]


class Frame:
    """One complete frame of one face."""

    __slots__ = (
        "number", "source_s", "sent_unix_ns", "received_unix_ns", "head_valid",
        "translation", "rotation", "points", "mask_vertices",
    )

    def latency_s(self):
        """Sent wall-clock → received here, seconds (same host or synchronised clocks)."""
        return (self.received_unix_ns - self.sent_unix_ns) * 1e-9


class _Pending:
    def __init__(self, number, mask_count):
        self.number = number
        self.frame = None  # the P/frame args
        self.head = None
        self.points = None
        self.mesh = np.empty((mask_count, 3), dtype=np.float32) if mask_count else None
        self.covered = np.zeros(mask_count, dtype=bool) if mask_count else None
        self.chunks = 0


class FaceStream:
    """Assembles the frames of one OSC prefix (see the module docs)."""

    def __init__(self, prefix="/facebridge"):
        prefix = "/" + prefix.strip("/") if prefix.strip("/") else ""
        self.prefix = prefix
        self.stats = dict(complete=0, incomplete=0, no_description=0, malformed=0, stale=0, skipped=0,
                          descriptions=0)
        self.reset_description()
        self._pending = None
        self._last_complete = None
        self.last_frame = None
        self._times = []  # receive times (s) of the last complete frames, for the rate

    # -- description -------------------------------------------------------------------------

    def reset_description(self):
        self.vertex_count = None
        self.mask_count = None
        self.fp_names = []
        self.mask = None  # np.uint32, avatar vertex index of each mask position
        self._desc_fp_seen = None
        self._desc_mask_cov = None
        self.step = None  # mesh16: metres per count
        self.rest = None  # mesh16: float32 (M, 3) rest positions of the vertices sent
        self._desc_rest_cov = None
        self.described = False

    @property
    def mode(self):
        """``mesh``, ``points`` or None before a description."""
        if not self.described:
            return None
        if not self.mask_count:
            return "points"
        return "mesh16" if self.step is not None else "mesh"

    def _desc(self, args):
        vc, m, n = args
        if vc < 0 or m < 0 or n < 0 or m > vc:
            raise ValueError("description counts %r" % (args,))
        if (vc, m, n) != (self.vertex_count, self.mask_count, len(self.fp_names)):
            self.reset_description()
            self.vertex_count, self.mask_count = vc, m
            self.fp_names = [None] * n
            self.mask = np.zeros(m, dtype=np.uint32)
        # A repeated description re-validates coverage (fresh names/mask chunks follow).
        self._desc_fp_seen = [False] * n
        self._desc_mask_cov = np.zeros(m, dtype=bool)
        self._desc_rest_cov = None

    def _desc_mesh16(self, args):
        m, step = args
        if self._desc_mask_cov is None or m != self.mask_count:
            raise ValueError("P/desc/mesh16 for %r vertices, the description has %r"
                             % (m, self.mask_count))
        if not (step > 0.0 and step < 1.0):
            raise ValueError("mesh16 step %r" % step)
        self.step = np.float32(step)
        if self.rest is None or len(self.rest) != m:
            self.rest = np.zeros((m, 3), dtype=np.float32)
        self._desc_rest_cov = np.zeros(m, dtype=bool)

    def _desc_rest(self, args):
        off, n, blob = args
        if self._desc_rest_cov is None or n < 0 or off < 0 or off + n > self.mask_count:
            raise ValueError("rest chunk %d+%d outside the description" % (off, n))
        if len(blob) != 12 * n:
            raise ValueError("rest chunk blob of %d bytes for %d vertices" % (len(blob), n))
        self.rest[off:off + n] = np.frombuffer(blob, dtype="<f4").reshape(n, 3)
        self._desc_rest_cov[off:off + n] = True

    def _desc_fp(self, args):
        i, name = args
        if self._desc_fp_seen is None or not 0 <= i < len(self.fp_names):
            raise ValueError("feature point index %r outside the description" % i)
        self.fp_names[i] = name
        self._desc_fp_seen[i] = True

    def _desc_mask(self, args):
        off, n, blob = args
        if self._desc_mask_cov is None or n < 0 or off < 0 or off + n > self.mask_count:
            raise ValueError("mask chunk %d+%d outside the description" % (off, n))
        if len(blob) != 4 * n:
            raise ValueError("mask chunk blob of %d bytes for %d indices" % (len(blob), n))
        idx = np.frombuffer(blob, dtype="<u4")
        if n and int(idx.max()) >= self.vertex_count:
            raise ValueError("mask index beyond the avatar's %d vertices" % self.vertex_count)
        self.mask[off:off + n] = idx
        self._desc_mask_cov[off:off + n] = True

    def _desc_end(self, args):
        m = args[0]
        if self._desc_fp_seen is None or m != self.mask_count:
            raise ValueError("description end for %r mask vertices" % m)
        if len(args) == 3:  # mesh16: the rest positions must have arrived too
            if self._desc_rest_cov is None or not bool(self._desc_rest_cov.all()):
                return
        elif len(args) == 2:
            self.step = self.rest = None
        else:
            raise ValueError("P/desc/end has %d arguments" % len(args))
        if all(self._desc_fp_seen) and bool(self._desc_mask_cov.all()):
            if not self.described:
                self.stats["descriptions"] += 1
            self.described = True

    # -- frames ------------------------------------------------------------------------------

    def _for_frame(self, number):
        """The pending frame for `number` (starting it, and dropping an unfinished one), or
        None for a message of a frame already finished."""
        p = self._pending
        if p is not None and p.number == number:
            return p
        if number == self._last_complete:
            self.stats["stale"] += 1
            return None
        if p is not None:
            self.stats["incomplete"] += 1
        self._pending = _Pending(number, self.mask_count or 0)
        return self._pending

    def _frame(self, args):
        if len(args) < 13:
            raise ValueError("P/frame has %d arguments" % len(args))
        number = args[0]
        if not self.described:
            self.stats["no_description"] += 1
            self._pending = None
            return
        p = self._for_frame(number)
        if p is not None:
            p.frame = args

    def _head(self, args):
        p = self._pending
        if p is not None and p.number == args[0]:
            p.head = args

    def _points(self, args, now_ns):
        number, n, blob = args
        if not self.described:
            return
        if n != len(self.fp_names) or len(blob) != 12 * n:
            raise ValueError("P/points: %d points, %d bytes, description says %d"
                             % (n, len(blob), len(self.fp_names)))
        p = self._pending
        if p is None or p.number != number or p.frame is None:
            return
        p.points = np.frombuffer(blob, dtype="<f4").reshape(n, 3).copy()
        if not self.mask_count:
            self._complete(p, now_ns)

    def _mesh(self, args):
        number, off, n, blob = args
        if not self.described or not self.mask_count:
            return
        if n < 0 or off < 0 or off + n > self.mask_count or len(blob) != 12 * n:
            raise ValueError("P/mesh chunk %d+%d (%d bytes) outside the %d mask vertices"
                             % (off, n, len(blob), self.mask_count))
        p = self._for_frame(number)
        if p is None:
            return
        p.mesh[off:off + n] = np.frombuffer(blob, dtype="<f4").reshape(n, 3)
        p.covered[off:off + n] = True
        p.chunks += 1

    def _mesh16(self, args):
        number, off, n, blob = args
        if not self.described or self.step is None:
            return
        if n < 0 or off < 0 or off + n > self.mask_count or len(blob) != 6 * n:
            raise ValueError("P/mesh16 chunk %d+%d (%d bytes) outside the %d vertices sent"
                             % (off, n, len(blob), self.mask_count))
        p = self._for_frame(number)
        if p is None:
            return
        q = np.frombuffer(blob, dtype="<i2").reshape(n, 3).astype(np.float32)
        p.mesh[off:off + n] = self.rest[off:off + n] + q * self.step
        p.covered[off:off + n] = True
        p.chunks += 1

    def _mesh_end(self, args, now_ns):
        number, total = args[0], args[1]
        if not self.described or not self.mask_count:
            return
        p = self._pending
        if p is None or p.number != number:
            if number != self._last_complete:
                self.stats["incomplete"] += 1
            return
        if (total == self.mask_count and p.frame is not None and p.points is not None
                and bool(p.covered.all())):
            self._complete(p, now_ns)
        else:
            self.stats["incomplete"] += 1
            self._pending = None

    def _complete(self, p, now_ns):
        f = Frame()
        a = p.frame
        f.number = p.number
        f.source_s = a[2]
        f.sent_unix_ns = a[11]
        f.received_unix_ns = now_ns
        if p.head is not None:
            h = p.head
            f.head_valid = bool(h[1])
            f.translation = (h[2], h[3], h[4])
            f.rotation = (h[5], h[6], h[7], h[8])  # x y z w
        else:
            f.head_valid, f.translation, f.rotation = False, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
        f.points = p.points
        f.mask_vertices = p.mesh
        self._pending = None
        self._last_complete = p.number
        self.last_frame = f
        self.stats["complete"] += 1
        self._times.append(now_ns * 1e-9)
        del self._times[:-60]
        self.completed.append((self, f))

    completed = None  # set per poll by the Receiver

    def rate_hz(self):
        """Complete frames per second over the last ≤ 60 frames."""
        t = self._times
        if len(t) < 2 or t[-1] <= t[0]:
            return 0.0
        return (len(t) - 1) / (t[-1] - t[0])

    def handle(self, address, args, now_ns):
        """One message already known to start with this stream's prefix."""
        sub = address[len(self.prefix):]
        try:
            if sub == "/frame":
                self._frame(args)
            elif sub == "/head":
                self._head(args)
            elif sub == "/points":
                self._points(args, now_ns)
            elif sub == "/mesh":
                self._mesh(args)
            elif sub == "/mesh/end":
                self._mesh_end(args[:3], now_ns)
            elif sub == "/mesh16":
                self._mesh16(args)
            elif sub == "/mesh16/end":
                self._mesh_end(args, now_ns)
            elif sub == "/desc/mesh16":
                self._desc_mesh16(args)
            elif sub == "/desc/rest":
                self._desc_rest(args)
            elif sub == "/desc":
                self._desc(args)
            elif sub == "/desc/fp":
                self._desc_fp(args)
            elif sub == "/desc/mask":
                self._desc_mask(args)
            elif sub == "/desc/end":
                self._desc_end(args)
            # Other addresses (fp mode, future additions) are not ours: ignored.
        except (ValueError, TypeError, IndexError):
            self.stats["malformed"] += 1


class Receiver:
    """A non-blocking UDP socket feeding :class:`FaceStream` objects by prefix.

    :meth:`poll` never blocks: it reads what the kernel holds (within a budget) and returns the
    frames completed, oldest first, as ``[(stream, frame), …]``.
    """

    def __init__(self, port, host="127.0.0.1", prefixes=("/facebridge",)):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        except OSError:
            pass
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.streams = [FaceStream(p) for p in prefixes]
        # Longest prefix first, so "/a/b" wins over "/a" for "/a/b/frame".
        self.streams.sort(key=lambda s: -len(s.prefix))
        self.datagrams = 0
        self.malformed = 0
        self.unrouted = 0

    def fileno(self):
        return self.sock.fileno()

    def close(self):
        self.sock.close()

    def _route(self, address):
        for s in self.streams:
            if address.startswith(s.prefix + "/"):
                return s
        return None

    def poll(self, max_datagrams=4096, max_seconds=0.02, latest_only=False):
        """The frames completed since the last call, oldest first.

        By default every datagram is decoded in arrival order, at most `max_datagrams` or
        `max_seconds` of them a call (the rest stay in the kernel for the next call): nothing
        is skipped, but a caller slower than the stream falls behind by as much as the socket
        buffer holds (seconds of mesh frames).

        With `latest_only` the call first reads everything the kernel holds (up to
        4 × `max_datagrams`, without decoding) and then decodes only each face's two newest
        frames and any description: a live view that shows the newest frame however slow the
        caller is. The frames passed over are counted per face as ``skipped``.
        """
        done = []
        for s in self.streams:
            s.completed = done
        start = time.monotonic()
        if not latest_only:
            for _ in range(max_datagrams):
                try:
                    data = self.sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                self._decode(data)
                if time.monotonic() - start > max_seconds:
                    break
            return done
        batch = []
        for _ in range(4 * max_datagrams):
            try:
                batch.append(self.sock.recv(65536))
            except (BlockingIOError, InterruptedError):
                break
        for data in self._newest(batch):
            self._decode(data)
        return done

    def _decode(self, data):
        self.datagrams += 1
        now_ns = time.time_ns()
        try:
            messages = parse_datagram(data)
        except OscError:
            self.malformed += 1
            return
        for address, args in messages:
            s = self._route(address)
            if s is None:
                self.unrouted += 1
            else:
                s.handle(address, args, now_ns)

    def _newest(self, batch):
        """The datagrams of `batch` worth decoding: per face, from the start of its
        second-newest frame on, plus every description datagram. Every datagram is one bundle
        whose messages share their face's prefix, so the first message's address (at byte 20,
        after `#bundle`, the timetag and the element size) tells the face."""
        owner = [None] * len(batch)
        starts = {s.prefix: [] for s in self.streams}
        for i, data in enumerate(batch):
            head = data[20:276]
            for s in self.streams:
                p = s.prefix.encode() + b"/"
                if head.startswith(p):
                    owner[i] = s
                    if head.startswith(p + b"frame\x00"):
                        starts[s.prefix].append(i)
                    break
        keep_from = {}
        for s in self.streams:
            st = starts[s.prefix]
            if len(st) > 2:
                keep_from[s.prefix] = st[-2]
                s.stats["skipped"] += len(st) - 2
                if s._pending is not None:  # its remaining chunks are among those passed over
                    s._pending = None
                    s.stats["skipped"] += 1
        out = []
        for i, data in enumerate(batch):
            s = owner[i]
            if s is None or i >= keep_from.get(s.prefix, 0) or b"/desc" in data[20:276]:
                out.append(data)
            else:
                self.datagrams += 1  # read, not decoded
        return out
