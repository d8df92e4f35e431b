//! Where the application keeps its data on disk.
//!
//! One directory holds everything a site must back up: the SQLite database, the
//! content-addressed media files, and (in later issues) trained models and raw recordings.
//! Keeping them together means a copy of the directory, taken while the application is
//! stopped, is a complete and consistent archive; `db backup` covers the running case.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::error::StoreError;
use super::keys::{self, SiteKeys};
use super::roles::Session;

/// Environment variable that overrides the platform data directory (below `--data-dir`).
pub const DATA_DIR_ENV: &str = "AIRWAY_BOOTH_DATA";

/// File name of the SQLite database inside the data directory.
pub const DATABASE_FILE: &str = "airway-booth.sqlite";

/// The resolved data directory and the fixed layout inside it.
///
/// A `DataDir` can also carry what opening it needs beyond its path: the site keys once
/// [`DataDir::unlock`] checked the passphrase, and the session once an account signed in
/// ([`Store::sign_in`](super::Store::sign_in)). The `DataDir` of a signed-in store
/// ([`Store::data_dir`](super::Store::data_dir)) therefore opens further connections (the
/// booth thread, training workers) with the same keys and as the same account, and a bare
/// `DataDir::at` opens only an unclaimed plain store (no account yet: tests, benchmarks).
#[derive(Clone)]
pub struct DataDir {
    root: PathBuf,
    keys: Option<Arc<SiteKeys>>,
    session: Option<Arc<Session>>,
}

impl PartialEq for DataDir {
    /// Two handles are the same directory whatever they carry.
    fn eq(&self, other: &Self) -> bool {
        self.root == other.root
    }
}

impl Eq for DataDir {}

impl std::fmt::Debug for DataDir {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DataDir")
            .field("root", &self.root)
            .field("unlocked", &self.keys.is_some())
            .field(
                "account",
                &self
                    .session
                    .as_ref()
                    .and_then(|s| s.account_name().map(str::to_owned)),
            )
            .finish()
    }
}

impl DataDir {
    /// The data directory chosen at start-up — the `--data-dir` flag or, below it, the
    /// [`DATA_DIR_ENV`] environment variable, which the command line parser (clap's `env`)
    /// merges into one value — or else the platform user data directory
    /// (`directories::ProjectDirs` for "airway-booth", e.g. `~/.local/share/airway-booth`).
    pub fn resolve(chosen: Option<PathBuf>) -> Result<Self, StoreError> {
        if let Some(root) = chosen {
            return Ok(Self::at(root));
        }
        directories::ProjectDirs::from("", "", "airway-booth")
            .map(|dirs| Self::at(dirs.data_dir().to_path_buf()))
            .ok_or(StoreError::NoDataDir)
    }

    /// A data directory rooted at an explicit path (tests, tools).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            keys: None,
            session: None,
        }
    }

    /// Whether the directory holds a site key envelope, i.e. its data are encrypted.
    pub fn is_encrypted(&self) -> bool {
        self.keys_path().is_file()
    }

    /// `<dir>/airway-booth.keys`: the data key wrapped by the site passphrase.
    pub fn keys_path(&self) -> PathBuf {
        keys::keys_path(&self.root)
    }

    /// This directory with its keys, unwrapped with the site passphrase. A wrong passphrase
    /// is [`StoreError::WrongPassphrase`] and changes nothing.
    pub fn unlock(&self, passphrase: &str) -> Result<DataDir, StoreError> {
        let keys = keys::unlock(&self.root, passphrase)?;
        Ok(self.with_keys(keys))
    }

    /// Makes a new data directory encrypted: writes its key envelope (refused when the
    /// directory already holds a database or an envelope) and returns it unlocked.
    pub fn create_encrypted(&self, passphrase: &str) -> Result<DataDir, StoreError> {
        if self.database_path().exists() {
            return Err(StoreError::Invalid {
                field: "data directory".into(),
                reason: format!(
                    "{} already holds a database; convert it with db migrate --encrypt",
                    self.root.display()
                ),
            });
        }
        self.create()?;
        let keys = keys::create(&self.root, passphrase)?;
        Ok(self.with_keys(keys))
    }

    pub(crate) fn with_keys(&self, keys: SiteKeys) -> DataDir {
        DataDir {
            keys: Some(Arc::new(keys)),
            ..self.clone()
        }
    }

    pub(crate) fn with_session(&self, session: Session) -> DataDir {
        DataDir {
            session: Some(Arc::new(session)),
            ..self.clone()
        }
    }

    pub(crate) fn keys(&self) -> Option<&SiteKeys> {
        self.keys.as_deref()
    }

    pub(crate) fn session(&self) -> Option<&Session> {
        self.session.as_deref()
    }

    /// Creates the directory and its `media/` subdirectory if they do not exist yet.
    pub fn create(&self) -> Result<(), StoreError> {
        for dir in [self.root.clone(), self.media_dir()] {
            std::fs::create_dir_all(&dir)
                .map_err(|source| StoreError::io(&dir, "create directory", source))?;
        }
        Ok(())
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `<dir>/airway-booth.sqlite`.
    pub fn database_path(&self) -> PathBuf {
        self.root.join(DATABASE_FILE)
    }

    /// `<dir>/media/`: content-addressed files, `media/ab/cdef…` by SHA-256.
    pub fn media_dir(&self) -> PathBuf {
        self.root.join("media")
    }

    /// `<dir>/models/`: reserved for trained model files (landmark and prediction models).
    pub fn models_dir(&self) -> PathBuf {
        self.root.join("models")
    }

    /// `<dir>/recordings/`: reserved for raw capture-session recordings.
    pub fn recordings_dir(&self) -> PathBuf {
        self.root.join("recordings")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chosen_directory_wins_over_the_platform_default() {
        let dir = DataDir::resolve(Some("/chosen".into())).unwrap();
        assert_eq!(dir.root(), Path::new("/chosen"));
        let dir = DataDir::resolve(None).unwrap();
        assert!(dir.root().to_string_lossy().contains("airway-booth"));
    }

    #[test]
    fn layout_is_fixed_under_the_root() {
        let dir = DataDir::at("/data");
        assert_eq!(dir.database_path(), Path::new("/data/airway-booth.sqlite"));
        assert_eq!(dir.media_dir(), Path::new("/data/media"));
        assert_eq!(dir.models_dir(), Path::new("/data/models"));
        assert_eq!(dir.recordings_dir(), Path::new("/data/recordings"));
    }
}
