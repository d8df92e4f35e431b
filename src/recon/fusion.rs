//! The KinectFusion loop of thesis 5.3 (fig. 5.1) for one depth clip: measurement (filter,
//! pyramid, vertex and normal maps, 5.3.1), pose estimation (ICP against the model, 5.3.2),
//! reconstruction update (TSDF integration, 5.3.3) and surface prediction (raycast, 5.3.4),
//! plus the head cut and the rejection of frames whose tracking fails.
//!
//! The world frame is the camera frame of the first integrated frame, as in KinectFusion,
//! unless poses are given (`fuse --poses`), in which case it is theirs.

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use super::bilateral::{bilateral_filter, BilateralParams};
use super::clock::{Lap, StageClock};
use super::components::largest_component;
use super::depth_image::{DepthImage, PinholeCamera};
use super::error::ReconError;
use super::head_cut::{cut_head, HeadCut};
use super::icp::{align, surface_points, IcpFailure, IcpParams, IcpResult, SurfacePoint};
use super::maps::{is_valid, PointMaps};
use super::marching_cubes::marching_cubes;
use super::mesh::Mesh;
use super::pyramid::{depth_pyramid, LEVELS};
use super::raycast::raycast;
use super::tsdf::{ColourView, DepthView, TsdfVolume};
use crate::capture::Intrinsics;

/// Fusion settings; the defaults are the (2 mm voxels, 8 mm truncation).
#[derive(Debug, Clone, PartialEq)]
pub struct FusionSettings {
    pub voxel_mm: f32,
    /// μ of eq. (5.7).
    pub truncation_mm: f32,
    /// Side of the cubic volume, centred on the first frame's head, millimetres.
    pub volume_side_mm: f32,
    /// The volume's centre lies this far behind the centroid of the first frame's readings
    /// (the visible face), so that the whole head fits.
    pub centre_behind_surface_mm: f32,
    /// Cap of the TSDF weight (eq. 5.6 with R in metres: head-on frames at 1 m).
    pub max_weight: f32,
    pub bilateral: BilateralParams,
    pub icp: IcpParams,
    /// `None` fuses the whole depth map.
    pub head_cut: Option<HeadCut>,
    /// Start each frame's ICP from the previous pose moved by the last inter-frame motion
    /// (KinectFusion starts from the previous pose; a turning head moves smoothly).
    pub constant_velocity: bool,
    /// A tracked pose that moves the face further than this from where the prediction put
    /// it, or turns it more, is a jump: rejected.
    pub max_jump_mm: f64,
    pub max_jump_deg: f64,
    /// Frames with fewer readings (after the head cut) are skipped.
    pub min_readings: usize,
}

impl Default for FusionSettings {
    fn default() -> Self {
        FusionSettings {
            voxel_mm: 2.0,
            truncation_mm: 8.0,
            volume_side_mm: 512.0,
            centre_behind_surface_mm: 80.0,
            max_weight: 64.0,
            bilateral: BilateralParams::default(),
            icp: IcpParams::default(),
            head_cut: Some(HeadCut::default()),
            constant_velocity: true,
            max_jump_mm: 40.0,
            max_jump_deg: 20.0,
            min_readings: 500,
        }
    }
}

impl FusionSettings {
    /// Checks the settings, naming the one at fault.
    pub fn check(&self) -> Result<(), ReconError> {
        let bad = |name: &'static str, reason: &str| {
            Err(ReconError::Setting {
                name,
                reason: reason.to_string(),
            })
        };
        if !(self.voxel_mm.is_finite() && (0.25..=20.0).contains(&self.voxel_mm)) {
            return bad("voxel_mm", "must be between 0.25 and 20 mm");
        }
        if !(self.truncation_mm.is_finite() && self.truncation_mm >= self.voxel_mm) {
            return bad("truncation_mm", "must be at least one voxel");
        }
        if self.truncation_mm > 100.0 {
            return bad("truncation_mm", "must be at most 100 mm");
        }
        if !(self.volume_side_mm.is_finite() && self.volume_side_mm > 0.0) {
            return bad("volume_side_mm", "must be positive");
        }
        if self.volume_side_mm / self.voxel_mm > super::tsdf::MAX_VOXELS_PER_SIDE as f32 {
            return bad(
                "volume_side_mm",
                "too many voxels per side for this voxel size",
            );
        }
        Ok(())
    }
}

/// Why a frame was not integrated.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Rejection {
    WrongSize {
        width: usize,
        height: usize,
    },
    TooFewReadings {
        readings: usize,
    },
    TrackingLost {
        detail: String,
    },
    Jump {
        translation_mm: f64,
        rotation_deg: f64,
    },
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::WrongSize { width, height } => {
                write!(f, "a {width}×{height} depth map does not fit the camera")
            }
            Rejection::TooFewReadings { readings } => write!(f, "only {readings} depth readings"),
            Rejection::TrackingLost { detail } => write!(f, "tracking lost: {detail}"),
            Rejection::Jump {
                translation_mm,
                rotation_deg,
            } => write!(
                f,
                "pose jumped {translation_mm:.1} mm / {rotation_deg:.1}° from the prediction"
            ),
        }
    }
}

/// Time spent in each stage of one frame (wall and thread CPU, [`Lap`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Head cut from background and shoulders.
    pub cut: Lap,
    /// Bilateral filter (5.3.1).
    pub filter: Lap,
    /// Pyramid, vertex and normal maps (5.1, 5.2).
    pub maps: Lap,
    /// Pose estimation (5.4).
    pub icp: Lap,
    /// TSDF update (5.5–5.7).
    pub integrate: Lap,
    /// Surface prediction (5.3.4).
    pub raycast: Lap,
}

impl StageTimes {
    /// The whole pipeline.
    pub fn total(&self) -> Lap {
        self.cut + self.filter + self.maps + self.icp + self.integrate + self.raycast
    }

    /// The stages by name, in pipeline order.
    pub fn stages(&self) -> [(&'static str, Lap); 6] {
        [
            ("cut", self.cut),
            ("filter", self.filter),
            ("maps", self.maps),
            ("icp", self.icp),
            ("integrate", self.integrate),
            ("raycast", self.raycast),
        ]
    }
}

/// What happened to one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameOutcome {
    Integrated {
        pose: Isometry3<f64>,
        /// `None` for the first frame and for given poses.
        icp: Option<IcpResult>,
    },
    Rejected(Rejection),
}

/// The fusion state of one clip.
#[derive(Clone)]
pub struct KinectFusion {
    settings: FusionSettings,
    width: usize,
    height: usize,
    cameras: Vec<PinholeCamera>,
    volume: Option<TsdfVolume>,
    /// Last integrated pose and the one before (for the velocity prediction).
    last_pose: Option<Isometry3<f64>>,
    previous_pose: Option<Isometry3<f64>>,
    /// The model raycast from `last_pose`, per level, world frame (`model_valid` says
    /// whether it is current; the maps are kept to be reused).
    model: Vec<PointMaps>,
    model_valid: bool,
    /// The frame's surface points per level, reused from frame to frame.
    points: Vec<Vec<SurfacePoint>>,
}

impl KinectFusion {
    /// Fusion for `width`×`height` depth maps from a camera with `intrinsics`.
    pub fn new(
        settings: FusionSettings,
        intrinsics: &Intrinsics,
        width: usize,
        height: usize,
    ) -> Result<KinectFusion, ReconError> {
        settings.check()?;
        if width < 8 || height < 8 {
            return Err(ReconError::Setting {
                name: "depth size",
                reason: format!("{width}×{height} is too small to fuse"),
            });
        }
        let base = PinholeCamera::from_intrinsics(intrinsics);
        let mut cameras = vec![base];
        for _ in 1..LEVELS {
            let next = cameras[cameras.len() - 1].half();
            cameras.push(next);
        }
        Ok(KinectFusion {
            settings,
            width,
            height,
            cameras,
            volume: None,
            last_pose: None,
            previous_pose: None,
            model: (0..LEVELS).map(|_| PointMaps::empty()).collect(),
            model_valid: false,
            points: vec![Vec::new(); LEVELS],
        })
    }

    pub fn settings(&self) -> &FusionSettings {
        &self.settings
    }

    pub fn volume(&self) -> Option<&TsdfVolume> {
        self.volume.as_ref()
    }

    /// Fuses one raw depth map (same size as given to [`KinectFusion::new`]); with
    /// `known_pose` (camera to world, mm) tracking is skipped.
    pub fn process(
        &mut self,
        raw: &DepthImage,
        colour: Option<&ColourView>,
        known_pose: Option<&Isometry3<f64>>,
    ) -> (FrameOutcome, StageTimes) {
        let mut times = StageTimes::default();
        let mut clock = StageClock::start();
        if raw.width != self.width || raw.height != self.height {
            return (
                FrameOutcome::Rejected(Rejection::WrongSize {
                    width: raw.width,
                    height: raw.height,
                }),
                times,
            );
        }
        let cut = match &self.settings.head_cut {
            Some(cut) => cut_head(raw, cut).0.crop_to_readings(1 << (LEVELS - 1)),
            None => raw.crop_to_readings(1 << (LEVELS - 1)),
        };
        times.cut = clock.lap();
        let readings = cut.as_ref().map_or(0, |(c, _)| c.valid_count());
        let Some((raw, corner)) = cut.filter(|_| readings >= self.settings.min_readings) else {
            return (
                FrameOutcome::Rejected(Rejection::TooFewReadings { readings }),
                times,
            );
        };
        // The window of the readings, seen by the correspondingly shifted cameras.
        let cameras: Vec<PinholeCamera> = (0..LEVELS)
            .map(|level| self.cameras[level].shifted(corner[0] >> level, corner[1] >> level))
            .collect();
        let filtered = bilateral_filter(&raw, &self.settings.bilateral);
        times.filter = clock.lap();
        let jump = 3.0 * self.settings.bilateral.sigma_depth_mm;
        let pyramid = depth_pyramid(filtered, cameras[0], jump);
        let frame: Vec<PointMaps> = pyramid
            .iter()
            .map(|(depth, camera)| PointMaps::from_depth(depth, camera))
            .collect();
        for (maps, points) in frame.iter().zip(self.points.iter_mut()) {
            surface_points(maps, points);
        }
        times.maps = clock.lap();

        let (pose, icp) = match (known_pose, self.last_pose) {
            (Some(pose), _) => (*pose, None),
            (None, None) => (Isometry3::identity(), None),
            (None, Some(last)) => {
                let predicted = match (self.settings.constant_velocity, self.previous_pose) {
                    (true, Some(previous)) => last * (previous.inverse() * last),
                    _ => last,
                };
                if !self.model_valid {
                    self.predict_surface(&last, None);
                    times.raycast += clock.lap();
                }
                if !self.model_valid {
                    return (
                        FrameOutcome::Rejected(Rejection::TrackingLost {
                            detail: "no model surface to track against".into(),
                        }),
                        times,
                    );
                }
                let aligned = align(
                    &self.points,
                    &self.model,
                    &self.cameras,
                    &last,
                    &predicted,
                    &self.settings.icp,
                );
                times.icp = clock.lap();
                match aligned {
                    Ok(result) => {
                        // How far the correction moves the face itself (the centroid of the
                        // frame's points), not the camera: a head turning about its centre
                        // 0.7 m from the sensor moves the camera by 12 mm per degree.
                        let face = nalgebra::Point3::from(surface_centroid(&frame[0]));
                        let dt = (result.pose * face - predicted * face).norm();
                        let dr = (predicted.inverse() * result.pose)
                            .rotation
                            .angle()
                            .to_degrees();
                        if dt > self.settings.max_jump_mm || dr > self.settings.max_jump_deg {
                            self.previous_pose = None;
                            return (
                                FrameOutcome::Rejected(Rejection::Jump {
                                    translation_mm: dt,
                                    rotation_deg: dr,
                                }),
                                times,
                            );
                        }
                        (result.pose, Some(result))
                    }
                    Err(failure) => {
                        self.previous_pose = None;
                        return (FrameOutcome::Rejected(lost(&failure)), times);
                    }
                }
            }
        };

        if self.volume.is_none() {
            match self.create_volume(&frame[0], &pose) {
                Ok(volume) => self.volume = Some(volume),
                Err(detail) => {
                    return (
                        FrameOutcome::Rejected(Rejection::TrackingLost { detail }),
                        times,
                    )
                }
            }
        }
        let view = DepthView {
            raw: &raw,
            normals: &frame[0].normals,
            camera: cameras[0],
            camera_to_world: pose.cast(),
        };
        if let Some(volume) = self.volume.as_mut() {
            volume.integrate(&view, colour);
        }
        times.integrate = clock.lap();

        self.previous_pose = self.last_pose;
        self.last_pose = Some(pose);
        self.model_valid = false;
        if known_pose.is_none() {
            self.predict_surface(&pose, Some((&raw, corner)));
            times.raycast += clock.lap();
        }
        (FrameOutcome::Integrated { pose, icp }, times)
    }

    /// The model's vertex and normal maps seen from `pose`, for every pyramid level, into
    /// `self.model`; `hint` is the window of the depth map just integrated from `pose`.
    fn predict_surface(&mut self, pose: &Isometry3<f64>, hint: Option<(&DepthImage, [usize; 2])>) {
        let Some(volume) = self.volume.as_ref() else {
            return;
        };
        raycast(
            volume,
            &self.cameras[0],
            self.width,
            self.height,
            &pose.cast(),
            hint,
            &mut self.model[0],
        );
        for level in 1..LEVELS {
            let (finer, coarser) = self.model.split_at_mut(level);
            finer[level - 1].half_into(&mut coarser[0]);
        }
        self.model_valid = true;
    }

    fn create_volume(&self, maps: &PointMaps, pose: &Isometry3<f64>) -> Result<TsdfVolume, String> {
        if !maps.vertices.iter().any(is_valid) {
            return Err("no vertices to place the volume".into());
        }
        // Behind the face along the viewing direction (camera +z).
        let centre_camera = surface_centroid(maps)
            + Vector3::new(0.0, 0.0, f64::from(self.settings.centre_behind_surface_mm));
        let centre = pose * nalgebra::Point3::from(centre_camera);
        TsdfVolume::new(
            centre.coords.cast(),
            self.settings.volume_side_mm,
            self.settings.voxel_mm,
            self.settings.truncation_mm,
            self.settings.max_weight,
        )
    }

    /// The fused surface: marching cubes on the TSDF, then its largest connected piece.
    pub fn mesh(&self) -> Mesh {
        match &self.volume {
            Some(volume) => largest_component(&marching_cubes(volume, 0.0)),
            None => Mesh::default(),
        }
    }
}

/// Mean of the valid vertices (camera frame), millimetres.
fn surface_centroid(maps: &PointMaps) -> Vector3<f64> {
    let (sum, n) = maps
        .vertices
        .iter()
        .filter(|v| is_valid(v))
        .fold((Vector3::<f64>::zeros(), 0.0), |(s, n), v| {
            (s + v.cast::<f64>(), n + 1.0)
        });
    if n > 0.0 {
        sum / n
    } else {
        Vector3::zeros()
    }
}

fn lost(failure: &IcpFailure) -> Rejection {
    Rejection::TrackingLost {
        detail: failure.to_string(),
    }
}
