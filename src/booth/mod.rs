//! The running booth: one consultation's walk through the protocol, wiring the sources
//! (`capture`), the live landmarks (`vision`), the protocol state machine (`protocol`) and the
//! store. It runs on its own thread with its own database connection, so the window only
//! renders the latest [`BoothView`] and sends [`BoothCommand`]s (rerun's split between a store
//! that ingests and a viewer that renders).
//!
//! Every capture — the best frame of each of the step's streams, the clip of a movement step,
//! the automatic landmarks and the gate metrics — is written in one transaction together with
//! the step's outcome (`protocol_step_outcomes`), so a crash never leaves half a step, and a
//! restarted consultation resumes at the first step without an outcome ([`resume_outcomes`]).
//! The capture loop never writes itself: it hands finished captures to the booth's writer
//! thread through a bounded queue ([`writer`]), so the gates and previews keep moving while a
//! clip is encoded and fsynced (issue 12).

mod frames;
pub mod fuser;
mod metrics;
mod provenance;
pub mod settings;
pub mod templates;
mod writer;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};

use crate::capture::devices::{self, CameraMode, DeviceSpec};
use crate::capture::{Frame, LiveStream, StreamRole as CaptureRole, WhenFull};
use crate::protocol::{
    self, Action, Observations, Phase, Protocol, Session, StepOutcome, StreamRole,
};
use crate::store::{DataDir, RowId, Store, StoreError};
use crate::vision::detect::{FaceDetector, BOOTH_MIN_FACE};
use crate::vision::ert::{ShapePredictor, DEFAULT_DLIB_MODEL_PATH};
use crate::vision::haar::{HaarDetector, HaarParams};
use crate::vision::pipeline::{FaceTracker, LivePipeline, TrackerConfig};
use crate::vision::scheme::BuiltinScheme;
use crate::vision::seeta::{SeetaDetector, SeetaParams};

pub use frames::{depth_preview, FrameRing};
pub use metrics::{FrontalAnalyser, FrontalObservation};
pub use writer::{SaveStatus, QUEUE_CAPTURES};

use writer::{BestFrontal, CaptureJob, PlannedFrame, StoreWriter, WriteJob};

/// Where one stream's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamSource {
    /// The stream of the demo recording shipped in `ui-assets/demo` (looping).
    Demo,
    /// A device or recording string as `airway-booth record` takes it (`/dev/video0`, a
    /// recording folder, `openni2`, `synthetic`).
    Device(String),
    /// Not recorded.
    Off,
}

/// What the booth needs besides the consultation: sources, model and protocol.
#[derive(Debug, Clone)]
pub struct BoothSettings {
    pub frontal: StreamSource,
    pub profile: StreamSource,
    pub depth: StreamSource,
    /// 68-point landmark model (dlib `.dat` or native).
    pub landmark_model: PathBuf,
    pub protocol: Protocol,
}

impl BoothSettings {
    /// The embedded defaults: every stream from the demo recording, dlib's 68-point model from
    /// Debian's `libdlib-data`, the thesis protocol.
    pub fn demo() -> Result<BoothSettings, protocol::ProtocolError> {
        Ok(BoothSettings {
            frontal: StreamSource::Demo,
            profile: StreamSource::Demo,
            depth: StreamSource::Demo,
            landmark_model: PathBuf::from(DEFAULT_DLIB_MODEL_PATH),
            protocol: Protocol::default_booth()?,
        })
    }
}

/// Operator commands from the capture and review screens.
#[derive(Debug, Clone, PartialEq)]
pub enum BoothCommand {
    /// Capture now although the gates do not hold (space bar), with the reason.
    ManualCapture { reason: String },
    /// Skip the current step (N), with the reason.
    Skip { reason: String },
    /// Capture a step again (R, or from review).
    Retake { step_id: String },
    /// The operator confirms the pose of a step no gate can verify (Enter).
    ConfirmPose,
}

/// What a step looks like on screen.
#[derive(Debug, Clone, PartialEq)]
pub struct StepView {
    pub id: String,
    pub title: String,
    pub outcome: Option<StepOutcome>,
    /// The step's capture (or skip) is being written and not committed yet.
    pub saving: bool,
}

/// The latest state of one stream, for display.
#[derive(Clone)]
pub struct StreamView {
    pub role: CaptureRole,
    /// Latest frame as RGB (depth as a colour map).
    pub preview: Option<Arc<image::RgbImage>>,
    /// Landmarks fitted on the frame shown, pixels.
    pub landmarks: Vec<[f64; 2]>,
    pub frames_received: u64,
    pub frames_dropped: u64,
    pub fps: f64,
    /// Capture → landmarks published, for the frontal stream.
    pub latency_ms: Option<f64>,
    /// The booth template's live points on this stream (frontal 99 on the frontal stream,
    /// profile 52 on the profile stream) when a template model is in use.
    pub template: Option<TemplateOverlay>,
}

/// A booth template's live points on a stream, with the model that fitted them; drawn apart
/// from the 68-point fit.
#[derive(Debug, Clone, PartialEq)]
pub struct TemplateOverlay {
    pub model: templates::TemplateModelView,
    pub points: Vec<[f64; 2]>,
}

/// A live template fit older than this (frame time) is not drawn: the worker dropped the
/// frames since, or the face was lost.
const LIVE_TEMPLATE_MAX_AGE_NS: i64 = 500_000_000;

impl std::fmt::Debug for StreamView {
    /// Pixels are left out: a failing test should print the state, not megabytes of image.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamView")
            .field("role", &self.role)
            .field(
                "preview",
                &self.preview.as_ref().map(|p| (p.width(), p.height())),
            )
            .field("landmarks", &self.landmarks.len())
            .field("frames_received", &self.frames_received)
            .field("frames_dropped", &self.frames_dropped)
            .field("fps", &self.fps)
            .field("latency_ms", &self.latency_ms)
            .field(
                "template",
                &self
                    .template
                    .as_ref()
                    .map(|t| (t.model.clone(), t.points.len())),
            )
            .finish()
    }
}

/// Everything the capture screen shows; replaced as a whole after every update.
#[derive(Debug, Clone, Default)]
pub struct BoothView {
    pub steps: Vec<StepView>,
    pub current: Option<usize>,
    pub instruction: String,
    /// The current step's illustration file.
    pub illustration: Option<PathBuf>,
    pub phase: Option<Phase>,
    pub gates: Vec<protocol::GateReport>,
    pub countdown_remaining: Option<f64>,
    pub streams: Vec<StreamView>,
    /// Why the booth could not do something (a refused command, a failed store).
    pub message: Option<String>,
    pub captures_stored: u64,
    /// Steps whose depth clip was committed this session, oldest first: each is fused into a
    /// scan in the background ([`fuser::ScanFuser`]).
    pub depth_clips_stored: Vec<(String, String)>,
    /// Captures on their way to the store (shown while a clip is written).
    pub saving: SaveStatus,
    /// Gate evaluations published so far: it keeps increasing while the booth analyses the
    /// frontal stream, so a pause in it is a pause of the gates on screen (`bench ui`).
    pub gate_updates: u64,
    pub finished: bool,
    /// Set when the booth thread stopped on an error.
    pub fatal: Option<String>,
    /// Where each open stream's frames come from, as stored with its captures
    /// ([`crate::domain::CaptureSource::Unknown`] until the booth thread has identified it).
    pub sources: Vec<(CaptureRole, crate::domain::CaptureSource)>,
    /// Why the current step waits for the operator's confirmation, when it does
    /// (`StepSpec::operator_confirms`).
    pub confirmation: Option<String>,
    /// The booth calibration the cameras' millimetres rest on (issue 14): its version, or
    /// nominal intrinsics when the booth has none.
    pub calibration: crate::capture::calibration::IntrinsicsOrigin,
    /// The 68-point model the booth tracks and fits with; its row is the one the automatic
    /// landmarks name.
    pub landmark_model: Option<LandmarkModelInUse>,
    /// The booth-template models in use ("Use in the booth"), by scheme.
    pub template_models: Vec<templates::TemplateModelView>,
}

/// The 68-point model the booth tracks and fits with (issue 13: "Use in the booth" for the
/// iBUG 68 scheme replaces the settings' file).
#[derive(Debug, Clone, PartialEq)]
pub enum LandmarkModelInUse {
    /// A model trained here, chosen for the booth.
    Trained { model_id: RowId, version: u32 },
    /// The settings' model file (dlib's or the site's), registered as a `landmarks_ert` row.
    File { model_id: RowId, path: PathBuf },
}

impl LandmarkModelInUse {
    /// The model row every automatic 68-point set names.
    pub fn model_id(&self) -> RowId {
        match self {
            LandmarkModelInUse::Trained { model_id, .. }
            | LandmarkModelInUse::File { model_id, .. } => *model_id,
        }
    }

    /// What the capture screen says.
    pub fn describe(&self) -> String {
        match self {
            LandmarkModelInUse::Trained { model_id, version } => {
                format!("68-point fit: iBUG 68 model trained here, v{version} (model {model_id})")
            }
            // The file names the model; its row is in every stored set.
            LandmarkModelInUse::File { path, .. } => {
                format!("68-point fit: model file {}", path.display())
            }
        }
    }
}

/// Why the booth cannot start.
#[derive(Debug, thiserror::Error)]
pub enum BoothError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot open the {role} stream: {source}")]
    Stream {
        role: &'static str,
        source: crate::capture::CaptureError,
    },
    #[error("the protocol needs a frontal stream (its gates read the frontal camera)")]
    NoFrontal,
    #[error("cannot load the landmark model {}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },
    #[error("cannot start the face detector: {0}")]
    Detector(String),
    #[error("cannot start a worker thread: {0}")]
    Thread(std::io::Error),
}

/// The outcomes already stored for `consultation`, as the protocol session resumes from them.
pub fn resume_outcomes(
    store: &Store,
    consultation: RowId,
) -> Result<Vec<(String, StepOutcome)>, StoreError> {
    store.step_outcomes(consultation)
}

/// The booth thread and the handles the UI talks to.
pub struct BoothRunner {
    commands: Sender<BoothCommand>,
    view: Arc<Mutex<BoothView>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl BoothRunner {
    /// Opens the sources and the model, resumes the consultation and starts the booth thread.
    pub fn start(
        data_dir: &DataDir,
        consultation: RowId,
        operator: &str,
        settings: BoothSettings,
    ) -> Result<BoothRunner, BoothError> {
        let mut core = BoothCore::open(data_dir, consultation, operator, settings)?;
        let (commands, command_rx) = crossbeam_channel::unbounded();
        let view = Arc::new(Mutex::new(core.view()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let view = Arc::clone(&view);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("booth".into())
                .spawn(move || core.run(&command_rx, &view, &stop))
                .map_err(BoothError::Thread)?
        };
        Ok(BoothRunner {
            commands,
            view,
            stop,
            thread: Some(thread),
        })
    }

    /// The latest state.
    pub fn view(&self) -> BoothView {
        self.view.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn send(&self, command: BoothCommand) {
        // The thread only stops when asked or on a fatal error it reports in the view.
        let _ = self.commands.send(command);
    }
}

impl Drop for BoothRunner {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The booth's capture loop: owns the streams, the analysers and the session, and hands
/// finished captures to its [`StoreWriter`].
struct BoothCore {
    writer: StoreWriter,
    /// A capture or skip the writer's full queue did not take yet, and what the session does
    /// once it is handed over; the booth stays on the step meanwhile.
    held_back: Option<(WriteJob, OnHandOver)>,
    /// Steps whose write failed while a job was held back: they are reopened once it is
    /// handed over (reopening earlier would lose the held-back step's state).
    reopen: Vec<String>,
    consultation: RowId,
    session: Session,
    streams: Vec<OpenStream>,
    frontal: FrontalAnalyser,
    pipeline_frames: Option<Sender<crate::vision::pipeline::Frame>>,
    pipeline: LivePipeline,
    model_id: RowId,
    landmark_model: LandmarkModelInUse,
    origin_ns: Option<i64>,
    last_update: Option<protocol::Update>,
    message: Option<String>,
    captures_stored: u64,
    /// (step id, title) of every committed depth clip.
    depth_clips_stored: Vec<(String, String)>,
    gate_updates: u64,
    calibration: crate::capture::calibration::IntrinsicsOrigin,
    /// The booth-template models chosen for the booth, their profile fitter and its live
    /// worker (`templates`).
    templates: templates::BoothTemplates,
    profile_fitter: Option<Arc<templates::ProfileFitter>>,
    profile_worker: Option<templates::ProfileWorker>,
    frontal_worker: Option<templates::FrontalWorker>,
}

/// What the session does when a job is handed to the writer.
#[derive(Debug, Clone)]
enum OnHandOver {
    /// The capture is on its way: the session moves to the next step.
    CaptureQueued,
    /// The skip is on its way: the session records it and moves on.
    Skip { reason: String },
}

struct OpenStream {
    role: CaptureRole,
    /// What the settings named, and the provenance stored with this stream's captures.
    configured: StreamSource,
    source: crate::domain::CaptureSource,
    stream: LiveStream,
    ring: FrameRing,
    preview: Option<Arc<image::RgbImage>>,
    preview_landmarks: Vec<[f64; 2]>,
    /// The template's live points on the frame shown (frontal 99 or profile 52).
    template_points: Option<Vec<[f64; 2]>>,
    received: u64,
    arrivals: VecDeque<Instant>,
}

impl BoothCore {
    fn open(
        data_dir: &DataDir,
        consultation: RowId,
        operator: &str,
        settings: BoothSettings,
    ) -> Result<Self, BoothError> {
        let mut store = Store::open(data_dir)?;
        store
            .consultation(consultation)?
            .ok_or(StoreError::NotFound {
                entity: "consultation",
                id: consultation.to_string(),
            })?;
        let done = resume_outcomes(&store, consultation)?;
        let ring_seconds = settings
            .protocol
            .steps
            .iter()
            .map(|s| match s.kind {
                protocol::StepKind::Movement { clip_seconds } => clip_seconds,
                protocol::StepKind::Still => 0.0,
            })
            .fold(2.0_f64, f64::max)
            + 1.0;
        let mut streams = Vec::new();
        let demo_needed =
            [&settings.frontal, &settings.profile, &settings.depth].contains(&&StreamSource::Demo);
        let mut demo = if demo_needed {
            devices::open_demo(None).map_err(|source| BoothError::Stream {
                role: "demo",
                source,
            })?
        } else {
            Vec::new()
        };
        for (role, source) in [
            (CaptureRole::Frontal, &settings.frontal),
            (CaptureRole::Profile, &settings.profile),
            (CaptureRole::Depth, &settings.depth),
        ] {
            let stream = match source {
                StreamSource::Off => continue,
                StreamSource::Demo => match demo
                    .iter()
                    .position(|s| crate::capture::FrameSource::info(s).role == role)
                {
                    Some(i) => {
                        let replay = demo.swap_remove(i);
                        LiveStream::start(
                            move || Ok(replay),
                            devices::DEFAULT_QUEUE_FRAMES,
                            WhenFull::DropNewest,
                        )
                    }
                    // The demo has no stream for this role (see ui-assets/demo/README.md).
                    None => continue,
                },
                StreamSource::Device(text) => devices::start_stream(
                    role,
                    &DeviceSpec::parse(text),
                    CameraMode::default(),
                    None,
                    2017,
                ),
            }
            .map_err(|source| BoothError::Stream {
                role: role.name(),
                source,
            })?;
            streams.push(OpenStream {
                role,
                configured: source.clone(),
                source: crate::domain::CaptureSource::Unknown,
                stream,
                ring: FrameRing::new(Duration::from_secs_f64(ring_seconds)),
                preview: None,
                preview_landmarks: Vec::new(),
                template_points: None,
                received: 0,
                arrivals: VecDeque::new(),
            });
        }
        let Some(frontal_info) = streams
            .iter()
            .find(|s| s.role == CaptureRole::Frontal)
            .map(|s| s.stream.info().clone())
        else {
            return Err(BoothError::NoFrontal);
        };
        let (templates, problems) = templates::BoothTemplates::load(&store);
        let mut message = (!problems.is_empty()).then(|| problems.join("; "));
        // A trained iBUG-68 model chosen for the booth tracks and fits instead of the
        // settings' file; the tracker's fits after the first start from the model's own
        // tracking box, i.e. a box placed as its training boxes were.
        let (predictor, landmark_model) = match &templates.ibug68 {
            Some(trained) => (
                Arc::clone(&trained.predictor),
                LandmarkModelInUse::Trained {
                    model_id: trained.model_id,
                    version: trained.version,
                },
            ),
            None => {
                let predictor = ShapePredictor::load(&settings.landmark_model).map_err(|e| {
                    BoothError::Model {
                        path: settings.landmark_model.clone(),
                        reason: e.to_string(),
                    }
                })?;
                let model_id =
                    register_landmark_model(&mut store, operator, &settings.landmark_model)?;
                (
                    Arc::new(predictor),
                    LandmarkModelInUse::File {
                        model_id,
                        path: settings.landmark_model.clone(),
                    },
                )
            }
        };
        let model_id = landmark_model.model_id();
        let tracker = FaceTracker::new(booth_face_detector()?, predictor, TrackerConfig::default());
        let (frame_tx, frame_rx) = crossbeam_channel::bounded(2);
        let pipeline = LivePipeline::spawn("landmarks-frontal", tracker, frame_rx)
            .map_err(BoothError::Thread)?;
        let calibration = crate::capture::calibration::IntrinsicsOrigin::of(
            store.calibration_in_force()?.as_ref(),
        );
        let profile_fitter = match templates.profile.clone().map(templates::ProfileFitter::new) {
            Some(Ok(fitter)) => Some(Arc::new(fitter)),
            Some(Err(problem)) => {
                message = Some(format!("the profile template cannot be fitted: {problem}"));
                None
            }
            None => None,
        };
        let has_profile = streams.iter().any(|s| s.role == CaptureRole::Profile);
        let profile_worker = match (&profile_fitter, has_profile) {
            (Some(fitter), true) => Some(
                templates::spawn_profile_worker(Arc::clone(fitter)).map_err(BoothError::Thread)?,
            ),
            _ => None,
        };
        let frontal_worker = match templates.frontal.clone() {
            Some(model) => {
                Some(templates::spawn_frontal_worker(model).map_err(BoothError::Thread)?)
            }
            None => None,
        };
        let writer = StoreWriter::spawn(store, operator.to_string()).map_err(BoothError::Thread)?;
        Ok(BoothCore {
            session: Session::resume(settings.protocol, &done),
            writer,
            held_back: None,
            reopen: Vec::new(),
            consultation,
            streams,
            frontal: FrontalAnalyser::new(&frontal_info),
            pipeline_frames: Some(frame_tx),
            pipeline,
            model_id,
            landmark_model,
            origin_ns: None,
            last_update: None,
            message,
            captures_stored: 0,
            depth_clips_stored: Vec::new(),
            gate_updates: 0,
            calibration,
            templates,
            profile_fitter,
            profile_worker,
            frontal_worker,
        })
    }

    fn run(
        &mut self,
        commands: &Receiver<BoothCommand>,
        view: &Mutex<BoothView>,
        stop: &std::sync::atomic::AtomicBool,
    ) {
        let mut last_result = None;
        // Hashing a recording reads all of it: here on the booth thread, before any capture.
        for open in &mut self.streams {
            match provenance::describe(&open.configured, open.stream.info()) {
                Ok(source) => open.source = source,
                Err(e) => {
                    self.message = Some(format!(
                        "The {} stream's source cannot be identified, so its frames cannot be stored: {e}",
                        open.role.name()
                    ))
                }
            }
        }
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            self.collect_writes();
            self.retry_held_back();
            while let Ok(command) = commands.try_recv() {
                self.handle(command);
            }
            let received = self.poll_streams();
            if let Some(result) = self.pipeline.latest() {
                if last_result != Some(result.frame_index) {
                    last_result = Some(result.frame_index);
                    self.observe(&result);
                }
            }
            *view.lock().unwrap_or_else(|p| p.into_inner()) = self.view();
            if !received {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        self.pipeline_frames = None;
        // A capture still held back is written, not dropped; then the writer drains its queue.
        if let Some((job, _)) = self.held_back.take() {
            if let Err(job) = self.writer.submit_waiting(job) {
                log::error!(
                    "the capture of {} could not be written: the writer stopped",
                    job.step_title()
                );
            }
        }
        self.writer.finish();
    }

    /// Takes the writer's reports: frames stored, or a step whose capture was not saved is
    /// opened again so that it is taken again.
    fn collect_writes(&mut self) {
        for done in self.writer.finished() {
            match done.result {
                Ok(frames) => {
                    self.captures_stored += frames as u64;
                    if done.is_capture && self.records_depth_clip(&done.step_id) {
                        self.depth_clips_stored
                            .push((done.step_id.clone(), done.step_title.clone()));
                    }
                    if self.held_back.is_none() {
                        self.message = None;
                    }
                }
                Err(e) => {
                    let what = if done.is_capture { "capture" } else { "skip" };
                    self.message = Some(format!(
                        "The {what} of {} was not saved and will be taken again: {e}",
                        done.step_title
                    ));
                    self.reopen.push(done.step_id);
                }
            }
        }
        if self.held_back.is_none() {
            for step_id in std::mem::take(&mut self.reopen) {
                let index = self
                    .session
                    .protocol()
                    .steps
                    .iter()
                    .position(|s| s.id == step_id);
                // A step retaken meanwhile is open already; its new capture will supersede.
                if index.is_some_and(|i| self.session.outcome(i).is_some()) {
                    let _ = self.session.retake(&step_id);
                }
            }
        }
    }

    /// Whether step `step_id` keeps a clip of the depth stream (the depth scan, thesis 5.3).
    fn records_depth_clip(&self, step_id: &str) -> bool {
        self.session.protocol().steps.iter().any(|s| {
            s.id == step_id
                && s.streams.contains(&protocol::StreamRole::Depth)
                && matches!(s.kind, protocol::StepKind::Movement { .. })
        })
    }

    /// Hands the held-back job over once the writer has room.
    fn retry_held_back(&mut self) {
        if let Some((job, then)) = self.held_back.take() {
            self.hand_over(job, then);
        }
    }

    /// Submits `job` to the writer and moves the session on, or holds the job back (and the
    /// session on its step) while the writer's queue is full.
    fn hand_over(&mut self, job: WriteJob, then: OnHandOver) {
        match self.writer.try_submit(job) {
            Ok(()) => {
                let moved = match then {
                    OnHandOver::CaptureQueued => self.session.capture_stored().map(|_| ()),
                    OnHandOver::Skip { reason } => self.session.skip(&reason).map(|_| ()),
                };
                if let Err(e) = moved {
                    self.message = Some(e.to_string());
                } else if self
                    .message
                    .as_deref()
                    .is_some_and(|m| m.starts_with(SAVING_BEHIND))
                {
                    self.message = None;
                }
            }
            Err(job) => {
                self.message = Some(format!(
                    "{SAVING_BEHIND}: {} waits until the earlier captures are written (nothing is lost).",
                    job.step_title()
                ));
                self.held_back = Some((job, then));
            }
        }
    }

    /// Moves every queued frame into its ring and the newest frontal frame to the landmarker.
    fn poll_streams(&mut self) -> bool {
        let mut any = false;
        let mut newest_frontal: Option<Frame> = None;
        for open in &mut self.streams {
            while let Some(frame) = open.stream.receiver().try_recv().ok() {
                any = true;
                open.received += 1;
                open.arrivals.push_back(Instant::now());
                while open.arrivals.len() > 30 {
                    open.arrivals.pop_front();
                }
                if self.origin_ns.is_none() {
                    self.origin_ns = Some(frame.timestamp_ns);
                }
                if open.role == CaptureRole::Frontal {
                    newest_frontal = Some(frame.clone());
                } else if let Some(preview) = frames::preview_of(&frame) {
                    if let (CaptureRole::Profile, Some(worker)) = (open.role, &self.profile_worker)
                    {
                        worker.offer(frame.clone());
                    }
                    open.preview = Some(Arc::new(preview));
                }
                open.ring.push(frame);
            }
        }
        if let Some(frame) = newest_frontal {
            match frame.to_rgb() {
                Ok(rgb) => {
                    if let Some(tx) = &self.pipeline_frames {
                        self.frontal.send(tx, frame.timestamp_ns, Arc::new(rgb));
                    }
                }
                Err(e) => {
                    self.message = Some(format!("frontal frame {} unreadable: {e}", frame.index))
                }
            }
        }
        any
    }

    fn observe(&mut self, result: &crate::vision::pipeline::FrameResult) {
        let Some(observed) = self.frontal.analyse(result) else {
            return;
        };
        let origin = self.origin_ns.unwrap_or(observed.timestamp_ns);
        let now = (observed.timestamp_ns - origin) as f64 * 1e-9;
        if let Some(frontal) = self
            .streams
            .iter_mut()
            .find(|s| s.role == CaptureRole::Frontal)
        {
            frontal.preview = Some(Arc::clone(&observed.image));
            frontal.preview_landmarks = observed.landmarks.clone();
            // The frontal template is boxed from this frame's 68 points, on its worker.
            if let Some(worker) = &self.frontal_worker {
                if observed.landmarks.len() == 68 {
                    worker.offer(templates::FrontalFrame {
                        timestamp_ns: observed.timestamp_ns,
                        image: Arc::clone(&observed.image),
                        ibug68: observed.landmarks.clone(),
                    });
                }
                frontal.template_points = worker
                    .latest()
                    .filter(|fit| {
                        !observed.landmarks.is_empty()
                            && observed.timestamp_ns - fit.timestamp_ns <= LIVE_TEMPLATE_MAX_AGE_NS
                    })
                    .and_then(|fit| fit.points);
            }
        }
        let profile = match &self.profile_worker {
            // With a profile model in use the profile gates see its real points: a face is
            // found when the profile template was fitted on the latest profile frame.
            Some(worker) => {
                let latest = worker.latest();
                let points = latest.and_then(|r| r.points);
                if let Some(open) = self
                    .streams
                    .iter_mut()
                    .find(|s| s.role == CaptureRole::Profile)
                {
                    open.template_points = points.clone();
                }
                self.streams
                    .iter()
                    .any(|s| s.role == CaptureRole::Profile)
                    .then(|| protocol::StreamMetrics {
                        face_found: points.is_some(),
                        ..Default::default()
                    })
            }
            // Without a profile model, profile gates see a face whenever the stream delivers
            // frames.
            None => self
                .streams
                .iter()
                .find(|s| s.role == CaptureRole::Profile)
                .map(|s| protocol::StreamMetrics {
                    face_found: s.preview.is_some(),
                    ..Default::default()
                }),
        };
        let observations = Observations {
            frontal: Some(observed.metrics.clone()),
            profile,
            depth: None,
        };
        if self.held_back.is_some() {
            // The step waits for its capture or skip to be handed over: no new capture.
            return;
        }
        let update = self.session.observe(now, &observations);
        if !update.gates.is_empty() {
            self.gate_updates += 1;
        }
        if let Some(Action::Capture { .. }) = &update.action {
            let action = update.action.clone();
            self.last_update = Some(update);
            if let Some(action) = action {
                self.store_capture(&action, origin);
            }
        } else {
            self.last_update = Some(update);
        }
    }

    fn handle(&mut self, command: BoothCommand) {
        let origin = self.origin_ns.unwrap_or(0);
        // A manual capture keeps the latest analysed frontal frame, so it has its landmarks.
        let latest = self.frontal.latest_timestamp().or_else(|| {
            self.streams
                .iter()
                .filter_map(|s| s.ring.newest_timestamp())
                .max()
        });
        let now = latest.map_or(0.0, |t| (t - origin) as f64 * 1e-9);
        if let Some((job, _)) = &self.held_back {
            self.message = Some(format!(
                "{SAVING_BEHIND}: {} still waits to be handed to the writer; try again in a moment.",
                job.step_title()
            ));
            return;
        }
        let result = match command {
            BoothCommand::ManualCapture { reason } => {
                match self.session.manual_capture(now, &reason) {
                    Ok(action) => {
                        self.store_capture(&action, origin);
                        Ok(())
                    }
                    Err(e) => Err(e.to_string()),
                }
            }
            BoothCommand::Skip { reason } => {
                let step = self
                    .session
                    .current_step()
                    .map(|s| (s.id.clone(), s.title.clone()));
                // The outcome as the session would record it; recorded once handed over.
                match (step, self.session.clone().skip(&reason)) {
                    (Some((step_id, step_title)), Ok(outcome)) => {
                        let job = WriteJob::Outcome {
                            consultation: self.consultation,
                            step_id,
                            step_title,
                            outcome,
                        };
                        self.hand_over(job, OnHandOver::Skip { reason });
                        return;
                    }
                    (_, Err(e)) => Err(e.to_string()),
                    (None, Ok(_)) => Ok(()),
                }
            }
            // The earlier outcome stays in force until the new capture supersedes it in its own
            // transaction, so a crash during a retake loses nothing.
            BoothCommand::Retake { step_id } => {
                self.session.retake(&step_id).map_err(|e| e.to_string())
            }
            BoothCommand::ConfirmPose => match self.session.confirm(now) {
                Ok(action) => {
                    self.store_capture(&action, origin);
                    Ok(())
                }
                Err(e) => Err(e.to_string()),
            },
        };
        self.message = result.err();
    }

    /// Hands the step's frames, landmarks, gate metrics and outcome to the writer, which
    /// stores them in one transaction ([`writer`]).
    fn store_capture(&mut self, action: &Action, origin_ns: i64) {
        let Action::Capture {
            step_id,
            best_time,
            best_score,
            clip,
            manual_reason,
            confirmed_by_operator,
        } = action;
        let Some(step) = self.session.protocol().step(step_id).cloned() else {
            return;
        };
        let to_ns = |t: f64| origin_ns + (t * 1e9).round() as i64;
        let best_ns = to_ns(*best_time);
        let clip_ns = clip.map(|(a, b)| (to_ns(a), to_ns(b)));
        let best_frontal = self.frontal.observation_at(best_ns).map(|o| BestFrontal {
            timestamp_ns: o.timestamp_ns,
            landmarks: o.landmarks,
            gate_metrics: o.gate_metrics,
        });
        let mut frames: Vec<PlannedFrame> = Vec::new();
        for role in &step.streams {
            let role = capture_role(*role);
            let Some(open) = self.streams.iter().find(|s| s.role == role) else {
                continue;
            };
            if let Some(frame) = open.ring.nearest(best_ns) {
                frames.push(PlannedFrame {
                    role,
                    frame: frame.clone(),
                    best: true,
                });
            }
            if let Some((start, end)) = clip_ns {
                for frame in open.ring.between(start, end) {
                    frames.push(PlannedFrame {
                        role,
                        frame: frame.clone(),
                        best: false,
                    });
                }
            }
        }
        let outcome = match manual_reason {
            Some(reason) => StepOutcome::CapturedManually {
                reason: reason.clone(),
            },
            None => StepOutcome::Captured,
        };
        let job = WriteJob::Capture(CaptureJob {
            consultation: self.consultation,
            step_id: step.id.clone(),
            step_title: step.title.clone(),
            outcome,
            best_score: *best_score,
            manual_reason: manual_reason.clone(),
            model_id: self.model_id,
            frames,
            best_frontal,
            confirmed_by_operator: *confirmed_by_operator,
            sources: self
                .streams
                .iter()
                .map(|s| (s.role, s.source.clone()))
                .collect(),
            geometry: self
                .streams
                .iter()
                .map(|s| (s.role, s.stream.info().clone()))
                .collect(),
            templates: self.templates.clone(),
            profile_fitter: self.profile_fitter.clone(),
        });
        self.hand_over(job, OnHandOver::CaptureQueued);
    }

    fn view(&self) -> BoothView {
        let protocol = self.session.protocol();
        let steps = protocol
            .steps
            .iter()
            .enumerate()
            .map(|(i, s)| StepView {
                id: s.id.clone(),
                title: s.title.clone(),
                outcome: self.session.outcome(i).cloned(),
                saving: self.writer.is_writing(&s.id)
                    || self
                        .held_back
                        .as_ref()
                        .is_some_and(|(job, _)| job.step_id() == s.id),
            })
            .collect();
        let update = self
            .last_update
            .as_ref()
            .filter(|u| Some(u.step_index) == Some(self.session.current_index()));
        BoothView {
            steps,
            current: (!self.session.is_finished()).then(|| self.session.current_index()),
            instruction: self
                .session
                .current_step()
                .map(|s| s.instruction.clone())
                .unwrap_or_default(),
            illustration: self
                .session
                .current_step()
                .and_then(|s| s.illustration_path()),
            phase: Some(self.session.phase().clone()),
            gates: update.map(|u| u.gates.clone()).unwrap_or_default(),
            countdown_remaining: update.and_then(|u| u.countdown_remaining),
            streams: self
                .streams
                .iter()
                .map(|s| {
                    let counters = s.stream.counters();
                    let fps = match (s.arrivals.front(), s.arrivals.back()) {
                        (Some(a), Some(b)) if s.arrivals.len() > 1 => {
                            (s.arrivals.len() - 1) as f64
                                / b.duration_since(*a).as_secs_f64().max(1e-6)
                        }
                        _ => 0.0,
                    };
                    StreamView {
                        role: s.role,
                        preview: s.preview.clone(),
                        landmarks: s.preview_landmarks.clone(),
                        frames_received: s.received,
                        frames_dropped: counters.dropped,
                        fps,
                        latency_ms: (s.role == CaptureRole::Frontal)
                            .then(|| self.frontal.latency_ms())
                            .flatten(),
                        template: self.template_overlay(s),
                    }
                })
                .collect(),
            message: self.message.clone(),
            captures_stored: self.captures_stored,
            depth_clips_stored: self.depth_clips_stored.clone(),
            saving: {
                let (jobs, frames) = self.writer.in_flight();
                SaveStatus {
                    jobs,
                    frames,
                    held_back: self
                        .held_back
                        .as_ref()
                        .map(|(job, _)| job.step_title().to_string()),
                }
            },
            gate_updates: self.gate_updates,
            // The review reads the store: it opens once every capture is committed.
            finished: self.session.is_finished()
                && self.held_back.is_none()
                && self.writer.in_flight().0 == 0,
            fatal: None,
            sources: self
                .streams
                .iter()
                .map(|s| (s.role, s.source.clone()))
                .collect(),
            confirmation: self
                .session
                .current_step()
                .and_then(|s| s.operator_confirms.clone()),
            calibration: self.calibration,
            landmark_model: Some(self.landmark_model.clone()),
            template_models: self.templates.views(),
        }
    }

    /// The stream's live template points with the model that fitted them.
    fn template_overlay(&self, stream: &OpenStream) -> Option<TemplateOverlay> {
        let points = stream.template_points.clone()?;
        let scheme = match stream.role {
            CaptureRole::Frontal => BuiltinScheme::BoothFrontal99,
            CaptureRole::Profile => BuiltinScheme::BoothProfile52,
            CaptureRole::Depth => return None,
        };
        let model = self
            .templates
            .views()
            .into_iter()
            .find(|m| m.scheme == scheme)?;
        Some(TemplateOverlay { model, points })
    }
}

/// How the capture screen's message starts while the writer holds the protocol back.
const SAVING_BEHIND: &str = "Saving is behind";

fn capture_role(role: StreamRole) -> CaptureRole {
    match role {
        StreamRole::Frontal => CaptureRole::Frontal,
        StreamRole::Profile => CaptureRole::Profile,
        StreamRole::Depth => CaptureRole::Depth,
    }
}

/// The detector the booth re-detects with: Viola-Jones on Debian's frontal cascade for faces of
/// at least [`BOOTH_MIN_FACE`] pixels (10.5 ms per 640×480 frame on one core, boxes identical to
/// OpenCV's; `bench vision`), or SeetaFace at the same minimum size (24 ms) when the cascade
/// file is not installed, so a missing `opencv-data` package slows the booth but never stops it.
fn booth_face_detector() -> Result<Box<dyn FaceDetector>, BoothError> {
    let min = BOOTH_MIN_FACE;
    match HaarDetector::frontal(HaarParams {
        min_size: (min, min),
        ..HaarParams::default()
    }) {
        Ok(haar) => Ok(Box::new(haar)),
        Err(error) => {
            log::warn!("frontal Haar cascade unavailable ({error}); detecting with SeetaFace");
            let seeta = SeetaDetector::new(SeetaParams {
                min_face_size: min,
                ..SeetaParams::default()
            })
            .map_err(|e| BoothError::Detector(e.to_string()))?;
            Ok(Box::new(seeta))
        }
    }
}

/// The landmark model's row in `models`, registered on first use (the file is Debian's or the
/// site's; it is referenced, not copied, since dlib's model may not be redistributed).
fn register_landmark_model(
    store: &mut Store,
    operator: &str,
    path: &std::path::Path,
) -> Result<RowId, StoreError> {
    let mut parameters = serde_json::Map::new();
    parameters.insert("scheme".into(), "ibug68".into());
    parameters.insert("format".into(), "dlib shape_predictor".into());
    store.write(operator, |w| w.landmark_model_in_use(path, parameters))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::FrameData;

    #[test]
    fn frame_data_kinds_have_store_encodings() {
        let depth = Frame {
            index: 0,
            timestamp_ns: 0,
            width: 2,
            height: 1,
            data: FrameData::Depth16(Arc::from(vec![700u16, 0])),
        };
        let (bytes, mime) = frames::encode_for_store(&depth).unwrap();
        assert_eq!(mime, "image/png");
        let decoded = image::load_from_memory(&bytes).unwrap().into_luma16();
        assert_eq!(decoded.as_raw(), &vec![700u16, 0]);
    }
}
