//! `db backup`: a consistent copy of the live database through SQLite's online backup API.
//!
//! The whole database is copied in a single `sqlite3_backup_step(-1)`, which runs inside one
//! read transaction: in WAL mode that is a snapshot of the last commit, and writers carry on
//! meanwhile (stepping in small chunks would instead restart whenever another connection
//! writes, and could never finish under a steady capture stream). The copy is written to a
//! temporary file beside the target, switched to a self-contained rollback journal, verified
//! with `integrity_check`, fsynced, and only then renamed into place: a backup file that
//! exists is always complete. Media files are immutable and content-addressed, so they are
//! backed up by copying `media/` (any order, any time, e.g. with rsync).

use std::path::{Path, PathBuf};
use std::thread;
use std::time::Duration;

use rusqlite::backup::{Backup, StepResult};
use rusqlite::Connection;
use serde::Serialize;

use super::keys::SiteKeys;
use super::media::sync_dir;
use super::roles::Action;
use super::{schema, Store, StoreError};

/// How often and how long a backup retries when the source is locked (e.g. a checkpoint).
const BUSY_RETRIES: u32 = 200;
const BUSY_PAUSE: Duration = Duration::from_millis(50);

/// What a finished backup holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BackupReport {
    pub path: PathBuf,
    pub schema_version: i64,
    pub pages: i64,
    pub bytes: u64,
}

impl Store {
    /// Backs the database up to `target`, which must not exist yet (an older backup is never
    /// overwritten by mistake).
    pub fn backup_to(&self, target: &Path) -> Result<BackupReport, StoreError> {
        self.authorize(Action::Backup)?;
        if target.exists() {
            return Err(StoreError::Backup {
                path: target.to_path_buf(),
                reason: "the file already exists".into(),
            });
        }
        let report = backup_connection(&self.conn, &self.path, target, self.data_dir.keys())?;
        if self.data_dir.keys().is_some() {
            super::keys::copy_envelope(self.data_dir.root(), &envelope_path_of(target))?;
        }
        Ok(report)
    }
}

/// Where the key envelope of an encrypted backup `FILE` goes: `FILE.keys`, so the copy opens
/// with the site passphrase wherever it is restored (as `airway-booth.sqlite` beside it as
/// `airway-booth.keys`).
pub fn envelope_path_of(backup: &Path) -> PathBuf {
    let mut name = backup.file_name().unwrap_or_default().to_os_string();
    name.push(".keys");
    backup.with_file_name(name)
}

/// Copies the database open on `source` (at `source_path`) to `target` atomically.
/// With `keys`, the copy is encrypted with the same SQLCipher key as the source.
pub(crate) fn backup_connection(
    source: &Connection,
    source_path: &Path,
    target: &Path,
    keys: Option<&SiteKeys>,
) -> Result<BackupReport, StoreError> {
    let fail = |reason: String| StoreError::Backup {
        path: target.to_path_buf(),
        reason,
    };
    let directory = match target.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = target
        .file_name()
        .ok_or_else(|| fail("the target has no file name".into()))?;
    let temp = directory.join(format!(
        ".{}.partial-{}",
        file_name.to_string_lossy(),
        std::process::id()
    ));
    let result = copy_and_verify(source, source_path, &temp, keys);
    let report = match result {
        Ok(report) => report,
        Err(error) => {
            let _ = std::fs::remove_file(&temp);
            return Err(error);
        }
    };
    std::fs::rename(&temp, target)
        .map_err(|source| StoreError::io(target, "move backup into place", source))?;
    sync_dir(&directory)?;
    let bytes = std::fs::metadata(target)
        .map_err(|source| StoreError::io(target, "stat backup", source))?
        .len();
    Ok(BackupReport {
        path: target.to_path_buf(),
        bytes,
        ..report
    })
}

fn copy_and_verify(
    source: &Connection,
    source_path: &Path,
    temp: &Path,
    keys: Option<&SiteKeys>,
) -> Result<BackupReport, StoreError> {
    let fail = |reason: String| StoreError::Backup {
        path: temp.to_path_buf(),
        reason,
    };
    let mut destination =
        Connection::open(temp).map_err(|error| fail(format!("cannot create: {error}")))?;
    if let Some(keys) = keys {
        super::apply_key(&destination, temp, keys)?;
    }
    {
        let backup = Backup::new(source, &mut destination)
            .map_err(|error| StoreError::sqlite(source_path, "start online backup", error))?;
        let mut retries = 0;
        loop {
            match backup
                .step(-1)
                .map_err(|error| StoreError::sqlite(source_path, "online backup step", error))?
            {
                StepResult::Done => break,
                StepResult::More => {}
                StepResult::Busy | StepResult::Locked => {
                    retries += 1;
                    if retries > BUSY_RETRIES {
                        return Err(fail(format!(
                            "the source stayed locked for {} s",
                            (BUSY_PAUSE * BUSY_RETRIES).as_secs()
                        )));
                    }
                    thread::sleep(BUSY_PAUSE);
                }
                _ => thread::sleep(BUSY_PAUSE),
            }
        }
    }
    let mode: String = destination
        .pragma_update_and_check(None, "journal_mode", "DELETE", |row| row.get(0))
        .map_err(|error| {
            fail(format!(
                "cannot switch the copy to a rollback journal: {error}"
            ))
        })?;
    if !mode.eq_ignore_ascii_case("delete") {
        return Err(fail(format!("the copy kept journal mode {mode:?}")));
    }
    let integrity: String = destination
        .query_row("PRAGMA integrity_check", [], |row| row.get(0))
        .map_err(|error| fail(format!("cannot verify the copy: {error}")))?;
    if integrity != "ok" {
        return Err(fail(format!(
            "the copy failed integrity_check: {integrity}"
        )));
    }
    let schema_version = schema::current_version(&destination, temp)?;
    let pages: i64 = destination
        .query_row("PRAGMA page_count", [], |row| row.get(0))
        .map_err(|error| fail(format!("cannot count pages: {error}")))?;
    destination
        .close()
        .map_err(|(_, error)| fail(format!("cannot close the copy: {error}")))?;
    std::fs::File::open(temp)
        .and_then(|file| file.sync_all())
        .map_err(|source| StoreError::io(temp, "sync backup", source))?;
    Ok(BackupReport {
        path: temp.to_path_buf(),
        schema_version,
        pages,
        bytes: 0,
    })
}
