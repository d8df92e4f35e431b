//! `db check`: the database and the media files verified together.
//!
//! - `PRAGMA integrity_check`: B-tree structure, page accounting, index consistency and CHECK
//!   / NOT NULL constraints of every row.
//! - `PRAGMA foreign_key_check`: rows whose parent is missing (possible only if foreign keys
//!   were ever disabled, e.g. by a hand edit).
//! - Media: every `media` row has its file with the right SHA-256 (missing and corrupt files),
//!   and every content file under `media/` has a row (orphans). Orphans are the expected trace
//!   of a transaction that wrote its file and was then interrupted or rolled back; they waste
//!   space but lose nothing, and [`remove_orphans`] deletes them safely.
//! - In a sealed (encrypted) store, every file is authenticated (XChaCha20-Poly1305): an
//!   altered byte, a truncation or a file sealed by another key is reported as tampered.
//!
//! The file list is taken *before* the rows are read, so a write committed during the check
//! cannot make a file look orphaned; a transaction still open at that moment can (its file
//! exists, its row is not yet visible), which is why removal re-checks under the write lock.

use std::collections::HashSet;
use std::fmt;
use std::path::PathBuf;

use rusqlite::TransactionBehavior;
use serde::Serialize;

use super::media::{FileState, MediaEntry, MediaHash, MediaStore};
use super::roles::Action;
use super::{Store, StoreError};

/// A row whose foreign key points at no parent row.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ForeignKeyViolation {
    pub table: String,
    pub rowid: Option<i64>,
    pub parent: String,
}

/// A media file whose bytes no longer hash to its name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CorruptFile {
    pub sha256: MediaHash,
    pub actual: MediaHash,
    pub path: PathBuf,
}

/// A sealed media file that failed authentication.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TamperedFile {
    pub sha256: MediaHash,
    pub path: PathBuf,
    pub reason: String,
}

/// Everything `db check` found.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CheckReport {
    /// Lines of `PRAGMA integrity_check` other than the single "ok".
    pub integrity_problems: Vec<String>,
    pub foreign_key_violations: Vec<ForeignKeyViolation>,
    /// Number of `media` rows verified.
    pub media_rows: usize,
    /// Rows whose file is absent.
    pub missing_files: Vec<MediaHash>,
    pub corrupt_files: Vec<CorruptFile>,
    /// Sealed files whose authentication failed, with the reason.
    pub tampered_files: Vec<TamperedFile>,
    /// Content files with no `media` row.
    pub orphaned_files: Vec<PathBuf>,
    /// Temporary files left by an interrupted write.
    pub temporary_files: Vec<PathBuf>,
    /// Files under `media/` not written by the store.
    pub foreign_files: Vec<PathBuf>,
}

impl CheckReport {
    /// True when nothing at all is wrong.
    pub fn is_ok(&self) -> bool {
        self.integrity_problems.is_empty()
            && self.foreign_key_violations.is_empty()
            && self.missing_files.is_empty()
            && self.corrupt_files.is_empty()
            && self.tampered_files.is_empty()
            && self.orphaned_files.is_empty()
            && self.temporary_files.is_empty()
            && self.foreign_files.is_empty()
    }

    /// True when no stored data is damaged or lost (leftover files aside).
    pub fn data_intact(&self) -> bool {
        self.integrity_problems.is_empty()
            && self.foreign_key_violations.is_empty()
            && self.missing_files.is_empty()
            && self.corrupt_files.is_empty()
            && self.tampered_files.is_empty()
    }
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let integrity = if self.integrity_problems.is_empty() {
            "ok".to_owned()
        } else {
            format!("{} problem(s)", self.integrity_problems.len())
        };
        writeln!(f, "integrity_check: {integrity}")?;
        for line in &self.integrity_problems {
            writeln!(f, "  {line}")?;
        }
        writeln!(
            f,
            "foreign_key_check: {} violation(s)",
            self.foreign_key_violations.len()
        )?;
        for violation in &self.foreign_key_violations {
            let rowid = violation
                .rowid
                .map_or_else(|| "?".to_owned(), |rowid| rowid.to_string());
            writeln!(
                f,
                "  {} rowid {rowid} has no parent in {}",
                violation.table, violation.parent
            )?;
        }
        writeln!(f, "media rows checked: {}", self.media_rows)?;
        writeln!(f, "missing files: {}", self.missing_files.len())?;
        for hash in &self.missing_files {
            writeln!(f, "  {hash}")?;
        }
        writeln!(f, "corrupt files: {}", self.corrupt_files.len())?;
        for corrupt in &self.corrupt_files {
            writeln!(
                f,
                "  {} hashes to {}",
                corrupt.path.display(),
                corrupt.actual
            )?;
        }
        writeln!(f, "tampered files: {}", self.tampered_files.len())?;
        for tampered in &self.tampered_files {
            writeln!(f, "  {}: {}", tampered.path.display(), tampered.reason)?;
        }
        writeln!(f, "orphaned files: {}", self.orphaned_files.len())?;
        for path in &self.orphaned_files {
            writeln!(f, "  {}", path.display())?;
        }
        writeln!(f, "temporary files: {}", self.temporary_files.len())?;
        for path in &self.temporary_files {
            writeln!(f, "  {}", path.display())?;
        }
        writeln!(f, "foreign files: {}", self.foreign_files.len())?;
        for path in &self.foreign_files {
            writeln!(f, "  {}", path.display())?;
        }
        write!(
            f,
            "result: {}",
            if self.is_ok() {
                "ok"
            } else if self.data_intact() {
                "data intact, leftover files"
            } else {
                "DAMAGED"
            }
        )
    }
}

/// Runs every check; see the module documentation.
pub fn check(store: &Store) -> Result<CheckReport, StoreError> {
    store.authorize(Action::CheckStore)?;
    let conn = store.connection();
    let path = store.database_path();
    let sqlite = |context: &'static str| move |source| StoreError::sqlite(path, context, source);
    let mut report = CheckReport::default();

    let mut statement = conn
        .prepare("PRAGMA integrity_check")
        .map_err(sqlite("integrity_check"))?;
    let lines = statement
        .query_map([], |row| row.get::<_, String>(0))
        .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
        .map_err(sqlite("integrity_check"))?;
    report.integrity_problems = lines.into_iter().filter(|line| line != "ok").collect();

    let mut statement = conn
        .prepare("PRAGMA foreign_key_check")
        .map_err(sqlite("foreign_key_check"))?;
    report.foreign_key_violations = statement
        .query_map([], |row| {
            Ok(ForeignKeyViolation {
                table: row.get(0)?,
                rowid: row.get(1)?,
                parent: row.get(2)?,
            })
        })
        .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
        .map_err(sqlite("foreign_key_check"))?;

    let entries = store.media().scan()?;
    let rows = media_rows(store)?;
    report.media_rows = rows.len();
    for hash in &rows {
        match store.media().state(hash)? {
            FileState::Intact => {}
            FileState::Missing => report.missing_files.push(*hash),
            FileState::Corrupt { actual } => report.corrupt_files.push(CorruptFile {
                sha256: *hash,
                actual,
                path: store.media().path_of(hash),
            }),
            FileState::Tampered { reason } => report.tampered_files.push(TamperedFile {
                sha256: *hash,
                path: store.media().path_of(hash),
                reason,
            }),
        }
    }
    let names = file_names(store.media(), &rows);
    classify_leftovers(&entries, &names, &mut report);
    Ok(report)
}

fn media_rows(store: &Store) -> Result<HashSet<MediaHash>, StoreError> {
    let path = store.database_path();
    let mut statement = store
        .connection()
        .prepare("SELECT sha256 FROM media")
        .map_err(|source| StoreError::sqlite(path, "list media", source))?;
    let rows = statement
        .query_map([], |row| row.get::<_, MediaHash>(0))
        .and_then(|rows| rows.collect::<rusqlite::Result<HashSet<_>>>())
        .map_err(|source| StoreError::sqlite(path, "list media", source))?;
    Ok(rows)
}

/// The digests the files of `rows` are named by (keyed in a sealed store).
fn file_names(media: &MediaStore, rows: &HashSet<MediaHash>) -> HashSet<MediaHash> {
    rows.iter().map(|hash| media.name_of(hash)).collect()
}

/// `names`: the file-name digests of the media rows ([`file_names`]).
fn classify_leftovers(
    entries: &[MediaEntry],
    names: &HashSet<MediaHash>,
    report: &mut CheckReport,
) {
    for entry in entries {
        match entry {
            MediaEntry::Content { hash, path } if !names.contains(hash) => {
                report.orphaned_files.push(path.clone())
            }
            MediaEntry::Content { .. } => {}
            MediaEntry::Temporary { path } => report.temporary_files.push(path.clone()),
            MediaEntry::Foreign { path } => report.foreign_files.push(path.clone()),
        }
    }
}

/// Deletes orphaned content files and temporary files, holding the database write lock so no
/// transaction can be between writing its file and committing its row. Foreign files are
/// never touched. Returns the deleted paths.
pub fn remove_orphans(store: &mut Store) -> Result<Vec<PathBuf>, StoreError> {
    store.authorize(Action::CheckStore)?;
    let path = store.database_path().to_path_buf();
    let media = store.media().clone();
    let tx = store
        .conn
        .transaction_with_behavior(TransactionBehavior::Immediate)
        .map_err(|source| StoreError::sqlite(&path, "lock database for orphan removal", source))?;
    let entries = media.scan()?;
    let mut statement = tx
        .prepare("SELECT sha256 FROM media")
        .map_err(|source| StoreError::sqlite(&path, "list media", source))?;
    let rows = statement
        .query_map([], |row| row.get::<_, MediaHash>(0))
        .and_then(|rows| rows.collect::<rusqlite::Result<HashSet<_>>>())
        .map_err(|source| StoreError::sqlite(&path, "list media", source))?;
    drop(statement);
    let mut leftovers = CheckReport::default();
    classify_leftovers(&entries, &file_names(&media, &rows), &mut leftovers);
    let mut removed = Vec::new();
    for file in leftovers
        .orphaned_files
        .into_iter()
        .chain(leftovers.temporary_files)
    {
        std::fs::remove_file(&file)
            .map_err(|source| StoreError::io(&file, "remove orphaned media file", source))?;
        removed.push(file);
    }
    tx.rollback()
        .map_err(|source| StoreError::sqlite(&path, "release database lock", source))?;
    Ok(removed)
}
