//! Replay of a recording as a [`FrameSource`], so that everything downstream (GUI, tracker,
//! fusion, tests) can run on recorded consultations exactly as on live devices.
//!
//! Three ways to consume a recording: at its original pace ([`Pace::Original`], what the booth
//! GUI uses for the demo), as fast as possible ([`Pace::AsFastAsPossible`], batch processing),
//! or stepped, by calling [`FrameSource::next_frame`] directly without a [`super::LiveStream`]
//! (tests). With looping the recording restarts at its end and timestamps keep increasing, as a
//! live camera's would.

use std::path::Path;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use super::error::CaptureError;
use super::frame::{Frame, StreamInfo, StreamRole};
use super::recording::{RecordedStream, Recording};
use super::source::FrameSource;

/// How fast a replay delivers frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Each frame is delivered when its capture time, relative to the start of the recording,
    /// has elapsed since the replay started.
    Original,
    /// No waiting.
    AsFastAsPossible,
}

/// Start instant shared by the streams of one replay, so that the three roles stay in step.
#[derive(Debug, Default)]
pub struct ReplayClock {
    started: OnceLock<Instant>,
}

impl ReplayClock {
    /// A clock that starts when the first frame of any of its streams is requested.
    pub fn new() -> Arc<ReplayClock> {
        Arc::new(ReplayClock::default())
    }

    /// Starts the clock now unless a stream already started it; returns the start instant.
    /// Frame `k` is due at start + (its capture time − the recording's first capture time).
    pub fn start(&self) -> Instant {
        *self.started.get_or_init(Instant::now)
    }

    fn elapsed(&self) -> Duration {
        self.start().elapsed()
    }
}

/// One stream of a recording replayed as a frame source.
pub struct ReplaySource {
    stream: Arc<RecordedStream>,
    info: StreamInfo,
    pace: Pace,
    looping: bool,
    clock: Arc<ReplayClock>,
    /// Capture time that maps to the clock's start.
    origin_ns: i64,
    /// Time by which one loop of the recording shifts timestamps.
    loop_period_ns: i64,
    position: usize,
    loops_done: u64,
    /// Index shift per loop, so that indices keep increasing.
    loop_index_span: u64,
}

impl ReplaySource {
    /// Replays `role` of `recording`, sharing `clock` with the other streams of the replay.
    pub fn new(
        recording: &Recording,
        role: StreamRole,
        pace: Pace,
        looping: bool,
        clock: Arc<ReplayClock>,
    ) -> Result<ReplaySource, CaptureError> {
        let stream = recording
            .stream(role)
            .ok_or_else(|| CaptureError::DeviceNotFound {
                device: format!("{} stream of {}", role, recording.dir().display()),
                available: format!(
                    "recorded streams: {}",
                    recording
                        .streams()
                        .iter()
                        .map(|s| s.info.role.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?
            .clone();
        let (first, last) = recording.time_span_ns();
        // One nominal frame interval separates the end of a loop from the start of the next.
        let fps = recording
            .streams()
            .iter()
            .map(|s| s.info.nominal_fps)
            .fold(0.0_f64, f64::max);
        let frame_interval_ns = (1e9 / fps).round() as i64;
        let mut info = stream.info.clone();
        info.device = format!("replay of {} ({})", recording.dir().display(), info.device);
        let first_index = stream.frames[0].0;
        let last_index = stream.frames[stream.frames.len() - 1].0;
        Ok(ReplaySource {
            info,
            pace,
            looping,
            clock,
            origin_ns: first,
            loop_period_ns: (last - first) + frame_interval_ns,
            position: 0,
            loops_done: 0,
            loop_index_span: last_index - first_index + 1,
            stream,
        })
    }

    /// Replays every stream of the recording in `dir` with one shared clock.
    pub fn open_all(
        dir: &Path,
        pace: Pace,
        looping: bool,
    ) -> Result<Vec<ReplaySource>, CaptureError> {
        let recording = Recording::open(dir)?;
        let clock = ReplayClock::new();
        recording
            .streams()
            .iter()
            .map(|s| ReplaySource::new(&recording, s.info.role, pace, looping, clock.clone()))
            .collect()
    }

    /// Number of complete passes over the recording so far.
    pub fn loops_done(&self) -> u64 {
        self.loops_done
    }
}

impl FrameSource for ReplaySource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        if self.position == self.stream.frames.len() {
            if !self.looping {
                return Ok(None);
            }
            self.position = 0;
            self.loops_done += 1;
        }
        let mut frame = self.stream.read_frame(self.position)?;
        self.position += 1;
        let loops = i64::try_from(self.loops_done).unwrap_or(i64::MAX);
        frame.timestamp_ns = frame
            .timestamp_ns
            .saturating_add(self.loop_period_ns.saturating_mul(loops));
        frame.index = frame
            .index
            .saturating_add(self.loop_index_span.saturating_mul(self.loops_done));
        if self.pace == Pace::Original {
            let due = Duration::from_nanos(
                u64::try_from(frame.timestamp_ns - self.origin_ns).unwrap_or(0),
            );
            let elapsed = self.clock.elapsed();
            if due > elapsed {
                std::thread::sleep(due - elapsed);
            }
        }
        Ok(Some(frame))
    }
}
