//! Errors of the calibration: each names the view (image file or index) and what was wrong.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// An image file could not be read or decoded.
    #[error("{path}: {reason}")]
    Image { path: PathBuf, reason: String },
    /// The board description is unusable (fewer than 2×2 inner corners, non-positive square).
    #[error("invalid board: {0}")]
    InvalidBoard(String),
    /// The chessboard was not found, or not completely, in an image: the detector reports this
    /// rather than returning corners it is not sure of.
    #[error("board not found: {0}")]
    BoardNotFound(String),
    /// Too few usable views for the solve.
    #[error("{found} usable view(s), at least {needed} needed")]
    TooFewViews { found: usize, needed: usize },
    /// The solve failed numerically (degenerate views, all boards parallel, ...).
    #[error("calibration failed: {0}")]
    Degenerate(String),
}
