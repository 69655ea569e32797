//! The two wire formats ROS messages are recorded in, read by one reader: ROS 1 serialization
//! (what `rosbag` records: little-endian, no alignment, `uint32` lengths before strings and
//! variable arrays) and ROS 2's CDR (what MCAP files from `ros2 bag` hold: a 4-byte
//! encapsulation header naming the byte order, each primitive aligned to its size from the end
//! of that header, strings counted with their terminating NUL). Each message decoder in
//! [`super::ros`] is written once over [`WireReader`]; the reader names the field it was
//! reading when the bytes run out or do not fit.

use super::ros::RosError;

/// How a message's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// ROS 1 serialization.
    Ros1,
    /// ROS 2 CDR with its encapsulation header (either byte order).
    Cdr,
}

impl Encoding {
    /// The encoding an MCAP channel's `message_encoding` names (`ros1`, `cdr`).
    pub fn from_mcap(name: &str) -> Option<Encoding> {
        match name {
            "ros1" => Some(Encoding::Ros1),
            "cdr" => Some(Encoding::Cdr),
            _ => None,
        }
    }
}

/// `std_msgs/Header` as both ROS versions carry it (ROS 1's `seq` is dropped).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Header {
    /// The stamp in nanoseconds since the epoch.
    pub stamp_ns: i64,
    pub frame_id: String,
}

/// A cursor over one serialized message.
pub struct WireReader<'a> {
    bytes: &'a [u8],
    at: usize,
    /// Where CDR alignment counts from (after the encapsulation header); 0 for ROS 1.
    origin: usize,
    big_endian: bool,
    encoding: Encoding,
    message: &'static str,
}

fn err(field: &str, message: String) -> RosError {
    RosError {
        field: field.into(),
        message,
    }
}

impl<'a> WireReader<'a> {
    /// A reader of `message` (its ROS type name, for errors) in `encoding`.
    ///
    /// # Errors
    /// A CDR message shorter than its encapsulation header, or one whose header names a
    /// representation other than plain CDR.
    pub fn new(
        bytes: &'a [u8],
        encoding: Encoding,
        message: &'static str,
    ) -> Result<Self, RosError> {
        let mut r = WireReader {
            bytes,
            at: 0,
            origin: 0,
            big_endian: false,
            encoding,
            message,
        };
        if encoding == Encoding::Cdr {
            let head = r.take(4, "encapsulation")?;
            r.big_endian = match (head[0], head[1]) {
                (0, 0) => true,
                (0, 1) => false,
                (a, b) => {
                    return Err(err(
                        "encapsulation",
                        format!(
                            "{message}: representation {a:#04x}{b:02x} is not plain CDR (0x0000 or 0x0001)"
                        ),
                    ));
                }
            };
            r.origin = 4;
        }
        Ok(r)
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], RosError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(err(
                what,
                format!(
                    "{}: needs {n} bytes at byte {}, the message has {}",
                    self.message,
                    self.at,
                    self.bytes.len()
                ),
            ));
        };
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    /// Skips CDR padding up to a multiple of `size` from the origin.
    fn align(&mut self, size: usize, what: &str) -> Result<(), RosError> {
        if self.encoding == Encoding::Cdr {
            let rel = self.at - self.origin;
            let pad = (size - rel % size) % size;
            self.take(pad, what)?;
        }
        Ok(())
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> Result<[u8; N], RosError> {
        self.align(N, what)?;
        let b = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        if self.big_endian {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8, RosError> {
        Ok(self.take(1, what)?[0])
    }

    pub fn bool(&mut self, what: &str) -> Result<bool, RosError> {
        Ok(self.u8(what)? != 0)
    }

    pub fn u32(&mut self, what: &str) -> Result<u32, RosError> {
        Ok(u32::from_le_bytes(self.fixed::<4>(what)?))
    }

    pub fn i32(&mut self, what: &str) -> Result<i32, RosError> {
        Ok(i32::from_le_bytes(self.fixed::<4>(what)?))
    }

    pub fn f64(&mut self, what: &str) -> Result<f64, RosError> {
        Ok(f64::from_le_bytes(self.fixed::<8>(what)?))
    }

    /// A sequence's element count, refused when even one byte per element would not fit.
    pub fn len(&mut self, what: &str) -> Result<usize, RosError> {
        let n = self.u32(what)? as usize;
        if n > self.bytes.len() - self.at {
            return Err(err(
                what,
                format!(
                    "{}: {n} elements announced at byte {}, the message has {} bytes",
                    self.message,
                    self.at,
                    self.bytes.len()
                ),
            ));
        }
        Ok(n)
    }

    /// A `uint8[]` (the data of a cloud or an image), borrowed.
    pub fn bytes(&mut self, what: &str) -> Result<&'a [u8], RosError> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }

    /// A `float64[]`.
    pub fn f64s(&mut self, what: &str) -> Result<Vec<f64>, RosError> {
        let n = self.len(what)?;
        (0..n).map(|_| self.f64(what)).collect()
    }

    pub fn string(&mut self, what: &str) -> Result<String, RosError> {
        let mut b = self.bytes(what)?;
        if self.encoding == Encoding::Cdr {
            // CDR counts the terminating NUL.
            match b.split_last() {
                Some((0, rest)) => b = rest,
                _ => {
                    return Err(err(
                        what,
                        format!("{}: a CDR string without its NUL", self.message),
                    ));
                }
            }
        }
        String::from_utf8(b.to_vec()).map_err(|_| err(what, format!("{}: not UTF-8", self.message)))
    }

    /// A `string[]`.
    pub fn strings(&mut self, what: &str) -> Result<Vec<String>, RosError> {
        let n = self.len(what)?;
        (0..n).map(|_| self.string(what)).collect()
    }

    /// `std_msgs/Header`: ROS 1's seq, stamp (sec, nsec) and frame id, or ROS 2's stamp
    /// (int32 sec, uint32 nanosec) and frame id.
    pub fn header(&mut self) -> Result<Header, RosError> {
        let stamp_ns = match self.encoding {
            Encoding::Ros1 => {
                self.u32("header.seq")?;
                let s = self.u32("header.stamp.sec")? as i64;
                let ns = self.u32("header.stamp.nsec")? as i64;
                s * 1_000_000_000 + ns
            }
            Encoding::Cdr => {
                let s = self.i32("header.stamp.sec")? as i64;
                let ns = self.u32("header.stamp.nanosec")? as i64;
                s * 1_000_000_000 + ns
            }
        };
        Ok(Header {
            stamp_ns,
            frame_id: self.string("header.frame_id")?,
        })
    }

    pub fn is_done(&self) -> bool {
        self.at == self.bytes.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CDR message written by hand, either byte order: a u8, then a u32 that must be
    /// aligned to 4, a string, a f64 aligned to 8.
    fn cdr(big: bool) -> Vec<u8> {
        let mut v = vec![0, if big { 0 } else { 1 }, 0, 0];
        let u32b = |x: u32| {
            if big {
                x.to_be_bytes()
            } else {
                x.to_le_bytes()
            }
        };
        v.push(7); // u8 at 0
        v.extend([0, 0, 0]); // padding to 4
        v.extend(u32b(42)); // u32 at 4
        v.extend(u32b(3)); // string length with NUL, at 8
        v.extend(b"ab\0"); // 12..15
        v.extend([0; 1]); // padding to 16
        let f = if big {
            2.5f64.to_be_bytes()
        } else {
            2.5f64.to_le_bytes()
        };
        v.extend(f); // f64 at 16
        v
    }

    #[test]
    fn cdr_aligns_from_the_encapsulation_header_in_either_byte_order() {
        for big in [false, true] {
            let bytes = cdr(big);
            let mut r = WireReader::new(&bytes, Encoding::Cdr, "test").unwrap();
            assert_eq!(r.u8("a").unwrap(), 7);
            assert_eq!(r.u32("b").unwrap(), 42);
            assert_eq!(r.string("c").unwrap(), "ab");
            assert_eq!(r.f64("d").unwrap(), 2.5);
            assert!(r.is_done());
        }
    }

    #[test]
    fn a_short_or_foreign_message_names_what_was_read() {
        let bytes = cdr(false);
        let mut r = WireReader::new(&bytes[..10], Encoding::Cdr, "test").unwrap();
        r.u8("a").unwrap();
        let e = r.u32("b").unwrap_err();
        assert_eq!(e.field, "b");
        let e = WireReader::new(&[0, 3, 0, 0], Encoding::Cdr, "test")
            .err()
            .unwrap();
        assert_eq!(e.field, "encapsulation");
        let mut r = WireReader::new(&[200, 0, 0, 0], Encoding::Ros1, "test").unwrap();
        assert_eq!(r.len("names").unwrap_err().field, "names");
    }
}
