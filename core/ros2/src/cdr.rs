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

/// Reads one message's CDR bytes, bounds-checked: every read of a payload from the network
/// either succeeds within the bytes or says why not — never panics, never allocates more than
/// the payload holds.
#[derive(Debug, Clone)]
pub struct CdrReader<'b> {
    body: &'b [u8],
    at: usize,
}

/// Why a payload could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CdrError {
    /// Not `00 01 00 00` (little-endian CDR) at the start.
    Encapsulation,
    /// The payload ends inside a field.
    Truncated,
    /// A string without its NUL, or not UTF-8.
    BadString,
}

impl std::fmt::Display for CdrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CdrError::Encapsulation => {
                "not little-endian CDR (the payload does not start with 00 01 00 00)"
            }
            CdrError::Truncated => "the payload ends inside a field",
            CdrError::BadString => "a string is not NUL-terminated UTF-8",
        })
    }
}

impl<'b> CdrReader<'b> {
    /// A reader of `payload` after its encapsulation header.
    pub fn new(payload: &'b [u8]) -> Result<CdrReader<'b>, CdrError> {
        match payload.split_first_chunk::<4>() {
            Some((h, body)) if *h == ENCAPSULATION_LE => Ok(CdrReader { body, at: 0 }),
            _ => Err(CdrError::Encapsulation),
        }
    }

    fn take(&mut self, align: usize, n: usize) -> Result<&'b [u8], CdrError> {
        let start = self.at.div_ceil(align) * align;
        let end = start.checked_add(n).ok_or(CdrError::Truncated)?;
        let bytes = self.body.get(start..end).ok_or(CdrError::Truncated)?;
        self.at = end;
        Ok(bytes)
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take(8, 8)?.try_into().expect("8")))
    }

    /// A `string` (its length counts the NUL).
    pub fn string(&mut self) -> Result<&'b str, CdrError> {
        let n = self.u32()? as usize;
        let bytes = self.take(1, n)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text).map_err(|_| CdrError::BadString),
            _ => Err(CdrError::BadString),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reader_reads_what_the_writer_wrote_and_refuses_short_or_foreign_payloads() {
        let mut w = CdrWriter::new();
        w.u32(7).f64(1.5).string("ab").i32(-3);
        let b = w.finish();
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u32(), Ok(7));
        assert_eq!(r.f64(), Ok(1.5));
        assert_eq!(r.string(), Ok("ab"));
        assert_eq!(r.i32(), Ok(-3));
        assert_eq!(r.i32(), Err(CdrError::Truncated));
        for cut in 0..b.len() {
            let mut r = match CdrReader::new(&b[..cut]) {
                Ok(r) => r,
                Err(e) => {
                    assert_eq!(e, CdrError::Encapsulation);
                    continue;
                }
            };
            let all = (|| -> Result<(), CdrError> {
                r.u32()?;
                r.f64()?;
                r.string()?;
                r.i32()?;
                Ok(())
            })();
            assert!(all.is_err(), "cut at {cut}");
        }
        assert_eq!(
            CdrReader::new(&[0, 0, 0, 0]).err(),
            Some(CdrError::Encapsulation),
            "big-endian CDR is not read as little"
        );
        let mut huge = ENCAPSULATION_LE.to_vec();
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            CdrReader::new(&huge).unwrap().string(),
            Err(CdrError::Truncated)
        );
    }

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
