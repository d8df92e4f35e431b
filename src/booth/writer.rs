//! The booth's storage writer (issue 12): the capture loop hands each finished capture — the
//! frames chosen from the rings, the best frame's landmarks and gate metrics, the step's
//! outcome — to this thread through a bounded queue, and goes on reading the cameras and
//! evaluating the gates while the capture is encoded and written.
//!
//! A capture is stored in two phases. First every frame is encoded (JPEG as delivered, depth
//! as 16-bit PNG) and its file written and fsynced into the media folder
//! ([`Store::stage_media`]), with no database lock held; then one transaction records the
//! media rows, the captures, the landmark set and the step outcome. The crash guarantee is the
//! one of a single transaction per capture: a kill before the commit leaves orphan files (which
//! `db check` reports and removes) and the step without an outcome, so a restarted booth takes
//! it again; a kill after it leaves the whole step. Because the write lock is held only for the
//! rows, a 16 s depth clip no longer makes the window's own saves wait on the busy timeout.
//!
//! The queue is bounded ([`QUEUE_CAPTURES`] waiting, one being written): when it is full the
//! booth keeps the capture it could not hand over, stays on its step and says so on screen
//! until the writer catches up — a capture is never dropped. Results come back in the order
//! the jobs were submitted.

use std::collections::VecDeque;
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender, TrySendError};

use super::frames;
use crate::capture::{Frame, StreamRole as CaptureRole};
use crate::protocol::StepOutcome;
use crate::store::landmarks::{LandmarkPoint, LandmarkSource, NewLandmarkSet, Visibility};
use crate::store::{RowId, Store, StoreError};
use crate::vision::gates::GateMetrics;

/// Jobs that may wait for the writer besides the one it is writing. Each capture holds its
/// frames (shared with the rings, but kept alive here once the rings move on): two waiting
/// depth-scan clips are about 600 MB of depth frames at 640×480, the most the booth lets
/// accumulate before it holds the protocol back.
pub const QUEUE_CAPTURES: usize = 2;

/// One frame of a capture and whether it is the step's best frame of its stream (the others
/// are the movement step's clip).
#[derive(Debug, Clone)]
pub(super) struct PlannedFrame {
    pub role: CaptureRole,
    pub frame: Frame,
    pub best: bool,
}

/// The analysed frontal frame chosen as the step's best: its landmarks become the capture's
/// automatic landmark set, its gate metrics are stored with it.
#[derive(Debug, Clone)]
pub(super) struct BestFrontal {
    pub timestamp_ns: i64,
    pub landmarks: Vec<[f64; 2]>,
    pub gate_metrics: Option<GateMetrics>,
}

/// A finished capture of one step, everything the transaction needs.
#[derive(Debug, Clone)]
pub(super) struct CaptureJob {
    pub consultation: RowId,
    pub step_id: String,
    pub step_title: String,
    pub outcome: StepOutcome,
    pub best_score: f64,
    pub manual_reason: Option<String>,
    /// The landmark model of the automatic landmarks.
    pub model_id: RowId,
    pub frames: Vec<PlannedFrame>,
    pub best_frontal: Option<BestFrontal>,
    /// The step waited for the operator's confirmation (no gate verifies its pose).
    pub confirmed_by_operator: bool,
    /// Where each stream's frames come from, stored with every capture.
    pub sources: Vec<(CaptureRole, crate::domain::CaptureSource)>,
    /// The geometry of each stream (intrinsics, depth units), stored with every depth capture
    /// so that a clip can be fused from the store alone ([`super::fuser`]).
    pub geometry: Vec<(CaptureRole, crate::capture::StreamInfo)>,
    /// The booth-template models chosen for the booth ("Use in the booth").
    pub templates: super::templates::BoothTemplates,
    pub profile_fitter: Option<std::sync::Arc<super::templates::ProfileFitter>>,
}

/// What the writer stores, in submission order.
#[derive(Debug, Clone)]
pub(super) enum WriteJob {
    Capture(CaptureJob),
    /// A step outcome without frames (a skip).
    Outcome {
        consultation: RowId,
        step_id: String,
        step_title: String,
        outcome: StepOutcome,
    },
}

impl WriteJob {
    pub fn step_id(&self) -> &str {
        match self {
            WriteJob::Capture(c) => &c.step_id,
            WriteJob::Outcome { step_id, .. } => step_id,
        }
    }

    pub fn step_title(&self) -> &str {
        match self {
            WriteJob::Capture(c) => &c.step_title,
            WriteJob::Outcome { step_title, .. } => step_title,
        }
    }

    pub fn frame_count(&self) -> usize {
        match self {
            WriteJob::Capture(c) => c.frames.len(),
            WriteJob::Outcome { .. } => 0,
        }
    }
}

/// A job the writer finished: the frames stored, or why nothing of it was committed.
#[derive(Debug)]
pub(super) struct WriteDone {
    pub step_id: String,
    pub step_title: String,
    pub is_capture: bool,
    pub result: Result<usize, StoreError>,
}

/// What the capture screen shows of the saving in progress.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SaveStatus {
    /// Captures and skips handed to the writer and not committed yet.
    pub jobs: usize,
    /// Frames of those captures.
    pub frames: usize,
    /// The step whose capture waits for room in the writer's queue: the booth stays on it until
    /// the capture is handed over.
    pub held_back: Option<String>,
}

/// The writer thread and its queues.
pub(super) struct StoreWriter {
    jobs: Option<Sender<WriteJob>>,
    done: Receiver<WriteDone>,
    /// Step id and frame count of every job submitted and not reported back, oldest first.
    in_flight: VecDeque<(String, usize)>,
    thread: Option<JoinHandle<()>>,
}

impl StoreWriter {
    /// Starts the writer on its own connection, acting as `operator`.
    pub fn spawn(store: Store, operator: String) -> std::io::Result<StoreWriter> {
        let (jobs, job_rx) = crossbeam_channel::bounded::<WriteJob>(QUEUE_CAPTURES);
        // At most QUEUE_CAPTURES + 1 jobs are in flight, so this channel is bounded too.
        let (done_tx, done) = crossbeam_channel::unbounded();
        let thread = std::thread::Builder::new()
            .name("booth-writer".into())
            .spawn(move || {
                let mut store = store;
                for job in job_rx {
                    let result = write_job(&mut store, &operator, &job);
                    let report = WriteDone {
                        step_id: job.step_id().to_string(),
                        step_title: job.step_title().to_string(),
                        is_capture: matches!(job, WriteJob::Capture(_)),
                        result,
                    };
                    if done_tx.send(report).is_err() {
                        // The booth is gone; the remaining jobs are still written.
                        continue;
                    }
                }
            })?;
        Ok(StoreWriter {
            jobs: Some(jobs),
            done,
            in_flight: VecDeque::new(),
            thread: Some(thread),
        })
    }

    /// Hands `job` over, or gives it back when the queue is full (never blocks).
    pub fn try_submit(&mut self, job: WriteJob) -> Result<(), WriteJob> {
        let Some(jobs) = &self.jobs else {
            return Err(job);
        };
        let entry = (job.step_id().to_string(), job.frame_count());
        match jobs.try_send(job) {
            Ok(()) => {
                self.in_flight.push_back(entry);
                Ok(())
            }
            Err(TrySendError::Full(job) | TrySendError::Disconnected(job)) => Err(job),
        }
    }

    /// Hands `job` over, waiting for room: only when the booth stops, so that a capture it
    /// still holds is written rather than dropped.
    pub fn submit_waiting(&mut self, job: WriteJob) -> Result<(), WriteJob> {
        let Some(jobs) = &self.jobs else {
            return Err(job);
        };
        let entry = (job.step_id().to_string(), job.frame_count());
        jobs.send(job).map_err(|e| e.into_inner())?;
        self.in_flight.push_back(entry);
        Ok(())
    }

    /// The jobs finished since the last call, oldest first.
    pub fn finished(&mut self) -> Vec<WriteDone> {
        let mut done = Vec::new();
        while let Ok(report) = self.done.try_recv() {
            self.in_flight.pop_front();
            done.push(report);
        }
        done
    }

    /// Whether a job of step `step_id` is submitted and not committed yet.
    pub fn is_writing(&self, step_id: &str) -> bool {
        self.in_flight.iter().any(|(id, _)| id == step_id)
    }

    /// Jobs and frames submitted and not reported back.
    pub fn in_flight(&self) -> (usize, usize) {
        (
            self.in_flight.len(),
            self.in_flight.iter().map(|(_, frames)| frames).sum(),
        )
    }

    /// Waits until every submitted job is written and stops the thread.
    pub fn finish(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                log::error!("the booth's writer thread panicked");
            }
        }
    }
}

impl Drop for StoreWriter {
    fn drop(&mut self) {
        self.finish();
    }
}

fn write_job(store: &mut Store, operator: &str, job: &WriteJob) -> Result<usize, StoreError> {
    match job {
        WriteJob::Capture(capture) => write_capture(store, operator, capture),
        WriteJob::Outcome {
            consultation,
            step_id,
            outcome,
            ..
        } => store
            .write(operator, |w| {
                w.record_step_outcome(*consultation, step_id, outcome)
            })
            .map(|_| 0),
    }
}

/// A model's fit on a stored capture, every point visible (the fitter has no occlusion).
fn automatic_set(
    capture: RowId,
    scheme: &str,
    model_id: RowId,
    points: &[[f64; 2]],
) -> NewLandmarkSet {
    NewLandmarkSet {
        capture_id: capture,
        scheme: scheme.into(),
        source: LandmarkSource::Auto { model_id },
        supersedes: None,
        points: points
            .iter()
            .map(|[x, y]| LandmarkPoint {
                x: *x,
                y: *y,
                visibility: Visibility::Visible,
            })
            .collect(),
    }
}

/// Encodes and stages every frame (no lock held), then records the whole step in one
/// transaction.
fn write_capture(store: &mut Store, operator: &str, job: &CaptureJob) -> Result<usize, StoreError> {
    // What the frames' pixels measure in millimetres: the booth calibration in force when
    // they are stored, or nominal intrinsics (issue 14), recorded with every capture.
    let calibration = store.calibration_in_force()?;
    let intrinsics = serde_json::to_value(crate::capture::calibration::IntrinsicsOrigin::of(
        calibration.as_ref(),
    ))
    .unwrap_or_default();
    // The depth camera a clip is fused with: the calibrated one when the calibration covers a
    // depth camera of this size, else the stream's nominal intrinsics.
    let depth_camera = job
        .geometry
        .iter()
        .find(|(r, _)| *r == CaptureRole::Depth)
        .map(|(_, info)| {
            let calibrated = calibration.as_ref().and_then(|c| {
                let camera = c.calibration.stream(CaptureRole::Depth)?.camera;
                ((camera.width, camera.height) == (info.width, info.height))
                    .then(|| camera.intrinsics())
            });
            (
                calibrated.unwrap_or(info.intrinsics),
                info.depth_scale_mm.unwrap_or(1.0),
            )
        });
    let staged = job
        .frames
        .iter()
        .map(|planned| {
            let frame = &planned.frame;
            let (bytes, mime) = frames::encode_for_store(frame)?;
            store.stage_media(&bytes, mime, Some((frame.width, frame.height)))
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    let template_sets = fit_templates(job);
    store.write(operator, |w| {
        let outcome_id = w.record_step_outcome(job.consultation, &job.step_id, &job.outcome)?;
        for (clip_index, (planned, media)) in job.frames.iter().zip(&staged).enumerate() {
            let frame = &planned.frame;
            let media = w.put_staged_media(media)?;
            let mut quality = serde_json::Map::new();
            quality.insert("best_frame".into(), planned.best.into());
            quality.insert("gate_score".into(), serde_json::json!(job.best_score));
            quality.insert("frame_index".into(), frame.index.into());
            quality.insert("intrinsics".into(), intrinsics.clone());
            if !planned.best {
                quality.insert("clip_index".into(), clip_index.into());
            }
            // A colour frame keeps its stream's nominal intrinsics: depth is registered to it
            // with them where the calibration does not cover the stream at this size
            // (`predict::stored_depth`).
            let colour_info = job
                .geometry
                .iter()
                .find(|(r, _)| *r == planned.role && *r != CaptureRole::Depth);
            if let Some((_, info)) = colour_info {
                quality.insert(
                    crate::predict::stored_depth::NOMINAL_INTRINSICS_KEY.into(),
                    serde_json::to_value(info.intrinsics).unwrap_or_default(),
                );
            }
            if let (CaptureRole::Depth, Some((camera, scale))) = (planned.role, depth_camera) {
                quality.insert(
                    super::fuser::DEPTH_INTRINSICS_KEY.into(),
                    serde_json::to_value(camera).unwrap_or_default(),
                );
                quality.insert(super::fuser::DEPTH_SCALE_KEY.into(), scale.into());
            }
            if let Some(reason) = &job.manual_reason {
                quality.insert("manual_reason".into(), reason.clone().into());
            }
            if job.confirmed_by_operator {
                quality.insert("operator_confirmed".into(), true.into());
            }
            let observation = job.best_frontal.as_ref().filter(|o| {
                planned.role == CaptureRole::Frontal && o.timestamp_ns == frame.timestamp_ns
            });
            if let Some(o) = observation {
                quality.insert(
                    "gate_metrics".into(),
                    serde_json::to_value(&o.gate_metrics).unwrap_or_default(),
                );
            }
            let capture = w.add_capture(&crate::store::captures::NewCapture {
                consultation_id: job.consultation,
                protocol_step: job.step_id.clone(),
                stream_role: planned.role.name().to_string(),
                media,
                frame_time_us: u64::try_from(frame.timestamp_ns / 1000).unwrap_or(0),
                quality,
                step_outcome_id: Some(outcome_id),
                source: job
                    .sources
                    .iter()
                    .find(|(r, _)| *r == planned.role)
                    .map(|(_, s)| s.clone())
                    .unwrap_or(crate::domain::CaptureSource::Unknown),
            })?;
            if let (Some(o), true) = (observation, planned.best) {
                w.add_landmark_set(&automatic_set(
                    capture,
                    "ibug68",
                    job.model_id,
                    &o.landmarks,
                ))?;
            }
            for (index, scheme, model_id, points) in &template_sets {
                if *index == clip_index {
                    w.add_landmark_set(&automatic_set(capture, scheme, *model_id, points))?;
                }
            }
        }
        Ok(job.frames.len())
    })
}

/// The booth templates on the step's best frames, before the transaction (no lock held):
/// (frame index in the job, scheme, model row, points). The frontal template needs the
/// frame's 68-point fit; the profile template finds its own face. A frame that cannot be
/// decoded or where no profile is found gets no template set.
fn fit_templates(job: &CaptureJob) -> Vec<(usize, &'static str, RowId, Vec<[f64; 2]>)> {
    let mut sets = Vec::new();
    for (index, planned) in job.frames.iter().enumerate() {
        if !planned.best {
            continue;
        }
        let gray = || {
            planned
                .frame
                .to_rgb()
                .ok()
                .map(|rgb| crate::vision::ert::dlib_gray(&rgb))
        };
        match planned.role {
            CaptureRole::Frontal => {
                let (Some(model), Some(o)) = (&job.templates.frontal, &job.best_frontal) else {
                    continue;
                };
                if o.timestamp_ns != planned.frame.timestamp_ns || o.landmarks.len() != 68 {
                    continue;
                }
                if let Some(points) =
                    gray().and_then(|g| super::templates::fit_frontal(model, &g, &o.landmarks))
                {
                    sets.push((index, "booth_frontal99", model.model_id, points));
                }
            }
            CaptureRole::Profile => {
                let Some(fitter) = &job.profile_fitter else {
                    continue;
                };
                if let Some(points) = gray().and_then(|g| fitter.fit(&g)) {
                    sets.push((index, "booth_profile52", fitter.model().model_id, points));
                }
            }
            _ => {}
        }
    }
    sets
}
