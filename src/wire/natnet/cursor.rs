//! Checked little-endian reading and writing, and zero-copy packed arrays.
//!
//! NatNet has no alignment padding (protocol §0) and is little-endian throughout, so every field
//! is read with `from_le_bytes` from an exact sub-slice obtained by `get`, never by indexing: a
//! short buffer becomes [`Error::Truncated`] instead of a panic. Nothing here allocates.

use core::fmt;
use core::marker::PhantomData;

use super::error::{Error, Section};

/// A 3-vector of `f32` (x, y, z), metres in Motive's frame.
pub type Vec3 = [f32; 3];
/// A quaternion in wire order (qx, qy, qz, qw) — note nalgebra's `Quaternion::new` takes w first
/// (protocol pitfall 12).
pub type Quat = [f32; 4];

/// A checked cursor over borrowed bytes. `base` is the absolute datagram offset of `buf[0]`, so
/// errors always report datagram offsets.
#[derive(Debug, Clone)]
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    base: usize,
    section: Section,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8], base: usize, section: Section) -> Self {
        Reader {
            buf,
            pos: 0,
            base,
            section,
        }
    }

    /// Absolute datagram offset of the next byte.
    pub(crate) fn at(&self) -> usize {
        self.base + self.pos
    }

    pub(crate) fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    pub(crate) fn section(&mut self, section: Section) {
        self.section = section;
    }

    pub(crate) fn current_section(&self) -> Section {
        self.section
    }

    pub(crate) fn bytes(&mut self, n: usize) -> Result<&'a [u8], Error> {
        let end = self.pos.checked_add(n);
        match end.and_then(|end| self.buf.get(self.pos..end)) {
            Some(s) => {
                self.pos += n;
                Ok(s)
            }
            None => Err(Error::Truncated {
                section: self.section,
                at: self.at(),
                need: n,
            }),
        }
    }

    pub(crate) fn array<const N: usize>(&mut self) -> Result<[u8; N], Error> {
        let s = self.bytes(N)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }

    pub(crate) fn u8(&mut self) -> Result<u8, Error> {
        Ok(self.array::<1>()?[0])
    }
    pub(crate) fn u16(&mut self) -> Result<u16, Error> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    pub(crate) fn i16(&mut self) -> Result<i16, Error> {
        Ok(i16::from_le_bytes(self.array()?))
    }
    pub(crate) fn i32(&mut self) -> Result<i32, Error> {
        Ok(i32::from_le_bytes(self.array()?))
    }
    pub(crate) fn u32(&mut self) -> Result<u32, Error> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    pub(crate) fn u64(&mut self) -> Result<u64, Error> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    pub(crate) fn f32(&mut self) -> Result<f32, Error> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    pub(crate) fn f64(&mut self) -> Result<f64, Error> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    pub(crate) fn vec3(&mut self) -> Result<Vec3, Error> {
        Ok([self.f32()?, self.f32()?, self.f32()?])
    }
    pub(crate) fn quat(&mut self) -> Result<Quat, Error> {
        Ok([self.f32()?, self.f32()?, self.f32()?, self.f32()?])
    }

    /// A NUL-terminated string of variable length; returns the bytes before the NUL.
    pub(crate) fn cstr(&mut self) -> Result<&'a [u8], Error> {
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        match rest.iter().position(|&b| b == 0) {
            Some(n) => {
                let s = self.bytes(n)?;
                self.pos += 1;
                Ok(s)
            }
            None => Err(Error::Unterminated {
                section: self.section,
                at: self.at(),
            }),
        }
    }

    /// An `i32` count of items that need at least `min_item` bytes each: rejected if negative or
    /// if the remaining bytes could not hold that many (protocol §7 step 3, pitfall 18).
    pub(crate) fn count(&mut self, section: Section, min_item: usize) -> Result<usize, Error> {
        self.section = section;
        let at = self.at();
        let raw = self.i32()?;
        let bad = Error::BadCount {
            section,
            at,
            count: i64::from(raw),
        };
        let n = usize::try_from(raw).map_err(|_| bad)?;
        // Every item counts as at least one byte, so no count can outrun the packet.
        match n.checked_mul(min_item.max(1)) {
            Some(need) if need <= self.remaining() => Ok(n),
            _ => Err(bad),
        }
    }

    /// A packed array of `n` fixed-size values.
    pub(crate) fn packed<T: LeValue>(&mut self, n: usize) -> Result<Packed<'a, T>, Error> {
        let at = self.at();
        let len = n.checked_mul(T::SIZE).ok_or(Error::BadCount {
            section: self.section,
            at,
            count: n as i64,
        })?;
        Ok(Packed::new(self.bytes(len)?))
    }

    /// The `len` bytes starting at absolute offset `offset` (which must lie in this reader).
    pub(crate) fn consumed_since(&self, offset: usize, len: usize) -> Result<&'a [u8], Error> {
        let start = offset.checked_sub(self.base);
        start
            .and_then(|s| self.buf.get(s..s.checked_add(len)?))
            .ok_or(Error::Truncated {
                section: self.section,
                at: offset,
                need: len,
            })
    }

    /// Fails unless every byte has been consumed.
    pub(crate) fn finish(&self) -> Result<(), Error> {
        match self.remaining() {
            0 => Ok(()),
            count => Err(Error::TrailingBytes {
                section: self.section,
                at: self.at(),
                count,
            }),
        }
    }
}

/// A fixed-size little-endian value that can live in a [`Packed`] array.
pub trait LeValue: Copy {
    /// Encoded size in bytes.
    const SIZE: usize;
    /// Decodes from exactly `SIZE` bytes; `None` if the slice has another length.
    fn read(bytes: &[u8]) -> Option<Self>;
}

impl LeValue for f32 {
    const SIZE: usize = 4;
    fn read(b: &[u8]) -> Option<Self> {
        Some(f32::from_le_bytes(b.try_into().ok()?))
    }
}
impl LeValue for i32 {
    const SIZE: usize = 4;
    fn read(b: &[u8]) -> Option<Self> {
        Some(i32::from_le_bytes(b.try_into().ok()?))
    }
}
impl LeValue for Vec3 {
    const SIZE: usize = 12;
    fn read(b: &[u8]) -> Option<Self> {
        let x = f32::read(b.get(0..4)?)?;
        let y = f32::read(b.get(4..8)?)?;
        let z = f32::read(b.get(8..12)?)?;
        (b.len() == 12).then_some([x, y, z])
    }
}

/// A borrowed, zero-copy array of little-endian values (for example the positions of a marker
/// set). Indexing is checked: `get` returns `None` out of range, iteration never panics.
#[derive(Clone, Copy)]
pub struct Packed<'a, T> {
    bytes: &'a [u8],
    _t: PhantomData<T>,
}

impl<'a, T: LeValue> Packed<'a, T> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Packed {
            bytes,
            _t: PhantomData,
        }
    }
    /// An empty array.
    pub fn empty() -> Self {
        Packed {
            bytes: &[],
            _t: PhantomData,
        }
    }
    /// Number of values.
    pub fn len(&self) -> usize {
        self.bytes.len() / T::SIZE
    }
    /// True if there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The `i`-th value, or `None` if out of range.
    pub fn get(&self, i: usize) -> Option<T> {
        let start = i.checked_mul(T::SIZE)?;
        T::read(self.bytes.get(start..start.checked_add(T::SIZE)?)?)
    }
    /// The raw little-endian bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
    /// Iterates over the values.
    pub fn iter(&self) -> PackedIter<'a, T> {
        PackedIter {
            chunks: self.bytes.chunks_exact(T::SIZE),
            _t: PhantomData,
        }
    }
}

impl<T: LeValue + fmt::Debug> fmt::Debug for Packed<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl<'a, T: LeValue> IntoIterator for Packed<'a, T> {
    type Item = T;
    type IntoIter = PackedIter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

/// Iterator over a [`Packed`] array.
#[derive(Clone)]
pub struct PackedIter<'a, T> {
    chunks: core::slice::ChunksExact<'a, u8>,
    _t: PhantomData<T>,
}

impl<T: LeValue> Iterator for PackedIter<'_, T> {
    type Item = T;
    fn next(&mut self) -> Option<T> {
        T::read(self.chunks.next()?)
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        self.chunks.size_hint()
    }
}

impl<T: LeValue> ExactSizeIterator for PackedIter<'_, T> {}

/// Displays a byte name lossily as UTF-8 (NatNet never specifies an encoding, pitfall 23).
pub fn lossy(bytes: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(bytes)
}

/// An owned name: raw bytes (not necessarily UTF-8, pitfall 23). Serializes as a lossy UTF-8
/// string so that `inspect --json` output stays readable; compare with [`Name::as_bytes`].
#[derive(Clone, PartialEq, Eq, Hash, Default)]
pub struct Name(pub Vec<u8>);

impl Name {
    /// The raw bytes (without NUL).
    pub fn as_bytes(&self) -> &[u8] {
        &self.0
    }
    /// Lossy UTF-8 rendering.
    pub fn to_lossy(&self) -> std::borrow::Cow<'_, str> {
        lossy(&self.0)
    }
}

impl From<&[u8]> for Name {
    fn from(b: &[u8]) -> Self {
        Name(b.to_vec())
    }
}
impl From<&str> for Name {
    fn from(s: &str) -> Self {
        Name(s.as_bytes().to_vec())
    }
}
impl fmt::Debug for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&*self.to_lossy(), f)
    }
}
impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_lossy())
    }
}
impl serde::Serialize for Name {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_lossy())
    }
}

/// A checked writer into a caller buffer. In counting mode (`Writer::counter`) nothing is stored
/// and only the length is computed (without validation, which `emit` does), so `buffer_len` and
/// `emit` share one code path and cannot disagree.
pub(crate) struct Writer<'b> {
    buf: Option<&'b mut [u8]>,
    pos: usize,
}

impl<'b> Writer<'b> {
    pub(crate) fn new(buf: &'b mut [u8]) -> Self {
        Writer {
            buf: Some(buf),
            pos: 0,
        }
    }
    pub(crate) fn counter() -> Writer<'static> {
        Writer { buf: None, pos: 0 }
    }
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }
    pub(crate) fn bytes(&mut self, b: &[u8]) -> Result<(), Error> {
        let end = self.pos.checked_add(b.len()).ok_or(Error::TooLong {
            section: Section::Payload,
            len: usize::MAX,
        })?;
        if let Some(buf) = self.buf.as_deref_mut() {
            let have = buf.len();
            match buf.get_mut(self.pos..end) {
                Some(dst) => dst.copy_from_slice(b),
                None => return Err(Error::BufferTooSmall { need: end, have }),
            }
        }
        self.pos = end;
        Ok(())
    }
    /// Overwrites bytes already written at `at` (used to patch the header length).
    pub(crate) fn patch(&mut self, at: usize, b: &[u8]) -> Result<(), Error> {
        if let Some(buf) = self.buf.as_deref_mut() {
            let have = buf.len();
            let end = at + b.len();
            match buf.get_mut(at..end) {
                Some(dst) => dst.copy_from_slice(b),
                None => return Err(Error::BufferTooSmall { need: end, have }),
            }
        }
        Ok(())
    }
    pub(crate) fn zeros(&mut self, n: usize) -> Result<(), Error> {
        for _ in 0..n {
            self.bytes(&[0])?;
        }
        Ok(())
    }
    pub(crate) fn u8(&mut self, v: u8) -> Result<(), Error> {
        self.bytes(&[v])
    }
    pub(crate) fn u16(&mut self, v: u16) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn i32(&mut self, v: i32) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn u32(&mut self, v: u32) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn u64(&mut self, v: u64) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn f32(&mut self, v: f32) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn f64(&mut self, v: f64) -> Result<(), Error> {
        self.bytes(&v.to_le_bytes())
    }
    pub(crate) fn vec3(&mut self, v: &Vec3) -> Result<(), Error> {
        v.iter().try_for_each(|&x| self.f32(x))
    }
    pub(crate) fn quat(&mut self, v: &Quat) -> Result<(), Error> {
        v.iter().try_for_each(|&x| self.f32(x))
    }
    /// A NUL-terminated string; an embedded NUL would change the message's meaning, so it is
    /// rejected rather than silently truncating.
    pub(crate) fn cstr(&mut self, section: Section, s: &[u8]) -> Result<(), Error> {
        if self.buf.is_some() && s.contains(&0) {
            return Err(Error::Unterminated {
                section,
                at: self.pos,
            });
        }
        self.bytes(s)?;
        self.u8(0)
    }
    /// A collection length as the wire's `i32` count.
    pub(crate) fn count(&mut self, section: Section, n: usize) -> Result<(), Error> {
        match i32::try_from(n) {
            Ok(v) => self.i32(v),
            Err(_) if self.buf.is_none() => self.i32(0),
            Err(_) => Err(Error::TooLong { section, len: n }),
        }
    }
    /// Reserves an `i32` (a 4.1+ byte count) to be filled by [`Writer::end_size`].
    pub(crate) fn begin_size(&mut self) -> Result<usize, Error> {
        let at = self.pos;
        self.i32(0)?;
        Ok(at)
    }
    pub(crate) fn end_size(&mut self, section: Section, at: usize) -> Result<(), Error> {
        if self.buf.is_none() {
            return Ok(());
        }
        let len = self.pos - at - 4;
        let v = i32::try_from(len).map_err(|_| Error::TooLong { section, len })?;
        self.patch(at, &v.to_le_bytes())
    }
}
