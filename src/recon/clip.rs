//! Fusing a recording's depth stream (the booth's depth-scan clip or any recording with a
//! depth stream) into a mesh, with the report that goes with it: frames used, frames skipped
//! and why (unreadable, corrupt, untracked), ICP residuals and timings.
//!
//! A recording made under a booth calibration carries it in its manifest (issue 14) and the
//! depth stream's calibrated intrinsics are used (`Manifest::stream_intrinsics`); otherwise
//! the manifest's nominal intrinsics are, and the report says so: every millimetre of such a
//! scan rests on them.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use super::depth_image::DepthImage;
use super::error::ReconError;
use super::fusion::{FrameOutcome, FusionSettings, KinectFusion, StageTimes};
use super::mesh::Mesh;
use super::trajectory::Trajectory;
use crate::capture::calibration::IntrinsicsOrigin;
use crate::capture::{Intrinsics, Recording, StreamRole};

/// Where the depth intrinsics came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IntrinsicsSource {
    /// The manifest's device intrinsics, without a booth calibration.
    Nominal,
    /// The depth camera of the booth calibration with this version.
    Calibrated(u32),
}

/// A frame that was not integrated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkippedFrame {
    /// Frame index in the recording.
    pub index: u64,
    pub reason: String,
}

/// The provenance and figures of one fused clip.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusionReport {
    pub recording: String,
    pub depth_device: String,
    pub intrinsics: Intrinsics,
    pub intrinsics_source: IntrinsicsSource,
    pub voxel_mm: f32,
    pub truncation_mm: f32,
    /// "icp" or "given poses".
    pub pose_source: String,
    /// Frames listed in the recording's depth stream.
    pub frames_listed: usize,
    /// Frame indices missing from the stream (dropped before they were written).
    pub frames_missing: u64,
    pub frames_used: usize,
    pub frames_skipped: Vec<SkippedFrame>,
    /// Final point-to-plane RMS residual of every tracked frame, millimetres.
    pub icp_rms_mm: Vec<f64>,
    pub median_integration_ms: f64,
    pub median_frame_ms: f64,
    pub total_ms: f64,
    pub mesh_vertices: usize,
    pub mesh_triangles: usize,
}

/// A fused clip.
#[derive(Debug, Clone)]
pub struct ClipFusion {
    pub mesh: Mesh,
    pub report: FusionReport,
    /// Camera-to-world pose of every integrated frame: (timestamp s, pose in mm).
    pub trajectory: Trajectory,
}

/// One depth frame of a clip as read: its index, capture time, and the depth map or why it
/// could not be read.
pub struct ClipFrame {
    pub index: u64,
    pub timestamp_ns: i64,
    pub depth: Result<DepthImage, String>,
}

/// The depth stream a clip comes from.
#[derive(Debug, Clone)]
pub struct ClipSource {
    /// The recording folder, or what the frames are (e.g. "depth-scan step of consultation …").
    pub name: String,
    pub device: String,
    pub intrinsics: Intrinsics,
    pub width: usize,
    pub height: usize,
    /// Whether `intrinsics` come from a booth calibration.
    pub intrinsics_source: IntrinsicsSource,
}

/// Fuses the depth stream of the recording in `dir`. `progress(done, total)` is called after
/// every frame; returning `false` cancels.
pub fn fuse_recording(
    dir: &Path,
    poses: Option<&Trajectory>,
    settings: FusionSettings,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<ClipFusion, ReconError> {
    let recording = Recording::open(dir)?;
    let stream = recording
        .stream(StreamRole::Depth)
        .ok_or_else(|| ReconError::Recording {
            path: dir.to_path_buf(),
            reason: "has no depth stream".into(),
        })?;
    let info = &stream.info;
    let scale = info.depth_scale_mm.unwrap_or(1.0) as f32;
    let (width, height) = (info.width as usize, info.height as usize);
    let (intrinsics, origin) = recording
        .manifest()
        .stream_intrinsics(StreamRole::Depth)
        .unwrap_or((info.intrinsics, IntrinsicsOrigin::Nominal));
    let source = ClipSource {
        name: dir.display().to_string(),
        device: info.device.clone(),
        intrinsics,
        width,
        height,
        intrinsics_source: match origin {
            IntrinsicsOrigin::Calibrated(version) => IntrinsicsSource::Calibrated(version),
            IntrinsicsOrigin::Nominal => IntrinsicsSource::Nominal,
        },
    };
    let frames = (0..stream.frames.len()).map(|position| {
        let (index, timestamp_ns) = stream.frames[position];
        let depth = match stream.read_frame(position) {
            Ok(frame) => frame
                .depth()
                .and_then(|d| DepthImage::from_sensor(d, width, height, scale))
                .ok_or_else(|| {
                    format!(
                        "{}: not a {width}×{height} depth frame",
                        stream.frame_path(position).display()
                    )
                }),
            Err(e) => Err(format!("unreadable: {e}")),
        };
        ClipFrame {
            index,
            timestamp_ns,
            depth,
        }
    });
    fuse_frames(
        &source,
        stream.frames.len(),
        frames,
        poses,
        settings,
        progress,
    )
}

/// Fuses `total` frames of a depth clip; the frames that cannot be read, have no pose in
/// `poses` or are rejected by fusion are skipped and listed with their reason.
pub fn fuse_frames(
    source: &ClipSource,
    total: usize,
    frames: impl Iterator<Item = ClipFrame>,
    poses: Option<&Trajectory>,
    settings: FusionSettings,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<ClipFusion, ReconError> {
    let started = Instant::now();
    let mut fusion = KinectFusion::new(
        settings.clone(),
        &source.intrinsics,
        source.width,
        source.height,
    )?;
    let mut skipped = Vec::new();
    let mut icp_rms = Vec::new();
    let mut times: Vec<StageTimes> = Vec::new();
    let mut trajectory = Trajectory::default();
    let mut indices = (u64::MAX, 0u64);
    let mut listed = 0;
    for frame in frames {
        listed += 1;
        let index = frame.index;
        indices = (indices.0.min(index), indices.1.max(index));
        let t_s = frame.timestamp_ns as f64 * 1e-9;
        let given = poses.map(|trajectory| trajectory.at(t_s));
        match (frame.depth, given) {
            (Err(reason), _) => skipped.push(SkippedFrame { index, reason }),
            (Ok(_), Some(None)) => skipped.push(SkippedFrame {
                index,
                reason: format!("no trajectory pose within 20 ms of {t_s:.3} s"),
            }),
            (Ok(depth), given) => {
                let (outcome, frame_times) = fusion.process(&depth, None, given.flatten().as_ref());
                match outcome {
                    FrameOutcome::Integrated { pose, icp } => {
                        times.push(frame_times);
                        if let Some(icp) = icp {
                            icp_rms.push(icp.rms_mm);
                        }
                        trajectory.poses.push((t_s, pose));
                    }
                    FrameOutcome::Rejected(why) => skipped.push(SkippedFrame {
                        index,
                        reason: why.to_string(),
                    }),
                }
            }
        }
        if !progress(listed, total) {
            return Err(ReconError::Cancelled { frames: listed });
        }
    }
    let mesh = fusion.mesh();
    let report = FusionReport {
        recording: source.name.clone(),
        depth_device: source.device.clone(),
        intrinsics: source.intrinsics,
        intrinsics_source: source.intrinsics_source,
        voxel_mm: settings.voxel_mm,
        truncation_mm: settings.truncation_mm,
        pose_source: if poses.is_some() {
            "given poses"
        } else {
            "icp"
        }
        .into(),
        frames_listed: listed,
        frames_missing: if listed == 0 {
            0
        } else {
            (indices.1 - indices.0 + 1).saturating_sub(listed as u64)
        },
        frames_used: times.len(),
        frames_skipped: skipped,
        icp_rms_mm: icp_rms,
        median_integration_ms: median(times.iter().map(|t| t.integrate.wall_ms).collect()),
        median_frame_ms: median(times.iter().map(|t| t.total().wall_ms).collect()),
        total_ms: started.elapsed().as_secs_f64() * 1000.0,
        mesh_vertices: mesh.positions.len(),
        mesh_triangles: mesh.triangles.len(),
    };
    Ok(ClipFusion {
        mesh,
        report,
        trajectory,
    })
}

/// Median of a list (0 when empty).
pub fn median(mut values: Vec<f64>) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}
