//! The booth's settings as the operator edits them (Settings screen), kept in
//! `<data-dir>/settings.json` so every consultation on this machine uses the same cameras,
//! model and protocol.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{BoothSettings, StreamSource};
use crate::capture::calibration::Board;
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
    /// Minutes without input after which the window locks (issue 11); files written before
    /// this setting existed get the default.
    #[serde(default = "default_idle_lock_minutes")]
    pub idle_lock_minutes: u32,
    /// The printed chessboard the Calibration screen looks for (issue 14): inner corners and
    /// square length. Files written before this setting existed get [`default_board`].
    #[serde(default = "default_board")]
    pub calibration_board: Board,
}

/// A 9 × 6 inner-corner board of 25 mm squares: OpenCV's sample board, printable on A4, and
/// cols + rows odd so that two cameras number its corners alike (stereo calibration).
pub fn default_board() -> Board {
    Board {
        cols: 9,
        rows: 6,
        square_mm: 25.0,
    }
}

/// The idle lock time of a new site: 5 minutes (issue 11).
pub const DEFAULT_IDLE_LOCK_MINUTES: u32 = 5;

/// The longest idle lock time the settings accept: an unattended booth on a ward must not
/// stay open for long.
pub const MAX_IDLE_LOCK_MINUTES: u32 = 60;

fn default_idle_lock_minutes() -> u32 {
    DEFAULT_IDLE_LOCK_MINUTES
}

/// Why `minutes` is not an idle lock time, or `None` when it is one.
fn idle_lock_problem(minutes: Option<u64>) -> Option<String> {
    match minutes {
        Some(m) if (1..=u64::from(MAX_IDLE_LOCK_MINUTES)).contains(&m) => None,
        _ => Some(format!(
            "must be a whole number of minutes from 1 to {MAX_IDLE_LOCK_MINUTES}"
        )),
    }
}

impl Default for SettingsFile {
    fn default() -> Self {
        SettingsFile {
            frontal: "demo".into(),
            profile: "demo".into(),
            depth: "demo".into(),
            landmark_model: PathBuf::from(DEFAULT_DLIB_MODEL_PATH),
            protocol_file: None,
            idle_lock_minutes: DEFAULT_IDLE_LOCK_MINUTES,
            calibration_board: default_board(),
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
    #[error("{}: field {field}: {problem}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        problem: String,
    },
    #[error("{}: {source}", path.display())]
    Unusable {
        path: PathBuf,
        source: Box<SettingsError>,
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

/// What a field of `settings.json` holds.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Text,
    TextOrNull,
    /// A whole number of minutes; may be absent (older files).
    IdleMinutes,
    /// `{"cols": …, "rows": …, "square_mm": …}`; may be absent (older files).
    Board,
}

/// The fields of `settings.json` and what each holds.
const FIELDS: [(&str, Kind); 7] = [
    ("frontal", Kind::Text),
    ("profile", Kind::Text),
    ("depth", Kind::Text),
    ("landmark_model", Kind::Text),
    ("protocol_file", Kind::TextOrNull),
    ("idle_lock_minutes", Kind::IdleMinutes),
    ("calibration_board", Kind::Board),
];

/// Why `value` is not a board, or `None` when it is one.
fn board_problem(value: &serde_json::Value) -> Option<String> {
    let shape = "must be {\"cols\": inner corners, \"rows\": inner corners, \"square_mm\": length}";
    let Ok(board) = serde_json::from_value::<Board>(value.clone()) else {
        return Some(format!("{shape}, found {value}"));
    };
    Board::new(board.cols, board.rows, board.square_mm)
        .err()
        .map(|e| e.to_string())
}

/// Checks the JSON field by field, so that an error names the field at fault (serde alone
/// says "invalid type: integer, expected a string at line 1 column 14").
fn check_fields(value: &serde_json::Value, path: &Path) -> Result<(), SettingsError> {
    let field_error = |field: &str, problem: String| SettingsError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        problem,
    };
    let Some(object) = value.as_object() else {
        return Err(field_error(
            "(the whole file)",
            "must be a JSON object of settings".into(),
        ));
    };
    let known: Vec<&str> = FIELDS.iter().map(|(name, _)| *name).collect();
    if let Some(unknown) = object.keys().find(|key| !known.contains(&key.as_str())) {
        return Err(field_error(
            unknown,
            format!("unknown field (the fields are {})", known.join(", ")),
        ));
    }
    for (name, kind) in FIELDS {
        match (kind, object.get(name)) {
            (Kind::Text | Kind::TextOrNull, Some(serde_json::Value::String(_))) => {}
            (Kind::TextOrNull, Some(serde_json::Value::Null) | None) => {}
            (Kind::IdleMinutes | Kind::Board, None) => {}
            (Kind::Board, Some(value)) => {
                if let Some(problem) = board_problem(value) {
                    return Err(field_error(name, problem));
                }
            }
            (Kind::IdleMinutes, Some(value)) => {
                if let Some(problem) = idle_lock_problem(value.as_u64()) {
                    return Err(field_error(name, format!("{problem}, found {value}")));
                }
            }
            (_, None) => return Err(field_error(name, "is missing".into())),
            (_, Some(other)) => {
                return Err(field_error(
                    name,
                    format!(
                        "must be text{}, found {other}",
                        if kind == Kind::TextOrNull {
                            " or null"
                        } else {
                            ""
                        }
                    ),
                ))
            }
        }
    }
    Ok(())
}

/// The booth settings in force: `<dir>/settings.json` read and checked (the demo defaults
/// when there is no file yet). Every error names the file, and the field when one is at
/// fault, so the screen can show what to fix instead of silently using the demo.
pub fn load_booth_settings(data_dir: &Path) -> Result<BoothSettings, SettingsError> {
    let file = SettingsFile::load(data_dir)?;
    file.to_booth().map_err(|source| SettingsError::Unusable {
        path: data_dir.join(SETTINGS_FILE),
        source: Box::new(source),
    })
}

impl SettingsFile {
    /// Reads `<dir>/settings.json`; the defaults when the file does not exist yet.
    pub fn load(data_dir: &Path) -> Result<SettingsFile, SettingsError> {
        let path = data_dir.join(SETTINGS_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let value: serde_json::Value =
                    serde_json::from_str(&text).map_err(|source| SettingsError::Json {
                        path: path.clone(),
                        source,
                    })?;
                check_fields(&value, &path)?;
                serde_json::from_value(value).map_err(|source| SettingsError::Json { path, source })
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
        self.idle_lock()?;
        let path = data_dir.join(SETTINGS_FILE);
        let json = serde_json::to_vec_pretty(self).map_err(|source| SettingsError::Json {
            path: path.clone(),
            source,
        })?;
        write_atomically(&path, &json, Existing::Replace)
            .map_err(|source| SettingsError::Write { path, source })
    }

    /// The calibration board, checked.
    pub fn board(&self) -> Result<Board, SettingsError> {
        let b = self.calibration_board;
        Board::new(b.cols, b.rows, b.square_mm).map_err(|e| SettingsError::Invalid {
            field: "calibration_board",
            problem: e.to_string(),
        })
    }

    /// The idle time after which the window locks, checked (1 to
    /// [`MAX_IDLE_LOCK_MINUTES`] minutes).
    pub fn idle_lock(&self) -> Result<std::time::Duration, SettingsError> {
        match idle_lock_problem(Some(u64::from(self.idle_lock_minutes))) {
            None => Ok(std::time::Duration::from_secs(
                60 * u64::from(self.idle_lock_minutes),
            )),
            Some(problem) => Err(SettingsError::Invalid {
                field: "idle_lock_minutes",
                problem: format!("{problem}, found {}", self.idle_lock_minutes),
            }),
        }
    }

    /// The booth settings these describe: the protocol file is read and validated here, the
    /// model file must exist (it is loaded when a capture starts).
    pub fn to_booth(&self) -> Result<BoothSettings, SettingsError> {
        self.board()?;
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
        assert!(
            err.contains("field frontal: must be text, found 3"),
            "{err}"
        );
    }

    #[test]
    fn unusable_settings_name_the_file_and_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join(SETTINGS_FILE);
        let write = |json: &str| std::fs::write(&file, json).unwrap();
        let problem = || load_booth_settings(dir.path()).unwrap_err().to_string();
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/x.dat", "protocl_file": null}"#,
        );
        let err = problem();
        assert!(
            err.contains(&file.display().to_string())
                && err.contains("field protocl_file: unknown field"),
            "{err}"
        );
        write(r#"{"frontal": "demo", "profile": "demo", "landmark_model": "/x.dat"}"#);
        assert!(
            problem().contains("field depth: is missing"),
            "{}",
            problem()
        );
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/nonexistent/model.dat"}"#,
        );
        let err = problem();
        assert!(
            err.starts_with(&format!("{}: landmark_model:", file.display()))
                && err.contains("/nonexistent/model.dat"),
            "{err}"
        );
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/x.dat", "idle_lock_minutes": 0}"#,
        );
        assert!(
            problem().contains(
                "field idle_lock_minutes: must be a whole number of minutes from 1 to 60, found 0"
            ),
            "{}",
            problem()
        );
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/x.dat", "idle_lock_minutes": "5"}"#,
        );
        assert!(
            problem().contains("field idle_lock_minutes: must be a whole number"),
            "{}",
            problem()
        );
        // Files from before the setting get the 5 minutes of issue 11; a saved value is kept.
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/x.dat"}"#,
        );
        let older = SettingsFile::load(dir.path()).unwrap();
        assert_eq!(
            older.idle_lock().unwrap(),
            std::time::Duration::from_secs(300)
        );
        write(
            r#"{"frontal": "demo", "profile": "demo", "depth": "demo", "landmark_model": "/x.dat", "idle_lock_minutes": 12}"#,
        );
        let chosen = SettingsFile::load(dir.path()).unwrap();
        assert_eq!(
            chosen.idle_lock().unwrap(),
            std::time::Duration::from_secs(720)
        );
        write("{ not json");
        assert!(
            problem().contains(&file.display().to_string()),
            "{}",
            problem()
        );
    }
}
