//! Extrinsics between two calibrated cameras (frontal ↔ profile ↔ depth/IR) from views in
//! which both see the whole board, as OpenCV's `stereoCalibrate` with `CALIB_FIX_INTRINSIC`:
//! each view's board pose in camera A and in camera B ([`solve_pnp`]) gives one estimate of the
//! A → B transform; the component-wise median of those starts a Levenberg–Marquardt over the
//! A → B transform and every view's board pose in A, minimising the reprojection error in both
//! images. Both cameras must number the corners alike: use a board with cols + rows odd (see
//! [`super::corners`]).

use nalgebra::{DMatrix, DVector, Point2};
use serde::{Deserialize, Serialize};

use super::calibrate::{solve_pnp, Reprojection};
use super::lm::{levenberg_marquardt, LeastSquares};
use super::{Board, CalibrationError, CameraModel, Pose};

/// The pose of camera B in camera A's frame, as a transform p_B = R p_A + t (mm).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StereoCalibration {
    pub a_to_b: Pose,
    /// RMS over the corners of both images of every pair (pixels).
    pub rms_px: f64,
    pub views: usize,
}

pub fn calibrate_stereo(
    cam_a: &CameraModel,
    cam_b: &CameraModel,
    board: &Board,
    pairs: &[(Vec<Point2<f64>>, Vec<Point2<f64>>)],
) -> Result<StereoCalibration, CalibrationError> {
    if pairs.is_empty() {
        return Err(CalibrationError::TooFewViews {
            found: 0,
            needed: 1,
        });
    }
    let n = board.corner_count();
    let mut poses_a = Vec::new();
    let mut rel: Vec<Pose> = Vec::new();
    for (k, (a, b)) in pairs.iter().enumerate() {
        if a.len() != n || b.len() != n {
            return Err(CalibrationError::Degenerate(format!(
                "pair {k}: corner counts differ from the board's {n}"
            )));
        }
        let pa = solve_pnp(cam_a, board, a).ok_or_else(|| {
            CalibrationError::Degenerate(format!("pair {k}: no pose in camera A"))
        })?;
        let pb = solve_pnp(cam_b, board, b).ok_or_else(|| {
            CalibrationError::Degenerate(format!("pair {k}: no pose in camera B"))
        })?;
        rel.push(pb.compose(&pa.inverse()));
        poses_a.push(pa);
    }
    let median = |f: &dyn Fn(&Pose) -> f64| {
        let mut v: Vec<f64> = rel.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let init = Pose {
        rvec: [
            median(&|p| p.rvec[0]),
            median(&|p| p.rvec[1]),
            median(&|p| p.rvec[2]),
        ],
        tvec: [
            median(&|p| p.tvec[0]),
            median(&|p| p.tvec[1]),
            median(&|p| p.tvec[2]),
        ],
    };
    let obj = board.object_points();
    let problem = Stereo {
        a: Reprojection {
            obj: &obj,
            views: pairs.iter().map(|p| p.0.as_slice()).collect(),
            fixed: Some(*cam_a),
        },
        b: Reprojection {
            obj: &obj,
            views: pairs.iter().map(|p| p.1.as_slice()).collect(),
            fixed: Some(*cam_b),
        },
    };
    let mut params = DVector::zeros(6 + 6 * pairs.len());
    params.as_mut_slice()[..6].copy_from_slice(&[
        init.rvec[0],
        init.rvec[1],
        init.rvec[2],
        init.tvec[0],
        init.tvec[1],
        init.tvec[2],
    ]);
    for (k, p) in poses_a.iter().enumerate() {
        params.as_mut_slice()[6 + 6 * k..12 + 6 * k].copy_from_slice(&[
            p.rvec[0], p.rvec[1], p.rvec[2], p.tvec[0], p.tvec[1], p.tvec[2],
        ]);
    }
    let report = levenberg_marquardt(&problem, &mut params, 100);
    if params.iter().any(|p| !p.is_finite()) {
        return Err(CalibrationError::Degenerate(
            "the stereo solve diverged".into(),
        ));
    }
    let count = (2 * n * pairs.len()) as f64;
    Ok(StereoCalibration {
        a_to_b: Pose {
            rvec: [params[0], params[1], params[2]],
            tvec: [params[3], params[4], params[5]],
        },
        rms_px: (2.0 * report.cost / count).sqrt(),
        views: pairs.len(),
    })
}

/// Residuals of A (views' poses) and B (the same poses moved by A → B), stacked.
struct Stereo<'a> {
    a: Reprojection<'a>,
    b: Reprojection<'a>,
}

impl Stereo<'_> {
    fn split(&self, p: &DVector<f64>) -> (DVector<f64>, DVector<f64>) {
        let rel = Pose {
            rvec: [p[0], p[1], p[2]],
            tvec: [p[3], p[4], p[5]],
        };
        let views = (p.len() - 6) / 6;
        let pa = DVector::from_column_slice(&p.as_slice()[6..]);
        let mut pb = DVector::zeros(6 * views);
        for k in 0..views {
            let s = &p.as_slice()[6 + 6 * k..12 + 6 * k];
            let q = rel.compose(&Pose {
                rvec: [s[0], s[1], s[2]],
                tvec: [s[3], s[4], s[5]],
            });
            pb.as_mut_slice()[6 * k..6 * k + 6].copy_from_slice(&[
                q.rvec[0], q.rvec[1], q.rvec[2], q.tvec[0], q.tvec[1], q.tvec[2],
            ]);
        }
        (pa, pb)
    }
}

impl LeastSquares for Stereo<'_> {
    fn residuals(&self, p: &DVector<f64>) -> DVector<f64> {
        let (pa, pb) = self.split(p);
        let ra = self.a.residuals(&pa);
        let rb = self.b.residuals(&pb);
        DVector::from_iterator(ra.len() + rb.len(), ra.iter().chain(rb.iter()).copied())
    }

    fn jacobian(&self, p: &DVector<f64>) -> DMatrix<f64> {
        let r0 = self.residuals(p);
        let mut j = DMatrix::zeros(r0.len(), p.len());
        for c in 0..p.len() {
            let h = 1e-6 * p[c].abs().max(1.0);
            let mut pp = p.clone();
            pp[c] += h;
            let rp = self.residuals(&pp);
            pp[c] -= 2.0 * h;
            let rm = self.residuals(&pp);
            j.set_column(c, &((rp - rm) / (2.0 * h)));
        }
        j
    }
}
