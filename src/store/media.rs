//! Content-addressed media files under `<data-dir>/media/`.
//!
//! A file's name is the SHA-256 of its bytes (`media/ab/cdef…`, the first two hex digits as a
//! fan-out directory so no directory grows beyond a few thousand entries). This makes files
//! immutable by construction, deduplicates identical frames, lets `db check` detect silent
//! corruption, and lets sites exchange media without renaming. Files are written atomically
//! (temporary file in the same directory, write, fsync, rename, fsync directory) and always
//! *before* the database row that refers to them is committed, so a crash can leave at worst
//! an orphaned file, never a row pointing at a missing or half-written file.
//!
//! In an encrypted data directory (issue 11) the store is *sealed*: each file holds the
//! XChaCha20-Poly1305 STREAM of its bytes ([`super::sealed`]) under a random nonce, and its
//! name is the keyed hash HMAC-SHA256(name key, SHA-256 of the bytes) rather than the plain
//! digest, so neither a file's content nor its name reveals anything (a plain digest would
//! let anyone holding a copy of a photo confirm that it is stored). Rows keep the plain
//! SHA-256 (inside the encrypted database), so the content address, deduplication and the
//! API are the same in both modes; every reader goes through [`MediaStore::read`], never
//! through the file.

use std::fmt;
use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use rand::RngCore;
use sha2::{Digest, Sha256};

use super::error::StoreError;
use super::keys::{hmac_sha256, MediaKeys};
use super::sealed;

/// Largest media file [`MediaStore::read`] loads into memory. Colour frames are a few MB and
/// depth frames about 1 MB; a fused scan or a model file stays well below this bound, which
/// exists so a damaged or hostile file cannot exhaust memory.
pub const MAX_MEDIA_READ_BYTES: u64 = 1 << 30;

/// Prefix of temporary files; never a valid content name, so `db check` can tell them apart.
const TEMP_PREFIX: &str = ".tmp-";

/// A SHA-256 digest, displayed and stored as 64 lowercase hex digits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MediaHash([u8; 32]);

impl MediaHash {
    pub(crate) fn from_digest(digest: [u8; 32]) -> Self {
        Self(digest)
    }

    pub fn of_bytes(bytes: &[u8]) -> Self {
        Self(Sha256::digest(bytes).into())
    }

    /// Hashes a reader in fixed-size chunks, so hashing never allocates the whole file.
    pub fn of_reader(mut reader: impl Read) -> io::Result<(Self, u64)> {
        let mut hasher = Sha256::new();
        let mut buffer = vec![0u8; 64 * 1024];
        let mut total = 0u64;
        loop {
            let read = reader.read(&mut buffer)?;
            if read == 0 {
                break;
            }
            hasher.update(&buffer[..read]);
            total += read as u64;
        }
        Ok((Self(hasher.finalize().into()), total))
    }
}

impl fmt::Display for MediaHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for byte in self.0 {
            write!(f, "{byte:02x}")?;
        }
        Ok(())
    }
}

impl FromStr for MediaHash {
    type Err = StoreError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let invalid = || StoreError::Invalid {
            field: "media sha256".into(),
            reason: format!(
                "{:?} is not 64 lowercase hex digits",
                text.chars().take(80).collect::<String>()
            ),
        };
        let bytes = text.as_bytes();
        if bytes.len() != 64 {
            return Err(invalid());
        }
        let mut digest = [0u8; 32];
        for (index, pair) in bytes.chunks_exact(2).enumerate() {
            let nibble = |byte: u8| match byte {
                b'0'..=b'9' => Some(byte - b'0'),
                b'a'..=b'f' => Some(byte - b'a' + 10),
                _ => None,
            };
            match (nibble(pair[0]), nibble(pair[1])) {
                (Some(high), Some(low)) => digest[index] = (high << 4) | low,
                _ => return Err(invalid()),
            }
        }
        Ok(Self(digest))
    }
}

impl serde::Serialize for MediaHash {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for MediaHash {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        String::deserialize(deserializer)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

impl rusqlite::ToSql for MediaHash {
    fn to_sql(&self) -> rusqlite::Result<rusqlite::types::ToSqlOutput<'_>> {
        Ok(rusqlite::types::ToSqlOutput::from(self.to_string()))
    }
}

impl rusqlite::types::FromSql for MediaHash {
    fn column_result(value: rusqlite::types::ValueRef<'_>) -> rusqlite::types::FromSqlResult<Self> {
        value
            .as_str()?
            .parse()
            .map_err(|error: StoreError| rusqlite::types::FromSqlError::Other(Box::new(error)))
    }
}

/// State of one expected media file on disk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileState {
    Intact,
    Missing,
    /// The file exists but its bytes hash to something else (bit rot, tampering, truncation).
    Corrupt {
        actual: MediaHash,
    },
    /// A sealed file whose authentication failed: altered, truncated or not sealed by this
    /// site's key.
    Tampered {
        reason: String,
    },
}

/// An entry found under `media/` while scanning.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MediaEntry {
    /// A correctly named content file. `hash` is the digest it is named by: the content's
    /// SHA-256 in a plain store, its keyed hash in a sealed one ([`MediaStore::name_of`]).
    Content { hash: MediaHash, path: PathBuf },
    /// A leftover temporary file from an interrupted write.
    Temporary { path: PathBuf },
    /// Anything else: not written by the store.
    Foreign { path: PathBuf },
}

/// The `media/` directory.
#[derive(Debug, Clone)]
pub struct MediaStore {
    dir: PathBuf,
    /// `Some` for a sealed store (module documentation).
    keys: Option<MediaKeys>,
}

impl MediaStore {
    /// A plain store: files hold the bytes and are named by their SHA-256.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            keys: None,
        }
    }

    /// A sealed store (module documentation).
    pub fn sealed(dir: impl Into<PathBuf>, keys: MediaKeys) -> Self {
        Self {
            dir: dir.into(),
            keys: Some(keys),
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn is_sealed(&self) -> bool {
        self.keys.is_some()
    }

    /// The digest the file of `hash` is named by: `hash` itself in a plain store, the keyed
    /// hash in a sealed one.
    pub fn name_of(&self, hash: &MediaHash) -> MediaHash {
        match &self.keys {
            None => *hash,
            Some(keys) => MediaHash(hmac_sha256(&keys.names, &hash.0)),
        }
    }

    /// `media/ab/cdef…` for a file named by the digest `abcdef…` ([`MediaStore::name_of`]).
    pub fn path_of(&self, hash: &MediaHash) -> PathBuf {
        let hex = self.name_of(hash).to_string();
        self.dir.join(&hex[..2]).join(&hex[2..])
    }

    /// Stores `bytes` under their hash and returns it. Idempotent: if an intact file with that
    /// hash exists it is kept; a corrupt one is replaced, which repairs it.
    pub fn put(&self, bytes: &[u8]) -> Result<MediaHash, StoreError> {
        let hash = MediaHash::of_bytes(bytes);
        if self.state(&hash)? == FileState::Intact {
            return Ok(hash);
        }
        let target = self.path_of(&hash);
        let parent = self.ensure_fan_out_dir(&target)?;
        let (temp_path, mut file) = create_temp_file(&parent)?;
        let content = match &self.keys {
            None => file.write_all(bytes),
            Some(keys) => sealed::seal(&keys.seal, bytes, &mut file).map(|_| ()),
        };
        let written = content
            .and_then(|()| file.sync_all())
            .map_err(|source| StoreError::io(&temp_path, "write media file", source));
        if let Err(error) = written {
            let _ = fs::remove_file(&temp_path);
            return Err(error);
        }
        drop(file);
        self.install(&temp_path, &target, &parent)?;
        Ok(hash)
    }

    /// Copies an external file into the store, hashing while copying (constant memory).
    pub fn put_file(&self, source_path: &Path) -> Result<(MediaHash, u64), StoreError> {
        let mut source = File::open(source_path)
            .map_err(|source| StoreError::io(source_path, "open media source", source))?;
        fs::create_dir_all(&self.dir)
            .map_err(|source| StoreError::io(&self.dir, "create directory", source))?;
        let (temp_path, file) = create_temp_file(&self.dir)?;
        let copied = (|| -> io::Result<(MediaHash, u64)> {
            if let Some(keys) = &self.keys {
                let mut writer = io::BufWriter::new(file);
                let result = sealed::seal(&keys.seal, &mut source, &mut writer)?;
                let file = writer.into_inner().map_err(|error| error.into_error())?;
                file.sync_all()?;
                return Ok(result);
            }
            let mut tee = HashingWriter {
                inner: file,
                hasher: Sha256::new(),
                written: 0,
            };
            io::copy(&mut source, &mut tee)?;
            tee.inner.sync_all()?;
            Ok((MediaHash(tee.hasher.finalize().into()), tee.written))
        })();
        let (hash, size) = match copied {
            Ok(result) => result,
            Err(source) => {
                let _ = fs::remove_file(&temp_path);
                return Err(StoreError::io(source_path, "copy media source", source));
            }
        };
        if self.state(&hash)? == FileState::Intact {
            let _ = fs::remove_file(&temp_path);
            return Ok((hash, size));
        }
        let target = self.path_of(&hash);
        let parent = self.ensure_fan_out_dir(&target)?;
        self.install(&temp_path, &target, &parent)?;
        sync_dir(&self.dir)?;
        Ok((hash, size))
    }

    /// Reads a file and verifies its hash; refuses files above [`MAX_MEDIA_READ_BYTES`].
    pub fn read(&self, hash: &MediaHash) -> Result<Vec<u8>, StoreError> {
        let path = self.path_of(hash);
        let file =
            File::open(&path).map_err(|source| StoreError::io(&path, "open media file", source))?;
        if let Some(keys) = &self.keys {
            let mut bytes = Vec::new();
            sealed::open(&keys.seal, file, MAX_MEDIA_READ_BYTES, |chunk| {
                bytes.extend_from_slice(chunk)
            })
            .map_err(|error| open_error(&path, hash, error))?;
            let actual = MediaHash::of_bytes(&bytes);
            if actual != *hash {
                return Err(StoreError::MediaHashMismatch {
                    path,
                    expected: hash.to_string(),
                    actual: actual.to_string(),
                });
            }
            return Ok(bytes);
        }
        let size = file
            .metadata()
            .map_err(|source| StoreError::io(&path, "stat media file", source))?
            .len();
        if size > MAX_MEDIA_READ_BYTES {
            return Err(StoreError::MediaTooLarge {
                sha256: hash.to_string(),
                size,
                limit: MAX_MEDIA_READ_BYTES,
            });
        }
        let mut bytes = Vec::with_capacity(size as usize);
        file.take(MAX_MEDIA_READ_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|source| StoreError::io(&path, "read media file", source))?;
        let actual = MediaHash::of_bytes(&bytes);
        if actual != *hash {
            return Err(StoreError::MediaHashMismatch {
                path,
                expected: hash.to_string(),
                actual: actual.to_string(),
            });
        }
        Ok(bytes)
    }

    /// Whether the file for `hash` exists and holds exactly the bytes with that hash (for a
    /// sealed file: authenticates, then hashes the plaintext, in constant memory).
    pub fn state(&self, hash: &MediaHash) -> Result<FileState, StoreError> {
        let path = self.path_of(hash);
        let file = match File::open(&path) {
            Ok(file) => file,
            Err(error) if error.kind() == io::ErrorKind::NotFound => return Ok(FileState::Missing),
            Err(source) => return Err(StoreError::io(&path, "open media file", source)),
        };
        if let Some(keys) = &self.keys {
            let mut hasher = Sha256::new();
            return match sealed::open(&keys.seal, file, u64::MAX, |chunk| hasher.update(chunk)) {
                Ok(_) => {
                    let actual = MediaHash(hasher.finalize().into());
                    Ok(if actual == *hash {
                        FileState::Intact
                    } else {
                        FileState::Corrupt { actual }
                    })
                }
                Err(sealed::OpenError::Io(source)) => {
                    Err(StoreError::io(&path, "read media file", source))
                }
                Err(error) => Ok(FileState::Tampered {
                    reason: error.to_string(),
                }),
            };
        }
        let (actual, _) = MediaHash::of_reader(file)
            .map_err(|source| StoreError::io(&path, "read media file", source))?;
        Ok(if actual == *hash {
            FileState::Intact
        } else {
            FileState::Corrupt { actual }
        })
    }

    /// Every entry under `media/`, classified. A missing `media/` directory is empty.
    pub fn scan(&self) -> Result<Vec<MediaEntry>, StoreError> {
        let mut entries = Vec::new();
        let top = match fs::read_dir(&self.dir) {
            Ok(top) => top,
            Err(error) if error.kind() == io::ErrorKind::NotFound => return Ok(entries),
            Err(source) => return Err(StoreError::io(&self.dir, "list directory", source)),
        };
        for entry in top {
            let entry =
                entry.map_err(|source| StoreError::io(&self.dir, "list directory", source))?;
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            let is_dir = entry
                .file_type()
                .map_err(|source| StoreError::io(&path, "stat", source))?
                .is_dir();
            if !is_dir {
                entries.push(classify_stray(path, &name));
                continue;
            }
            let is_fan_out = name.len() == 2
                && name
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
            if !is_fan_out {
                entries.push(MediaEntry::Foreign { path });
                continue;
            }
            let inner = fs::read_dir(&path)
                .map_err(|source| StoreError::io(&path, "list directory", source))?;
            for file in inner {
                let file =
                    file.map_err(|source| StoreError::io(&path, "list directory", source))?;
                let file_name = file.file_name().to_string_lossy().into_owned();
                let file_path = file.path();
                match format!("{name}{file_name}").parse::<MediaHash>() {
                    Ok(hash) => entries.push(MediaEntry::Content {
                        hash,
                        path: file_path,
                    }),
                    Err(_) => entries.push(classify_stray(file_path, &file_name)),
                }
            }
        }
        entries.sort_by(|a, b| entry_path(a).cmp(entry_path(b)));
        Ok(entries)
    }

    /// Creates `media/ab/` when needed and makes its directory entry durable.
    fn ensure_fan_out_dir(&self, target: &Path) -> Result<PathBuf, StoreError> {
        let parent = target.parent().unwrap_or(&self.dir).to_path_buf();
        if !parent.is_dir() {
            fs::create_dir_all(&parent)
                .map_err(|source| StoreError::io(&parent, "create directory", source))?;
            sync_dir(&self.dir)?;
        }
        Ok(parent)
    }

    /// Renames a fully synced temporary file onto its content name and syncs the directory,
    /// so after return the file survives a power cut. Content files are made read-only: they
    /// are immutable by design and this guards against accidental edits.
    fn install(&self, temp_path: &Path, target: &Path, parent: &Path) -> Result<(), StoreError> {
        set_read_only(temp_path)?;
        if let Err(source) = fs::rename(temp_path, target) {
            let _ = fs::remove_file(temp_path);
            return Err(StoreError::io(
                target,
                "rename media file into place",
                source,
            ));
        }
        sync_dir(parent)
    }
}

/// A sealed file that did not open, as a store error naming the file.
fn open_error(path: &Path, hash: &MediaHash, error: sealed::OpenError) -> StoreError {
    match error {
        sealed::OpenError::Io(source) => StoreError::io(path, "read media file", source),
        sealed::OpenError::TooLarge { limit } => StoreError::MediaTooLarge {
            sha256: hash.to_string(),
            size: limit + 1,
            limit,
        },
        other => StoreError::MediaTampered {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    }
}

fn classify_stray(path: PathBuf, name: &str) -> MediaEntry {
    if name.starts_with(TEMP_PREFIX) {
        MediaEntry::Temporary { path }
    } else {
        MediaEntry::Foreign { path }
    }
}

fn entry_path(entry: &MediaEntry) -> &Path {
    match entry {
        MediaEntry::Content { path, .. }
        | MediaEntry::Temporary { path }
        | MediaEntry::Foreign { path } => path,
    }
}

fn create_temp_file(dir: &Path) -> Result<(PathBuf, File), StoreError> {
    let mut random = [0u8; 8];
    rand::rng().fill_bytes(&mut random);
    let name = format!("{TEMP_PREFIX}{}", u64::from_be_bytes(random));
    let path = dir.join(name);
    let file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&path)
        .map_err(|source| StoreError::io(&path, "create temporary media file", source))?;
    Ok((path, file))
}

fn set_read_only(path: &Path) -> Result<(), StoreError> {
    let mut permissions = fs::metadata(path)
        .map_err(|source| StoreError::io(path, "stat media file", source))?
        .permissions();
    permissions.set_readonly(true);
    fs::set_permissions(path, permissions)
        .map_err(|source| StoreError::io(path, "make media file read-only", source))
}

/// fsync on a directory makes a rename or a new entry in it durable (POSIX leaves this to
/// the application; ext4 and xfs need it for the new name to survive a power cut).
pub(crate) fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|handle| handle.sync_all())
        .map_err(|source| StoreError::io(dir, "sync directory", source))
}

struct HashingWriter {
    inner: File,
    hasher: Sha256,
    written: u64,
}

impl Write for HashingWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let written = self.inner.write(buf)?;
        self.hasher.update(&buf[..written]);
        self.written += written as u64;
        Ok(written)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_abc_matches_fips_180_2_example() {
        assert_eq!(
            MediaHash::of_bytes(b"abc").to_string(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn hash_text_round_trips_and_rejects_uppercase() {
        let hash = MediaHash::of_bytes(b"frame");
        assert_eq!(hash.to_string().parse::<MediaHash>().unwrap(), hash);
        assert!(hash
            .to_string()
            .to_uppercase()
            .parse::<MediaHash>()
            .is_err());
        assert!("abc".parse::<MediaHash>().is_err());
    }

    #[test]
    fn put_is_content_addressed_deduplicated_and_readable() {
        let dir = tempfile::tempdir().unwrap();
        let media = MediaStore::new(dir.path().join("media"));
        let first = media.put(b"frontal frame").unwrap();
        let second = media.put(b"frontal frame").unwrap();
        assert_eq!(first, second);
        let hex = first.to_string();
        assert_eq!(
            media.path_of(&first),
            dir.path().join("media").join(&hex[..2]).join(&hex[2..])
        );
        assert_eq!(media.read(&first).unwrap(), b"frontal frame");
        let contents: Vec<_> = media.scan().unwrap();
        assert_eq!(
            contents,
            vec![MediaEntry::Content {
                hash: first,
                path: media.path_of(&first)
            }]
        );
    }

    #[test]
    fn put_file_streams_an_external_file() {
        let dir = tempfile::tempdir().unwrap();
        let source = dir.path().join("scan.bin");
        let bytes: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
        fs::write(&source, &bytes).unwrap();
        let media = MediaStore::new(dir.path().join("media"));
        let (hash, size) = media.put_file(&source).unwrap();
        assert_eq!(hash, MediaHash::of_bytes(&bytes));
        assert_eq!(size, bytes.len() as u64);
        assert_eq!(media.read(&hash).unwrap(), bytes);
        assert!(media
            .scan()
            .unwrap()
            .iter()
            .all(|entry| matches!(entry, MediaEntry::Content { .. })));
    }

    #[test]
    fn corruption_is_detected_and_repaired_by_a_new_put() {
        let dir = tempfile::tempdir().unwrap();
        let media = MediaStore::new(dir.path().join("media"));
        let hash = media.put(b"profile frame").unwrap();
        let path = media.path_of(&hash);
        let mut permissions = fs::metadata(&path).unwrap().permissions();
        assert!(permissions.readonly());
        #[allow(clippy::permissions_set_readonly_false)]
        permissions.set_readonly(false);
        fs::set_permissions(&path, permissions).unwrap();
        fs::write(&path, b"profile frame, edited").unwrap();
        assert_eq!(
            media.state(&hash).unwrap(),
            FileState::Corrupt {
                actual: MediaHash::of_bytes(b"profile frame, edited")
            }
        );
        assert!(matches!(
            media.read(&hash),
            Err(StoreError::MediaHashMismatch { .. })
        ));
        media.put(b"profile frame").unwrap();
        assert_eq!(media.state(&hash).unwrap(), FileState::Intact);
        fs::remove_file(&path).unwrap();
        assert_eq!(media.state(&hash).unwrap(), FileState::Missing);
    }

    #[test]
    fn scan_classifies_temporary_and_foreign_files() {
        let dir = tempfile::tempdir().unwrap();
        let media = MediaStore::new(dir.path().join("media"));
        let hash = media.put(b"x").unwrap();
        let fan_out = media.path_of(&hash).parent().unwrap().to_path_buf();
        fs::write(fan_out.join(".tmp-123"), b"half").unwrap();
        fs::write(media.dir().join("notes.txt"), b"?").unwrap();
        let entries = media.scan().unwrap();
        assert_eq!(entries.len(), 3);
        assert!(entries.contains(&MediaEntry::Temporary {
            path: fan_out.join(".tmp-123")
        }));
        assert!(entries.contains(&MediaEntry::Foreign {
            path: media.dir().join("notes.txt")
        }));
    }
}
