//! Intrinsic calibration from several views of the board, as OpenCV's `calibrateCamera` with
//! its default flags: Zhang's closed form ([`super::zhang`]) gives K and the poses with zero
//! distortion, then Levenberg–Marquardt ([`super::lm`]) minimises the reprojection error over
//! fx, fy, cx, cy, k1, k2, p1, p2, k3 and every view's pose (Zhang 2000, §3.2–3.3, eq. 14 with
//! OpenCV's distortion model). RMS is OpenCV's: √(Σ‖x − x̂‖² / N) over all corners (and per
//! view over that view's). A view whose RMS exceeds both 3× the median and
//! [`CalibrationOptions::reject_floor_px`] is rejected (a misdetected or moving board) and the
//! solve repeated without it, worst first, while at least [`CalibrationOptions::min_views`]
//! remain.

use nalgebra::{DMatrix, DVector, Point2, Point3};
use serde::{Deserialize, Serialize};

use super::homography::homography;
use super::lm::{levenberg_marquardt, LeastSquares};
use super::zhang::{intrinsics_from_homographies, pose_from_normalised_homography};
use super::{Board, CalibrationError, CameraModel, Distortion, Pose};

#[derive(Debug, Clone, Copy)]
pub struct CalibrationOptions {
    pub min_views: usize,
    /// A view is rejected only if its RMS is also above this (pixels).
    pub reject_floor_px: f64,
    pub max_iterations: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            min_views: 3,
            reject_floor_px: 0.5,
            max_iterations: 100,
        }
    }
}

/// One input view after the solve.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ViewResult {
    /// Index among the views given.
    pub index: usize,
    /// Board → camera pose (mm); `None` for rejected views.
    pub pose: Option<Pose>,
    /// RMS reprojection error of this view's corners (pixels), with the final camera (a
    /// rejected view is measured against its own best pose under that camera).
    pub rms_px: f64,
    pub used: bool,
}

/// A solved camera.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CameraCalibration {
    pub camera: CameraModel,
    pub board: Board,
    /// RMS over the corners of the views used.
    pub rms_px: f64,
    pub views: Vec<ViewResult>,
}

impl CameraCalibration {
    pub fn views_used(&self) -> usize {
        self.views.iter().filter(|v| v.used).count()
    }
}

/// Calibrates one camera from the corners of each view (board order, as
/// [`super::find_chessboard_corners`] returns them).
pub fn calibrate_camera(
    board: &Board,
    views: &[Vec<Point2<f64>>],
    width: u32,
    height: u32,
    opts: &CalibrationOptions,
) -> Result<CameraCalibration, CalibrationError> {
    for (i, v) in views.iter().enumerate() {
        if v.len() != board.corner_count() {
            return Err(CalibrationError::Degenerate(format!(
                "view {i} has {} corners, the board {}",
                v.len(),
                board.corner_count()
            )));
        }
    }
    let mut used: Vec<usize> = (0..views.len()).collect();
    loop {
        if used.len() < opts.min_views.max(2) {
            return Err(CalibrationError::TooFewViews {
                found: used.len(),
                needed: opts.min_views.max(2),
            });
        }
        let subset: Vec<&Vec<Point2<f64>>> = used.iter().map(|&i| &views[i]).collect();
        let (camera, poses) = solve(board, &subset, width, height, opts)?;
        let rms: Vec<f64> = subset
            .iter()
            .zip(&poses)
            .map(|(v, p)| view_rms(&camera, board, p, v))
            .collect();
        let mut sorted = rms.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let worst = rms
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, &r)| (k, r));
        if let Some((k, r)) = worst {
            if r > 3.0 * median && r > opts.reject_floor_px && used.len() > opts.min_views.max(2) {
                used.remove(k);
                continue;
            }
        }
        let n = board.corner_count() as f64;
        let total = (rms.iter().map(|r| r * r * n).sum::<f64>() / (n * rms.len() as f64)).sqrt();
        let mut results = Vec::with_capacity(views.len());
        for (i, v) in views.iter().enumerate() {
            if let Some(k) = used.iter().position(|&u| u == i) {
                results.push(ViewResult {
                    index: i,
                    pose: Some(poses[k]),
                    rms_px: rms[k],
                    used: true,
                });
            } else {
                let rms_px = solve_pnp(&camera, board, v)
                    .map(|p| view_rms(&camera, board, &p, v))
                    .unwrap_or(f64::NAN);
                results.push(ViewResult {
                    index: i,
                    pose: None,
                    rms_px,
                    used: false,
                });
            }
        }
        return Ok(CameraCalibration {
            camera,
            board: *board,
            rms_px: total,
            views: results,
        });
    }
}

/// RMS reprojection error of one view.
pub fn view_rms(camera: &CameraModel, board: &Board, pose: &Pose, corners: &[Point2<f64>]) -> f64 {
    let obj = board.object_points();
    let sum: f64 = obj
        .iter()
        .zip(corners)
        .map(|(o, c)| (camera.project(&pose.transform(o)) - c).norm_squared())
        .sum();
    (sum / obj.len() as f64).sqrt()
}

/// The board's pose in a calibrated camera (OpenCV's `solvePnP` for a planar target):
/// homography of the undistorted normalised corners, then LM on the reprojection error.
pub fn solve_pnp(camera: &CameraModel, board: &Board, corners: &[Point2<f64>]) -> Option<Pose> {
    let obj = board.object_points();
    let plane: Vec<Point2<f64>> = obj.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let norm: Vec<Point2<f64>> = corners
        .iter()
        .map(|c| {
            let (x, y) = camera.normalise(c.x, c.y);
            Point2::new(x, y)
        })
        .collect();
    let g = homography(&plane, &norm)?;
    let init = pose_from_normalised_homography(&g)?;
    let problem = Reprojection {
        obj: &obj,
        views: vec![corners],
        fixed: Some(*camera),
    };
    let mut params = DVector::from_iterator(6, init.rvec.into_iter().chain(init.tvec));
    levenberg_marquardt(&problem, &mut params, 50);
    Some(pose_at(&params, 0))
}

fn solve(
    board: &Board,
    views: &[&Vec<Point2<f64>>],
    width: u32,
    height: u32,
    opts: &CalibrationOptions,
) -> Result<(CameraModel, Vec<Pose>), CalibrationError> {
    let obj = board.object_points();
    let plane: Vec<Point2<f64>> = obj.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let hs: Vec<_> = views
        .iter()
        .map(|v| homography(&plane, v))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| {
            CalibrationError::Degenerate("a view's corners are degenerate (collinear)".into())
        })?;
    // OpenCV's fallback when the closed form fails: principal point at the centre.
    let [fx, fy, cx, cy] = intrinsics_from_homographies(&hs, width, height).unwrap_or_else(|| {
        let f = f64::from(width.max(height));
        [
            f,
            f,
            (f64::from(width) - 1.0) / 2.0,
            (f64::from(height) - 1.0) / 2.0,
        ]
    });
    let mut camera = CameraModel {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        distortion: Distortion::default(),
    };
    let kinv = camera
        .k()
        .try_inverse()
        .ok_or_else(|| CalibrationError::Degenerate("singular initial intrinsics".into()))?;
    let mut params = DVector::zeros(9 + 6 * views.len());
    params.as_mut_slice()[..9].copy_from_slice(&[fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0]);
    for (k, h) in hs.iter().enumerate() {
        let pose = pose_from_normalised_homography(&(kinv * h)).ok_or_else(|| {
            CalibrationError::Degenerate(format!("view {k}: no pose from its homography"))
        })?;
        params.as_mut_slice()[9 + 6 * k..9 + 6 * k + 6].copy_from_slice(&[
            pose.rvec[0],
            pose.rvec[1],
            pose.rvec[2],
            pose.tvec[0],
            pose.tvec[1],
            pose.tvec[2],
        ]);
    }
    let problem = Reprojection {
        obj: &obj,
        views: views.iter().map(|v| v.as_slice()).collect(),
        fixed: None,
    };
    levenberg_marquardt(&problem, &mut params, opts.max_iterations);
    if params.iter().any(|p| !p.is_finite()) || params[0] <= 0.0 || params[1] <= 0.0 {
        return Err(CalibrationError::Degenerate("the solve diverged".into()));
    }
    camera = camera_at(&params, width, height);
    let poses = (0..views.len())
        .map(|k| pose_at(&params, 9 + 6 * k))
        .collect();
    Ok((camera, poses))
}

fn camera_at(p: &DVector<f64>, width: u32, height: u32) -> CameraModel {
    CameraModel {
        width,
        height,
        fx: p[0],
        fy: p[1],
        cx: p[2],
        cy: p[3],
        distortion: Distortion {
            k1: p[4],
            k2: p[5],
            p1: p[6],
            p2: p[7],
            k3: p[8],
        },
    }
}

fn pose_at(p: &DVector<f64>, at: usize) -> Pose {
    Pose {
        rvec: [p[at], p[at + 1], p[at + 2]],
        tvec: [p[at + 3], p[at + 4], p[at + 5]],
    }
}

/// Reprojection residuals of several views: the camera's 9 parameters (unless fixed) then 6
/// pose parameters per view (Rodrigues vector, translation).
pub(crate) struct Reprojection<'a> {
    pub obj: &'a [Point3<f64>],
    pub views: Vec<&'a [Point2<f64>]>,
    pub fixed: Option<CameraModel>,
}

impl Reprojection<'_> {
    fn offset(&self) -> usize {
        if self.fixed.is_some() {
            0
        } else {
            9
        }
    }

    fn camera(&self, p: &DVector<f64>) -> CameraModel {
        self.fixed.unwrap_or_else(|| camera_at(p, 0, 0))
    }

    fn view_residuals(&self, camera: &CameraModel, pose: &Pose, k: usize, out: &mut [f64]) {
        let r = pose.rotation();
        let t = pose.translation();
        for (n, (o, c)) in self.obj.iter().zip(self.views[k]).enumerate() {
            let q = camera.project(&(r * o + t));
            out[2 * n] = q.x - c.x;
            out[2 * n + 1] = q.y - c.y;
        }
    }
}

fn step_for(v: f64) -> f64 {
    1e-6 * v.abs().max(1.0)
}

impl LeastSquares for Reprojection<'_> {
    fn residuals(&self, p: &DVector<f64>) -> DVector<f64> {
        let m = 2 * self.obj.len();
        let mut out = DVector::zeros(m * self.views.len());
        let camera = self.camera(p);
        for k in 0..self.views.len() {
            let pose = pose_at(p, self.offset() + 6 * k);
            self.view_residuals(
                &camera,
                &pose,
                k,
                &mut out.as_mut_slice()[k * m..(k + 1) * m],
            );
        }
        out
    }

    /// Central differences, exploiting that a view's pose moves only its own residuals.
    fn jacobian(&self, p: &DVector<f64>) -> DMatrix<f64> {
        let m = 2 * self.obj.len();
        let rows = m * self.views.len();
        let mut j = DMatrix::zeros(rows, p.len());
        let off = self.offset();
        for c in 0..off {
            let h = step_for(p[c]);
            let mut pp = p.clone();
            pp[c] += h;
            let rp = self.residuals(&pp);
            pp[c] -= 2.0 * h;
            let rm = self.residuals(&pp);
            j.set_column(c, &((rp - rm) / (2.0 * h)));
        }
        let camera = self.camera(p);
        let mut bufp = vec![0.0; m];
        let mut bufm = vec![0.0; m];
        for k in 0..self.views.len() {
            for q in 0..6 {
                let c = off + 6 * k + q;
                let h = step_for(p[c]);
                let mut pp = p.clone();
                pp[c] += h;
                self.view_residuals(&camera, &pose_at(&pp, off + 6 * k), k, &mut bufp);
                pp[c] -= 2.0 * h;
                self.view_residuals(&camera, &pose_at(&pp, off + 6 * k), k, &mut bufm);
                for r in 0..m {
                    j[(k * m + r, c)] = (bufp[r] - bufm[r]) / (2.0 * h);
                }
            }
        }
        j
    }
}
