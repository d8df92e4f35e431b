//! Coverage feedback while views are collected: a calibration is only as good as the image
//! regions and board tilts its views span (Zhang 2000 §5: parallel boards are degenerate; the
//! distortion terms are only observed where corners fall, mostly near the image border).
//! The image is divided into 3 × 3 regions, each needing corners from the views; the tilts
//! needed are a frontal board and a board turned more than 15° each way about both axes.

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use super::calibrate::solve_pnp;
use super::{Board, CameraModel};

/// Corners a region needs before it counts as covered.
pub const CORNERS_PER_REGION: usize = 4;
/// Tilt (degrees) beyond which a board counts as turned.
pub const TILT_DEG: f64 = 15.0;

const REGION_NAMES: [&str; 9] = [
    "top-left",
    "top",
    "top-right",
    "left",
    "centre",
    "right",
    "bottom-left",
    "bottom",
    "bottom-right",
];
const TILT_NAMES: [&str; 5] = [
    "frontal",
    "turned left (yaw < −15°)",
    "turned right (yaw > 15°)",
    "tilted up (pitch < −15°)",
    "tilted down (pitch > 15°)",
];

/// Accumulated coverage of the views seen so far.
#[derive(Debug, Clone)]
pub struct Coverage {
    width: f64,
    height: f64,
    regions: [usize; 9],
    tilts: [usize; 5],
    views: usize,
}

/// What is covered and what is missing, for the screen and the CLI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageReport {
    pub views: usize,
    /// Corners per region, row by row from the top-left.
    pub region_corners: [usize; 9],
    pub missing_regions: Vec<String>,
    pub missing_tilts: Vec<String>,
}

impl CoverageReport {
    pub fn complete(&self) -> bool {
        self.missing_regions.is_empty() && self.missing_tilts.is_empty()
    }
}

impl Coverage {
    pub fn new(width: u32, height: u32) -> Self {
        Coverage {
            width: f64::from(width),
            height: f64::from(height),
            regions: [0; 9],
            tilts: [0; 5],
            views: 0,
        }
    }

    /// Adds one view's corners; its tilt is measured with `camera` (the calibration so far, or
    /// nominal intrinsics before the first solve).
    pub fn add(&mut self, corners: &[Point2<f64>], board: &Board, camera: &CameraModel) {
        self.views += 1;
        for c in corners {
            let col = ((c.x / self.width * 3.0).floor() as isize).clamp(0, 2) as usize;
            let row = ((c.y / self.height * 3.0).floor() as isize).clamp(0, 2) as usize;
            self.regions[row * 3 + col] += 1;
        }
        if let Some(pose) = solve_pnp(camera, board, corners) {
            let n = pose.rotation() * Vector3::z();
            let yaw = n.x.atan2(n.z).to_degrees();
            let pitch = n.y.atan2(n.z).to_degrees();
            if yaw.abs() < TILT_DEG && pitch.abs() < TILT_DEG {
                self.tilts[0] += 1;
            }
            if yaw < -TILT_DEG {
                self.tilts[1] += 1;
            }
            if yaw > TILT_DEG {
                self.tilts[2] += 1;
            }
            if pitch < -TILT_DEG {
                self.tilts[3] += 1;
            }
            if pitch > TILT_DEG {
                self.tilts[4] += 1;
            }
        }
    }

    pub fn report(&self) -> CoverageReport {
        CoverageReport {
            views: self.views,
            region_corners: self.regions,
            missing_regions: (0..9)
                .filter(|&k| self.regions[k] < CORNERS_PER_REGION)
                .map(|k| REGION_NAMES[k].to_string())
                .collect(),
            missing_tilts: (0..5)
                .filter(|&k| self.tilts[k] == 0)
                .map(|k| TILT_NAMES[k].to_string())
                .collect(),
        }
    }
}
