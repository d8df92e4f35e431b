//! Live landmarking of one camera stream (thesis 4.3.1, "Detecting the face and tracking the
//! landmarks"): detect → fit the 68 landmarks → track → publish the latest result.
//!
//! Detection is the expensive step and is only needed to (re)acquire the face: while a face is
//! being tracked, each frame's fit starts from the box implied by the previous frame's shape
//! ([`ShapePredictor::tracking_rect`]), which is how cascaded shape regression (thesis
//! Algorithm 1) is initialised from "an average shape, scaled and translated". The detector runs
//! again
//! - every [`TrackerConfig::redetect_every`] frames, so a second face or a drifted box is caught;
//! - as soon as the fit degrades: the shape stops looking like a similarity transform of the mean
//!   face ([`ShapePredictor::shape_residual`]), its box jumps in scale between two frames, or
//!   the pixels it samples are flat (the face left the box).
//!
//! [`FaceTracker`] is the synchronous core (deterministic, testable); [`LivePipeline`] runs one
//! on a worker thread fed by a channel of [`Frame`]s. The capture module owns the cameras: it
//! only has to send `Frame { image, captured_at }` into the channel. The worker always
//! processes the newest frame and drops older queued ones, so latency stays one frame.

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::Receiver;
use image::{GrayImage, RgbImage};

use super::detect::{DetectError, DlibRect, FaceBox, FaceDetector};
use super::ert::{dlib_gray, FitScratch, FittedShape, ShapePredictor};

/// One colour frame from a camera.
#[derive(Debug, Clone)]
pub struct Frame {
    pub image: RgbImage,
    /// When the camera delivered the frame (monotonic clock), for latency figures.
    pub captured_at: Instant,
}

/// When to re-run the detector instead of tracking.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Run the detector on every this-many-th frame even while tracking succeeds (15 = twice a
    /// second at 30 fps); 0 or 1 detects on every frame.
    pub redetect_every: u32,
    /// A tracked fit whose [`ShapePredictor::shape_residual`] exceeds this is degraded. Fits of
    /// dlib's 68-point model on the golden faces (rolls up to 22.6°, boxes shifted by up to 8%
    /// or scaled by 0.9–1.4) stay at or below 0.16 (`real_face_fits_pass_the_tracking_checks`
    /// in tests/it/vision/ert.rs); 0.25 leaves room for the booth's mouth-open and tongue-out
    /// poses, whose inner-lip points move away from the neutral mean shape.
    pub max_shape_residual: f64,
    /// A tracked fit whose sampled pixels have a standard deviation below this many grey
    /// levels ([`FitScratch::sampled_contrast`]) is on a flat region, not a face: faces under
    /// booth lighting give tens of grey levels, a covered lens or an empty frame almost 0.
    pub min_sampled_contrast: f64,
    /// A tracked box whose side changes by more than this factor from one frame to the next
    /// is degraded (a face does not change distance by 30% in 1/30 s).
    pub max_scale_change: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            redetect_every: 15,
            max_shape_residual: 0.25,
            min_sampled_contrast: 4.0,
            max_scale_change: 1.3,
        }
    }
}

/// How the box of a fit was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum FaceSource {
    /// From the detector on this frame.
    Detected,
    /// From the previous frame's shape.
    Tracked,
}

/// The face found in one frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackedFace {
    pub shape: FittedShape,
    pub source: FaceSource,
    /// [`ShapePredictor::shape_residual`] of the fit (0 = mean face shape).
    pub shape_residual: f64,
    /// The detector box and score when `source` is `Detected`.
    pub detection: Option<FaceBox>,
}

/// Time spent in each stage of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageTimings {
    pub grayscale: Duration,
    /// Zero when the frame was tracked without detection.
    pub detection: Duration,
    pub landmarks: Duration,
    pub total: Duration,
}

/// What the tracker made of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackStep {
    pub face: Option<TrackedFace>,
    pub detection_ran: bool,
    pub detection_time: Duration,
    pub landmark_time: Duration,
}

/// The result published for one processed frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// Index of the frame among those received (dropped frames included).
    pub frame_index: u64,
    pub captured_at: Instant,
    pub width: u32,
    pub height: u32,
    pub face: Option<TrackedFace>,
    pub timings: StageTimings,
    /// Frames dropped since the previous result because a newer one was already queued.
    pub frames_dropped: u64,
    /// Why detection failed on this frame, if it did.
    pub detector_error: Option<String>,
}

/// Detect / fit / track state machine for one stream.
pub struct FaceTracker {
    detector: Box<dyn FaceDetector>,
    predictor: Arc<ShapePredictor>,
    config: TrackerConfig,
    tracked: Option<DlibRect>,
    frames_since_detection: u32,
    scratch: FitScratch,
}

impl FaceTracker {
    pub fn new(
        detector: Box<dyn FaceDetector>,
        predictor: Arc<ShapePredictor>,
        config: TrackerConfig,
    ) -> Self {
        Self {
            detector,
            predictor,
            config,
            tracked: None,
            frames_since_detection: 0,
            scratch: FitScratch::default(),
        }
    }

    /// Forgets the tracked face (e.g. when the booth moves to the next patient).
    pub fn reset(&mut self) {
        self.tracked = None;
    }

    /// Processes one grey frame: tracks the previous face if that still gives a good fit,
    /// otherwise detects and fits the best face (the one overlapping the tracked face most, or
    /// the detector's best).
    pub fn step(&mut self, gray: &GrayImage) -> Result<TrackStep, DetectError> {
        let landmark_start = Instant::now();
        if let Some(previous) = self.tracked {
            if self.frames_since_detection + 1 < self.config.redetect_every {
                let shape = self.predictor.fit_with(gray, previous, &mut self.scratch);
                if let Some((next, residual)) = self.accept_tracked(&shape, previous) {
                    self.tracked = Some(next);
                    self.frames_since_detection += 1;
                    return Ok(TrackStep {
                        face: Some(TrackedFace {
                            shape,
                            source: FaceSource::Tracked,
                            shape_residual: residual,
                            detection: None,
                        }),
                        detection_ran: false,
                        detection_time: Duration::ZERO,
                        landmark_time: landmark_start.elapsed(),
                    });
                }
            }
        }
        let tracking_time = landmark_start.elapsed();

        let detect_start = Instant::now();
        let boxes = self.detector.detect(gray);
        let detection_time = detect_start.elapsed();
        let boxes = match boxes {
            Ok(boxes) => boxes,
            Err(e) => {
                self.tracked = None;
                return Err(e);
            }
        };
        let previous = self.tracked.map(|r| FaceBox::from_dlib_rect(r, 0.0));
        // The box overlapping the tracked face most keeps following the same person; without
        // overlap (or without a tracked face) the detector's best box wins.
        let overlapping = previous.and_then(|prev| {
            boxes
                .iter()
                .copied()
                .filter(|b| b.iou(&prev) > 0.0)
                .max_by(|a, b| a.iou(&prev).total_cmp(&b.iou(&prev)))
        });
        let chosen = overlapping.or_else(|| boxes.first().copied());
        let fit_start = Instant::now();
        let face = chosen.map(|detection| {
            let shape = self
                .predictor
                .fit_with(gray, detection.to_dlib_rect(), &mut self.scratch);
            let residual = self
                .predictor
                .shape_residual(&shape)
                .unwrap_or(f64::INFINITY);
            (detection, shape, residual)
        });
        self.frames_since_detection = 0;
        self.tracked = face
            .as_ref()
            .and_then(|(_, shape, _)| self.predictor.tracking_rect(shape));
        Ok(TrackStep {
            face: face.map(|(detection, shape, shape_residual)| TrackedFace {
                shape,
                source: FaceSource::Detected,
                shape_residual,
                detection: Some(detection),
            }),
            detection_ran: true,
            detection_time,
            landmark_time: tracking_time + fit_start.elapsed(),
        })
    }

    /// The next frame's box and this fit's residual, or `None` if the fit has degraded.
    fn accept_tracked(&self, shape: &FittedShape, previous: DlibRect) -> Option<(DlibRect, f64)> {
        let residual = self.predictor.shape_residual(shape)?;
        if residual > self.config.max_shape_residual
            || self.scratch.sampled_contrast() < self.config.min_sampled_contrast
        {
            return None;
        }
        let next = self.predictor.tracking_rect(shape)?;
        let side = |r: DlibRect| (r.right - r.left) as f64;
        let ratio = side(next) / side(previous).max(1.0);
        let limit = self.config.max_scale_change;
        (ratio <= limit && ratio * limit >= 1.0).then_some((next, residual))
    }
}

/// Latest result slot shared between the worker and readers.
#[derive(Default)]
struct Latest {
    result: Mutex<Option<Arc<FrameResult>>>,
    updated: Condvar,
}

/// A [`FaceTracker`] running on its own thread for one stream.
pub struct LivePipeline {
    latest: Arc<Latest>,
    worker: JoinHandle<()>,
}

impl LivePipeline {
    /// Starts the worker thread `name`; it runs until every sender of `frames` is dropped.
    pub fn spawn(
        name: &str,
        mut tracker: FaceTracker,
        frames: Receiver<Frame>,
    ) -> std::io::Result<LivePipeline> {
        let latest = Arc::new(Latest::default());
        let published = Arc::clone(&latest);
        let worker = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                let mut received: u64 = 0;
                while let Ok(mut frame) = frames.recv() {
                    received += 1;
                    let mut dropped = 0;
                    while let Ok(newer) = frames.try_recv() {
                        frame = newer;
                        received += 1;
                        dropped += 1;
                    }
                    let result = process_frame(&mut tracker, &frame, received - 1, dropped);
                    let mut slot = published.result.lock().unwrap_or_else(|p| p.into_inner());
                    *slot = Some(Arc::new(result));
                    published.updated.notify_all();
                }
            })?;
        Ok(LivePipeline { latest, worker })
    }

    /// The most recent result, if any frame has been processed.
    pub fn latest(&self) -> Option<Arc<FrameResult>> {
        self.latest
            .result
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Waits until a result for a frame after `after_index` (or any result, for `None`) is
    /// published, or `timeout` passes.
    pub fn wait_for_result(
        &self,
        after_index: Option<u64>,
        timeout: Duration,
    ) -> Option<Arc<FrameResult>> {
        let is_new = |r: &Option<Arc<FrameResult>>| match (r, after_index) {
            (Some(r), Some(i)) => r.frame_index > i,
            (Some(_), None) => true,
            (None, _) => false,
        };
        let guard = self.latest.result.lock().unwrap_or_else(|p| p.into_inner());
        let (guard, _) = self
            .latest
            .updated
            .wait_timeout_while(guard, timeout, |r| !is_new(r))
            .unwrap_or_else(|p| p.into_inner());
        guard.clone().filter(|r| is_new(&Some(Arc::clone(r))))
    }

    /// Waits for the worker to finish (after every frame sender has been dropped).
    pub fn join(self) -> std::thread::Result<()> {
        self.worker.join()
    }
}

fn process_frame(
    tracker: &mut FaceTracker,
    frame: &Frame,
    index: u64,
    dropped: u64,
) -> FrameResult {
    let start = Instant::now();
    let gray = dlib_gray(&frame.image);
    let grayscale = start.elapsed();
    let (face, detection, landmarks, detector_error) = match tracker.step(&gray) {
        Ok(step) => (step.face, step.detection_time, step.landmark_time, None),
        Err(e) => (None, Duration::ZERO, Duration::ZERO, Some(e.to_string())),
    };
    FrameResult {
        frame_index: index,
        captured_at: frame.captured_at,
        width: frame.image.width(),
        height: frame.image.height(),
        face,
        timings: StageTimings {
            grayscale,
            detection,
            landmarks,
            total: start.elapsed(),
        },
        frames_dropped: dropped,
        detector_error,
    }
}
