//! CDR (XCDR1), little-endian, as ROS 2 carries a message: the encapsulation header
//! `00 01 00 00`, then each field aligned to its own size (counted from after the header),
//! strings as a `u32` length with the terminating NUL, then the bytes and the NUL; sequences as
//! a `u32` count, then the elements.

/// The encapsulation header of a little-endian CDR payload.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes one message's CDR bytes.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        CdrWriter::new()
    }
}

impl CdrWriter {
    /// A payload with its header written.
    pub fn new() -> CdrWriter {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let at = self.buf.len() - ENCAPSULATION_LE.len();
        let pad = (n - at % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `string` (UTF-8; a NUL inside would end it early for a C reader, so it is refused
    /// by the caller's types, which never carry one).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A sequence's length, before its elements.
    pub fn len(&mut self, n: usize) -> &mut Self {
        self.u32(n as u32)
    }

    /// The payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_align_to_their_size_counted_after_the_header() {
        let mut w = CdrWriter::new();
        w.u32(7).f64(1.0).string("ab").f64(2.0);
        let b = w.finish();
        assert_eq!(&b[..4], &ENCAPSULATION_LE);
        assert_eq!(&b[4..8], &7u32.to_le_bytes());
        assert_eq!(&b[8..12], &[0; 4], "padding to 8");
        assert_eq!(&b[12..20], &1.0f64.to_le_bytes());
        assert_eq!(&b[20..24], &3u32.to_le_bytes(), "length with the NUL");
        assert_eq!(&b[24..27], b"ab\0");
        assert_eq!(
            &b[27..28],
            &[0],
            "padding to 8 (offset 24 after the header)"
        );
        assert_eq!(&b[28..36], &2.0f64.to_le_bytes());
        assert_eq!(b.len(), 36);
    }
}
