//! dlib's portable binary serialization (`dlib/serialize.h`, `dlib/float_details.h`), the format
//! of dlib's `shape_predictor_*.dat` model files.
//!
//! The building blocks, as dlib writes them:
//! - **Integers** are variable length: one control byte, then 1–8 little-endian magnitude bytes.
//!   The low 4 bits of the control byte give the byte count; for signed types bit `0x80` is the
//!   sign (the magnitude is stored, not two's complement). Unsigned types mask the control byte
//!   with `0x8F`, so a sign bit on an unsigned value is an error, as is a count of 0 or more bytes
//!   than the type holds (`unsigned long` and `long` are 8 bytes, `int` is 4, `int16` is 2).
//! - **Floats** are a `float_details`: a signed 64-bit mantissa then a signed 16-bit exponent,
//!   both as integers above, meaning `mantissa · 2^exponent`; exponents 32000, 32001 and 32002
//!   stand for +∞, −∞ and NaN. dlib's older ASCII float encoding is recognised (its first byte
//!   has one of the bits `0x70` set) and rejected with a clear error: no shipped model uses it.
//! - **`std::vector<T>`** is an `unsigned long` length then the elements; **`dlib::matrix`** is
//!   `-rows`, `-columns` (as `long`) then the elements row by row; **`dlib::vector<T,2>`** is `x`
//!   then `y`.
//!
//! Every length read from a file is capped by what the rest of the file could hold, so a
//! corrupted length can never cause a large allocation.

/// A byte sequence that does not follow dlib's serialization format.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DlibFormatError {
    #[error("{what} at byte {offset}: the data ends early")]
    UnexpectedEnd { what: &'static str, offset: usize },
    #[error("{what} at byte {offset}: invalid integer control byte 0x{byte:02x}")]
    BadIntegerControl {
        what: &'static str,
        offset: usize,
        byte: u8,
    },
    #[error("{what} at byte {offset}: value {value} is outside the allowed range")]
    IntegerOutOfRange {
        what: &'static str,
        offset: usize,
        value: i128,
    },
    #[error(
        "{what} at byte {offset}: dlib's legacy ASCII floating-point encoding is not supported"
    )]
    AsciiFloat { what: &'static str, offset: usize },
    #[error(
        "{what} at byte {offset}: length {len} exceeds the maximum of {max} \
         (limited by the {remaining} bytes left)"
    )]
    LengthTooLarge {
        what: &'static str,
        offset: usize,
        len: u64,
        max: u64,
        remaining: usize,
    },
}

/// `float_details` exponent values that encode non-finite floats (dlib/float_details.h).
const EXPONENT_INF: i16 = 32000;
const EXPONENT_NEG_INF: i16 = 32001;
const EXPONENT_NAN: i16 = 32002;

/// Sequential reader over dlib-serialized bytes. Every read names the field it reads (`what`) so
/// errors say which part of a model file is broken and where.
#[derive(Debug)]
pub struct DlibReader<'a> {
    data: &'a [u8],
    offset: usize,
}

impl<'a> DlibReader<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Self { data, offset: 0 }
    }

    /// Byte offset of the next read.
    pub fn offset(&self) -> usize {
        self.offset
    }

    pub fn remaining(&self) -> usize {
        self.data.len() - self.offset
    }

    fn next_byte(&mut self, what: &'static str) -> Result<u8, DlibFormatError> {
        let byte = *self
            .data
            .get(self.offset)
            .ok_or(DlibFormatError::UnexpectedEnd {
                what,
                offset: self.offset,
            })?;
        self.offset += 1;
        Ok(byte)
    }

    /// Reads one variable-length integer of at most `max_bytes` magnitude bytes; returns the
    /// magnitude and whether the sign bit was set.
    fn read_magnitude(
        &mut self,
        what: &'static str,
        max_bytes: u8,
        signed: bool,
    ) -> Result<(u64, bool), DlibFormatError> {
        let start = self.offset;
        let control = self.next_byte(what)?;
        let (count, negative) = if signed {
            (control & 0x0F, control & 0x80 != 0)
        } else {
            (control & 0x8F, false)
        };
        if count == 0 || count > max_bytes {
            return Err(DlibFormatError::BadIntegerControl {
                what,
                offset: start,
                byte: control,
            });
        }
        let end = self.offset + usize::from(count);
        let bytes = self
            .data
            .get(self.offset..end)
            .ok_or(DlibFormatError::UnexpectedEnd {
                what,
                offset: self.offset,
            })?;
        let magnitude = bytes
            .iter()
            .rev()
            .fold(0u64, |acc, &b| (acc << 8) | u64::from(b));
        self.offset = end;
        Ok((magnitude, negative))
    }

    /// An `unsigned long` (8 bytes on the platforms dlib models are made on).
    pub fn read_u64(&mut self, what: &'static str) -> Result<u64, DlibFormatError> {
        Ok(self.read_magnitude(what, 8, false)?.0)
    }

    /// A signed `long` (8 bytes). dlib negates the decoded magnitude with wrap-around, as here.
    pub fn read_i64(&mut self, what: &'static str) -> Result<i64, DlibFormatError> {
        let (magnitude, negative) = self.read_magnitude(what, 8, true)?;
        let value = magnitude as i64;
        Ok(if negative {
            value.wrapping_neg()
        } else {
            value
        })
    }

    /// A signed `int` (4 bytes).
    pub fn read_i32(&mut self, what: &'static str) -> Result<i32, DlibFormatError> {
        let (magnitude, negative) = self.read_magnitude(what, 4, true)?;
        let value = magnitude as u32 as i32;
        Ok(if negative {
            value.wrapping_neg()
        } else {
            value
        })
    }

    fn read_i16(&mut self, what: &'static str) -> Result<i16, DlibFormatError> {
        let (magnitude, negative) = self.read_magnitude(what, 2, true)?;
        let value = magnitude as u16 as i16;
        Ok(if negative {
            value.wrapping_neg()
        } else {
            value
        })
    }

    /// A `float` in dlib's `float_details` encoding, converted as dlib does:
    /// `ldexp((float)mantissa, exponent)`.
    pub fn read_f32(&mut self, what: &'static str) -> Result<f32, DlibFormatError> {
        match self.data.get(self.offset) {
            None => {
                return Err(DlibFormatError::UnexpectedEnd {
                    what,
                    offset: self.offset,
                })
            }
            Some(first) if first & 0x70 != 0 => {
                return Err(DlibFormatError::AsciiFloat {
                    what,
                    offset: self.offset,
                })
            }
            Some(_) => {}
        }
        let mantissa = self.read_i64(what)?;
        let exponent = self.read_i16(what)?;
        Ok(match exponent {
            EXPONENT_INF => f32::INFINITY,
            EXPONENT_NEG_INF => f32::NEG_INFINITY,
            e if e >= EXPONENT_NAN => f32::NAN,
            e => ldexp_f32(mantissa as f32, i32::from(e)),
        })
    }

    /// A container length (`unsigned long`), rejected if it exceeds `max` or if `len` elements
    /// of at least `min_element_bytes` each cannot fit in the rest of the data.
    pub fn read_len(
        &mut self,
        what: &'static str,
        min_element_bytes: usize,
        max: usize,
    ) -> Result<usize, DlibFormatError> {
        let offset = self.offset;
        let len = self.read_u64(what)?;
        let remaining = self.remaining();
        let fit = remaining / min_element_bytes.max(1);
        let limit = fit.min(max);
        if len > limit as u64 {
            return Err(DlibFormatError::LengthTooLarge {
                what,
                offset,
                len,
                max: limit as u64,
                remaining,
            });
        }
        Ok(len as usize)
    }
}

/// `x · 2^exp` rounded once to `f32`, like C's `ldexpf` (including overflow to ±∞ and gradual
/// underflow). `x` is an `f32`, so the product is exact in `f64` whenever it is representable.
fn ldexp_f32(x: f32, exp: i32) -> f32 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    // |x| < 2^64 for a converted i64 mantissa, so exponents beyond ±400 over- or underflow f32
    // for every non-zero x; clamping keeps the power of two representable in f64.
    let clamped = exp.clamp(-400, 400);
    let scaled = f64::from(x) * 2f64.powi(clamped / 2) * 2f64.powi(clamped - clamped / 2);
    scaled as f32
}

/// Serializer producing dlib's format, for exporting models trained here to dlib tools and for
/// building test models.
#[derive(Debug, Default)]
pub struct DlibWriter {
    bytes: Vec<u8>,
}

impl DlibWriter {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }

    fn write_magnitude(&mut self, magnitude: u64, negative: bool) {
        let le = magnitude.to_le_bytes();
        let count = le.iter().rposition(|&b| b != 0).map_or(1, |last| last + 1);
        self.bytes
            .push(count as u8 | if negative { 0x80 } else { 0 });
        self.bytes.extend_from_slice(&le[..count]);
    }

    pub fn write_u64(&mut self, value: u64) {
        self.write_magnitude(value, false);
    }

    pub fn write_i64(&mut self, value: i64) {
        self.write_magnitude(value.unsigned_abs(), value < 0);
    }

    pub fn write_i32(&mut self, value: i32) {
        self.write_i64(i64::from(value));
    }

    /// dlib's `float_details` conversion of a `float`: `frexp` mantissa scaled to 24 bits, then
    /// trailing zero bytes shifted out (at most 8 times) to keep the encoding short.
    pub fn write_f32(&mut self, value: f32) {
        let (mantissa, exponent): (i64, i16) = if value == f32::INFINITY {
            (0, EXPONENT_INF)
        } else if value == f32::NEG_INFINITY {
            (0, EXPONENT_NEG_INF)
        } else if value.is_nan() {
            (0, EXPONENT_NAN)
        } else {
            let (fraction, exp) = frexp_f32(value);
            let mut mantissa = (f64::from(fraction) * f64::from(1u32 << 24)) as i64;
            // A finite f32 has a binary exponent in [-149, 128], so this fits easily in i16.
            let mut exponent = (exp - 24) as i16;
            for _ in 0..8 {
                if mantissa & 0xFF != 0 {
                    break;
                }
                mantissa >>= 8;
                exponent += 8;
            }
            (mantissa, exponent)
        };
        self.write_i64(mantissa);
        self.write_i64(i64::from(exponent));
    }

    pub fn write_len(&mut self, len: usize) {
        self.write_u64(len as u64);
    }
}

/// C's `frexp` for a finite `f32`: `value = fraction · 2^exp` with `|fraction|` in [0.5, 1),
/// and (0, 0) for zero.
fn frexp_f32(value: f32) -> (f32, i32) {
    if value == 0.0 {
        return (value, 0);
    }
    let (normal, bias) = if value.is_subnormal() {
        (value * 2f32.powi(25), -25)
    } else {
        (value, 0)
    };
    let bits = normal.to_bits();
    let biased = ((bits >> 23) & 0xFF) as i32;
    let exp = biased - 126 + bias;
    let fraction = f32::from_bits((bits & 0x807F_FFFF) | (126 << 23));
    (fraction, exp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_round_trip_and_match_dlib_bytes() {
        let mut w = DlibWriter::new();
        w.write_i32(1);
        w.write_i64(-136);
        w.write_u64(0);
        w.write_u64(u64::MAX);
        let bytes = w.into_bytes();
        // dlib writes int 1 as 01 01 and long -136 as 81 88 (start of the 68-point model).
        assert_eq!(&bytes[..4], &[0x01, 0x01, 0x81, 0x88]);
        let mut r = DlibReader::new(&bytes);
        assert_eq!(r.read_i32("a").unwrap(), 1);
        assert_eq!(r.read_i64("b").unwrap(), -136);
        assert_eq!(r.read_u64("c").unwrap(), 0);
        assert_eq!(r.read_u64("d").unwrap(), u64::MAX);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn floats_round_trip_bit_exactly() {
        let values = [
            0.0f32,
            -0.0,
            1.0,
            -1.5,
            0.1,
            1e-40,
            f32::MIN_POSITIVE,
            f32::MAX,
            -123_456.79,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        let mut w = DlibWriter::new();
        for v in values {
            w.write_f32(v);
        }
        w.write_f32(f32::NAN);
        let bytes = w.into_bytes();
        let mut r = DlibReader::new(&bytes);
        for v in values {
            let got = r.read_f32("v").unwrap();
            // dlib's mantissa has no separate sign, so -0.0 comes back as +0.0 there too.
            if v == 0.0 {
                assert_eq!(got, 0.0);
            } else {
                assert_eq!(got.to_bits(), v.to_bits(), "{v}");
            }
        }
        assert!(r.read_f32("nan").unwrap().is_nan());
    }

    #[test]
    fn float_bytes_match_the_dlib_model_prefix() {
        // First element of the 68-point model's initial shape: mantissa 03 4d 38 f1, exponent 81 1d.
        let bytes = [0x03, 0x4d, 0x38, 0xf1, 0x81, 0x1d];
        let value = DlibReader::new(&bytes).read_f32("x").unwrap();
        let expected = 0x00f1_384d as f32 * 2f32.powi(-29);
        assert_eq!(value, expected);
        let mut w = DlibWriter::new();
        w.write_f32(value);
        assert_eq!(w.into_bytes(), bytes);
    }

    #[test]
    fn malformed_integers_are_errors() {
        let too_long = [0x09, 1, 2, 3, 4, 5, 6, 7, 8, 9];
        assert!(matches!(
            DlibReader::new(&too_long).read_u64("n"),
            Err(DlibFormatError::BadIntegerControl { byte: 0x09, .. })
        ));
        let signed_unsigned = [0x81, 0x01];
        assert!(DlibReader::new(&signed_unsigned).read_u64("n").is_err());
        let int_too_long = [0x05, 1, 2, 3, 4, 5];
        assert!(DlibReader::new(&int_too_long).read_i32("n").is_err());
        let truncated = [0x03, 1];
        assert!(matches!(
            DlibReader::new(&truncated).read_i64("n"),
            Err(DlibFormatError::UnexpectedEnd { .. })
        ));
        assert!(matches!(
            DlibReader::new(b"1.5 ").read_f32("f"),
            Err(DlibFormatError::AsciiFloat { .. })
        ));
    }

    #[test]
    fn lengths_are_capped_by_the_remaining_bytes() {
        let mut w = DlibWriter::new();
        w.write_len(1000);
        w.write_u64(7);
        let bytes = w.into_bytes();
        let err = DlibReader::new(&bytes).read_len("count", 2, usize::MAX);
        assert!(matches!(
            err,
            Err(DlibFormatError::LengthTooLarge { len: 1000, .. })
        ));
        let mut r = DlibReader::new(&bytes);
        assert!(r.read_len("count", 1, 10).is_err());
    }
}
