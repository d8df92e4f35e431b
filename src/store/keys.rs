//! The site's keys: one random data key, wrapped by a key derived from the site passphrase.
//!
//! ```text
//! passphrase ──Argon2id(salt, m, t, p)──▶ wrapping key ──XChaCha20-Poly1305──▶ data key (32 random bytes)
//! data key ──HMAC-SHA256("…database")──▶ SQLCipher raw key
//!          ──HMAC-SHA256("…media")─────▶ media AEAD key (sealed)
//!          ──HMAC-SHA256("…names")─────▶ media name key (keyed content addresses)
//! ```
//!
//! The wrapped data key lives in `<data-dir>/airway-booth.keys` (JSON), beside the database
//! it opens. Changing the passphrase rewraps the same data key (a new salt and nonce), so no
//! byte of the database or of the media is re-encrypted; a wrong passphrase fails the AEAD tag
//! and nothing is written. Subkeys are derived with HMAC (RFC 2104) as a pseudo-random
//! function keyed by the data key, one label per use, so no key serves two algorithms.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use chacha20poly1305::aead::{Aead, KeyInit, Payload};
use chacha20poly1305::{XChaCha20Poly1305, XNonce};
use rand::RngCore;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::error::StoreError;
use super::media::sync_dir;

/// File name of the key envelope inside the data directory.
pub const KEYS_FILE: &str = "airway-booth.keys";

const FORMAT: &str = "airway-booth site key v1";

/// Argon2id cost for the passphrase: 64 MiB, 3 passes, one lane (RFC 9106 section 4's second
/// recommended option for memory-constrained uses). It is paid once per start-up.
const WRAP_M_COST_KIB: u32 = 64 * 1024;
const WRAP_T_COST: u32 = 3;
const WRAP_P_COST: u32 = 1;

/// Bounds on the costs read back from a key file, so a damaged or hostile file cannot make
/// start-up allocate gigabytes or spin for hours.
const MAX_M_COST_KIB: u32 = 1024 * 1024;
const MAX_T_COST: u32 = 16;
const MAX_P_COST: u32 = 8;

/// Shortest site passphrase accepted when one is set.
pub const MIN_PASSPHRASE_CHARS: usize = 8;

/// HMAC-SHA256 (RFC 2104): `H((K ⊕ opad) ‖ H((K ⊕ ipad) ‖ m))` with the key zero-padded to
/// the 64-byte block (keys longer than a block are hashed first).
pub fn hmac_sha256(key: &[u8], message: &[u8]) -> [u8; 32] {
    let mut block = [0u8; 64];
    if key.len() > 64 {
        block[..32].copy_from_slice(&Sha256::digest(key));
    } else {
        block[..key.len()].copy_from_slice(key);
    }
    let mut inner = Sha256::new();
    inner.update(block.map(|byte| byte ^ 0x36));
    inner.update(message);
    let mut outer = Sha256::new();
    outer.update(block.map(|byte| byte ^ 0x5c));
    outer.update(inner.finalize());
    outer.finalize().into()
}

/// The keys derived from the unwrapped data key. Never serialised, never printed.
#[derive(Clone, PartialEq, Eq)]
pub struct SiteKeys {
    database: [u8; 32],
    media: MediaKeys,
}

/// The two media keys: the AEAD key of sealed files and the key of their names.
#[derive(Clone, PartialEq, Eq)]
pub struct MediaKeys {
    pub(crate) seal: [u8; 32],
    pub(crate) names: [u8; 32],
}

impl std::fmt::Debug for SiteKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SiteKeys(..)")
    }
}

impl std::fmt::Debug for MediaKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MediaKeys(..)")
    }
}

impl SiteKeys {
    fn derive(data_key: &[u8; 32]) -> Self {
        SiteKeys {
            database: hmac_sha256(data_key, b"airway-booth database"),
            media: MediaKeys {
                seal: hmac_sha256(data_key, b"airway-booth media"),
                names: hmac_sha256(data_key, b"airway-booth media names"),
            },
        }
    }

    /// The SQLCipher key as a `PRAGMA key` value: a raw 256-bit key (`x'…'`), so SQLCipher
    /// skips its own PBKDF2 (the passphrase was already stretched by Argon2id).
    pub(crate) fn sqlcipher_pragma(&self) -> String {
        format!("x'{}'", hex(&self.database))
    }

    pub fn media(&self) -> &MediaKeys {
        &self.media
    }
}

/// The JSON of `airway-booth.keys`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Envelope {
    format: String,
    kdf: String,
    m_cost_kib: u32,
    t_cost: u32,
    p_cost: u32,
    salt: String,
    aead: String,
    nonce: String,
    wrapped_key: String,
}

/// Where the key envelope of the data directory rooted at `root` lives.
pub fn keys_path(root: &Path) -> PathBuf {
    root.join(KEYS_FILE)
}

/// Creates the envelope of a new encrypted data directory with a fresh random data key.
/// Refuses to overwrite an existing envelope (that would orphan every encrypted byte).
pub fn create(root: &Path, passphrase: &str) -> Result<SiteKeys, StoreError> {
    create_at(&keys_path(root), passphrase)
}

/// [`create`] at an explicit path (`db migrate --encrypt` writes the envelope aside first).
pub(crate) fn create_at(path: &Path, passphrase: &str) -> Result<SiteKeys, StoreError> {
    let path = path.to_path_buf();
    if path.exists() {
        return Err(StoreError::Invalid {
            field: "site key".into(),
            reason: format!("{} already exists", path.display()),
        });
    }
    check_passphrase(passphrase)?;
    let mut data_key = [0u8; 32];
    rand::rng().fill_bytes(&mut data_key);
    write_envelope(&path, &wrap(&data_key, passphrase, &path)?)?;
    Ok(SiteKeys::derive(&data_key))
}

/// Unwraps the data key with `passphrase`. A wrong passphrase is reported as such and
/// nothing is written.
pub fn unlock(root: &Path, passphrase: &str) -> Result<SiteKeys, StoreError> {
    let path = keys_path(root);
    let envelope = read_envelope(&path)?;
    Ok(SiteKeys::derive(&unwrap(&envelope, passphrase, &path)?))
}

/// Rewraps the data key under `new` after checking `old`; the data are not touched. The new
/// envelope replaces the old one atomically (a crash leaves one or the other, both valid).
pub fn change_passphrase(root: &Path, old: &str, new: &str) -> Result<(), StoreError> {
    check_passphrase(new)?;
    let path = keys_path(root);
    let envelope = read_envelope(&path)?;
    let data_key = unwrap(&envelope, old, &path)?;
    write_envelope(&path, &wrap(&data_key, new, &path)?)
}

/// Copies the envelope next to a backup (`FILE.keys`), so the backup opens with the site
/// passphrase wherever it is restored.
pub fn copy_envelope(root: &Path, target: &Path) -> Result<(), StoreError> {
    let source = keys_path(root);
    let envelope = read_envelope(&source)?;
    write_envelope(target, &envelope)
}

fn check_passphrase(passphrase: &str) -> Result<(), StoreError> {
    if passphrase.chars().count() < MIN_PASSPHRASE_CHARS {
        return Err(StoreError::Invalid {
            field: "site passphrase".into(),
            reason: format!("must have at least {MIN_PASSPHRASE_CHARS} characters"),
        });
    }
    Ok(())
}

fn wrapping_key(
    passphrase: &str,
    salt: &[u8],
    (m, t, p): (u32, u32, u32),
    path: &Path,
) -> Result<[u8; 32], StoreError> {
    let params = argon2::Params::new(m, t, p, Some(32)).map_err(|error| StoreError::Crypto {
        path: path.to_path_buf(),
        reason: format!("Argon2id parameters m={m} KiB t={t} p={p}: {error}"),
    })?;
    let argon = argon2::Argon2::new(argon2::Algorithm::Argon2id, argon2::Version::V0x13, params);
    let mut key = [0u8; 32];
    argon
        .hash_password_into(passphrase.as_bytes(), salt, &mut key)
        .map_err(|error| StoreError::Crypto {
            path: path.to_path_buf(),
            reason: format!("Argon2id: {error}"),
        })?;
    Ok(key)
}

fn wrap(data_key: &[u8; 32], passphrase: &str, path: &Path) -> Result<Envelope, StoreError> {
    let mut salt = [0u8; 16];
    let mut nonce = [0u8; 24];
    rand::rng().fill_bytes(&mut salt);
    rand::rng().fill_bytes(&mut nonce);
    let costs = (WRAP_M_COST_KIB, WRAP_T_COST, WRAP_P_COST);
    let key = wrapping_key(passphrase, &salt, costs, path)?;
    let cipher = XChaCha20Poly1305::new(&key.into());
    let wrapped = cipher
        .encrypt(
            &XNonce::from(nonce),
            Payload {
                msg: data_key,
                aad: FORMAT.as_bytes(),
            },
        )
        .map_err(|_| StoreError::Crypto {
            path: path.to_path_buf(),
            reason: "cannot wrap the data key".into(),
        })?;
    Ok(Envelope {
        format: FORMAT.into(),
        kdf: "argon2id".into(),
        m_cost_kib: costs.0,
        t_cost: costs.1,
        p_cost: costs.2,
        salt: hex(&salt),
        aead: "xchacha20poly1305".into(),
        nonce: hex(&nonce),
        wrapped_key: hex(&wrapped),
    })
}

fn unwrap(envelope: &Envelope, passphrase: &str, path: &Path) -> Result<[u8; 32], StoreError> {
    let bad = |reason: String| StoreError::Crypto {
        path: path.to_path_buf(),
        reason,
    };
    if envelope.format != FORMAT
        || envelope.kdf != "argon2id"
        || envelope.aead != "xchacha20poly1305"
    {
        return Err(bad(format!(
            "unknown key format {:?} ({}, {})",
            envelope.format, envelope.kdf, envelope.aead
        )));
    }
    if envelope.m_cost_kib > MAX_M_COST_KIB
        || envelope.t_cost > MAX_T_COST
        || envelope.p_cost == 0
        || envelope.p_cost > MAX_P_COST
    {
        return Err(bad(format!(
            "Argon2id costs m={} KiB t={} p={} are beyond the accepted bounds",
            envelope.m_cost_kib, envelope.t_cost, envelope.p_cost
        )));
    }
    let salt = unhex(&envelope.salt).ok_or_else(|| bad("field salt is not hex".into()))?;
    let nonce: [u8; 24] = unhex(&envelope.nonce)
        .and_then(|bytes| bytes.try_into().ok())
        .ok_or_else(|| bad("field nonce is not 24 hex bytes".into()))?;
    let wrapped =
        unhex(&envelope.wrapped_key).ok_or_else(|| bad("field wrapped_key is not hex".into()))?;
    let costs = (envelope.m_cost_kib, envelope.t_cost, envelope.p_cost);
    let key = wrapping_key(passphrase, &salt, costs, path)?;
    let cipher = XChaCha20Poly1305::new(&key.into());
    let data_key = cipher
        .decrypt(
            &XNonce::from(nonce),
            Payload {
                msg: &wrapped,
                aad: FORMAT.as_bytes(),
            },
        )
        .map_err(|_| StoreError::WrongPassphrase {
            path: path.to_path_buf(),
        })?;
    data_key
        .try_into()
        .map_err(|_| bad("the wrapped key is not 32 bytes".into()))
}

fn read_envelope(path: &Path) -> Result<Envelope, StoreError> {
    let text = match fs::read(path) {
        Ok(bytes) if bytes.len() <= 64 * 1024 => bytes,
        Ok(bytes) => {
            return Err(StoreError::Crypto {
                path: path.to_path_buf(),
                reason: format!("{} bytes is too large for a key file", bytes.len()),
            })
        }
        Err(source) => return Err(StoreError::io(path, "read site key file", source)),
    };
    serde_json::from_slice(&text).map_err(|error| StoreError::Crypto {
        path: path.to_path_buf(),
        reason: format!("not a key file: {error}"),
    })
}

/// Writes the envelope atomically: temporary file, fsync, rename, fsync of the directory.
fn write_envelope(path: &Path, envelope: &Envelope) -> Result<(), StoreError> {
    let directory = path
        .parent()
        .filter(|parent| !parent.as_os_str().is_empty())
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    let temp = directory.join(format!(".{KEYS_FILE}.partial-{}", std::process::id()));
    let text = serde_json::to_vec_pretty(envelope).map_err(|error| StoreError::Crypto {
        path: path.to_path_buf(),
        reason: error.to_string(),
    })?;
    let written = fs::File::create(&temp)
        .and_then(|mut file| file.write_all(&text).and_then(|()| file.sync_all()));
    if let Err(source) = written {
        let _ = fs::remove_file(&temp);
        return Err(StoreError::io(&temp, "write site key file", source));
    }
    fs::rename(&temp, path)
        .map_err(|source| StoreError::io(path, "install site key file", source))?;
    sync_dir(&directory)
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|byte| format!("{byte:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if text.len() % 2 != 0 || text.len() > 1024 {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|index| u8::from_str_radix(text.get(index..index + 2)?, 16).ok())
        .collect()
}

impl super::Store {
    /// Changes the site passphrase of this store's encrypted directory (administrator):
    /// [`change_passphrase`], then an audit entry naming the account (never either
    /// passphrase). A wrong `old` changes nothing and logs nothing.
    pub fn change_passphrase(&self, old: &str, new: &str) -> Result<(), StoreError> {
        self.authorize(super::Action::ChangePassphrase)?;
        let root = self.data_dir().root().to_path_buf();
        if !self.is_encrypted() {
            return Err(StoreError::Invalid {
                field: "db passphrase".into(),
                reason: format!("{} is not encrypted", root.display()),
            });
        }
        change_passphrase(&root, old, new)?;
        self.audit_site_event(
            "site_keys",
            "data_key",
            super::audit::AuditAction::Update,
            None,
            &serde_json::json!({ "event": "site passphrase changed; data key rewrapped" }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RFC 4231, test cases 1 and 2.
    #[test]
    fn hmac_matches_rfc_4231() {
        assert_eq!(
            hex(&hmac_sha256(&[0x0b; 20], b"Hi There")),
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"
        );
        assert_eq!(
            hex(&hmac_sha256(b"Jefe", b"what do ya want for nothing?")),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn the_passphrase_unwraps_and_a_changed_one_rewraps_the_same_key() {
        let dir = tempfile::tempdir().unwrap();
        let created = create(dir.path(), "correct horse").unwrap();
        assert_eq!(unlock(dir.path(), "correct horse").unwrap(), created);
        let before = fs::read(keys_path(dir.path())).unwrap();
        let error = unlock(dir.path(), "wrong horse!").unwrap_err();
        assert!(
            matches!(error, StoreError::WrongPassphrase { .. }),
            "{error}"
        );
        assert!(
            change_passphrase(dir.path(), "wrong horse!", "battery staple").is_err(),
            "the old passphrase is checked"
        );
        assert_eq!(
            fs::read(keys_path(dir.path())).unwrap(),
            before,
            "nothing changed"
        );
        change_passphrase(dir.path(), "correct horse", "battery staple").unwrap();
        assert_ne!(fs::read(keys_path(dir.path())).unwrap(), before);
        assert_eq!(unlock(dir.path(), "battery staple").unwrap(), created);
        assert!(unlock(dir.path(), "correct horse").is_err());
        assert!(
            create(dir.path(), "another one").is_err(),
            "never overwritten"
        );
    }

    #[test]
    fn a_hostile_cost_is_refused_before_any_allocation() {
        let dir = tempfile::tempdir().unwrap();
        create(dir.path(), "correct horse").unwrap();
        let path = keys_path(dir.path());
        let mut envelope: serde_json::Value =
            serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        envelope["m_cost_kib"] = serde_json::json!(u32::MAX);
        fs::write(&path, serde_json::to_vec(&envelope).unwrap()).unwrap();
        let message = unlock(dir.path(), "correct horse").unwrap_err().to_string();
        assert!(message.contains("beyond the accepted bounds"), "{message}");
        assert!(message.contains(KEYS_FILE), "{message}");
    }
}
