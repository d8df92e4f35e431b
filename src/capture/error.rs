//! Errors of the capture layer. Every variant that comes from outside the program (a device, a
//! recording folder, an imported data set) names the device or the file so that an operator can
//! find and fix the culprit without reading logs.

use std::path::PathBuf;

/// Everything that can go wrong while opening, reading, writing or replaying a frame stream.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The recording folder has no `manifest.json`.
    #[error("{path}: recording manifest not found")]
    ManifestMissing { path: PathBuf },
    /// The manifest is not valid JSON or does not have the documented fields.
    #[error("{path}: invalid recording manifest: {reason}")]
    ManifestInvalid { path: PathBuf, reason: String },
    /// A file is larger than anything its role can legitimately be (a corrupt or wrong file).
    #[error("{path}: file is {bytes} bytes, more than the {limit} allowed")]
    FileTooLarge {
        path: PathBuf,
        bytes: u64,
        limit: u64,
    },
    /// The manifest was written by a newer (or unknown) version of the recording format.
    #[error("{path}: recording format version {found} is not supported (this program reads version {supported})")]
    UnsupportedFormatVersion {
        path: PathBuf,
        found: u64,
        supported: u32,
    },
    /// A timestamps file has a malformed line or indices/times out of order.
    #[error("{path}, line {line}: {reason}")]
    TimestampsInvalid {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// A stream of a recording lists no frames at all.
    #[error("{path}: stream '{stream}' has no frames")]
    NoFrames { stream: String, path: PathBuf },
    /// A frame file is missing, truncated, corrupt or does not match its stream's declared
    /// size and pixel format.
    #[error("{path}: bad frame: {reason}")]
    BadFrame { path: PathBuf, reason: String },
    /// The requested camera or depth sensor does not exist.
    #[error("device '{device}' not found ({available})")]
    DeviceNotFound { device: String, available: String },
    /// A device exists but failed to open, configure or deliver a frame.
    #[error("device '{device}': {reason}")]
    Device { device: String, reason: String },
    /// An imported data set (TUM RGB-D) has a malformed index file or frame.
    #[error("{path}, line {line}: {reason}")]
    ImportInvalid {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// A frame handed to a writer or sync routine does not belong to the stream it was given to.
    #[error("stream '{stream}': {reason}")]
    StreamMismatch { stream: String, reason: String },
    /// A caller-supplied parameter is out of its valid range.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// The background thread of a live stream stopped unexpectedly.
    #[error("stream '{stream}': capture thread panicked")]
    ThreadPanicked { stream: String },
}

impl CaptureError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        CaptureError::Io {
            path: path.into(),
            source,
        }
    }

    /// A frame-level problem in `path`.
    pub fn bad_frame(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        CaptureError::BadFrame {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
