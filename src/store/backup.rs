//! `db backup`: a consistent copy of the live database through SQLite's online backup API.
//!
//! The whole database is copied in a single `sqlite3_backup_step(-1)`, which runs inside one
//! read transaction: in WAL mode that is a snapshot of the last commit, and writers carry on
//! meanwhile (stepping in small chunks would instead restart whenever another connection
//! writes, and could never finish under a steady capture stream). The copy is written to a
//! temporary file beside the target, switched to a self-contained rollback journal, verified
//! with `integrity_check`, fsynced, and only then moved into place without replacing anything
//! (`store::atomic`): a backup file that exists is always complete, and an existing file is
//! never overwritten, even one created while the copy ran. Media files are immutable and content-addressed, so they are
//! backed up by copying `media/` (any order, any time, e.g. with rsync).

use std::path::{Path, PathBuf};
use std::thread;
use std::time::Duration;

use rusqlite::backup::{Backup, StepResult};
use rusqlite::Connection;
use serde::Serialize;

use super::atomic::{self, Existing};
use super::keys::SiteKeys;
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
        let report = backup_connection(
            &self.conn,
            &self.path,
            target,
            Existing::Refuse,
            self.data_dir.keys(),
        )?;
        if self.data_dir.keys().is_some() {
            super::keys::copy_envelope(self.data_dir.root(), &envelope_path_of(target))?;
        }
        self.audit_site_event(
            "backups",
            &report.path.display().to_string(),
            super::audit::AuditAction::Insert,
            None,
            &serde_json::json!({
                "schema_version": report.schema_version,
                "pages": report.pages,
                "bytes": report.bytes,
                "encrypted": self.data_dir.keys().is_some(),
            }),
        )?;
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

/// Copies the database open on `source` (at `source_path`) to `target` atomically. With
/// [`Existing::Refuse`] a target that exists is kept — also one that appears while the copy
/// runs: the finished copy is moved into place with a no-replace rename ([`atomic::commit`]),
/// not checked and then renamed over. With `keys`, the copy is encrypted with the same
/// SQLCipher key as the source.
pub(crate) fn backup_connection(
    source: &Connection,
    source_path: &Path,
    target: &Path,
    existing: Existing,
    keys: Option<&SiteKeys>,
) -> Result<BackupReport, StoreError> {
    let (temp, file) = atomic::create_temp_beside(target)
        .map_err(|source| StoreError::io(target, "create backup file", source))?;
    drop(file);
    let report = match copy_and_verify(source, source_path, &temp, keys) {
        Ok(report) => report,
        Err(error) => {
            let _ = std::fs::remove_file(&temp);
            return Err(error);
        }
    };
    atomic::commit(&temp, target, existing).map_err(|source| {
        if source.kind() == std::io::ErrorKind::AlreadyExists {
            StoreError::Backup {
                path: target.to_path_buf(),
                reason: "the file already exists".into(),
            }
        } else {
            StoreError::io(target, "move backup into place", source)
        }
    })?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::DataDir;

    /// A file that appears at the target after the up-front check (another backup, a user's
    /// copy) is kept, the copy is refused and no temporary file is left behind.
    #[test]
    fn a_target_that_appears_meanwhile_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&DataDir::at(dir.path().join("data"))).unwrap();
        let out = dir.path().join("backups");
        std::fs::create_dir(&out).unwrap();
        let target = out.join("nightly.sqlite");
        std::fs::write(&target, b"someone else's file").unwrap();
        let error = backup_connection(&store.conn, &store.path, &target, Existing::Refuse, None)
            .unwrap_err();
        assert!(error.to_string().contains("already exists"), "{error}");
        assert_eq!(std::fs::read(&target).unwrap(), b"someone else's file");
        let left: Vec<_> = std::fs::read_dir(&out).unwrap().collect();
        assert_eq!(left.len(), 1);
        let fresh = out.join("fresh.sqlite");
        let report =
            backup_connection(&store.conn, &store.path, &fresh, Existing::Refuse, None).unwrap();
        assert_eq!(report.path, fresh);
        assert!(report.bytes > 0);
    }
}
