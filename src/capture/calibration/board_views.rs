//! A replay source of rendered chessboard views (issue 14): this site has no printed board in
//! front of its cameras, so the Calibration screen, its tests and a demonstration need views
//! to detect corners in. [`BoardRig::demo`] is a two-camera rig (frontal and profile webcams,
//! 640×480, with barrel distortion) and a tour of board poses that covers the nine image
//! regions and the four tilts [`super::coverage`] asks for, several of them seen by both
//! cameras at once (the stereo views). [`BoardViewSource`] plays the tour as a
//! [`FrameSource`], holding each pose for a while as a person holding the board would, both
//! streams on one clock so that a frame of each at the same time shows the same pose.
//!
//! Everything here is synthetic: the stream's device string says DEMO, and the rig's cameras
//! are the ground truth a solve from these views must recover (rendered by
//! [`super::render::render_board`], the renderer the calibration tests use).

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, Vector3};

use super::render::{render_board, RenderOptions};
use super::{Board, CameraModel, Distortion, Pose};
use crate::capture::{
    CaptureError, Frame, FrameData, FrameSource, PixelFormat, StreamInfo, StreamRole,
};

/// What every stream of the rendered board says it is.
pub const BOARD_VIEWS_DEVICE: &str =
    "DEMO: rendered chessboard views (synthetic board, synthetic cameras)";

/// A synthetic rig: the cameras, the transform between them and the tour of board poses.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardRig {
    pub board: Board,
    pub frontal: CameraModel,
    pub profile: CameraModel,
    /// p_profile = R p_frontal + t (mm).
    pub frontal_to_profile: Pose,
    /// Board → frontal camera poses, in the order they are shown.
    pub poses: Vec<Pose>,
}

fn camera(fx: f64, cx: f64, cy: f64, k1: f64, k2: f64) -> CameraModel {
    CameraModel {
        width: 640,
        height: 480,
        fx,
        fy: fx * 1.002,
        cx,
        cy,
        distortion: Distortion {
            k1,
            k2,
            p1: 0.0005,
            p2: -0.0004,
            k3: 0.0,
        },
    }
}

impl BoardRig {
    /// The demo rig for `board`: the profile camera 30° round to the patient's left of the
    /// frontal one, both aimed at a point 600 mm in front of the frontal camera (the booth's
    /// profile webcam is at 90°, where no board is seen by both; a rig calibrated with the
    /// board seen by both cameras needs the board turned between them, as here).
    pub fn demo(board: Board) -> BoardRig {
        let aim = Vector3::new(0.0, 0.0, 600.0);
        // Profile camera to frontal frame: rotated −30° about y, placed 600 mm from the aim.
        let turn = Rotation3::from_axis_angle(&Vector3::y_axis(), -30f64.to_radians());
        let centre = aim - turn * Vector3::new(0.0, 0.0, 600.0);
        let profile_to_frontal = Pose::from_rotation(&turn, &centre);
        let size = Vector3::new(
            (board.cols - 1) as f64 * board.square_mm,
            (board.rows - 1) as f64 * board.square_mm,
            0.0,
        );
        // Board centre in the frontal frame (mm), yaw and pitch (degrees) of each pose.
        let tour: [(f64, f64, f64, f64, f64); 15] = [
            (0.0, 0.0, 600.0, 0.0, 0.0),
            (-170.0, -110.0, 700.0, 5.0, -5.0),
            (0.0, -120.0, 680.0, -5.0, 5.0),
            (170.0, -110.0, 700.0, -5.0, -5.0),
            (-180.0, 0.0, 680.0, 8.0, 0.0),
            (180.0, 0.0, 680.0, -8.0, 0.0),
            (-170.0, 110.0, 700.0, 5.0, 5.0),
            (0.0, 120.0, 680.0, 0.0, -6.0),
            (170.0, 110.0, 700.0, -5.0, 5.0),
            (-60.0, 0.0, 620.0, 25.0, 0.0),
            (60.0, 0.0, 620.0, -25.0, 0.0),
            (0.0, -50.0, 620.0, 0.0, 25.0),
            (0.0, 50.0, 620.0, 0.0, -25.0),
            (40.0, 20.0, 640.0, -15.0, 10.0),
            (-30.0, -20.0, 600.0, -12.0, -12.0),
        ];
        let poses = tour
            .iter()
            .map(|&(x, y, z, yaw, pitch)| {
                let r = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw.to_radians())
                    * Rotation3::from_axis_angle(&Vector3::x_axis(), pitch.to_radians());
                // p_cam = R p_board + t with the board's centre at (x, y, z).
                let t = Vector3::new(x, y, z) - r * (size / 2.0);
                Pose::from_rotation(&r, &t)
            })
            .collect();
        BoardRig {
            board,
            frontal: camera(640.0, 322.0, 236.5, -0.12, 0.04),
            profile: camera(655.0, 317.5, 241.0, -0.09, 0.02),
            frontal_to_profile: profile_to_frontal.inverse(),
            poses,
        }
    }

    /// The rig's camera of `role`, if it has one (no depth camera: the depth sensor is
    /// calibrated on its IR stream, which this rig does not render).
    pub fn camera(&self, role: StreamRole) -> Option<&CameraModel> {
        match role {
            StreamRole::Frontal => Some(&self.frontal),
            StreamRole::Profile => Some(&self.profile),
            StreamRole::Depth => None,
        }
    }

    /// Board → camera pose of view `view` in the camera of `role`.
    pub fn pose(&self, role: StreamRole, view: usize) -> Option<Pose> {
        let frontal = *self.poses.get(view)?;
        match role {
            StreamRole::Frontal => Some(frontal),
            StreamRole::Profile => Some(self.frontal_to_profile.compose(&frontal)),
            StreamRole::Depth => None,
        }
    }
}

/// Plays a [`BoardRig`]'s tour for one camera: every pose is held for `hold`, frames come at
/// `fps`, as 8-bit grey replicated to RGB.
pub struct BoardViewSource {
    rig: Arc<BoardRig>,
    role: StreamRole,
    camera: CameraModel,
    info: StreamInfo,
    frames_per_view: u64,
    period: Duration,
    start_ns: i64,
    started: Option<Instant>,
    next_index: u64,
    /// Rendered views, by pose index (rendering is the slow part; the tour repeats).
    rendered: Vec<Option<Arc<[u8]>>>,
}

impl BoardViewSource {
    /// The stream of `role` of `rig`, first frame stamped `start_ns` (give every stream of
    /// the rig the same start so that their frames pair by time).
    pub fn new(
        rig: Arc<BoardRig>,
        role: StreamRole,
        fps: f64,
        hold: Duration,
        start_ns: i64,
    ) -> Result<BoardViewSource, CaptureError> {
        let camera = *rig.camera(role).ok_or(CaptureError::InvalidParameter {
            name: "board views role",
            reason: format!("the rendered board rig has no {} camera", role.name()),
        })?;
        if !(fps.is_finite() && fps > 0.0) || rig.poses.is_empty() {
            return Err(CaptureError::InvalidParameter {
                name: "board views",
                reason: "the frame rate must be positive and the tour not empty".into(),
            });
        }
        let frames_per_view = ((hold.as_secs_f64() * fps).round() as u64).max(1);
        let info = StreamInfo {
            role,
            width: camera.width,
            height: camera.height,
            pixel_format: PixelFormat::Rgb8,
            nominal_fps: fps,
            intrinsics: camera.intrinsics(),
            depth_scale_mm: None,
            device: BOARD_VIEWS_DEVICE.into(),
        };
        let views = rig.poses.len();
        Ok(BoardViewSource {
            rig,
            role,
            camera,
            info,
            frames_per_view,
            period: Duration::from_secs_f64(1.0 / fps),
            start_ns,
            started: None,
            next_index: 0,
            rendered: vec![None; views],
        })
    }

    /// The pose index frame `index` shows.
    pub fn view_of(&self, index: u64) -> usize {
        ((index / self.frames_per_view) % self.rig.poses.len() as u64) as usize
    }

    fn render(&mut self, view: usize) -> Result<Arc<[u8]>, CaptureError> {
        if let Some(Some(done)) = self.rendered.get(view) {
            return Ok(Arc::clone(done));
        }
        let pose = self
            .rig
            .pose(self.role, view)
            .ok_or(CaptureError::InvalidParameter {
                name: "board view",
                reason: format!("no pose {view}"),
            })?;
        let options = RenderOptions {
            supersample: 4,
            noise_sigma: 1.5,
            seed: view as u64 + 1,
            ..RenderOptions::default()
        };
        let grey = render_board(&self.camera, &self.rig.board, &pose, &options);
        let rgb: Arc<[u8]> = grey
            .data
            .iter()
            .flat_map(|&v| {
                let v = v.clamp(0.0, 255.0) as u8;
                [v, v, v]
            })
            .collect();
        self.rendered[view] = Some(Arc::clone(&rgb));
        Ok(rgb)
    }
}

impl FrameSource for BoardViewSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        let index = self.next_index;
        let due = self.period * u32::try_from(index).unwrap_or(u32::MAX);
        let started = *self.started.get_or_insert_with(Instant::now);
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        self.next_index += 1;
        let data = self.render(self.view_of(index))?;
        let offset = i64::try_from(due.as_nanos()).unwrap_or(i64::MAX);
        Ok(Some(Frame {
            index,
            timestamp_ns: self.start_ns.saturating_add(offset),
            width: self.camera.width,
            height: self.camera.height,
            data: FrameData::Rgb8(data),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::calibration::render::true_corners;
    use crate::capture::calibration::{
        calibrate_camera, calibrate_stereo, find_chessboard_corners, CalibrationOptions, Coverage,
        DetectOptions, GreyImage,
    };

    fn grey(frame: &Frame) -> GreyImage {
        let FrameData::Rgb8(rgb) = &frame.data else {
            panic!("not RGB");
        };
        let mut img = GreyImage::new(frame.width as usize, frame.height as usize, 0.0);
        for (v, px) in img.data.iter_mut().zip(rgb.chunks(3)) {
            *v = f32::from(px[0]);
        }
        img
    }

    /// The tour, played through both streams and detected, covers every region and tilt
    /// the coverage asks for, and solving from it recovers the rig's cameras and the
    /// transform between them: focal lengths within 0.5 % (the bound against OpenCV),
    /// the transform's translation within 0.5 % of the board's distance plus 0.5 mm (a focal length off
    /// by δf/f moves the second camera by about that fraction of the distance).
    #[test]
    fn the_tour_covers_the_image_and_solves_to_the_rig() {
        let board = Board::new(9, 6, 25.0).unwrap();
        let rig = Arc::new(BoardRig::demo(board));
        let fps = 1000.0;
        let mut frontal = BoardViewSource::new(
            Arc::clone(&rig),
            StreamRole::Frontal,
            fps,
            Duration::ZERO,
            0,
        )
        .unwrap();
        let mut profile = BoardViewSource::new(
            Arc::clone(&rig),
            StreamRole::Profile,
            fps,
            Duration::ZERO,
            0,
        )
        .unwrap();
        assert!(frontal.info().device.starts_with("DEMO"));
        let mut views = Vec::new();
        let mut profile_views = Vec::new();
        let mut pairs = Vec::new();
        let mut coverage = Coverage::new(640, 480);
        for view in 0..rig.poses.len() {
            let (f, p) = (
                frontal.next_frame().unwrap().unwrap(),
                profile.next_frame().unwrap().unwrap(),
            );
            assert_eq!(f.timestamp_ns, p.timestamp_ns);
            assert_eq!(frontal.view_of(f.index), view);
            let found_f = find_chessboard_corners(&grey(&f), &board, &DetectOptions::default());
            let found_p = find_chessboard_corners(&grey(&p), &board, &DetectOptions::default());
            if let Ok(corners) = &found_f {
                // Detected where the renderer put them (sub-pixel, noise σ 1.5 grey levels).
                let truth = true_corners(
                    &rig.frontal,
                    &board,
                    &rig.pose(StreamRole::Frontal, view).unwrap(),
                );
                let worst = corners
                    .iter()
                    .zip(&truth)
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0, f64::max);
                assert!(worst < 0.3, "view {view}: corner off by {worst} px");
                coverage.add(corners, &board, &rig.frontal);
                views.push(corners.clone());
            }
            if let Ok(corners) = &found_p {
                profile_views.push(corners.clone());
            }
            if let (Ok(a), Ok(b)) = (found_f, found_p) {
                pairs.push((a, b));
            }
        }
        let report = coverage.report();
        assert!(report.complete(), "{report:?}");
        assert!(pairs.len() >= 3, "{} stereo views", pairs.len());
        let options = CalibrationOptions::default();
        let solved_f = calibrate_camera(&board, &views, 640, 480, &options).unwrap();
        let solved_p = calibrate_camera(&board, &profile_views, 640, 480, &options).unwrap();
        for (solved, truth) in [(&solved_f, &rig.frontal), (&solved_p, &rig.profile)] {
            let c = solved.camera;
            assert!((c.fx / truth.fx - 1.0).abs() < 0.005, "{c:?} vs {truth:?}");
            assert!((c.fy / truth.fy - 1.0).abs() < 0.005, "{c:?} vs {truth:?}");
            assert!(solved.rms_px < 0.3, "RMS {}", solved.rms_px);
        }
        let stereo = calibrate_stereo(&solved_f.camera, &solved_p.camera, &board, &pairs).unwrap();
        let error = (stereo.a_to_b.translation() - rig.frontal_to_profile.translation()).norm();
        // A focal length off by δf/f (at most 0.5 %) misplaces the board by that fraction of
        // its distance from the cameras, and the second camera with it.
        let farthest = rig
            .poses
            .iter()
            .map(|p| p.translation().norm())
            .fold(0.0, f64::max);
        let bound = 0.005 * farthest + 0.5;
        assert!(
            error < bound,
            "translation off by {error} mm (bound {bound:.2})"
        );
    }
}
