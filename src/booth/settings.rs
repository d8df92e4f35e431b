//! The booth's settings as the operator edits them (Settings screen), kept in
//! `<data-dir>/settings.json` so every consultation on this machine uses the same cameras,
//! model and protocol.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{BoothSettings, StreamSource};
use crate::protocol::Protocol;
use crate::store::atomic::{write_atomically, Existing};
use crate::vision::ert::DEFAULT_DLIB_MODEL_PATH;

/// File name of the settings inside the data directory.
pub const SETTINGS_FILE: &str = "settings.json";

/// The settings as stored: sources as the words the operator types.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettingsFile {
    /// `demo`, `off`, or a device or recording as `airway-booth record` takes it.
    pub frontal: String,
    pub profile: String,
    pub depth: String,
    pub landmark_model: PathBuf,
    /// A protocol file; the thesis protocol shipped with the application when absent.
    pub protocol_file: Option<PathBuf>,
}

impl Default for SettingsFile {
    fn default() -> Self {
        SettingsFile {
            frontal: "demo".into(),
            profile: "demo".into(),
            depth: "demo".into(),
            landmark_model: PathBuf::from(DEFAULT_DLIB_MODEL_PATH),
            protocol_file: None,
        }
    }
}

/// Why settings cannot be read, saved or used; names the file or field.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} is not valid settings JSON: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("cannot save {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{field}: {problem}")]
    Invalid {
        field: &'static str,
        problem: String,
    },
    #[error(transparent)]
    Protocol(#[from] crate::protocol::ProtocolError),
}

fn source_of(field: &'static str, text: &str) -> Result<StreamSource, SettingsError> {
    match text.trim() {
        "" => Err(SettingsError::Invalid {
            field,
            problem: "type demo, off, or a device or recording".into(),
        }),
        "demo" => Ok(StreamSource::Demo),
        "off" => Ok(StreamSource::Off),
        device => Ok(StreamSource::Device(device.to_string())),
    }
}

impl SettingsFile {
    /// Reads `<dir>/settings.json`; the defaults when the file does not exist yet.
    pub fn load(data_dir: &Path) -> Result<SettingsFile, SettingsError> {
        let path = data_dir.join(SETTINGS_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                serde_json::from_str(&text).map_err(|source| SettingsError::Json { path, source })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(SettingsFile::default()),
            Err(source) => Err(SettingsError::Read { path, source }),
        }
    }

    /// Writes the settings atomically and durably ([`crate::store::atomic`]), after checking
    /// them: a crash or a second window saving at the same time leaves the old settings or
    /// the new ones, never a mixture.
    pub fn save(&self, data_dir: &Path) -> Result<(), SettingsError> {
        self.to_booth()?;
        let path = data_dir.join(SETTINGS_FILE);
        let json = serde_json::to_vec_pretty(self).map_err(|source| SettingsError::Json {
            path: path.clone(),
            source,
        })?;
        write_atomically(&path, &json, Existing::Replace)
            .map_err(|source| SettingsError::Write { path, source })
    }

    /// The booth settings these describe: the protocol file is read and validated here, the
    /// model file must exist (it is loaded when a capture starts).
    pub fn to_booth(&self) -> Result<BoothSettings, SettingsError> {
        if !self.landmark_model.is_file() {
            return Err(SettingsError::Invalid {
                field: "landmark_model",
                problem: format!(
                    "{} is not a file (Debian's libdlib-data installs {DEFAULT_DLIB_MODEL_PATH})",
                    self.landmark_model.display()
                ),
            });
        }
        let protocol = match &self.protocol_file {
            Some(path) => Protocol::load(path)?,
            None => Protocol::default_booth()?,
        };
        Ok(BoothSettings {
            frontal: source_of("frontal", &self.frontal)?,
            profile: source_of("profile", &self.profile)?,
            depth: source_of("depth", &self.depth)?,
            landmark_model: self.landmark_model.clone(),
            protocol,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_bad_values_name_their_field() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            SettingsFile::load(dir.path()).unwrap(),
            SettingsFile::default()
        );
        let mut settings = SettingsFile {
            profile: "off".into(),
            ..SettingsFile::default()
        };
        if settings.landmark_model.is_file() {
            settings.save(dir.path()).unwrap();
            assert_eq!(SettingsFile::load(dir.path()).unwrap(), settings);
            assert_eq!(settings.to_booth().unwrap().profile, StreamSource::Off);
        }
        settings.frontal = " ".into();
        settings.landmark_model = dir.path().join("none.dat");
        let err = settings.to_booth().unwrap_err().to_string();
        assert!(
            err.starts_with("landmark_model:") && err.contains("none.dat"),
            "{err}"
        );
        settings.landmark_model = PathBuf::from(DEFAULT_DLIB_MODEL_PATH);
        settings.protocol_file = Some(dir.path().join("missing.json"));
        if settings.landmark_model.is_file() {
            let err = settings.to_booth().unwrap_err().to_string();
            assert!(err.contains("missing.json"), "{err}");
        }
        // A leftover of an interrupted save under the old fixed temporary name (here even a
        // directory) neither blocks the next save nor is mistaken for the settings.
        let fresh = SettingsFile {
            depth: "off".into(),
            ..SettingsFile::default()
        };
        if fresh.landmark_model.is_file() {
            std::fs::create_dir(dir.path().join(format!("{SETTINGS_FILE}.tmp"))).unwrap();
            fresh.save(dir.path()).unwrap();
            assert_eq!(SettingsFile::load(dir.path()).unwrap(), fresh);
        }
        std::fs::write(dir.path().join(SETTINGS_FILE), "{ \"frontal\": 3 }").unwrap();
        let err = SettingsFile::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains(SETTINGS_FILE), "{err}");
    }
}
