//! Row identifiers that stay unique when databases from several sites are merged.
//!
//! Integer autoincrement keys collide as soon as two booths exchange data, so every entity row
//! is keyed by a UUID version 7 (RFC 9562 §5.7): 48 bits of Unix milliseconds followed by 74
//! random bits. The time prefix keeps B-tree inserts local and lets ids sort by creation time;
//! the random part makes a collision between sites negligible (2⁻⁷⁴ per pair in the same ms).

use std::fmt;
use std::str::FromStr;

use rand::RngCore;

use super::error::StoreError;

/// A UUIDv7 row id, stored as its canonical 36-character lowercase text form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RowId(u128);

impl RowId {
    /// A fresh id for the current wall-clock time.
    pub fn new() -> Self {
        let millis = chrono::Utc::now().timestamp_millis().max(0) as u128;
        let mut random = [0u8; 16];
        rand::rng().fill_bytes(&mut random);
        Self::from_parts(millis, u128::from_be_bytes(random))
    }

    fn from_parts(millis: u128, random: u128) -> Self {
        let time = (millis & 0xFFFF_FFFF_FFFF) << 80;
        let version = 0x7u128 << 76;
        let rand_a = ((random >> 64) & 0xFFF) << 64;
        let variant = 0b10u128 << 62;
        let rand_b = random & 0x3FFF_FFFF_FFFF_FFFF;
        Self(time | version | rand_a | variant | rand_b)
    }

    /// Unix milliseconds encoded in the id.
    pub fn timestamp_millis(&self) -> u64 {
        (self.0 >> 80) as u64
    }
}

impl Default for RowId {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Display for RowId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        write!(
            f,
            "{:08x}-{:04x}-{:04x}-{:04x}-{:012x}",
            (v >> 96) as u32,
            (v >> 80) as u16,
            (v >> 64) as u16,
            (v >> 48) as u16,
            v & 0xFFFF_FFFF_FFFF
        )
    }
}

impl FromStr for RowId {
    type Err = StoreError;

    /// Accepts only the canonical hyphenated form, so every id in the database compares
    /// equal as text exactly when it is equal as a value.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let invalid = || StoreError::InvalidId {
            text: text.chars().take(64).collect(),
        };
        let bytes = text.as_bytes();
        if bytes.len() != 36 {
            return Err(invalid());
        }
        let mut value: u128 = 0;
        for (index, &byte) in bytes.iter().enumerate() {
            if matches!(index, 8 | 13 | 18 | 23) {
                if byte != b'-' {
                    return Err(invalid());
                }
                continue;
            }
            let digit = match byte {
                b'0'..=b'9' => byte - b'0',
                b'a'..=b'f' => byte - b'a' + 10,
                _ => return Err(invalid()),
            };
            value = (value << 4) | u128::from(digit);
        }
        Ok(Self(value))
    }
}

impl serde::Serialize for RowId {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for RowId {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl rusqlite::ToSql for RowId {
    fn to_sql(&self) -> rusqlite::Result<rusqlite::types::ToSqlOutput<'_>> {
        Ok(rusqlite::types::ToSqlOutput::from(self.to_string()))
    }
}

impl rusqlite::types::FromSql for RowId {
    fn column_result(value: rusqlite::types::ValueRef<'_>) -> rusqlite::types::FromSqlResult<Self> {
        let text = value.as_str()?;
        text.parse()
            .map_err(|error: StoreError| rusqlite::types::FromSqlError::Other(Box::new(error)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_form_round_trips_and_has_version_and_variant() {
        let id = RowId::new();
        let text = id.to_string();
        assert_eq!(text.len(), 36);
        assert_eq!(&text[14..15], "7", "version nibble in {text}");
        assert!(
            matches!(&text[19..20], "8" | "9" | "a" | "b"),
            "variant in {text}"
        );
        assert_eq!(text.parse::<RowId>().unwrap(), id);
    }

    #[test]
    fn timestamp_prefix_orders_ids_by_creation_time() {
        let earlier = RowId::from_parts(1_000, u128::MAX);
        let later = RowId::from_parts(1_001, 0);
        assert!(earlier < later);
        assert!(earlier.to_string() < later.to_string());
        assert_eq!(later.timestamp_millis(), 1_001);
    }

    #[test]
    fn malformed_text_is_rejected() {
        for text in [
            "",
            "0190f1c2-7d3e-7abc-8def-0123456789a",
            "0190f1c2-7d3e-7abc-8def-0123456789AB",
            "0190f1c2_7d3e-7abc-8def-0123456789ab",
            "0190f1c2-7d3e-7abc-8def-0123456789ag",
        ] {
            assert!(text.parse::<RowId>().is_err(), "{text:?} accepted");
        }
    }

    #[test]
    fn ten_thousand_fresh_ids_are_distinct() {
        let ids: std::collections::HashSet<RowId> = (0..10_000).map(|_| RowId::new()).collect();
        assert_eq!(ids.len(), 10_000);
    }
}
