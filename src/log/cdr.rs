//! OMG CDR (XCDR1, "plain CDR") as rosbag2 / rmw_fastrtps write it.
//!
//! A message is a 4-byte encapsulation header followed by the fields in declaration order.
//! Every primitive is aligned to its own size (8 for f64/i64, also in XCDR1), counted from the
//! end of the encapsulation header, not from the start of the buffer. Strings are a u32 length
//! that includes the terminating NUL, the bytes, then the NUL. Sequences are a u32 element count
//! followed by the elements; fixed arrays have no count.
//!
//! The writer always produces little-endian (`00 01 00 00`). The reader also accepts big-endian
//! (`00 00 ..`), and checks every length against the buffer, so arbitrary bytes give a
//! [`CdrError`], never a panic.

use thiserror::Error;

/// Encapsulation header for CDR little-endian: representation id 0x0001, options 0.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
const HEADER_LEN: usize = 4;

#[derive(Debug, Error, PartialEq, Eq)]
pub enum CdrError {
    #[error("message ends early: {needed} bytes needed at offset {offset}, message has {len}")]
    UnexpectedEnd {
        needed: usize,
        offset: usize,
        len: usize,
    },
    #[error(
        "unsupported CDR encapsulation {0:#04x} {1:#04x} (expected 00 01 = CDR little-endian or 00 00 = CDR big-endian)"
    )]
    Encapsulation(u8, u8),
    #[error("string at offset {offset} is not NUL-terminated UTF-8")]
    BadString { offset: usize },
    #[error("{0}")]
    Invalid(String),
}

/// Serialises into a caller-owned buffer, so one buffer is reused for every message.
pub struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> CdrWriter<'a> {
    /// Clears `buf` and writes the encapsulation header.
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let misalignment = (self.buf.len() - HEADER_LEN) % n;
        if misalignment != 0 {
            self.buf.resize(self.buf.len() + n - misalignment, 0);
        }
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i64(&mut self, v: i64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }
    /// A string whose length (with NUL) must fit a u32; our strings are frame ids and field names.
    pub fn string(&mut self, s: &str) -> Result<(), CdrError> {
        let len = u32::try_from(s.len() + 1)
            .map_err(|_| CdrError::Invalid(format!("string of {} bytes is too long", s.len())))?;
        self.u32(len);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }
    /// Starts a `uint8[]` of `len` bytes and returns the buffer for the caller to append exactly
    /// `len` bytes to (avoids staging large point clouds in a second buffer).
    pub fn byte_sequence_start(&mut self, len: usize) -> Result<&mut Vec<u8>, CdrError> {
        let len32 = u32::try_from(len)
            .map_err(|_| CdrError::Invalid(format!("byte sequence of {len} bytes exceeds u32")))?;
        self.u32(len32);
        self.buf.reserve(len);
        Ok(self.buf)
    }
}

/// Bounds-checked reader over one serialised message.
pub struct CdrReader<'a> {
    /// The message without its encapsulation header: alignment is relative to its start.
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

macro_rules! read_prim {
    ($name:ident, $t:ty) => {
        pub fn $name(&mut self) -> Result<$t, CdrError> {
            const N: usize = std::mem::size_of::<$t>();
            self.align(N)?;
            let bytes: [u8; N] = self.take_array::<N>()?;
            Ok(if self.big_endian {
                <$t>::from_be_bytes(bytes)
            } else {
                <$t>::from_le_bytes(bytes)
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    pub fn new(msg: &'a [u8]) -> Result<Self, CdrError> {
        if msg.len() < HEADER_LEN {
            return Err(CdrError::UnexpectedEnd {
                needed: HEADER_LEN,
                offset: 0,
                len: msg.len(),
            });
        }
        let big_endian = match (msg[0], msg[1]) {
            (0x00, 0x01) => false,
            (0x00, 0x00) => true,
            (a, b) => return Err(CdrError::Encapsulation(a, b)),
        };
        Ok(Self {
            body: &msg[HEADER_LEN..],
            pos: 0,
            big_endian,
        })
    }

    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    fn end_error(&self, needed: usize) -> CdrError {
        CdrError::UnexpectedEnd {
            needed,
            offset: self.pos + HEADER_LEN,
            len: self.body.len() + HEADER_LEN,
        }
    }

    fn align(&mut self, n: usize) -> Result<(), CdrError> {
        let misalignment = self.pos % n;
        if misalignment != 0 {
            let pad = n - misalignment;
            if self.body.len() - self.pos < pad {
                return Err(self.end_error(pad));
            }
            self.pos += pad;
        }
        Ok(())
    }

    /// Takes `n` raw bytes (no alignment).
    pub fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        if self.body.len() - self.pos < n {
            return Err(self.end_error(n));
        }
        let out = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn take_array<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1)?[0])
    }
    pub fn i8(&mut self) -> Result<i8, CdrError> {
        Ok(self.take(1)?[0] as i8)
    }
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.take(1)?[0] != 0)
    }
    read_prim!(u16, u16);
    read_prim!(u32, u32);
    read_prim!(i32, i32);
    read_prim!(f32, f32);
    read_prim!(i64, i64);
    read_prim!(f64, f64);

    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }

    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let len = self.u32()? as usize;
        let offset = self.pos + HEADER_LEN;
        if len == 0 {
            // Not valid CDR (the NUL is counted), but some writers emit it for "".
            return Ok("");
        }
        let bytes = self.take(len)?;
        let (last, text) = bytes.split_last().ok_or(CdrError::BadString { offset })?;
        if *last != 0 {
            return Err(CdrError::BadString { offset });
        }
        std::str::from_utf8(text).map_err(|_| CdrError::BadString { offset })
    }

    /// A sequence length that must be coverable by the remaining bytes at `min_elem_size`
    /// bytes per element, so a corrupt count cannot make the caller allocate gigabytes.
    pub fn sequence_len(&mut self, min_elem_size: usize) -> Result<usize, CdrError> {
        let n = self.u32()? as usize;
        let remaining = self.body.len() - self.pos;
        if n.saturating_mul(min_elem_size.max(1)) > remaining {
            return Err(CdrError::Invalid(format!(
                "sequence of {n} elements does not fit the {remaining} bytes left"
            )));
        }
        Ok(n)
    }

    /// `uint8[]`: returns the bytes borrowed from the message.
    pub fn byte_sequence(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.sequence_len(1)?;
        self.take(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_end_of_the_header() {
        let mut buf = Vec::new();
        let mut w = CdrWriter::new(&mut buf);
        w.u8(7);
        w.f64(1.5);
        w.u16(3);
        w.u32(9);
        // header(4) + u8(1) + pad(7) + f64(8) + u16(2) + pad(2) + u32(4)
        assert_eq!(buf.len(), 4 + 1 + 7 + 8 + 2 + 2 + 4);
        assert_eq!(&buf[12..20], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&buf).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.u16().unwrap(), 3);
        assert_eq!(r.u32().unwrap(), 9);
        assert!(matches!(r.u8(), Err(CdrError::UnexpectedEnd { .. })));
    }

    #[test]
    fn strings_carry_their_nul() {
        let mut buf = Vec::new();
        let mut w = CdrWriter::new(&mut buf);
        w.string("imu").unwrap();
        assert_eq!(&buf[4..], &[4, 0, 0, 0, b'i', b'm', b'u', 0]);
        let mut r = CdrReader::new(&buf).unwrap();
        assert_eq!(r.string().unwrap(), "imu");
    }

    #[test]
    fn big_endian_is_read() {
        // header, u32 0, 4 bytes padding (f64 aligns to 8 in XCDR1), f64 1.5 big-endian
        let buf = [
            0, 0, 0, 0, 0, 0, 0, 0, 9, 9, 9, 9, 0x3f, 0xf8, 0, 0, 0, 0, 0, 0,
        ];
        let mut r = CdrReader::new(&buf).unwrap();
        assert_eq!(r.u32().unwrap(), 0);
        assert_eq!(r.f64().unwrap(), 1.5);
    }

    #[test]
    fn huge_sequence_count_is_rejected_before_allocating() {
        let buf = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 1, 2];
        let mut r = CdrReader::new(&buf).unwrap();
        assert!(matches!(r.sequence_len(8), Err(CdrError::Invalid(_))));
    }

    #[test]
    fn unknown_encapsulation_is_an_error() {
        assert_eq!(
            CdrReader::new(&[0, 7, 0, 0]).err(),
            Some(CdrError::Encapsulation(0, 7))
        );
    }
}
