//! Head pose (yaw, pitch, roll) from the 68 iBUG landmarks and the camera intrinsics.
//!
//! The thesis assumes frontal images and normalises every distance by the distance between the
//! eyes (4.3.2); it names head-pose deviation as the main bias of that normalisation (4.5,
//! "A further limitation of the proposed method is its 2D nature"). The booth therefore measures
//! the pose live and only captures when the face is frontal (see `gates`).
//!
//! Method: a perspective-n-point problem between image landmarks and a generic 3D face.
//! - The 3D face is the `model_mm` column of `ui-assets/schemes/ibug68.json`: a symmetric adult
//!   face built from Farkas' anthropometric norms (Anthropometry of the Head and Face, 1994),
//!   documented point by point in `docs/landmark-schemes.md`.
//! - Only landmarks on rigid structures are used: the eyes (36–47) and the nose (27–35). The jaw
//!   contour is a silhouette that slides over the face when the head turns, and the lips and
//!   brows move with expression; the booth's mouth-open and tongue-out poses would otherwise
//!   tilt the estimated pitch.
//! - Initialisation by the scaled-orthographic (weak-perspective) camera fitted linearly to the
//!   centred points, the first step of DeMenthon & Davis' POSIT (1995); faces are small compared
//!   with their distance to the camera, so this lands within a few degrees of the answer.
//! - Refinement by Levenberg–Marquardt on the reprojection error in pixels, with the rotation
//!   updated on SO(3) through the exponential map.

use nalgebra::{Matrix2x3, Matrix3, Matrix6, Point2, Point3, Rotation3, Vector2, Vector3, Vector6};
use serde::Serialize;

use super::scheme::{BuiltinScheme, Scheme, SchemeError};

/// Number of points of the iBUG 68 markup the estimator reads.
pub const IBUG68_POINTS: usize = 68;

/// Landmarks on rigid structures used for pose: nose bridge and base (27–35) and both eyes
/// (36–47), in iBUG indices.
pub const RIGID_LANDMARKS: [usize; 21] = [
    27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47,
];

/// Below this ratio of the smaller to the larger spread (standard deviation) of the image
/// points, they lie on a line (or a point) and no rotation can be recovered from them.
const MIN_SPREAD_RATIO: f64 = 1e-3;
const MAX_ITERATIONS: usize = 50;
/// Stop when an update moves the pose by less than this (radians, and millimetres).
const STEP_TOLERANCE: f64 = 1e-9;

/// Why no pose could be estimated.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error("head pose needs the {expected} iBUG landmarks, got {actual} points")]
    PointCount { expected: usize, actual: usize },
    #[error("landmark {index} is not a finite number ({x}, {y})")]
    NonFiniteLandmark { index: usize, x: f64, y: f64 },
    #[error("camera intrinsics must be finite with positive focal lengths (fx {fx}, fy {fy}, cx {cx}, cy {cy})")]
    InvalidIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("the landmarks used for head pose are collinear or coincident (spread ratio {spread_ratio:.2e}); no pose can be recovered")]
    DegenerateLandmarks { spread_ratio: f64 },
    #[error("head pose estimation diverged (non-finite reprojection error)")]
    Diverged,
    #[error("the estimated head lies behind the camera; the landmarks do not fit a face")]
    BehindCamera,
    #[error("landmark scheme `{scheme}` has no 3D model positions (`model_mm`) for head pose")]
    NoModel { scheme: String },
    #[error(transparent)]
    Scheme(#[from] SchemeError),
}

/// Pinhole intrinsics in pixels (lens distortion is neglected: webcam lenses bend the face
/// region by well under a pixel, far below the landmark error).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, PoseError> {
        let valid = [fx, fy, cx, cy].iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0;
        if valid {
            Ok(CameraIntrinsics { fx, fy, cx, cy })
        } else {
            Err(PoseError::InvalidIntrinsics { fx, fy, cx, cy })
        }
    }

    /// Intrinsics of an uncalibrated camera from its horizontal field of view: square pixels,
    /// principal point at the image centre (pixel centres at integer coordinates). A focal
    /// error of 20% changes the recovered angles by about a degree near frontal, which is
    /// why an uncalibrated webcam still gates frontalness usefully.
    pub fn from_horizontal_fov(width: u32, height: u32, fov_deg: f64) -> Result<Self, PoseError> {
        let half = (fov_deg.to_radians() / 2.0).tan();
        let f = f64::from(width) / 2.0 / half;
        if !(fov_deg > 0.0 && fov_deg < 180.0) || width == 0 || height == 0 {
            return Err(PoseError::InvalidIntrinsics {
                fx: f,
                fy: f,
                cx: f64::from(width),
                cy: f64::from(height),
            });
        }
        CameraIntrinsics::new(
            f,
            f,
            (f64::from(width) - 1.0) / 2.0,
            (f64::from(height) - 1.0) / 2.0,
        )
    }

    /// Projects a point given in the camera frame (x right, y down, z forward) to pixels.
    pub fn project(&self, p: &Point3<f64>) -> Point2<f64> {
        Point2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }
}

/// A head pose: the rigid transform taking the generic face model (x to the subject's left,
/// y down, z into the head) into the camera frame (x right, y down, z forward), so that a face
/// looking straight into the camera has zero angles.
///
/// Angles follow `R = Rz(roll) · Ry(yaw) · Rx(pitch)`:
/// - yaw > 0: the face turns toward the image's left (the subject turns to their right);
/// - pitch > 0: the face tilts down (chin toward the chest);
/// - roll > 0: the head tilts clockwise in the image (toward the subject's left shoulder).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeadPose {
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// Model origin (midline, eye-corner line, nose-tip depth) in the camera frame, mm.
    pub translation_mm: [f64; 3],
    /// Centroid of the model landmarks used, in the camera frame, mm.
    pub face_centre_mm: [f64; 3],
    /// Rotation matrix, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Root-mean-square distance between the landmarks and the reprojected model, pixels.
    pub rms_reprojection_px: f64,
}

impl HeadPose {
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        let r = &self.rotation;
        Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        )
    }

    /// Builds a pose from angles and a translation (used to render synthetic views).
    pub fn from_angles(
        yaw_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
        translation_mm: [f64; 3],
    ) -> HeadPose {
        let r = rotation_from_angles(yaw_deg, pitch_deg, roll_deg);
        HeadPose {
            yaw_deg,
            pitch_deg,
            roll_deg,
            translation_mm,
            face_centre_mm: translation_mm,
            rotation: rows(r.matrix()),
            rms_reprojection_px: 0.0,
        }
    }

    /// Transforms a model point (mm) into the camera frame.
    pub fn transform(&self, model_point: &Point3<f64>) -> Point3<f64> {
        let t = Vector3::from(self.translation_mm);
        Point3::from(self.rotation_matrix() * model_point.coords + t)
    }
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn rotation_from_angles(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Rotation3<f64> {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw_deg.to_radians());
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), pitch_deg.to_radians());
    rz * ry * rx
}

/// (yaw, pitch, roll) in degrees of `R = Rz(roll) · Ry(yaw) · Rx(pitch)`.
fn angles_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let yaw = (-r[(2, 0)]).atan2((r[(0, 0)].powi(2) + r[(1, 0)].powi(2)).sqrt());
    let pitch = r[(2, 1)].atan2(r[(2, 2)]);
    let roll = r[(1, 0)].atan2(r[(0, 0)]);
    (yaw.to_degrees(), pitch.to_degrees(), roll.to_degrees())
}

/// Estimates head poses against a 3D face model.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadPoseEstimator {
    /// 3D positions of all 68 landmarks, mm.
    model: Vec<Point3<f64>>,
}

impl HeadPoseEstimator {
    /// The estimator with the generic anthropometric face of the built-in iBUG 68 scheme.
    pub fn generic() -> Result<Self, PoseError> {
        HeadPoseEstimator::from_scheme(&BuiltinScheme::Ibug68.load()?)
    }

    /// The estimator with the 3D positions of an iBUG-68-compatible scheme.
    pub fn from_scheme(scheme: &Scheme) -> Result<Self, PoseError> {
        if scheme.len() != IBUG68_POINTS {
            return Err(PoseError::PointCount {
                expected: IBUG68_POINTS,
                actual: scheme.len(),
            });
        }
        let model = scheme
            .points()
            .iter()
            .map(|p| p.model_mm.map(|[x, y, z]| Point3::new(x, y, z)))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| PoseError::NoModel {
                scheme: scheme.id.clone(),
            })?;
        Ok(HeadPoseEstimator { model })
    }

    /// The model's 68 points, mm.
    pub fn model_points(&self) -> &[Point3<f64>] {
        &self.model
    }

    /// Projects the model's 68 points through `pose` (synthetic views for tests and overlays).
    pub fn render(&self, pose: &HeadPose, camera: &CameraIntrinsics) -> Vec<Point2<f64>> {
        self.model
            .iter()
            .map(|p| camera.project(&pose.transform(p)))
            .collect()
    }

    /// The pose of the face whose 68 landmarks (pixels) are `shape`.
    pub fn estimate(
        &self,
        shape: &[Point2<f64>],
        camera: &CameraIntrinsics,
    ) -> Result<HeadPose, PoseError> {
        if shape.len() != IBUG68_POINTS {
            return Err(PoseError::PointCount {
                expected: IBUG68_POINTS,
                actual: shape.len(),
            });
        }
        if let Some((index, p)) = shape
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(PoseError::NonFiniteLandmark {
                index,
                x: p.x,
                y: p.y,
            });
        }
        CameraIntrinsics::new(camera.fx, camera.fy, camera.cx, camera.cy)?;

        let image: Vec<Point2<f64>> = RIGID_LANDMARKS.iter().map(|&i| shape[i]).collect();
        let model: Vec<Point3<f64>> = RIGID_LANDMARKS.iter().map(|&i| self.model[i]).collect();
        let normalised: Vec<Vector2<f64>> = image
            .iter()
            .map(|p| Vector2::new((p.x - camera.cx) / camera.fx, (p.y - camera.cy) / camera.fy))
            .collect();
        check_spread(&normalised)?;

        let (rotation, translation) = weak_perspective_initialisation(&normalised, &model)?;
        let (rotation, translation, rms) = refine(rotation, translation, &image, &model, camera)?;

        let centroid =
            model.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / model.len() as f64;
        let face_centre = rotation * centroid + translation;
        if model
            .iter()
            .any(|p| (rotation * p.coords + translation).z <= 0.0)
        {
            return Err(PoseError::BehindCamera);
        }
        let (yaw_deg, pitch_deg, roll_deg) = angles_from_rotation(rotation.matrix());
        Ok(HeadPose {
            yaw_deg,
            pitch_deg,
            roll_deg,
            translation_mm: translation.into(),
            face_centre_mm: face_centre.into(),
            rotation: rows(rotation.matrix()),
            rms_reprojection_px: rms,
        })
    }
}

/// Rejects point sets whose 2D spread is (nearly) one-dimensional.
fn check_spread(points: &[Vector2<f64>]) -> Result<(), PoseError> {
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let cov = points.iter().fold(nalgebra::Matrix2::zeros(), |a, p| {
        a + (p - mean) * (p - mean).transpose()
    }) / n;
    let eig = cov.symmetric_eigenvalues();
    let (small, large) = (eig.min().max(0.0), eig.max());
    let spread_ratio = if large > 0.0 {
        (small / large).sqrt()
    } else {
        0.0
    };
    if large > 0.0 && spread_ratio >= MIN_SPREAD_RATIO {
        Ok(())
    } else {
        Err(PoseError::DegenerateLandmarks { spread_ratio })
    }
}

/// Fits the scaled-orthographic camera `m ≈ s·R₁₂·X + c` to normalised image points by linear
/// least squares, projects the 2×3 block onto scaled orthonormal rows, and completes the
/// rotation with the cross product (POSIT's first iteration, DeMenthon & Davis 1995).
fn weak_perspective_initialisation(
    normalised: &[Vector2<f64>],
    model: &[Point3<f64>],
) -> Result<(Rotation3<f64>, Vector3<f64>), PoseError> {
    let n = model.len() as f64;
    let model_mean = model.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let image_mean = normalised.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mut cross = Matrix2x3::zeros();
    let mut scatter = Matrix3::zeros();
    for (m, x) in normalised.iter().zip(model) {
        let xc = x.coords - model_mean;
        cross += (m - image_mean) * xc.transpose();
        scatter += xc * xc.transpose();
    }
    let scatter_inverse = scatter.try_inverse().ok_or(PoseError::Diverged)?;
    let affine: Matrix2x3<f64> = cross * scatter_inverse;
    let svd = affine.svd(true, true);
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(PoseError::Diverged),
    };
    let scale = (svd.singular_values[0] + svd.singular_values[1]) / 2.0;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(PoseError::Diverged);
    }
    let rows12 = u * v_t;
    let r1 = Vector3::new(rows12[(0, 0)], rows12[(0, 1)], rows12[(0, 2)]);
    let r2 = Vector3::new(rows12[(1, 0)], rows12[(1, 1)], rows12[(1, 2)]);
    let r3 = r1.cross(&r2);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        r1.transpose(),
        r2.transpose(),
        r3.transpose(),
    ]));
    let rotated_mean = rotation * model_mean;
    let depth = 1.0 / scale;
    let translation = Vector3::new(
        image_mean.x * depth - rotated_mean.x,
        image_mean.y * depth - rotated_mean.y,
        depth - rotated_mean.z,
    );
    Ok((rotation, translation))
}

/// Squared reprojection error (pixels²) summed over the points, or `None` if a point is at or
/// behind the camera plane.
fn reprojection_cost(
    rotation: &Rotation3<f64>,
    translation: &Vector3<f64>,
    image: &[Point2<f64>],
    model: &[Point3<f64>],
    camera: &CameraIntrinsics,
) -> Option<f64> {
    let mut cost = 0.0;
    for (u, x) in image.iter().zip(model) {
        let p = Point3::from(rotation * x.coords + translation);
        if p.z <= 0.0 {
            return None;
        }
        cost += (camera.project(&p) - u).norm_squared();
    }
    Some(cost)
}

/// Levenberg–Marquardt on the pixel reprojection error. Parameters: a rotation increment `ω`
/// applied on the left (`R ← exp([ω]×)·R`) and the translation; for `P = R·X + t`,
/// `∂P/∂ω = −[R·X]×` and `∂P/∂t = I`.
fn refine(
    mut rotation: Rotation3<f64>,
    mut translation: Vector3<f64>,
    image: &[Point2<f64>],
    model: &[Point3<f64>],
    camera: &CameraIntrinsics,
) -> Result<(Rotation3<f64>, Vector3<f64>, f64), PoseError> {
    let mut cost = reprojection_cost(&rotation, &translation, image, model, camera)
        .ok_or(PoseError::BehindCamera)?;
    let mut damping = 1e-3;
    for _ in 0..MAX_ITERATIONS {
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        for (u, x) in image.iter().zip(model) {
            let rx = rotation * x.coords;
            let p = rx + translation;
            let inv_z = 1.0 / p.z;
            let projected = camera.project(&Point3::from(p));
            let residual = projected - u;
            // d(pixel)/dP for the pinhole projection.
            let du = Vector3::new(camera.fx * inv_z, 0.0, -camera.fx * p.x * inv_z * inv_z);
            let dv = Vector3::new(0.0, camera.fy * inv_z, -camera.fy * p.y * inv_z * inv_z);
            let skew = rx.cross_matrix();
            for (row, r) in [(du, residual.x), (dv, residual.y)] {
                // d(pixel)/dω = row · (−[R·X]×), d(pixel)/dt = row.
                let d_omega = -(row.transpose() * skew);
                let j = Vector6::new(d_omega[0], d_omega[1], d_omega[2], row.x, row.y, row.z);
                jtj += j * j.transpose();
                jtr += j * r;
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut system = jtj;
            for k in 0..6 {
                system[(k, k)] += damping * jtj[(k, k)].max(1e-12);
            }
            let step = match system.cholesky() {
                Some(c) => c.solve(&(-jtr)),
                None => {
                    damping *= 10.0;
                    continue;
                }
            };
            let omega = Vector3::new(step[0], step[1], step[2]);
            let candidate_rotation = Rotation3::new(omega) * rotation;
            let candidate_translation = translation + Vector3::new(step[3], step[4], step[5]);
            match reprojection_cost(
                &candidate_rotation,
                &candidate_translation,
                image,
                model,
                camera,
            ) {
                Some(c) if c.is_finite() && c <= cost => {
                    rotation = candidate_rotation;
                    translation = candidate_translation;
                    let converged =
                        step.norm() < STEP_TOLERANCE || cost - c <= 1e-15 * cost.max(1.0);
                    cost = c;
                    damping = (damping / 10.0).max(1e-12);
                    improved = !converged;
                    break;
                }
                _ => damping *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    let rms = (cost / image.len() as f64).sqrt();
    if rms.is_finite() {
        Ok((rotation, translation, rms))
    } else {
        Err(PoseError::Diverged)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics::from_horizontal_fov(640, 480, 60.0).unwrap()
    }

    #[test]
    fn angles_round_trip_through_the_rotation() {
        for &(yaw, pitch, roll) in &[(0.0, 0.0, 0.0), (30.0, -20.0, 10.0), (-45.0, 15.0, -25.0)] {
            let r = rotation_from_angles(yaw, pitch, roll);
            let (y, p, r) = angles_from_rotation(r.matrix());
            assert!((y - yaw).abs() < 1e-9 && (p - pitch).abs() < 1e-9 && (r - roll).abs() < 1e-9);
        }
    }

    #[test]
    fn sign_conventions_match_the_documentation() {
        let estimator = HeadPoseEstimator::generic().unwrap();
        let cam = camera();
        // The nose tip relative to the middle of the face contour at the ears (points 0 and
        // 16, 95 mm behind it): the direction the face points in the image.
        let nose_direction = |shape: &[Point2<f64>]| {
            let ears = Point2::from((shape[0].coords + shape[16].coords) / 2.0);
            shape[30] - ears
        };
        let at = |yaw, pitch| {
            nose_direction(&estimator.render(
                &HeadPose::from_angles(yaw, pitch, 0.0, [0.0, 0.0, 600.0]),
                &cam,
            ))
        };
        let frontal = at(0.0, 0.0);
        // Positive yaw points the nose to the image's left, positive pitch points it down.
        assert!(at(20.0, 0.0).x < frontal.x - 10.0);
        assert!(at(0.0, 20.0).y > frontal.y + 10.0);
        // Positive roll lowers the subject's left eye (image right, index 45).
        let rolled = estimator.render(
            &HeadPose::from_angles(0.0, 0.0, 15.0, [0.0, 0.0, 600.0]),
            &cam,
        );
        assert!(rolled[45].y > rolled[36].y + 10.0);
    }

    #[test]
    fn exact_projection_is_recovered_to_numerical_precision() {
        let estimator = HeadPoseEstimator::generic().unwrap();
        let truth = HeadPose::from_angles(25.0, -12.0, 8.0, [30.0, -20.0, 650.0]);
        let shape = estimator.render(&truth, &camera());
        let pose = estimator.estimate(&shape, &camera()).unwrap();
        assert!((pose.yaw_deg - 25.0).abs() < 1e-4, "{pose:?}");
        assert!((pose.pitch_deg + 12.0).abs() < 1e-4, "{pose:?}");
        assert!((pose.roll_deg - 8.0).abs() < 1e-4, "{pose:?}");
        assert!(pose.rms_reprojection_px < 1e-6);
        assert!((pose.translation_mm[2] - 650.0).abs() < 1e-3);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]

        /// Arbitrary landmark sets (a landmarker gone wrong) give a pose with finite angles
        /// or an error, never a panic.
        #[test]
        fn arbitrary_landmarks_never_panic(
            coords in proptest::collection::vec(-1e6f64..1e6, 2 * IBUG68_POINTS),
        ) {
            let estimator = HeadPoseEstimator::generic().unwrap();
            let shape: Vec<Point2<f64>> = coords.chunks(2).map(|c| Point2::new(c[0], c[1])).collect();
            if let Ok(pose) = estimator.estimate(&shape, &camera()) {
                proptest::prop_assert!(pose.yaw_deg.is_finite() && pose.pitch_deg.is_finite() && pose.roll_deg.is_finite());
                proptest::prop_assert!(pose.rms_reprojection_px.is_finite());
            }
        }
    }

    #[test]
    fn invalid_intrinsics_are_rejected() {
        assert!(CameraIntrinsics::new(0.0, 500.0, 320.0, 240.0).is_err());
        assert!(CameraIntrinsics::new(500.0, f64::NAN, 320.0, 240.0).is_err());
        assert!(CameraIntrinsics::from_horizontal_fov(640, 480, 180.0).is_err());
    }
}
