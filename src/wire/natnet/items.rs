//! A lazily decoding, never-panicking iterator over the items of an already validated section.

use core::fmt;

use super::cursor::Reader;
use super::error::{Error, Section};
use super::Version;

/// Decoder of one item from a cursor.
pub(crate) type ReadFn<'a, T> = fn(&mut Reader<'a>, Version) -> Result<T, Error>;

/// Iterator over `count` items stored back to back in `bytes`.
///
/// The enclosing `parse` has already decoded every item once with the same function, so the
/// iterator cannot meet an error; if it somehow did (it is built only by this module), it ends
/// instead of panicking.
pub struct Items<'a, T> {
    r: Reader<'a>,
    left: usize,
    version: Version,
    read: ReadFn<'a, T>,
}

impl<T> Clone for Items<'_, T> {
    fn clone(&self) -> Self {
        Items {
            r: self.r.clone(),
            left: self.left,
            version: self.version,
            read: self.read,
        }
    }
}

impl<'a, T> Items<'a, T> {
    pub(crate) fn new(
        bytes: &'a [u8],
        base: usize,
        count: usize,
        version: Version,
        read: ReadFn<'a, T>,
    ) -> Self {
        Items {
            r: Reader::new(bytes, base, Section::Payload),
            left: count,
            version,
            read,
        }
    }

    pub(crate) fn empty(version: Version, read: ReadFn<'a, T>) -> Self {
        Self::new(&[], 0, 0, version, read)
    }

    /// Number of items not yet yielded.
    pub fn len(&self) -> usize {
        self.left
    }

    /// True if no items are left.
    pub fn is_empty(&self) -> bool {
        self.left == 0
    }

    /// Decodes `count` items from `r` (validation) and returns an iterator over the bytes they
    /// occupied.
    pub(crate) fn walk(
        r: &mut Reader<'a>,
        count: usize,
        version: Version,
        read: ReadFn<'a, T>,
    ) -> Result<Self, Error> {
        let base = r.at();
        for _ in 0..count {
            read(r, version)?;
        }
        let bytes = r.consumed_since(base, r.at() - base)?;
        Ok(Self::new(bytes, base, count, version, read))
    }
}

impl<T> Iterator for Items<'_, T> {
    type Item = T;
    fn next(&mut self) -> Option<T> {
        if self.left == 0 {
            return None;
        }
        match (self.read)(&mut self.r, self.version) {
            Ok(item) => {
                self.left -= 1;
                Some(item)
            }
            Err(_) => {
                self.left = 0;
                None
            }
        }
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        (0, Some(self.left))
    }
}

impl<T: fmt::Debug> fmt::Debug for Items<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.clone()).finish()
    }
}
