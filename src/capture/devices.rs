//! Choosing a source for each booth role from a device string, and recording a take from
//! several live sources into one recording folder.
//!
//! A device string is one of: `synthetic` (the synthetic sensor or camera of this role), a path
//! to a recording folder (its stream of the same role is replayed at the original pace),
//! `openni2` or `openni2:URI` (an OpenNI depth sensor, with the `openni2` feature), or a webcam
//! (V4L index, `/dev/videoN`, or part of its name).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::calibration::CalibrationInForce;
use super::error::CaptureError;
use super::frame::{StreamInfo, StreamRole};
use super::recording::{create_calibrated_recording, Recording, StreamWriter};
use super::replay::{Pace, ReplayClock, ReplaySource};
use super::source::{capture_clock_ns, LiveStream, StreamCounters, WhenFull};
use super::synthetic::{
    head_mesh, HeadMotion, HeadShape, KinectNoise, SyntheticCamera, SyntheticScene, SyntheticSource,
};
use super::webcam::{WebcamRequest, WebcamSource};

/// Where a role's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceSpec {
    Synthetic,
    Recording(PathBuf),
    OpenNi(String),
    Webcam(String),
}

impl DeviceSpec {
    /// Interprets a device string (module documentation).
    pub fn parse(text: &str) -> DeviceSpec {
        if text == "synthetic" {
            DeviceSpec::Synthetic
        } else if text == "openni2" {
            DeviceSpec::OpenNi(String::new())
        } else if let Some(uri) = text.strip_prefix("openni2:") {
            DeviceSpec::OpenNi(uri.to_string())
        } else if text.starts_with("/dev/video") {
            DeviceSpec::Webcam(text.to_string())
        } else if text.contains('/') || Path::new(text).is_dir() {
            DeviceSpec::Recording(PathBuf::from(text))
        } else {
            DeviceSpec::Webcam(text.to_string())
        }
    }
}

/// Resolution and rate asked of webcams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CameraMode {
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

impl Default for CameraMode {
    /// The booth's HD webcams: 1280×720 at 30 fps.
    fn default() -> Self {
        CameraMode {
            width: 1280,
            height: 720,
            fps: 30,
        }
    }
}

/// Frames a live stream may fall behind before dropping: about a quarter of a second at 30 fps.
pub const DEFAULT_QUEUE_FRAMES: usize = 8;

/// Starts the source for `role`. `seconds` bounds synthetic sources; `seed` seeds their noise.
pub fn start_stream(
    role: StreamRole,
    spec: &DeviceSpec,
    mode: CameraMode,
    seconds: Option<f64>,
    seed: u64,
) -> Result<LiveStream, CaptureError> {
    let queue = DEFAULT_QUEUE_FRAMES;
    match spec.clone() {
        DeviceSpec::Synthetic => {
            let camera = SyntheticCamera::booth(role, Some(KinectNoise::default()));
            let frames = seconds.map(|s| (s * camera.fps).ceil().max(0.0) as u64);
            let scene = SyntheticScene {
                mesh: Arc::new(head_mesh(&HeadShape::default())?),
                motion: HeadMotion {
                    yaw_amplitude_rad: 20f64.to_radians(),
                    period_s: 4.0,
                },
                camera,
            };
            LiveStream::start(
                move || {
                    SyntheticSource::new(scene, capture_clock_ns(), frames, Pace::Original, seed)
                },
                queue,
                WhenFull::DropNewest,
            )
        }
        DeviceSpec::Recording(dir) => LiveStream::start(
            move || {
                let recording = Recording::open(&dir)?;
                ReplaySource::new(&recording, role, Pace::Original, false, ReplayClock::new())
            },
            queue,
            WhenFull::DropNewest,
        ),
        DeviceSpec::Webcam(device) => {
            let request = WebcamRequest {
                device,
                role,
                width: mode.width,
                height: mode.height,
                fps: mode.fps,
            };
            LiveStream::start(
                move || WebcamSource::open(&request),
                queue,
                WhenFull::DropNewest,
            )
        }
        DeviceSpec::OpenNi(uri) => start_openni(role, uri, queue),
    }
}

#[cfg(feature = "openni2")]
fn start_openni(role: StreamRole, uri: String, queue: usize) -> Result<LiveStream, CaptureError> {
    if role != StreamRole::Depth {
        return Err(CaptureError::InvalidParameter {
            name: "device",
            reason: format!("an OpenNI depth sensor cannot be the {role} stream"),
        });
    }
    LiveStream::start(
        move || super::openni2::OpenNiDepthSource::open(&uri),
        queue,
        WhenFull::DropNewest,
    )
}

#[cfg(not(feature = "openni2"))]
fn start_openni(_role: StreamRole, uri: String, _queue: usize) -> Result<LiveStream, CaptureError> {
    Err(CaptureError::DeviceNotFound {
        device: if uri.is_empty() {
            "openni2".into()
        } else {
            format!("openni2:{uri}")
        },
        available: "this build has no OpenNI2 support; rebuild with --features openni2".into(),
    })
}

/// What happened to one stream during a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedStreamSummary {
    pub info: StreamInfo,
    pub frames_written: u64,
    pub counters: StreamCounters,
}

/// Records the given live streams into `out` for `seconds`, one writer thread per stream so
/// that a slow disk on one stream does not hold up the others. The manifest carries
/// `calibration` (the booth calibration in force; `None` for an uncalibrated booth).
pub fn record(
    streams: Vec<LiveStream>,
    seconds: f64,
    out: &Path,
    calibration: Option<&CalibrationInForce>,
) -> Result<Vec<RecordedStreamSummary>, CaptureError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(CaptureError::InvalidParameter {
            name: "seconds",
            reason: format!("must be positive, got {seconds}"),
        });
    }
    let infos: Vec<StreamInfo> = streams.iter().map(|s| s.info().clone()).collect();
    let writers = create_calibrated_recording(out, &infos, "airway-booth record", calibration)?;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let handles: Vec<_> = streams
        .into_iter()
        .zip(writers)
        .map(|(stream, writer)| std::thread::spawn(move || write_until(stream, writer, deadline)))
        .collect();
    let mut summaries = Vec::new();
    let mut first_error = None;
    for (handle, info) in handles.into_iter().zip(infos) {
        match handle.join() {
            Ok(Ok(summary)) => summaries.push(summary),
            Ok(Err(e)) => {
                first_error.get_or_insert(e);
            }
            Err(_) => {
                first_error.get_or_insert(CaptureError::ThreadPanicked {
                    stream: info.role.name().to_string(),
                });
            }
        }
    }
    match first_error {
        Some(e) => Err(e),
        None => Ok(summaries),
    }
}

fn write_until(
    stream: LiveStream,
    mut writer: StreamWriter,
    deadline: Instant,
) -> Result<RecordedStreamSummary, CaptureError> {
    loop {
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        match stream.recv_timeout(deadline - now) {
            Ok(Some(frame)) => writer.write(&frame)?,
            Ok(None) => break,
            Err(_ended) => break,
        }
    }
    let info = stream.info().clone();
    let counters = stream.finish()?;
    let frames_written = writer.finish()?;
    Ok(RecordedStreamSummary {
        info,
        frames_written,
        counters,
    })
}

/// Environment variable that points the application at another demo recording.
pub const DEMO_DIR_ENV: &str = "AIRWAY_BOOTH_DEMO_DIR";

/// Folder of the demo recording the booth replays when no camera is configured:
/// `override_dir`, else `$AIRWAY_BOOTH_DEMO_DIR`, else the one shipped in `ui-assets/demo/recording`.
pub fn demo_recording_dir(override_dir: Option<&Path>) -> PathBuf {
    if let Some(dir) = override_dir {
        return dir.to_path_buf();
    }
    match std::env::var_os(DEMO_DIR_ENV) {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/ui-assets/demo/recording"
        )),
    }
}

/// Opens every stream of the demo recording, looping at the original pace, as live sources.
pub fn open_demo(override_dir: Option<&Path>) -> Result<Vec<ReplaySource>, CaptureError> {
    ReplaySource::open_all(&demo_recording_dir(override_dir), Pace::Original, true)
}
