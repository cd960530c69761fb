//! The two wire formats of ROS messages: CDR (ROS 2: a 4-byte encapsulation header, then
//! primitives aligned to their size from the end of that header, strings with their NUL) and
//! ROS 1's serialisation (little-endian, packed, strings without NUL).
//!
//! Hand-written for the dozen field kinds of the message types this crate reads (see
//! [`crate::msgs`]): the ROS 2 CDR crates on crates.io either generate code from `.msg` files
//! at build time or go through serde with a schema per type, which is more machinery than
//! these few fixed layouts need. Every length is checked against the bytes left before
//! anything is allocated, so a corrupt message is an error, never a panic or a huge
//! allocation.

/// What went wrong reading a message's fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WireError {
    /// The message ends before a field.
    Truncated {
        /// The field.
        field: &'static str,
        /// Its offset.
        at: usize,
        /// Bytes it needs.
        needed: usize,
        /// Bytes in the message.
        len: usize,
    },
    /// A string is not UTF-8.
    NotUtf8 {
        /// The field.
        field: &'static str,
    },
    /// A value outside its type's range.
    Invalid {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// The CDR encapsulation header names a representation other than plain CDR.
    Encapsulation {
        /// The header's first two bytes.
        id: [u8; 2],
    },
}

impl std::fmt::Display for WireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Truncated { field, at, needed, len } => {
                write!(f, "truncated: field '{field}' needs {needed} bytes at offset {at} of {len}")
            }
            Self::NotUtf8 { field } => write!(f, "field '{field}' is not UTF-8"),
            Self::Invalid { field, detail } => write!(f, "field '{field}': {detail}"),
            Self::Encapsulation { id } => {
                write!(f, "CDR encapsulation {:#04x}{:02x} is not plain CDR (0x0000 big-endian, 0x0001 little-endian)", id[0], id[1])
            }
        }
    }
}

/// How a message is serialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// ROS 2's CDR (`cdr` in MCAP and rosbag2).
    Cdr,
    /// ROS 1's serialisation (`ros1`).
    Ros1,
}

/// A cursor over one message's bytes.
pub struct Wire<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Offset alignment is counted from (after CDR's header); `None`: packed (ROS 1).
    align_origin: Option<usize>,
    big_endian: bool,
    encoding: Encoding,
}

impl<'a> Wire<'a> {
    /// A reader of `buf` in `encoding` (CDR: the encapsulation header is read and checked).
    pub fn new(buf: &'a [u8], encoding: Encoding) -> Result<Self, WireError> {
        match encoding {
            Encoding::Ros1 => Ok(Self { buf, pos: 0, align_origin: None, big_endian: false, encoding }),
            Encoding::Cdr => {
                let header = buf.get(..4).ok_or(WireError::Truncated { field: "CDR header", at: 0, needed: 4, len: buf.len() })?;
                let big_endian = match [header[0], header[1]] {
                    [0, 0] => true,
                    [0, 1] => false,
                    id => return Err(WireError::Encapsulation { id }),
                };
                Ok(Self { buf, pos: 4, align_origin: Some(4), big_endian, encoding })
            }
        }
    }

    /// The wire format.
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], WireError> {
        let err = WireError::Truncated { field, at: self.pos, needed: n, len: self.buf.len() };
        let end = self.pos.checked_add(n).ok_or(err.clone())?;
        let s = self.buf.get(self.pos..end).ok_or(err)?;
        self.pos = end;
        Ok(s)
    }

    fn align(&mut self, size: usize, field: &'static str) -> Result<(), WireError> {
        if let Some(origin) = self.align_origin {
            let rel = self.pos - origin;
            let pad = (size - rel % size) % size;
            self.take(pad, field)?;
        }
        Ok(())
    }

    fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], WireError> {
        self.align(N, field)?;
        let mut b: [u8; N] = self.take(N, field)?.try_into().expect("took N bytes");
        if self.big_endian {
            b.reverse();
        }
        Ok(b)
    }

    /// A `uint8` (or `bool`).
    pub fn u8(&mut self, field: &'static str) -> Result<u8, WireError> {
        Ok(self.take(1, field)?[0])
    }
    /// A `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.fixed(field)?))
    }
    /// An `int32`.
    pub fn i32(&mut self, field: &'static str) -> Result<i32, WireError> {
        Ok(i32::from_le_bytes(self.fixed(field)?))
    }
    /// A `float64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, WireError> {
        Ok(f64::from_le_bytes(self.fixed(field)?))
    }
    /// `n` `float64`s (a fixed-size array).
    pub fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], WireError> {
        let mut out = [0.0; N];
        for x in &mut out {
            *x = self.f64(field)?;
        }
        Ok(out)
    }
    /// A sequence length, checked against the bytes left at `elem` bytes an element.
    fn len(&mut self, field: &'static str, elem: usize) -> Result<usize, WireError> {
        let n = self.u32(field)? as usize;
        let left = self.buf.len() - self.pos;
        match n.checked_mul(elem) {
            Some(bytes) if bytes <= left => Ok(n),
            _ => Err(WireError::Truncated { field, at: self.pos, needed: n.saturating_mul(elem), len: self.buf.len() }),
        }
    }
    /// A `string`.
    pub fn string(&mut self, field: &'static str) -> Result<&'a str, WireError> {
        let n = self.len(field, 1)?;
        let mut s = self.take(n, field)?;
        // CDR strings carry their terminating NUL; ROS 1's do not.
        if self.encoding == Encoding::Cdr
            && let [head @ .., 0] = s
        {
            s = head;
        }
        std::str::from_utf8(s).map_err(|_| WireError::NotUtf8 { field })
    }
    /// A `uint8[]`, borrowed.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], WireError> {
        let n = self.len(field, 1)?;
        self.take(n, field)
    }
    /// A `float64[]`.
    pub fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, WireError> {
        let n = self.len(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }
    /// The length of a sequence of structures whose every element takes at least `min_elem`
    /// bytes (bounds the element count by the bytes left).
    pub fn seq_len(&mut self, field: &'static str, min_elem: usize) -> Result<usize, WireError> {
        self.len(field, min_elem.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_aligns_from_the_end_of_its_header_and_strips_the_nul() {
        // header, u8 7, pad 3, u32 5 ("abcd\0"), pad 3 (after 13 bytes: 16), f64 1.5
        let mut b = vec![0u8, 1, 0, 0, 7, 0, 0, 0, 5, 0, 0, 0];
        b.extend(b"abcd\0");
        b.extend([0, 0, 0]);
        b.extend(1.5f64.to_le_bytes());
        let mut w = Wire::new(&b, Encoding::Cdr).unwrap();
        assert_eq!(w.u8("a").unwrap(), 7);
        assert_eq!(w.string("s").unwrap(), "abcd");
        assert_eq!(w.f64("x").unwrap(), 1.5);
        assert!(w.u8("end").is_err());
    }

    #[test]
    fn big_endian_cdr_and_packed_ros1() {
        let b = [0u8, 0, 0, 0, 0, 0, 0, 2];
        assert_eq!(Wire::new(&b, Encoding::Cdr).unwrap().u32("n").unwrap(), 2);
        let r = [7u8, 2, 0, 0, 0, b'h', b'i'];
        let mut w = Wire::new(&r, Encoding::Ros1).unwrap();
        assert_eq!(w.u8("a").unwrap(), 7);
        assert_eq!(w.string("s").unwrap(), "hi");
        assert_eq!(Wire::new(&[0u8, 2, 0, 0], Encoding::Cdr).err(), Some(WireError::Encapsulation { id: [0, 2] }));
    }

    #[test]
    fn a_length_beyond_the_message_is_an_error_before_any_allocation() {
        let b = [0u8, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        let mut w = Wire::new(&b, Encoding::Cdr).unwrap();
        assert!(matches!(w.f64_seq("d"), Err(WireError::Truncated { field: "d", .. })));
        let mut w = Wire::new(&b, Encoding::Cdr).unwrap();
        assert!(w.bytes("data").is_err());
    }
}
