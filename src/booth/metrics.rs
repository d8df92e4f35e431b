//! Turns the frontal landmarker's results into the protocol's gate metrics: head pose from the
//! 68 points and the camera intrinsics, mouth opening and stillness (`vision::pose`,
//! `vision::gates`), with the protocol's sign conventions.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::Sender;
use nalgebra::Point2;

use crate::capture::StreamInfo;
use crate::protocol::StreamMetrics;
use crate::vision::gates::{GateMetrics, StillnessWindow};
use crate::vision::pipeline::{Frame as PipelineFrame, FrameResult};
use crate::vision::pose::{CameraIntrinsics, HeadPose, HeadPoseEstimator};

/// Frames over which stillness is measured: half a second at 30 fps.
const STILLNESS_FRAMES: usize = 15;
/// Observations kept to find the landmarks of a step's best frame.
const HISTORY: usize = 64;

/// One analysed frontal frame.
#[derive(Debug, Clone)]
pub struct FrontalObservation {
    pub timestamp_ns: i64,
    pub image: Arc<image::RgbImage>,
    /// Sub-pixel 68 points; empty when no face was found.
    pub landmarks: Vec<[f64; 2]>,
    pub metrics: StreamMetrics,
    pub gate_metrics: Option<GateMetrics>,
    pub pose: Option<HeadPose>,
}

/// Sends frontal frames to the landmarker and analyses what comes back.
pub struct FrontalAnalyser {
    camera: Option<CameraIntrinsics>,
    estimator: Option<HeadPoseEstimator>,
    stillness: Option<StillnessWindow>,
    sent: VecDeque<(u64, i64, Arc<image::RgbImage>)>,
    sent_count: u64,
    history: VecDeque<FrontalObservation>,
    latency_ms: Option<f64>,
}

impl FrontalAnalyser {
    pub fn new(info: &StreamInfo) -> FrontalAnalyser {
        let k = info.intrinsics;
        FrontalAnalyser {
            camera: CameraIntrinsics::new(k.fx, k.fy, k.cx, k.cy).ok(),
            estimator: HeadPoseEstimator::generic().ok(),
            stillness: StillnessWindow::new(STILLNESS_FRAMES).ok(),
            sent: VecDeque::new(),
            sent_count: 0,
            history: VecDeque::new(),
            latency_ms: None,
        }
    }

    /// Offers a frame to the landmarker; it is skipped when the landmarker is still busy with
    /// two frames (only the newest frames matter for the gates).
    pub fn send(
        &mut self,
        to: &Sender<PipelineFrame>,
        timestamp_ns: i64,
        image: Arc<image::RgbImage>,
    ) {
        let frame = PipelineFrame {
            image: (*image).clone(),
            captured_at: Instant::now(),
        };
        if to.try_send(frame).is_ok() {
            self.sent.push_back((self.sent_count, timestamp_ns, image));
            self.sent_count += 1;
            while self.sent.len() > 8 {
                self.sent.pop_front();
            }
        }
    }

    /// The gate metrics of a landmarker result (`None` if the frame is no longer known).
    pub fn analyse(&mut self, result: &FrameResult) -> Option<FrontalObservation> {
        let position = self
            .sent
            .iter()
            .position(|(index, _, _)| *index == result.frame_index)?;
        let (_, timestamp_ns, image) = self.sent[position].clone();
        self.latency_ms = Some(result.captured_at.elapsed().as_secs_f64() * 1e3);
        let observation = match &result.face {
            None => {
                if let Some(window) = &mut self.stillness {
                    window.clear();
                }
                FrontalObservation {
                    timestamp_ns,
                    image,
                    landmarks: Vec::new(),
                    metrics: StreamMetrics::default(),
                    gate_metrics: None,
                    pose: None,
                }
            }
            Some(face) => {
                let shape: Vec<Point2<f64>> = face
                    .shape
                    .points
                    .iter()
                    .map(|[x, y]| Point2::new(*x, *y))
                    .collect();
                let pose = match (&self.estimator, &self.camera) {
                    (Some(estimator), Some(camera)) => estimator.estimate(&shape, camera).ok(),
                    _ => None,
                };
                if let Some(window) = &mut self.stillness {
                    if window.push(&shape).is_err() {
                        window.clear();
                    }
                }
                let gates =
                    GateMetrics::compute(&shape, pose.as_ref(), self.stillness.as_ref()).ok();
                // vision's yaw is positive when the face turns to the image's left (the
                // patient's right) and its pitch positive chin-down; the protocol counts yaw
                // towards the patient's left and pitch in extension, hence the signs.
                let metrics = StreamMetrics {
                    face_found: true,
                    yaw_degrees: pose.as_ref().map(|p| -p.yaw_deg),
                    pitch_degrees: pose.as_ref().map(|p| -p.pitch_deg),
                    mouth_opening: gates.as_ref().map(|g| g.mouth_opening),
                    motion: gates.as_ref().and_then(|g| g.stillness_motion),
                };
                FrontalObservation {
                    timestamp_ns,
                    image,
                    landmarks: face.shape.points.clone(),
                    metrics,
                    gate_metrics: gates,
                    pose,
                }
            }
        };
        self.history.push_back(observation.clone());
        while self.history.len() > HISTORY {
            self.history.pop_front();
        }
        Some(observation)
    }

    /// The analysed observation of the frame captured at `timestamp_ns`.
    pub fn observation_at(&self, timestamp_ns: i64) -> Option<FrontalObservation> {
        self.history
            .iter()
            .find(|o| o.timestamp_ns == timestamp_ns)
            .cloned()
    }

    /// Capture time of the latest analysed frame.
    pub fn latest_timestamp(&self) -> Option<i64> {
        self.history.back().map(|o| o.timestamp_ns)
    }

    /// Capture-to-metrics latency of the latest result.
    pub fn latency_ms(&self) -> Option<f64> {
        self.latency_ms
    }
}
