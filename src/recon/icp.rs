//! Pose estimation (thesis 5.3.2): projective data association (Blais and Levine 1995) and
//! point-to-plane ICP against the surface predicted from the model, eq. (5.4)
//! E(T_g,k) = Σ_u ‖(T_g,k·V̇_k(u) − V̂_{k−1}(û))ᵀ·N̂_{k−1}(û)‖,
//! run coarse to fine over the pyramid.
//!
//! Each iteration transforms the frame's vertices with the current estimate, projects them
//! into the model's view to find their partner û, keeps the pairs that are close and have
//! similar normals, and solves the 6×6 normal equations of the linearised (5.4) for a small
//! rotation ω and translation t applied in the world frame (Low, "Linear least-squares
//! optimization for point-to-plane ICP", 2004). The rotation is taken about the centroid of
//! the frame's points rather than the world origin, which keeps the system well conditioned
//! when the face is 600 mm from the origin.

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use super::depth_image::PinholeCamera;
use super::maps::{is_valid, PointMaps};
use super::pyramid::LEVELS;

/// ICP parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpParams {
    /// Iterations per level, finest first (KinectFusion: 10, 5, 4).
    pub iterations: [usize; LEVELS],
    /// Correspondences farther apart are rejected, millimetres.
    pub max_distance_mm: f32,
    /// Correspondences whose normals differ more are rejected, degrees.
    pub max_normal_angle_deg: f32,
    /// The frame is lost if fewer of its finest-level vertices find a partner.
    pub min_inlier_fraction: f32,
    /// The frame is lost if the final point-to-plane RMS residual is larger, millimetres.
    pub max_rms_mm: f32,
}

impl Default for IcpParams {
    fn default() -> Self {
        IcpParams {
            iterations: [10, 5, 4],
            max_distance_mm: 25.0,
            max_normal_angle_deg: 30.0,
            min_inlier_fraction: 0.25,
            max_rms_mm: 4.0,
        }
    }
}

/// A converged alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// T_g,k, camera to world.
    pub pose: Isometry3<f64>,
    /// Point-to-plane RMS residual of the final iteration, millimetres.
    pub rms_mm: f64,
    /// Correspondences in the final iteration.
    pub inliers: usize,
    /// Inliers over valid frame vertices at the finest level.
    pub inlier_fraction: f64,
    /// Iterations run over all levels.
    pub iterations: usize,
}

/// Why tracking failed.
#[derive(Debug, Clone, PartialEq)]
pub enum IcpFailure {
    TooFewCorrespondences { level: usize, found: usize },
    Degenerate { level: usize },
    LowOverlap { fraction: f64 },
    LargeResidual { rms_mm: f64 },
}

impl std::fmt::Display for IcpFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IcpFailure::TooFewCorrespondences { level, found } => {
                write!(f, "only {found} correspondences at pyramid level {level}")
            }
            IcpFailure::Degenerate { level } => {
                write!(
                    f,
                    "the normal equations are singular at pyramid level {level}"
                )
            }
            IcpFailure::LowOverlap { fraction } => {
                write!(
                    f,
                    "only {:.0} % of the frame overlaps the model",
                    fraction * 100.0
                )
            }
            IcpFailure::LargeResidual { rms_mm } => {
                write!(f, "point-to-plane residual {rms_mm:.2} mm RMS")
            }
        }
    }
}

/// Fewest correspondences for a 6-DoF solve to be trusted at any level.
const MIN_CORRESPONDENCES: usize = 60;

/// Aligns the frame (camera-frame maps per level) to the model (world-frame maps raycast from
/// `model_pose`, per level), starting from `initial`.
pub fn align(
    frame: &[PointMaps],
    model: &[PointMaps],
    cameras: &[PinholeCamera],
    model_pose: &Isometry3<f64>,
    initial: &Isometry3<f64>,
    params: &IcpParams,
) -> Result<IcpResult, IcpFailure> {
    let mut pose = *initial;
    let world_to_model: Isometry3<f32> = model_pose.inverse().cast();
    let cos_max = params.max_normal_angle_deg.to_radians().cos();
    let max_d2 = params.max_distance_mm * params.max_distance_mm;
    let mut iterations = 0;
    let mut last = (0usize, 0f64);
    for level in (0..frame.len().min(model.len()).min(cameras.len())).rev() {
        let (f, m, cam) = (&frame[level], &model[level], &cameras[level]);
        let centroid = centroid(&f.vertices);
        for _ in 0..params.iterations[level] {
            iterations += 1;
            let t: Isometry3<f32> = pose.cast();
            let c = t * Point3::from(centroid);
            let mut a = Matrix6::<f64>::zeros();
            let mut b = Vector6::<f64>::zeros();
            let mut sum_r2 = 0f64;
            let mut count = 0usize;
            for (v, n) in f.vertices.iter().zip(&f.normals) {
                if !is_valid(v) || !is_valid(n) {
                    continue;
                }
                let p = t * Point3::from(*v);
                let q = world_to_model * p;
                if q.z <= 0.0 {
                    continue;
                }
                let (u, w) = cam.project(&q.coords);
                let (u, w) = (u.round(), w.round());
                if u < 0.0 || w < 0.0 || u >= m.width as f32 || w >= m.height as f32 {
                    continue;
                }
                let slot = w as usize * m.width + u as usize;
                let (mv, mn) = (m.vertices[slot], m.normals[slot]);
                if !is_valid(&mv) || !is_valid(&mn) {
                    continue;
                }
                let diff = p.coords - mv;
                if diff.norm_squared() > max_d2 || (t.rotation * n).dot(&mn) < cos_max {
                    continue;
                }
                let r = f64::from(diff.dot(&mn));
                let arm = (p - c).cast::<f64>();
                let nn = mn.cast::<f64>();
                let rot = arm.cross(&nn);
                let j = Vector6::new(rot.x, rot.y, rot.z, nn.x, nn.y, nn.z);
                a += j * j.transpose();
                b += j * r;
                sum_r2 += r * r;
                count += 1;
            }
            if count < MIN_CORRESPONDENCES {
                return Err(IcpFailure::TooFewCorrespondences {
                    level,
                    found: count,
                });
            }
            last = (count, (sum_r2 / count as f64).sqrt());
            let Some(chol) = a.cholesky() else {
                return Err(IcpFailure::Degenerate { level });
            };
            let x = chol.solve(&(-b));
            if !x.iter().all(|v| v.is_finite()) {
                return Err(IcpFailure::Degenerate { level });
            }
            let omega = Vector3::new(x[0], x[1], x[2]);
            let translation = Vector3::new(x[3], x[4], x[5]);
            let c = c.coords.cast::<f64>();
            let rotation = UnitQuaternion::from_scaled_axis(omega);
            let increment =
                Isometry3::from_parts(Translation3::from(c + translation - rotation * c), rotation);
            pose = increment * pose;
            if omega.norm() < 1e-6 && translation.norm() < 1e-4 {
                break;
            }
        }
    }
    let valid = frame[0]
        .vertices
        .iter()
        .zip(&frame[0].normals)
        .filter(|(v, n)| is_valid(v) && is_valid(n))
        .count()
        .max(1);
    let fraction = last.0 as f64 / valid as f64;
    if fraction < f64::from(params.min_inlier_fraction) {
        return Err(IcpFailure::LowOverlap { fraction });
    }
    if last.1 > f64::from(params.max_rms_mm) {
        return Err(IcpFailure::LargeResidual { rms_mm: last.1 });
    }
    Ok(IcpResult {
        pose,
        rms_mm: last.1,
        inliers: last.0,
        inlier_fraction: fraction,
        iterations,
    })
}

fn centroid(vertices: &[Vector3<f32>]) -> Vector3<f32> {
    let (sum, n) = vertices
        .iter()
        .filter(|v| is_valid(v))
        .fold((Vector3::zeros(), 0.0), |(s, n), v| (s + v, n + 1.0));
    if n > 0.0 {
        sum / n
    } else {
        Vector3::zeros()
    }
}
