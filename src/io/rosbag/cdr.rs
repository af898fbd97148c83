//! The slice of OMG CDR (XCDR1, as ROS 2's rmw serialises) that the fixed ROS messages of
//! [`super::msg`] need: a 4-byte encapsulation header (`00 01` little-endian, `00 00`
//! big-endian), then primitives each aligned to its own size (8 for `float64`) counted from
//! the end of that header, strings as a `uint32` length that includes the NUL, sequences as a
//! `uint32` count then the elements. Every read is bounds-checked and fails with a reason.

/// Reads CDR from a borrowed message; strings and byte sequences borrow from it.
pub struct Reader<'a> {
    buf: &'a [u8],
    /// Offset of the next byte in `buf` (past the encapsulation header).
    pos: usize,
    big_endian: bool,
}

/// A CDR read error: what was being read and why it failed.
pub type CdrResult<T> = std::result::Result<T, String>;

/// Size of the encapsulation header; alignment counts from its end.
const ENCAPSULATION: usize = 4;

impl<'a> Reader<'a> {
    /// Checks the encapsulation header (plain CDR, either byte order).
    pub fn new(buf: &'a [u8]) -> CdrResult<Reader<'a>> {
        let Some(h) = buf.get(..ENCAPSULATION) else {
            return Err(format!("{} bytes, shorter than the CDR header", buf.len()));
        };
        let big_endian = match (h[0], h[1]) {
            (0, 0) => true,
            (0, 1) => false,
            (a, b) => {
                return Err(format!(
                    "encapsulation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01)"
                ));
            }
        };
        Ok(Reader {
            buf,
            pos: ENCAPSULATION,
            big_endian,
        })
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - ENCAPSULATION;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, what: &str) -> CdrResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(format!(
                "message ends at byte {} inside {what} ({n} bytes from byte {})",
                self.buf.len(),
                self.pos.min(self.buf.len())
            )),
        }
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> CdrResult<[u8; N]> {
        self.align(N);
        let s = self.take(N, what)?;
        let mut b: [u8; N] = s.try_into().expect("take returned N bytes");
        if self.big_endian != cfg!(target_endian = "big") {
            b.reverse();
        }
        Ok(b)
    }

    /// Reads a `uint8`; `what` names the field in the error when the message ends early.
    pub fn u8(&mut self, what: &str) -> CdrResult<u8> {
        Ok(self.take(1, what)?[0])
    }
    /// Reads a `bool` (one byte, any value but 0 is true).
    pub fn bool(&mut self, what: &str) -> CdrResult<bool> {
        Ok(self.u8(what)? != 0)
    }
    /// Reads an aligned `uint32` in the message's byte order.
    pub fn u32(&mut self, what: &str) -> CdrResult<u32> {
        Ok(u32::from_ne_bytes(self.fixed(what)?))
    }
    /// Reads an aligned `int32` in the message's byte order.
    pub fn i32(&mut self, what: &str) -> CdrResult<i32> {
        Ok(i32::from_ne_bytes(self.fixed(what)?))
    }
    /// Reads an aligned `float64` in the message's byte order.
    pub fn f64(&mut self, what: &str) -> CdrResult<f64> {
        Ok(f64::from_ne_bytes(self.fixed(what)?))
    }

    /// A string (its length counts the NUL; a zero length, as some writers emit for "", is
    /// accepted).
    pub fn string(&mut self, what: &str) -> CdrResult<&'a str> {
        let n = self.u32(what)? as usize;
        let s = self.take(n, what)?;
        let s = s.strip_suffix(&[0]).unwrap_or(s);
        std::str::from_utf8(s).map_err(|_| format!("{what} is not UTF-8"))
    }

    /// A sequence's element count, checked against the bytes left (each element takes at
    /// least `min_size` bytes), so a corrupt count cannot drive a long loop.
    pub fn seq_len(&mut self, min_size: usize, what: &str) -> CdrResult<usize> {
        let n = self.u32(what)? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(min_size.max(1)) > left {
            return Err(format!(
                "{what} claims {n} elements, the message has {left} bytes left"
            ));
        }
        Ok(n)
    }

    /// A `uint8[]`: the bytes in place.
    pub fn bytes(&mut self, what: &str) -> CdrResult<&'a [u8]> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }
}

/// Writes CDR (little-endian) into a reused buffer.
pub struct Writer<'b> {
    buf: &'b mut Vec<u8>,
    big_endian: bool,
}

impl<'b> Writer<'b> {
    /// Clears `buf` and writes the encapsulation header.
    pub fn new(buf: &'b mut Vec<u8>, big_endian: bool) -> Writer<'b> {
        buf.clear();
        buf.extend_from_slice(&[0, u8::from(!big_endian), 0, 0]);
        Writer { buf, big_endian }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - ENCAPSULATION).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn put<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) {
        self.align(N);
        self.buf
            .extend_from_slice(if self.big_endian { &be } else { &le });
    }

    /// Writes a `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// Writes a `bool` as one byte (0 or 1).
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    /// Writes an aligned `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    /// Writes an aligned `int32`.
    pub fn i32(&mut self, v: i32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    /// Writes an aligned `float64`.
    pub fn f64(&mut self, v: f64) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    /// Writes a string: its length counting the NUL, its bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// A `uint8[]` of `n` bytes, returned for the caller to fill.
    pub fn bytes(&mut self, n: usize) -> &mut [u8] {
        self.u32(n as u32);
        let start = self.buf.len();
        self.buf.resize(start + n, 0);
        &mut self.buf[start..]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_align_from_the_end_of_the_header_in_both_byte_orders() {
        for be in [false, true] {
            let mut buf = Vec::new();
            let mut w = Writer::new(&mut buf, be);
            w.u8(7);
            w.f64(1.5); // 7 bytes of padding before it
            w.string("ab");
            w.u32(0xdead_beef); // aligned after the 3-byte string
            w.bool(true);
            w.i32(-3);
            assert_eq!(buf.len(), 4 + 1 + 7 + 8 + 4 + 3 + 1 + 4 + 1 + 3 + 4);
            let mut r = Reader::new(&buf).unwrap();
            assert_eq!(r.u8("a").unwrap(), 7);
            assert_eq!(r.f64("b").unwrap(), 1.5);
            assert_eq!(r.string("c").unwrap(), "ab");
            assert_eq!(r.u32("d").unwrap(), 0xdead_beef);
            assert!(r.bool("e").unwrap());
            assert_eq!(r.i32("f").unwrap(), -3);
            assert!(r.u8("g").unwrap_err().contains("message ends"));
        }
    }

    #[test]
    fn bad_headers_and_counts_are_errors() {
        assert!(Reader::new(&[0, 1]).err().unwrap().contains("shorter"));
        assert!(
            Reader::new(&[0, 3, 0, 0])
                .err()
                .unwrap()
                .contains("not plain CDR")
        );
        let mut buf = Vec::new();
        let mut w = Writer::new(&mut buf, false);
        w.u32(1_000_000);
        w.u32(1);
        let mut r = Reader::new(&buf).unwrap();
        let e = r.seq_len(4, "fields").unwrap_err();
        assert!(e.contains("claims 1000000 elements"), "{e}");
        let mut r = Reader::new(&buf).unwrap();
        assert!(r.bytes("data").unwrap_err().contains("inside data"));
    }
}
