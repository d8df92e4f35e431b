//! Errors of fusion and its inputs, naming the file, line or setting at fault.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::capture::CaptureError;

#[derive(Debug, Error)]
pub enum ReconError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("trajectory {path}, line {line}: {reason}")]
    Trajectory {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("recording {path}: {reason}")]
    Recording { path: PathBuf, reason: String },
    #[error(transparent)]
    Capture(#[from] CaptureError),
    #[error("setting {name}: {reason}")]
    Setting { name: &'static str, reason: String },
    #[error("fusion cancelled after {frames} frames")]
    Cancelled { frames: usize },
}

impl ReconError {
    pub fn io(path: &Path, source: std::io::Error) -> ReconError {
        ReconError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
