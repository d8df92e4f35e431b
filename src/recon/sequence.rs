//! Synthetic depth sequences with ground truth (the synthetic sensor of
//! [`crate::capture::synthetic`]: a known head mesh, known camera poses, the Kinect noise
//! model), and the error measures fusion is judged by: absolute trajectory error and mean
//! vertex-to-truth distance. Used by the tests and by `bench recon`.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::depth_image::DepthImage;
use super::distance::MeshDistance;
use super::mesh::Mesh;
use crate::capture::synthetic::{
    head_mesh, render_depth, sensor_depth_mm, HeadMotion, HeadShape, KinectNoise, SyntheticCamera,
    SyntheticScene, TriangleMesh,
};
use crate::capture::{CaptureError, StreamRole};

/// A pose in metres (the synthetic sensor's unit) as a pose in millimetres (fusion's).
pub fn pose_to_mm(pose_m: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose_m.translation.vector * 1000.0),
        pose_m.rotation,
    )
}

/// Renders what the depth camera sees from `pose_m` (camera to head, metres), in mm.
pub fn render_frame(
    mesh: &TriangleMesh,
    camera: &SyntheticCamera,
    pose_m: &Isometry3<f64>,
    rng: &mut ChaCha8Rng,
) -> DepthImage {
    let render = render_depth(
        mesh,
        &camera.intrinsics,
        camera.width,
        camera.height,
        pose_m,
    );
    let values = sensor_depth_mm(&render, camera.noise.as_ref(), rng);
    DepthImage {
        width: camera.width as usize,
        height: camera.height as usize,
        mm: values.iter().map(|&v| f32::from(v)).collect(),
    }
}

/// A rendered sequence and its truth.
pub struct SyntheticSequence {
    pub camera: SyntheticCamera,
    pub mesh: Arc<TriangleMesh>,
    pub frames: Vec<DepthImage>,
    pub timestamps_s: Vec<f64>,
    /// Camera to head, millimetres.
    pub poses_mm: Vec<Isometry3<f64>>,
}

impl SyntheticSequence {
    /// The booth's depth camera (640×480, 0.7 m) watching the procedural head turn by
    /// ±`amplitude_deg` over one period of `frames` frames at 30 Hz, with or without the
    /// Kinect noise model.
    pub fn head_turn(
        frames: usize,
        amplitude_deg: f64,
        noise: bool,
        seed: u64,
    ) -> Result<SyntheticSequence, CaptureError> {
        let mesh = Arc::new(head_mesh(&HeadShape::default())?);
        let camera = SyntheticCamera::booth(StreamRole::Depth, noise.then(KinectNoise::default));
        let scene = SyntheticScene {
            mesh: mesh.clone(),
            motion: HeadMotion {
                yaw_amplitude_rad: amplitude_deg.to_radians(),
                period_s: frames as f64 / camera.fps,
            },
            camera: camera.clone(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = SyntheticSequence {
            camera: camera.clone(),
            mesh: mesh.clone(),
            frames: Vec::with_capacity(frames),
            timestamps_s: Vec::with_capacity(frames),
            poses_mm: Vec::with_capacity(frames),
        };
        for k in 0..frames {
            let t = k as f64 / camera.fps;
            let pose = scene.camera_pose_at(t);
            out.frames
                .push(render_frame(&mesh, &camera, &pose, &mut rng));
            out.timestamps_s.push(t);
            out.poses_mm.push(pose_to_mm(&pose));
        }
        Ok(out)
    }

    /// The head mesh in millimetres, indexed for distance queries.
    pub fn truth(&self) -> MeshDistance {
        let positions: Vec<[f64; 3]> = self
            .mesh
            .vertices
            .iter()
            .map(|v| [v.x * 1000.0, v.y * 1000.0, v.z * 1000.0])
            .collect();
        MeshDistance::new(&positions, &self.mesh.triangles, 6.0)
    }
}

/// Absolute trajectory error (Sturm et al. 2012), RMS of the camera-position differences,
/// with the estimate brought into the truth's frame by the first pose (no fitted alignment,
/// which can only make the figure smaller): `truth[0]·estimate[0]⁻¹·estimate[k]`.
pub fn ate_rms_mm(estimate: &[Isometry3<f64>], truth: &[Isometry3<f64>]) -> f64 {
    if estimate.is_empty() || estimate.len() != truth.len() {
        return f64::NAN;
    }
    let align = truth[0] * estimate[0].inverse();
    let sum: f64 = estimate
        .iter()
        .zip(truth)
        .map(|(e, t)| ((align * e).translation.vector - t.translation.vector).norm_squared())
        .sum();
    (sum / estimate.len() as f64).sqrt()
}

/// Mean distance of the mesh vertices (in the fusion world frame, brought to the truth's
/// frame by `world_to_truth`) to the true surface, millimetres.
pub fn mean_vertex_error_mm(
    mesh: &Mesh,
    world_to_truth: &Isometry3<f64>,
    truth: &MeshDistance,
) -> f64 {
    if mesh.positions.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = mesh
        .positions
        .iter()
        .filter_map(|p| truth.distance(&(world_to_truth * Point3::from(Vector3::from(*p))).coords))
        .sum();
    sum / mesh.positions.len() as f64
}
