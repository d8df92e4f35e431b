//! Errors of the store. Every variant names the file, table or field concerned, because the
//! person reading it is usually a clinician or a site administrator, not the developer.
//! The underlying I/O or SQLite error is part of the message itself (field `cause`, not a
//! `source()` chain), so a screen showing `to_string()` and a CLI printing the anyhow chain
//! both show it exactly once.

use std::path::PathBuf;

/// Everything that can go wrong while reading or writing the data directory.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("no data directory: pass --data-dir or set AIRWAY_BOOTH_DATA (the platform user data directory could not be determined)")]
    NoDataDir,

    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        cause: std::io::Error,
    },

    #[error(
        "no database at {}; run `airway-booth db init` to create one, or check --data-dir and \
         AIRWAY_BOOTH_DATA",
        path.display()
    )]
    NoDatabase { path: PathBuf },

    #[error("database {}: {context}: {cause}", path.display())]
    Sqlite {
        path: PathBuf,
        context: String,
        cause: rusqlite::Error,
    },

    #[error(
        "database {} has schema version {found}, newer than version {supported} supported by this \
         airway-booth; install a newer airway-booth to open it (the file was left untouched)",
        path.display()
    )]
    NewerSchema {
        path: PathBuf,
        found: i64,
        supported: i64,
    },

    #[error("migration {name} failed on database {}: {cause}", path.display())]
    Migration {
        path: PathBuf,
        name: &'static str,
        cause: rusqlite::Error,
    },

    #[error("invalid row id {text:?}: expected a lowercase hyphenated UUID")]
    InvalidId { text: String },

    #[error("{entity} {id} not found")]
    NotFound { entity: &'static str, id: String },

    /// Domain validation failed; every rejected field is named (see `domain::validation`).
    #[error("rejected: {0}")]
    Validation(#[from] crate::domain::ValidationErrors),

    #[error("invalid {field}: {reason}")]
    Invalid { field: String, reason: String },

    #[error("media file {} has SHA-256 {actual}, expected {expected}", path.display())]
    MediaHashMismatch {
        path: PathBuf,
        expected: String,
        actual: String,
    },

    #[error("media {sha256} is {size} bytes, larger than the limit of {limit} bytes")]
    MediaTooLarge {
        sha256: String,
        size: u64,
        limit: u64,
    },

    #[error("backup to {} failed: {reason}", path.display())]
    Backup { path: PathBuf, reason: String },

    /// The session's role does not allow the action (the store checks every call).
    #[error("{account} (role {role}) may not {action}")]
    Forbidden {
        account: String,
        role: super::roles::Role,
        action: super::roles::Action,
    },

    #[error("the store is signed in as {account}; it cannot record work as {given:?}")]
    ActorMismatch { account: String, given: String },

    #[error(
        "{} has accounts: sign in first (--user NAME, the password from the terminal or \
         AIRWAY_BOOTH_PASSWORD)",
        path.display()
    )]
    SignInRequired { path: PathBuf },

    /// Deliberately the same message for an unknown name and a wrong password.
    #[error("sign-in failed for {name:?}: unknown account or wrong password")]
    SignInFailed { name: String },

    #[error(
        "account {name:?} is disabled; an administrator can enable it with users reset-password"
    )]
    AccountDisabled { name: String },

    #[error("too many failed sign-ins for {name:?}; try again after {until}")]
    RateLimited { name: String, until: String },

    #[error(
        "data directory {} is encrypted: give the site passphrase (from the terminal or \
         AIRWAY_BOOTH_PASSPHRASE)",
        path.display()
    )]
    Encrypted { path: PathBuf },

    #[error("wrong site passphrase for {}; nothing was changed", path.display())]
    WrongPassphrase { path: PathBuf },

    #[error("{}: {reason}", path.display())]
    Crypto { path: PathBuf, reason: String },

    #[error("media file {} failed authentication: {reason}", path.display())]
    MediaTampered { path: PathBuf, reason: String },
}

impl StoreError {
    /// A SQLite error with the database path and what the store was doing.
    pub(crate) fn sqlite(
        path: &std::path::Path,
        context: impl Into<String>,
        source: rusqlite::Error,
    ) -> Self {
        Self::Sqlite {
            path: path.to_path_buf(),
            context: context.into(),
            cause: source,
        }
    }

    pub(crate) fn io(path: &std::path::Path, action: &'static str, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            action,
            cause: source,
        }
    }
}
