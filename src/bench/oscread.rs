//! A minimal OSC 1.0 reader for the bench's receiver: walks bundles and messages in a borrowed
//! datagram and hands out each message's address and numeric arguments, without allocating.
//!
//! The receiver stamps a datagram's arrival *before* reading it, so this reader's cost does not
//! enter the measured latency; it only has to keep up with mesh mode (hundreds of datagrams per
//! frame at 360 Hz), which an allocating decoder (rosc builds a `Vec` per message and blob)
//! makes needlessly hard on a loaded 2-core machine. Malformed input ends the walk with an
//! error; it never panics.

/// Most arguments of one message the reader indexes (the schema's widest, `P/frame`, has 13).
pub const MAX_ARGS: usize = 24;

/// A malformed datagram: where the walk stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OscError {
    /// Byte offset in the datagram.
    pub offset: usize,
}

/// One argument's type tag and position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Arg {
    tag: u8,
    at: usize,
}

/// A parsed message: address and typed access to its arguments.
#[derive(Debug, Clone, Copy)]
pub struct Message<'a> {
    /// The OSC address.
    pub address: &'a str,
    data: &'a [u8],
    args: [Arg; MAX_ARGS],
    count: usize,
}

impl Message<'_> {
    /// Number of arguments.
    pub fn len(&self) -> usize {
        self.count
    }

    /// `true` without arguments.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn arg(&self, i: usize, tag: u8, n: usize) -> Option<&[u8]> {
        let a = self.args.get(i).filter(|_| i < self.count)?;
        (a.tag == tag).then(|| self.data.get(a.at..a.at + n))?
    }

    /// Argument `i` as int32 (`i`).
    pub fn int(&self, i: usize) -> Option<i32> {
        Some(i32::from_be_bytes(self.arg(i, b'i', 4)?.try_into().ok()?))
    }

    /// Argument `i` as int64 (`h`).
    pub fn long(&self, i: usize) -> Option<i64> {
        Some(i64::from_be_bytes(self.arg(i, b'h', 8)?.try_into().ok()?))
    }

    /// Argument `i` as float64 (`d`).
    pub fn double(&self, i: usize) -> Option<f64> {
        Some(f64::from_be_bytes(self.arg(i, b'd', 8)?.try_into().ok()?))
    }

    /// Argument `i` as float32 (`f`).
    pub fn float(&self, i: usize) -> Option<f32> {
        Some(f32::from_be_bytes(self.arg(i, b'f', 4)?.try_into().ok()?))
    }

    /// Argument `i` as a blob (`b`): its bytes.
    pub fn blob(&self, i: usize) -> Option<&[u8]> {
        let len = self.arg(i, b'b', 4)?;
        let n = usize::try_from(i32::from_be_bytes(len.try_into().ok()?)).ok()?;
        let at = self.args[i].at + 4;
        self.data.get(at..at + n)
    }
}

fn pad4(n: usize) -> usize {
    (n + 3) & !3
}

/// An OSC string at `at`: its text and the offset after its padding.
fn string(d: &[u8], at: usize) -> Result<(&str, usize), OscError> {
    let err = OscError { offset: at };
    let rest = d.get(at..).ok_or(err)?;
    let nul = rest.iter().position(|&b| b == 0).ok_or(err)?;
    let s = std::str::from_utf8(&rest[..nul]).map_err(|_| err)?;
    let end = at + pad4(nul + 1);
    if end > d.len() {
        return Err(err);
    }
    Ok((s, end))
}

fn message(d: &[u8]) -> Result<Message<'_>, OscError> {
    let (address, at) = string(d, 0)?;
    let mut m = Message {
        address,
        data: d,
        args: [Arg::default(); MAX_ARGS],
        count: 0,
    };
    if at == d.len() {
        return Ok(m); // no type tag string: no arguments (OSC 1.0 tolerates this)
    }
    let (tags, mut at) = string(d, at)?;
    let tags = tags.strip_prefix(',').ok_or(OscError { offset: at })?;
    for tag in tags.bytes() {
        let size = match tag {
            b'i' | b'f' | b'c' | b'r' | b'm' => 4,
            b'h' | b'd' | b't' => 8,
            b'T' | b'F' | b'N' | b'I' => 0,
            b's' | b'S' => string(d, at)?.1 - at,
            b'b' => {
                let len = d.get(at..at + 4).ok_or(OscError { offset: at })?;
                let n = i32::from_be_bytes([len[0], len[1], len[2], len[3]]);
                let n = usize::try_from(n).map_err(|_| OscError { offset: at })?;
                4 + pad4(n)
            }
            _ => return Err(OscError { offset: at }),
        };
        if at + size > d.len() {
            return Err(OscError { offset: at });
        }
        if let Some(slot) = m.args.get_mut(m.count) {
            *slot = Arg { tag, at };
            m.count += 1;
        }
        at += size;
    }
    Ok(m)
}

/// Calls `f` with every message in `datagram` (a message or a bundle, nested bundles included,
/// depth-limited to 8), in order.
pub fn for_each_message<'a>(
    datagram: &'a [u8],
    f: &mut dyn FnMut(&Message<'a>),
) -> Result<(), OscError> {
    walk(datagram, 0, 0, f)
}

fn walk<'a>(
    d: &'a [u8],
    base: usize,
    depth: u8,
    f: &mut dyn FnMut(&Message<'a>),
) -> Result<(), OscError> {
    if !d.starts_with(b"#bundle\0") {
        let m = message(d).map_err(|e| OscError {
            offset: base + e.offset,
        })?;
        f(&m);
        return Ok(());
    }
    if depth >= 8 || d.len() < 16 {
        return Err(OscError { offset: base });
    }
    let mut at = 16; // "#bundle\0" + timetag
    while at < d.len() {
        let err = OscError { offset: base + at };
        let size = d.get(at..at + 4).ok_or(err)?;
        let n = usize::try_from(i32::from_be_bytes([size[0], size[1], size[2], size[3]]))
            .map_err(|_| err)?;
        let element = d.get(at + 4..at + 4 + n).ok_or(err)?;
        walk(element, base + at + 4, depth + 1, f)?;
        at += 4 + n;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rosc::{encoder, OscBundle, OscMessage, OscPacket, OscTime, OscType};

    #[test]
    fn reads_what_rosc_writes() {
        let frame = OscMessage {
            addr: "/facebridge/frame".into(),
            args: vec![
                OscType::Int(7),
                OscType::Long(-5),
                OscType::Double(1.5),
                OscType::Blob(vec![1, 2, 3]),
                OscType::String("hi".into()),
                OscType::Float(2.5),
            ],
        };
        let inner = OscBundle {
            timetag: OscTime::from((0, 1)),
            content: vec![OscPacket::Message(OscMessage {
                addr: "/x".into(),
                args: vec![],
            })],
        };
        let bundle = OscPacket::Bundle(OscBundle {
            timetag: OscTime::from((0, 1)),
            content: vec![OscPacket::Message(frame), OscPacket::Bundle(inner)],
        });
        let bytes = encoder::encode(&bundle).unwrap();
        let mut seen = Vec::new();
        for_each_message(&bytes, &mut |m| {
            seen.push(m.address.to_owned());
            if m.address == "/facebridge/frame" {
                assert_eq!(m.len(), 6);
                assert_eq!(m.int(0), Some(7));
                assert_eq!(m.long(1), Some(-5));
                assert_eq!(m.double(2), Some(1.5));
                assert_eq!(m.blob(3), Some(&[1u8, 2, 3][..]));
                assert_eq!(m.float(5), Some(2.5));
                assert_eq!(m.int(1), None, "wrong type");
                assert_eq!(m.int(9), None, "out of range");
            }
        })
        .unwrap();
        assert_eq!(seen, ["/facebridge/frame", "/x"]);
    }

    #[test]
    fn truncations_are_errors_not_panics() {
        let msg = OscPacket::Message(OscMessage {
            addr: "/a/b".into(),
            args: vec![OscType::Int(1), OscType::Blob(vec![9; 10])],
        });
        let bundle = OscPacket::Bundle(OscBundle {
            timetag: OscTime::from((0, 1)),
            content: vec![msg],
        });
        let bytes = encoder::encode(&bundle).unwrap();
        for n in 0..bytes.len() {
            let _ = for_each_message(&bytes[..n], &mut |_| {});
        }
        assert!(for_each_message(&bytes[..bytes.len() - 1], &mut |_| {}).is_err());
    }
}
