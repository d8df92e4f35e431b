//! `db migrate --encrypt`: converts a plain data directory (from before issue 11) in place.
//!
//! 1. `db check` must find the data intact, and a verified online backup of the plain
//!    database is taken (`airway-booth.sqlite.plain-backup`, integrity-checked).
//! 2. A new data key is wrapped by the passphrase into `airway-booth.keys.pending`.
//! 3. `sqlcipher_export` copies every table, index and trigger into
//!    `airway-booth.sqlite.encrypting` under the SQLCipher key (and the schema version, which
//!    the export does not carry); every media file is sealed into `media.encrypting/`.
//! 4. The copy is verified: `integrity_check`, the row count of every table, and every sealed
//!    file authenticated and hashing to its row.
//! 5. Only then the directory is switched: the plain `media/` becomes
//!    `media.plain-backup/`, the sealed folder `media/`, the encrypted database and the key
//!    envelope take their names. Until step 5 the plain directory is untouched; if step 5 is
//!    interrupted, the two `plain-backup` copies restore it by hand. They hold the plain
//!    identifying data, so the report asks the administrator to delete them once the
//!    encrypted directory has been checked.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::check::check;
use super::media::{sync_dir, FileState, MediaStore};
use super::roles::Action;
use super::{keys, schema, DataDir, Store, StoreError};

/// What the conversion did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EncryptionReport {
    pub database_backup: PathBuf,
    pub media_backup: PathBuf,
    pub tables: usize,
    pub rows: i64,
    pub media_files: usize,
}

fn leftover_paths(root: &Path) -> [PathBuf; 5] {
    [
        root.join("airway-booth.sqlite.plain-backup"),
        root.join("airway-booth.sqlite.encrypting"),
        root.join("airway-booth.keys.pending"),
        root.join("media.encrypting"),
        root.join("media.plain-backup"),
    ]
}

/// Row counts of every table of the database `schema_name` on `conn`.
fn row_counts(
    conn: &rusqlite::Connection,
    schema_name: &str,
    path: &Path,
) -> Result<Vec<(String, i64)>, StoreError> {
    let read = |source| StoreError::sqlite(path, "count rows", source);
    let mut statement = conn
        .prepare(&format!(
            "SELECT name FROM {schema_name}.sqlite_schema WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name"
        ))
        .map_err(read)?;
    let tables = statement
        .query_map([], |row| row.get::<_, String>(0))
        .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
        .map_err(read)?;
    tables
        .into_iter()
        .map(|table| {
            let rows = conn
                .query_row(
                    &format!("SELECT count(*) FROM {schema_name}.\"{table}\""),
                    [],
                    |row| row.get(0),
                )
                .map_err(read)?;
            Ok((table, rows))
        })
        .collect()
}

/// Encrypts the plain data directory of `store` (administrator) with a new data key wrapped
/// by `passphrase`; returns the directory unlocked (and signed in as before).
pub fn encrypt_in_place(
    store: Store,
    passphrase: &str,
) -> Result<(DataDir, EncryptionReport), StoreError> {
    store.authorize(Action::Backup)?;
    store.authorize(Action::ChangePassphrase)?;
    let root = store.data_dir().root().to_path_buf();
    let fail = |reason: String| StoreError::Invalid {
        field: "db migrate --encrypt".into(),
        reason,
    };
    if store.is_encrypted() || store.data_dir().is_encrypted() {
        return Err(fail(format!("{} is already encrypted", root.display())));
    }
    if let Some(leftover) = leftover_paths(&root).into_iter().find(|path| path.exists()) {
        return Err(fail(format!(
            "{} exists from an earlier conversion; restore or remove it first",
            leftover.display()
        )));
    }
    let [database_backup, encrypting, pending_keys, sealed_dir, media_backup] =
        leftover_paths(&root);
    let report = check(&store)?;
    if !report.data_intact() {
        return Err(fail(format!(
            "db check found damaged data; fix it first:\n{report}"
        )));
    }
    store.backup_to(&database_backup)?;
    let path = store.database_path().to_path_buf();
    let plain_counts = row_counts(store.connection(), "main", &path)?;
    let site_keys = keys::create_at(&pending_keys, passphrase)?;

    let quoted = encrypting.to_string_lossy().replace('\'', "''");
    store
        .connection()
        .execute_batch(&format!(
            "ATTACH DATABASE '{quoted}' AS encrypted KEY \"{}\";
             SELECT sqlcipher_export('encrypted');
             PRAGMA encrypted.user_version = {};
             DETACH DATABASE encrypted;",
            site_keys.sqlcipher_pragma(),
            schema::current_version(store.connection(), &path)?
        ))
        .map_err(|source| StoreError::sqlite(&path, "export to the encrypted copy", source))?;

    let sealed = MediaStore::sealed(&sealed_dir, site_keys.media().clone());
    let hashes = {
        let mut statement = store
            .connection()
            .prepare("SELECT sha256 FROM media ORDER BY sha256")
            .map_err(|source| StoreError::sqlite(&path, "list media", source))?;
        let rows = statement
            .query_map([], |row| row.get::<_, super::MediaHash>(0))
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|source| StoreError::sqlite(&path, "list media", source))?;
        rows
    };
    for hash in &hashes {
        let plain = store.media().path_of(hash);
        let (sealed_hash, _) = sealed.put_file(&plain)?;
        if sealed_hash != *hash {
            return Err(StoreError::MediaHashMismatch {
                path: plain,
                expected: hash.to_string(),
                actual: sealed_hash.to_string(),
            });
        }
    }

    // Verify the copy before anything of the plain directory changes.
    let copy = rusqlite::Connection::open(&encrypting)
        .map_err(|source| StoreError::sqlite(&encrypting, "open the encrypted copy", source))?;
    super::apply_key(&copy, &encrypting, &site_keys)?;
    let integrity: String = copy
        .query_row("PRAGMA integrity_check", [], |row| row.get(0))
        .map_err(|source| StoreError::sqlite(&encrypting, "integrity_check", source))?;
    if integrity != "ok" {
        return Err(fail(format!(
            "the encrypted copy failed integrity_check: {integrity}"
        )));
    }
    let copied_counts = row_counts(&copy, "main", &encrypting)?;
    if copied_counts != plain_counts {
        return Err(fail(format!(
            "the encrypted copy has other row counts: {copied_counts:?} instead of {plain_counts:?}"
        )));
    }
    drop(copy);
    for hash in &hashes {
        if sealed.state(hash)? != FileState::Intact {
            return Err(fail(format!("sealed media {hash} does not verify")));
        }
    }
    let session = store.data_dir().session().cloned();
    drop(store);

    let rename = |from: &Path, to: &Path| {
        std::fs::rename(from, to)
            .map_err(|source| StoreError::io(to, "switch to the encrypted copy", source))
    };
    let media_dir = root.join("media");
    if media_dir.exists() {
        rename(&media_dir, &media_backup)?;
    }
    rename(&sealed_dir, &media_dir)?;
    for suffix in ["-wal", "-shm"] {
        let stale = PathBuf::from(format!("{}{suffix}", path.display()));
        if stale.exists() {
            std::fs::remove_file(&stale)
                .map_err(|source| StoreError::io(&stale, "remove the plain WAL", source))?;
        }
    }
    rename(&encrypting, &path)?;
    rename(&pending_keys, &keys::keys_path(&root))?;
    sync_dir(&root)?;

    let mut unlocked = DataDir::at(&root).with_keys(site_keys);
    if let Some(session) = session {
        unlocked = unlocked.with_session(session);
    }
    Store::open(&unlocked)?.audit_site_event(
        "site_keys",
        "data_key",
        super::audit::AuditAction::Insert,
        None,
        &serde_json::json!({
            "event": "data directory encrypted in place",
            "tables": copied_counts.len(),
            "media_files": hashes.len(),
        }),
    )?;
    let rows = plain_counts.iter().map(|(_, rows)| rows).sum();
    Ok((
        unlocked,
        EncryptionReport {
            database_backup,
            media_backup,
            tables: plain_counts.len(),
            rows,
            media_files: hashes.len(),
        },
    ))
}
