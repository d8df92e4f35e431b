//! The sealed media file: XChaCha20-Poly1305 in the STREAM construction (Hoang, Reyhanitabar,
//! Rogaway, Vizár, "Online Authenticated-Encryption and its Nonce-Reuse Misuse-Resistance",
//! CRYPTO 2015, section 7), so files of any size are sealed and opened in constant memory.
//!
//! ```text
//! "ABSEAL01" (8 bytes) ‖ nonce prefix P (19 random bytes) ‖ C₀ ‖ C₁ ‖ … ‖ Cₙ
//! Cᵢ = AEAD(key, nonce = P ‖ be32(i) ‖ last?, chunk i of 64 KiB plaintext)   (chunk + 16-byte tag)
//! ```
//!
//! The random prefix makes every file's nonces fresh (19 bytes: a collision is negligible
//! over any number of files a site will write); the counter orders the chunks and the last
//! flag marks the end, so reordering, dropping or truncating chunks fails authentication.
//! The magic keeps any file from starting with a JPEG or PNG signature.

use std::io::{self, BufRead, BufReader, Read, Write};

use chacha20poly1305::aead::{Aead, KeyInit};
use chacha20poly1305::{XChaCha20Poly1305, XNonce};
use rand::RngCore;
use sha2::{Digest, Sha256};

use super::media::MediaHash;

pub const MAGIC: &[u8; 8] = b"ABSEAL01";
const PREFIX_LEN: usize = 19;
const CHUNK: usize = 64 * 1024;
const TAG: usize = 16;

/// Why a sealed file did not open.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("{0}")]
    Io(#[from] io::Error),
    #[error("not a sealed media file (no ABSEAL01 header)")]
    NotSealed,
    #[error("authentication failed at chunk {chunk}: the file was altered, truncated or sealed with another key")]
    Tampered { chunk: u32 },
    #[error("the plaintext is larger than the limit of {limit} bytes")]
    TooLarge { limit: u64 },
}

fn nonce(prefix: &[u8; PREFIX_LEN], counter: u32, last: bool) -> XNonce {
    let mut bytes = [0u8; 24];
    bytes[..PREFIX_LEN].copy_from_slice(prefix);
    bytes[PREFIX_LEN..PREFIX_LEN + 4].copy_from_slice(&counter.to_be_bytes());
    bytes[23] = u8::from(last);
    XNonce::from(bytes)
}

/// Seals everything `source` yields into `sink`; returns the SHA-256 and length of the
/// plaintext (the content address is computed on the way, in one pass).
pub fn seal(
    key: &[u8; 32],
    mut source: impl Read,
    mut sink: impl Write,
) -> io::Result<(MediaHash, u64)> {
    let cipher = XChaCha20Poly1305::new(&(*key).into());
    let mut prefix = [0u8; PREFIX_LEN];
    rand::rng().fill_bytes(&mut prefix);
    sink.write_all(MAGIC)?;
    sink.write_all(&prefix)?;
    let mut hasher = Sha256::new();
    let mut total = 0u64;
    let mut current = vec![0u8; CHUNK];
    let mut filled = read_full(&mut source, &mut current)?;
    let mut counter = 0u32;
    loop {
        // Look one chunk ahead: the last chunk is the one after which the source is empty.
        let mut next = vec![0u8; CHUNK];
        let next_filled = if filled == CHUNK {
            read_full(&mut source, &mut next)?
        } else {
            0
        };
        let last = next_filled == 0;
        let plain = &current[..filled];
        hasher.update(plain);
        total += filled as u64;
        let sealed = cipher
            .encrypt(&nonce(&prefix, counter, last), plain)
            .map_err(|_| io::Error::other("XChaCha20-Poly1305 refused to seal a chunk"))?;
        sink.write_all(&sealed)?;
        if last {
            break;
        }
        counter = counter
            .checked_add(1)
            .ok_or_else(|| io::Error::other("media file too large to seal (2³² chunks)"))?;
        current = next;
        filled = next_filled;
    }
    Ok((MediaHash::from_digest(hasher.finalize().into()), total))
}

/// Opens a sealed stream, giving each authenticated plaintext chunk to `consume` in order.
/// Nothing unauthenticated is ever passed on. Stops with [`OpenError::TooLarge`] beyond
/// `limit` plaintext bytes.
pub fn open(
    key: &[u8; 32],
    source: impl Read,
    limit: u64,
    mut consume: impl FnMut(&[u8]),
) -> Result<u64, OpenError> {
    let cipher = XChaCha20Poly1305::new(&(*key).into());
    let mut reader = BufReader::with_capacity(CHUNK + TAG + 1, source);
    let mut header = [0u8; 8 + PREFIX_LEN];
    if read_full(&mut reader, &mut header)? != header.len() || &header[..8] != MAGIC {
        return Err(OpenError::NotSealed);
    }
    let mut prefix = [0u8; PREFIX_LEN];
    prefix.copy_from_slice(&header[8..]);
    let mut chunk = vec![0u8; CHUNK + TAG];
    let mut counter = 0u32;
    let mut total = 0u64;
    loop {
        let filled = read_full(&mut reader, &mut chunk)?;
        let last = filled < chunk.len() || reader.fill_buf()?.is_empty();
        let plain = cipher
            .decrypt(&nonce(&prefix, counter, last), &chunk[..filled])
            .map_err(|_| OpenError::Tampered { chunk: counter })?;
        total += plain.len() as u64;
        if total > limit {
            return Err(OpenError::TooLarge { limit });
        }
        consume(&plain);
        if last {
            return Ok(total);
        }
        counter = counter
            .checked_add(1)
            .ok_or(OpenError::Tampered { chunk: counter })?;
    }
}

/// Reads until `buffer` is full or the source ends; returns the bytes read.
fn read_full(source: &mut impl Read, buffer: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buffer.len() {
        match source.read(&mut buffer[filled..]) {
            Ok(0) => break,
            Ok(read) => filled += read,
            Err(error) if error.kind() == io::ErrorKind::Interrupted => {}
            Err(error) => return Err(error),
        }
    }
    Ok(filled)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open_all(key: &[u8; 32], sealed: &[u8]) -> Result<Vec<u8>, OpenError> {
        let mut plain = Vec::new();
        open(key, sealed, u64::MAX, |chunk| {
            plain.extend_from_slice(chunk)
        })?;
        Ok(plain)
    }

    #[test]
    fn round_trips_at_every_chunk_boundary() {
        let key = [7u8; 32];
        for len in [0, 1, CHUNK - 1, CHUNK, CHUNK + 1, 3 * CHUNK] {
            let plain: Vec<u8> = (0..len).map(|i| (i * 31 % 251) as u8).collect();
            let mut sealed = Vec::new();
            let (hash, size) = seal(&key, plain.as_slice(), &mut sealed).unwrap();
            assert_eq!((hash, size), (MediaHash::of_bytes(&plain), len as u64));
            let chunks = len.div_ceil(CHUNK).max(1);
            assert_eq!(
                sealed.len(),
                8 + PREFIX_LEN + len + chunks * TAG,
                "length {len}"
            );
            assert_eq!(open_all(&key, &sealed).unwrap(), plain, "length {len}");
        }
    }

    #[test]
    fn the_same_bytes_seal_differently_each_time() {
        let key = [1u8; 32];
        let (mut a, mut b) = (Vec::new(), Vec::new());
        seal(&key, &b"same frame"[..], &mut a).unwrap();
        seal(&key, &b"same frame"[..], &mut b).unwrap();
        assert_ne!(a, b, "a random nonce per file");
    }

    #[test]
    fn flipped_bits_truncation_and_another_key_fail_authentication() {
        let key = [9u8; 32];
        let plain = vec![0x42u8; 2 * CHUNK + 100];
        let mut sealed = Vec::new();
        seal(&key, plain.as_slice(), &mut sealed).unwrap();
        let mut flipped = sealed.clone();
        flipped[8 + PREFIX_LEN + CHUNK + 40] ^= 1;
        assert!(matches!(
            open_all(&key, &flipped),
            Err(OpenError::Tampered { chunk: 1 })
        ));
        // Cut exactly at a chunk boundary: the remaining chunk was not sealed as the last.
        let cut = &sealed[..8 + PREFIX_LEN + 2 * (CHUNK + TAG)];
        assert!(matches!(
            open_all(&key, cut),
            Err(OpenError::Tampered { chunk: 1 })
        ));
        assert!(matches!(
            open_all(&[8u8; 32], &sealed),
            Err(OpenError::Tampered { chunk: 0 })
        ));
        assert!(matches!(
            open_all(&key, b"\xff\xd8\xff\xe0 a jpeg"),
            Err(OpenError::NotSealed)
        ));
    }

    #[test]
    fn the_plaintext_limit_stops_reading() {
        let key = [3u8; 32];
        let mut sealed = Vec::new();
        seal(&key, &vec![0u8; 3 * CHUNK][..], &mut sealed).unwrap();
        let result = open(&key, sealed.as_slice(), CHUNK as u64, |_| {});
        assert!(matches!(result, Err(OpenError::TooLarge { .. })));
    }
}
