//! Gate metrics: the quantities the booth protocol checks before it keeps a frame, as pure
//! functions of the 68 iBUG landmarks (pixels) and the head pose.
//!
//! - Frontalness: the thesis measures on frontal images and names head-pose deviation as the
//!   bias of its normalisation (4.3.2, 4.5), so the frontal steps wait for a near-zero angle.
//! - Inter-ocular distance: thesis 4.3.2 divides every distance "by the distance between the
//!   eyes", computed "from the landmarks around the eyes as they are very accurate". We take the
//!   distance between the eye centres, each the centroid of its six contour landmarks (36–41,
//!   42–47): it uses all the eye landmarks the thesis relies on, and it is the pupil distance
//!   for a subject looking at the camera. The outer-corner distance (36–45) used by the 300-W
//!   benchmark's normalised error (thesis 1.4.2, Sagonas et al. 2015) is
//!   [`outer_canthal_distance`].
//! - Mouth opening: inner-lip height over inter-ocular distance, the normalised form of the
//!   mouth-opening height of thesis 4.3.2 (figure 4.3b line 1); the mouth-open step waits for
//!   a wide opening.
//! - Eye openness: the eye aspect ratio of Soukupová & Čech (2016), about 0.3 for an open eye
//!   and near 0 for a closed one; frames with closed eyes are not kept.
//! - Stillness: RMS landmark motion over the last k frames normalised by inter-ocular
//!   distance, so that motion blur and a moving patient do not enter the measurements.
//!
//! A `booth_frontal99` shape begins with the 68 iBUG points in iBUG order, so its first 68
//! points (`&shape[..68]`) serve these functions and the head-pose estimator as they are.

use std::collections::VecDeque;

use nalgebra::{Point2, Vector3};
use serde::Serialize;

use super::pose::{HeadPose, IBUG68_POINTS};

/// Why a gate metric cannot be computed on a landmark set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GateError {
    #[error("gate metrics need the {expected} iBUG landmarks, got {actual} points")]
    PointCount { expected: usize, actual: usize },
    #[error("landmark {index} is not a finite number")]
    NonFiniteLandmark { index: usize },
    #[error("the eye centres coincide; the landmarks do not describe a face")]
    CoincidentEyes,
    #[error("the {eye:?} eye's corners coincide; its openness is undefined")]
    DegenerateEye { eye: Eye },
    #[error("a stillness window needs at least 2 frames, got {0}")]
    WindowTooShort(usize),
}

/// The subject's eye (the right eye appears on the image's left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Eye {
    Right,
    Left,
}

impl Eye {
    /// iBUG indices of the eye contour in the order of Soukupová & Čech's `p1…p6`: corner,
    /// two upper-lid points, the other corner, two lower-lid points.
    fn contour(self) -> [usize; 6] {
        match self {
            Eye::Right => [36, 37, 38, 39, 40, 41],
            Eye::Left => [42, 43, 44, 45, 46, 47],
        }
    }
}

/// Inner-lip landmark pairs facing each other across the mouth opening (61–67, 62–66, 63–65).
const INNER_LIP_PAIRS: [(usize, usize); 3] = [(61, 67), (62, 66), (63, 65)];

fn checked(shape: &[Point2<f64>]) -> Result<&[Point2<f64>], GateError> {
    if shape.len() != IBUG68_POINTS {
        return Err(GateError::PointCount {
            expected: IBUG68_POINTS,
            actual: shape.len(),
        });
    }
    match shape
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite()))
    {
        Some(index) => Err(GateError::NonFiniteLandmark { index }),
        None => Ok(shape),
    }
}

/// Centroid of the eye's six contour landmarks.
pub fn eye_centre(shape: &[Point2<f64>], eye: Eye) -> Result<Point2<f64>, GateError> {
    let shape = checked(shape)?;
    let sum = eye
        .contour()
        .iter()
        .fold(nalgebra::Vector2::zeros(), |acc, &i| acc + shape[i].coords);
    Ok(Point2::from(sum / 6.0))
}

/// Distance between the eye centres (pixels): the normaliser of thesis 4.3.2.
pub fn inter_ocular_distance(shape: &[Point2<f64>]) -> Result<f64, GateError> {
    let d = (eye_centre(shape, Eye::Left)? - eye_centre(shape, Eye::Right)?).norm();
    if d > 0.0 {
        Ok(d)
    } else {
        Err(GateError::CoincidentEyes)
    }
}

/// Distance between the outer eye corners 36 and 45 (pixels), the 300-W normaliser.
pub fn outer_canthal_distance(shape: &[Point2<f64>]) -> Result<f64, GateError> {
    let shape = checked(shape)?;
    Ok((shape[45] - shape[36]).norm())
}

/// Mean inner-lip gap (61–67, 62–66, 63–65) divided by the inter-ocular distance: 0 for closed
/// lips, about 0.1 for parted lips, 0.5 and more for a wide-open mouth.
pub fn mouth_opening(shape: &[Point2<f64>]) -> Result<f64, GateError> {
    let iod = inter_ocular_distance(shape)?;
    let gap = INNER_LIP_PAIRS
        .iter()
        .map(|&(upper, lower)| (shape[lower] - shape[upper]).norm())
        .sum::<f64>()
        / INNER_LIP_PAIRS.len() as f64;
    Ok(gap / iod)
}

/// Eye aspect ratio `(|p2−p6| + |p3−p5|) / (2·|p1−p4|)` (Soukupová & Čech 2016).
pub fn eye_aspect_ratio(shape: &[Point2<f64>], eye: Eye) -> Result<f64, GateError> {
    let shape = checked(shape)?;
    let [p1, p2, p3, p4, p5, p6] = eye.contour().map(|i| shape[i]);
    let width = (p4 - p1).norm();
    if width <= 0.0 {
        return Err(GateError::DegenerateEye { eye });
    }
    Ok(((p2 - p6).norm() + (p3 - p5).norm()) / (2.0 * width))
}

/// Angle in degrees between the direction the face looks and the line from the face to the
/// camera: 0 when the camera sees the face exactly from the front. Measured against the line
/// of sight rather than the optical axis, because a face off the image centre that looks at
/// the lens is imaged frontally.
pub fn frontalness_deg(pose: &HeadPose) -> f64 {
    // The model looks along −z (toward the camera when frontal).
    let facing = pose.rotation_matrix() * Vector3::new(0.0, 0.0, -1.0);
    let to_camera = -Vector3::from(pose.face_centre_mm);
    let cos = facing.dot(&to_camera) / to_camera.norm().max(f64::MIN_POSITIVE);
    cos.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The last `k` landmark sets of a stream and their RMS motion.
#[derive(Debug, Clone)]
pub struct StillnessWindow {
    capacity: usize,
    frames: VecDeque<Vec<Point2<f64>>>,
}

impl StillnessWindow {
    /// A window over the last `frames` frames (at least 2).
    pub fn new(frames: usize) -> Result<Self, GateError> {
        if frames < 2 {
            return Err(GateError::WindowTooShort(frames));
        }
        Ok(StillnessWindow {
            capacity: frames,
            frames: VecDeque::with_capacity(frames),
        })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Forgets the history (the face was lost or the step changed).
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// Adds a frame's landmarks, dropping the oldest frame once the window is full.
    pub fn push(&mut self, shape: &[Point2<f64>]) -> Result<(), GateError> {
        let shape = checked(shape)?;
        inter_ocular_distance(shape)?;
        if self.frames.len() == self.capacity {
            self.frames.pop_front();
        }
        self.frames.push_back(shape.to_vec());
        Ok(())
    }

    /// RMS distance of the landmarks from their mean positions over the window, divided by the
    /// mean inter-ocular distance; `None` until the window is full. Measuring against the
    /// window's mean shape counts slow drift as well as jitter (a drift of `d` across the
    /// window gives about `d / √12`).
    pub fn motion(&self) -> Option<f64> {
        if self.frames.len() < self.capacity {
            return None;
        }
        let k = self.frames.len() as f64;
        let mut mean = vec![nalgebra::Vector2::zeros(); IBUG68_POINTS];
        let mut iod_sum = 0.0;
        for frame in &self.frames {
            for (m, p) in mean.iter_mut().zip(frame) {
                *m += p.coords / k;
            }
            iod_sum += inter_ocular_distance(frame).ok()?;
        }
        let squared: f64 = self
            .frames
            .iter()
            .flat_map(|frame| {
                frame
                    .iter()
                    .zip(&mean)
                    .map(|(p, m)| (p.coords - m).norm_squared())
            })
            .sum();
        let rms = (squared / (k * IBUG68_POINTS as f64)).sqrt();
        Some(rms / (iod_sum / k))
    }
}

/// All gate metrics of one frame, as the protocol and the CLI report them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateMetrics {
    /// Angle from frontal, degrees (`None` without a pose).
    pub frontalness_deg: Option<f64>,
    /// Eye-centre distance, pixels.
    pub inter_ocular_px: f64,
    /// Inner-lip height / inter-ocular distance.
    pub mouth_opening: f64,
    /// Eye aspect ratio of the subject's right and left eye.
    pub eye_openness_right: f64,
    pub eye_openness_left: f64,
    /// RMS landmark motion / inter-ocular distance over the stillness window (`None` until the
    /// window is full).
    pub stillness_motion: Option<f64>,
}

impl GateMetrics {
    pub fn compute(
        shape: &[Point2<f64>],
        pose: Option<&HeadPose>,
        stillness: Option<&StillnessWindow>,
    ) -> Result<GateMetrics, GateError> {
        Ok(GateMetrics {
            frontalness_deg: pose.map(frontalness_deg),
            inter_ocular_px: inter_ocular_distance(shape)?,
            mouth_opening: mouth_opening(shape)?,
            eye_openness_right: eye_aspect_ratio(shape, Eye::Right)?,
            eye_openness_left: eye_aspect_ratio(shape, Eye::Left)?,
            stillness_motion: stillness.and_then(StillnessWindow::motion),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 68-point set with every point at `(100, 100)` except the ones placed by `f`.
    fn shape_with(f: impl Fn(&mut [Point2<f64>])) -> Vec<Point2<f64>> {
        let mut s = vec![Point2::new(100.0, 100.0); IBUG68_POINTS];
        f(&mut s);
        s
    }

    /// Eyes as axis-aligned hexagons: corners at `centre ± half_width`, lids at `± half_height`
    /// above and below the points a third of the way in from each corner.
    fn place_eye(
        s: &mut [Point2<f64>],
        first: usize,
        centre: (f64, f64),
        half_width: f64,
        half_height: f64,
    ) {
        let (cx, cy) = centre;
        let third = half_width / 3.0;
        s[first] = Point2::new(cx - half_width, cy);
        s[first + 1] = Point2::new(cx - third, cy - half_height);
        s[first + 2] = Point2::new(cx + third, cy - half_height);
        s[first + 3] = Point2::new(cx + half_width, cy);
        s[first + 4] = Point2::new(cx + third, cy + half_height);
        s[first + 5] = Point2::new(cx - third, cy + half_height);
    }

    fn two_eyes(half_height: f64) -> Vec<Point2<f64>> {
        shape_with(|s| {
            place_eye(s, 36, (200.0, 300.0), 15.0, half_height);
            place_eye(s, 42, (260.0, 300.0), 15.0, half_height);
        })
    }

    #[test]
    fn inter_ocular_distance_is_the_eye_centre_distance() {
        let s = two_eyes(5.0);
        assert!((inter_ocular_distance(&s).unwrap() - 60.0).abs() < 1e-12);
        // Outer corners at x = 185 and x = 275.
        assert!((outer_canthal_distance(&s).unwrap() - 90.0).abs() < 1e-12);
    }

    #[test]
    fn eye_aspect_ratio_of_a_hexagonal_eye() {
        // Lids 2·5 = 10 px apart, corners 30 px apart: (10 + 10) / (2·30).
        let s = two_eyes(5.0);
        assert!((eye_aspect_ratio(&s, Eye::Right).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        let closed = two_eyes(0.0);
        assert!(eye_aspect_ratio(&closed, Eye::Left).unwrap().abs() < 1e-12);
    }

    #[test]
    fn mouth_opening_is_inner_lip_gap_over_inter_ocular_distance() {
        let mut s = two_eyes(5.0);
        // Inner upper lip at y = 400, inner lower lip at y = 418: an 18 px gap, IOD 60 px.
        for (k, &(upper, lower)) in INNER_LIP_PAIRS.iter().enumerate() {
            let x = 215.0 + 15.0 * k as f64;
            s[upper] = Point2::new(x, 400.0);
            s[lower] = Point2::new(x, 418.0);
        }
        assert!((mouth_opening(&s).unwrap() - 0.3).abs() < 1e-12);
    }

    #[test]
    fn malformed_shapes_are_errors() {
        assert_eq!(
            inter_ocular_distance(&[Point2::new(0.0, 0.0); 5]),
            Err(GateError::PointCount {
                expected: 68,
                actual: 5
            })
        );
        let mut s = two_eyes(5.0);
        s[40].y = f64::NAN;
        assert_eq!(
            mouth_opening(&s),
            Err(GateError::NonFiniteLandmark { index: 40 })
        );
        let collapsed = shape_with(|_| {});
        assert_eq!(
            inter_ocular_distance(&collapsed),
            Err(GateError::CoincidentEyes)
        );
        assert_eq!(
            eye_aspect_ratio(&collapsed, Eye::Right),
            Err(GateError::DegenerateEye { eye: Eye::Right })
        );
        assert_eq!(
            StillnessWindow::new(1).err(),
            Some(GateError::WindowTooShort(1))
        );
    }

    #[test]
    fn stillness_of_a_still_face_is_zero_and_of_a_jittering_face_is_known() {
        let mut window = StillnessWindow::new(4).unwrap();
        let base = two_eyes(5.0);
        for _ in 0..3 {
            window.push(&base).unwrap();
        }
        assert_eq!(window.motion(), None, "window not full yet");
        window.push(&base).unwrap();
        assert!(window.motion().unwrap().abs() < 1e-12);
        // Alternate ±3 px horizontal shifts: every point is 3 px from its mean position, so
        // the RMS motion is 3 px, 3 / 60 of the inter-ocular distance.
        for k in 0..4 {
            let dx = if k % 2 == 0 { 3.0 } else { -3.0 };
            let moved: Vec<_> = base.iter().map(|p| Point2::new(p.x + dx, p.y)).collect();
            window.push(&moved).unwrap();
        }
        assert_eq!(window.len(), 4);
        assert!((window.motion().unwrap() - 0.05).abs() < 1e-12);
        window.clear();
        assert_eq!(window.motion(), None);
    }

    #[test]
    fn frontalness_is_the_angle_to_the_line_of_sight() {
        let frontal = HeadPose::from_angles(0.0, 0.0, 0.0, [0.0, 0.0, 600.0]);
        assert!(frontalness_deg(&frontal).abs() < 1e-9);
        // Roll does not make a face less frontal; yaw and pitch combine.
        let rolled = HeadPose::from_angles(0.0, 0.0, 30.0, [0.0, 0.0, 600.0]);
        assert!(frontalness_deg(&rolled).abs() < 1e-9);
        let turned = HeadPose::from_angles(20.0, 0.0, 0.0, [0.0, 0.0, 600.0]);
        assert!((frontalness_deg(&turned) - 20.0).abs() < 1e-9);
        // A face 600 mm to the side of the axis at 600 mm depth, turned 45° toward the camera,
        // looks straight at it (positive yaw turns the face toward −x, where the camera is).
        let off_axis = HeadPose::from_angles(45.0, 0.0, 0.0, [600.0, 0.0, 600.0]);
        assert!(frontalness_deg(&off_axis).abs() < 1e-9);
    }
}
