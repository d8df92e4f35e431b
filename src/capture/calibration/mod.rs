//! Booth calibration (issue 14): a printed chessboard shown to each camera gives its intrinsics
//! and lens distortion, and views of the board seen by two cameras at once give the pose of one
//! camera in the other (frontal ↔ profile ↔ depth/IR). Without it the depth cannot be registered
//! to the colour cameras and no millimetre is measured (thesis 4.2.1, 5.3).
//!
//! One concept per file, in pipeline order:
//! - [`grey`]: the grey image the detector works on, bilinear sampling;
//! - [`board`]: the chessboard's geometry (inner corners, square length);
//! - [`camera_model`]: the pinhole camera with OpenCV's radial/tangential distortion;
//! - [`corners`]: chessboard inner-corner detection (saddle points, grid growth, colour check);
//! - [`subpix`]: sub-pixel refinement by gradient orthogonality (OpenCV's `cornerSubPix`);
//! - [`homography`]: normalised DLT of a plane-to-image homography;
//! - [`lm`]: a small dense Levenberg–Marquardt;
//! - [`zhang`]: Zhang's closed-form intrinsics and per-view poses from homographies;
//! - [`calibrate`]: the full intrinsic calibration (as OpenCV's `calibrateCamera`), RMS and
//!   rejection of bad views;
//! - [`coverage`]: which image regions and board tilts are still missing;
//! - [`stereo`]: extrinsics between two calibrated cameras;
//! - [`render`]: rendered board views through a known camera (test data with ground truth);
//! - [`booth`]: the booth's calibration as one value (cameras per stream, transforms between
//!   streams), what the store versions and each recording's manifest carries;
//! - [`reproject`]: a depth frame registered to a colour camera with it.

pub mod board;
pub mod board_views;
pub mod booth;
pub mod calibrate;
pub mod camera_model;
pub mod corners;
pub mod coverage;
pub mod error;
pub mod grey;
pub mod homography;
pub mod lm;
pub mod render;
pub mod reproject;
pub mod session;
pub mod stereo;
pub mod subpix;
pub mod zhang;

pub use board::Board;
pub use booth::{
    BoothCalibration, CalibrationInForce, IntrinsicsOrigin, StreamCalibration, StreamExtrinsics,
};
pub use calibrate::{calibrate_camera, CalibrationOptions, CameraCalibration, ViewResult};
pub use camera_model::{CameraModel, Distortion, Pose};
pub use corners::{find_chessboard_corners, DetectOptions};
pub use coverage::{Coverage, CoverageReport};
pub use error::CalibrationError;
pub use grey::GreyImage;
pub use reproject::{register_depth, RegisteredDepth, ReprojectError};
pub use stereo::{calibrate_stereo, StereoCalibration};
pub use subpix::{corner_subpix, SubpixOptions};
