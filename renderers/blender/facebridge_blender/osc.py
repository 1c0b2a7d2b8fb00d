"""OSC 1.0 decoding for facebridge's schema (docs/osc.md), pure Python, no bpy.

Every facebridge datagram is one bundle of messages; plain messages and nested bundles are
accepted too. Arguments decode to Python values: ``i`` int, ``f`` float, ``h`` int (64-bit),
``d`` float, ``s`` str, ``b`` a ``memoryview`` of the blob's bytes (zero copy), ``T``/``F``
bool, ``N`` None. Anything malformed (truncated, a length that runs past the datagram, an
unknown type tag) raises :class:`OscError`; the caller counts it.
"""

import struct

__all__ = ["OscError", "parse_datagram"]

_I = struct.Struct(">i")
_F = struct.Struct(">f")
_H = struct.Struct(">q")
_D = struct.Struct(">d")
_BUNDLE = b"#bundle\x00"
# Fixed-size arguments by type tag: i, f, h, d.
_FIXED = {0x69: _I, 0x66: _F, 0x68: _H, 0x64: _D}


class OscError(ValueError):
    """A datagram that is not valid OSC 1.0."""


def _string(buf, at):
    end = buf.find(b"\x00", at)
    if end < 0:
        raise OscError("unterminated string at byte %d" % at)
    s = bytes(buf[at:end])
    nxt = (end + 4) & ~3
    if nxt > len(buf):
        raise OscError("string padding runs past the end at byte %d" % at)
    return s, nxt


def _message(buf, out):
    address, at = _string(buf, 0)
    if not address.startswith(b"/"):
        raise OscError("address %r does not start with /" % address[:40])
    if at >= len(buf):
        out.append((address.decode("utf-8", "replace"), ()))
        return
    tags, at = _string(buf, at)
    if not tags.startswith(b","):
        raise OscError("type tags %r do not start with ," % tags[:40])
    args = []
    n = len(buf)
    for t in tags[1:]:
        fixed = _FIXED.get(t)
        if fixed is not None:
            if at + fixed.size > n:
                raise OscError("truncated %r argument" % chr(t))
            args.append(fixed.unpack_from(buf, at)[0])
            at += fixed.size
        elif t == 0x73:  # s
            s, at = _string(buf, at)
            args.append(s.decode("utf-8", "replace"))
        elif t == 0x62:  # b
            if at + 4 > n:
                raise OscError("truncated blob size")
            size = _I.unpack_from(buf, at)[0]
            at += 4
            if size < 0 or at + size > n:
                raise OscError("blob of %d bytes runs past the datagram" % size)
            args.append(memoryview(buf)[at:at + size])
            at = (at + size + 3) & ~3
        elif t == 0x54:  # T
            args.append(True)
        elif t == 0x46:  # F
            args.append(False)
        elif t == 0x4E:  # N
            args.append(None)
        else:
            raise OscError("unsupported type tag %r" % chr(t))
    out.append((address.decode("utf-8", "replace"), args))


def _packet(buf, out, depth):
    if depth > 8:
        raise OscError("bundles nested too deep")
    if buf[:8] == _BUNDLE:
        if len(buf) < 16:
            raise OscError("truncated bundle header")
        at = 16
        while at < len(buf):
            if at + 4 > len(buf):
                raise OscError("truncated bundle element size")
            size = _I.unpack_from(buf, at)[0]
            at += 4
            if size < 0 or size % 4 or at + size > len(buf):
                raise OscError("bundle element of %d bytes runs past the datagram" % size)
            _packet(buf[at:at + size], out, depth + 1)
            at += size
    elif len(buf) % 4:
        raise OscError("message length %d is not a multiple of 4" % len(buf))
    else:
        _message(buf, out)


def parse_datagram(data):
    """Decodes one datagram into a list of ``(address, args)``; raises :class:`OscError`."""
    buf = bytes(data)
    out = []
    _packet(buf, out, 0)
    return out
