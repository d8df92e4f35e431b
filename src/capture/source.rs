//! The frame-source trait and the background thread that runs a source.
//!
//! A device must never wait for a slow consumer (the GUI, the landmark tracker, the recorder):
//! a camera that is not read keeps overwriting its driver buffers and the frames are lost
//! anyway, but with unpredictable latency. [`LiveStream`] therefore reads its source on a
//! dedicated thread and hands frames over through a bounded queue; when the queue is full the
//! newest frame is dropped and counted, so memory stays bounded and drops are visible.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crossbeam_channel::{Receiver, RecvTimeoutError, SendTimeoutError, Sender, TrySendError};

use super::error::CaptureError;
use super::frame::{Frame, StreamInfo};

/// A timestamped stream of colour or depth frames: a webcam, a depth sensor, a recording being
/// replayed or the synthetic sensor. Implementations block in [`FrameSource::next_frame`] until
/// the next frame exists; [`LiveStream`] runs them on a background thread. Tests drive a source
/// directly, one `next_frame` call per step.
pub trait FrameSource {
    /// Role, size, pixel format, intrinsics and device of the stream.
    fn info(&self) -> &StreamInfo;

    /// The next frame, or `None` once a finite source (a recording without looping) is done.
    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError>;
}

impl FrameSource for Box<dyn FrameSource> {
    fn info(&self) -> &StreamInfo {
        (**self).info()
    }
    fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
        (**self).next_frame()
    }
}

/// Capture time in nanoseconds since the Unix epoch, read from a monotonic clock anchored once
/// per process to the wall clock: all streams of a recording share it, it never jumps back when
/// NTP adjusts the system time, and it still tells when the consultation happened.
pub fn capture_clock_ns() -> i64 {
    static ANCHOR: OnceLock<(Instant, i64)> = OnceLock::new();
    let (instant, wall_ns) = ANCHOR.get_or_init(|| {
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
            .unwrap_or(0);
        (Instant::now(), wall)
    });
    let elapsed = i64::try_from(instant.elapsed().as_nanos()).unwrap_or(i64::MAX);
    wall_ns.saturating_add(elapsed)
}

/// What the background thread does when the consumer has not emptied the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WhenFull {
    /// Drop the new frame and count it: the right choice for devices and real-time replay.
    DropNewest,
    /// Wait for room: lossless, for replaying a recording as fast as the consumer can go.
    Wait,
}

/// Frame counters of a live stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamCounters {
    /// Frames the source produced.
    pub produced: u64,
    /// Frames dropped because the queue was full.
    pub dropped: u64,
}

#[derive(Default)]
struct SharedCounters {
    produced: AtomicU64,
    dropped: AtomicU64,
}

/// A [`FrameSource`] running on its own thread, delivering frames through a bounded queue.
pub struct LiveStream {
    info: StreamInfo,
    frames: Receiver<Frame>,
    counters: Arc<SharedCounters>,
    stop: Arc<AtomicBool>,
    outcome: Arc<Mutex<Option<CaptureError>>>,
    thread: Option<JoinHandle<()>>,
}

impl LiveStream {
    /// Starts a stream. `open` runs on the new thread (device handles such as nokhwa's are not
    /// `Send`), and its error is returned here. `queue_capacity` is the number of frames the
    /// consumer may fall behind before frames are dropped (or, with [`WhenFull::Wait`], before
    /// the source pauses).
    pub fn start<S, F>(
        open: F,
        queue_capacity: usize,
        when_full: WhenFull,
    ) -> Result<LiveStream, CaptureError>
    where
        S: FrameSource + 'static,
        F: FnOnce() -> Result<S, CaptureError> + Send + 'static,
    {
        if queue_capacity == 0 {
            return Err(CaptureError::InvalidParameter {
                name: "queue_capacity",
                reason: "must be at least 1".into(),
            });
        }
        let (frame_tx, frame_rx) = crossbeam_channel::bounded(queue_capacity);
        let (info_tx, info_rx) = crossbeam_channel::bounded(1);
        let counters = Arc::new(SharedCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let outcome = Arc::new(Mutex::new(None));
        let thread = {
            let counters = Arc::clone(&counters);
            let stop = Arc::clone(&stop);
            let outcome = Arc::clone(&outcome);
            std::thread::Builder::new()
                .name("frame-source".into())
                .spawn(move || {
                    let source = match open() {
                        Ok(source) => source,
                        Err(e) => {
                            // The receiver waits for exactly one message.
                            let _ = info_tx.send(Err(e));
                            return;
                        }
                    };
                    if info_tx.send(Ok(source.info().clone())).is_err() {
                        return;
                    }
                    let result = pump(source, &frame_tx, when_full, &counters, &stop);
                    if let Err(e) = result {
                        if let Ok(mut slot) = outcome.lock() {
                            *slot = Some(e);
                        }
                    }
                })
                .map_err(|e| CaptureError::io("<capture thread>", e))?
        };
        let info = match info_rx.recv() {
            Ok(Ok(info)) => info,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                let _ = thread.join();
                return Err(CaptureError::ThreadPanicked {
                    stream: "<opening>".into(),
                });
            }
        };
        Ok(LiveStream {
            info,
            frames: frame_rx,
            counters,
            stop,
            outcome,
            thread: Some(thread),
        })
    }

    /// Role, size, pixel format, intrinsics and device of the stream.
    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// The queue the frames arrive in (for `select!` over several streams).
    pub fn receiver(&self) -> &Receiver<Frame> {
        &self.frames
    }

    /// Waits for the next frame; `None` once the source has ended (see [`LiveStream::finish`]
    /// for why).
    pub fn recv(&self) -> Option<Frame> {
        self.frames.recv().ok()
    }

    /// Waits at most `timeout` for the next frame. `Ok(None)` means the timeout passed.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<Frame>, StreamEnded> {
        match self.frames.recv_timeout(timeout) {
            Ok(frame) => Ok(Some(frame)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(StreamEnded),
        }
    }

    /// Produced and dropped frame counts so far.
    pub fn counters(&self) -> StreamCounters {
        StreamCounters {
            produced: self.counters.produced.load(Ordering::Relaxed),
            dropped: self.counters.dropped.load(Ordering::Relaxed),
        }
    }

    /// Frames currently waiting in the queue (never more than its capacity).
    pub fn queued(&self) -> usize {
        self.frames.len()
    }

    /// Stops the source, waits for its thread and reports the final counters, or the error
    /// that ended the source early.
    pub fn finish(mut self) -> Result<StreamCounters, CaptureError> {
        self.stop_thread()?;
        let error = self.outcome.lock().ok().and_then(|mut slot| slot.take());
        match error {
            Some(e) => Err(e),
            None => Ok(self.counters()),
        }
    }

    fn stop_thread(&mut self) -> Result<(), CaptureError> {
        self.stop.store(true, Ordering::Relaxed);
        // Empty the queue so a source waiting for room notices the stop flag promptly.
        while self.frames.try_recv().is_ok() {}
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| CaptureError::ThreadPanicked {
                stream: self.info.role.name().to_string(),
            }),
            None => Ok(()),
        }
    }
}

impl Drop for LiveStream {
    fn drop(&mut self) {
        // A panic of the source thread has already been reported by the panic hook; there is
        // nobody left to return it to.
        let _ = self.stop_thread();
    }
}

/// The source of a [`LiveStream`] has ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamEnded;

/// How often a waiting source re-checks the stop flag.
const STOP_POLL: Duration = Duration::from_millis(20);

fn pump<S: FrameSource>(
    mut source: S,
    frames: &Sender<Frame>,
    when_full: WhenFull,
    counters: &SharedCounters,
    stop: &AtomicBool,
) -> Result<(), CaptureError> {
    while !stop.load(Ordering::Relaxed) {
        let Some(frame) = source.next_frame()? else {
            return Ok(());
        };
        counters.produced.fetch_add(1, Ordering::Relaxed);
        match when_full {
            WhenFull::DropNewest => match frames.try_send(frame) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    counters.dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Disconnected(_)) => return Ok(()),
            },
            WhenFull::Wait => {
                let mut pending = frame;
                loop {
                    match frames.send_timeout(pending, STOP_POLL) {
                        Ok(()) => break,
                        Err(SendTimeoutError::Timeout(frame)) => {
                            if stop.load(Ordering::Relaxed) {
                                return Ok(());
                            }
                            pending = frame;
                        }
                        Err(SendTimeoutError::Disconnected(_)) => return Ok(()),
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::frame::{FrameData, Intrinsics, PixelFormat, StreamRole};

    /// A finite source of tiny depth frames, counting up, that optionally fails at the end.
    struct Counting {
        info: StreamInfo,
        next: u64,
        count: u64,
        fail_at_end: bool,
    }

    impl Counting {
        fn new(count: u64, fail_at_end: bool) -> Counting {
            Counting {
                info: StreamInfo {
                    role: StreamRole::Depth,
                    width: 2,
                    height: 1,
                    pixel_format: PixelFormat::Depth16,
                    nominal_fps: 30.0,
                    intrinsics: Intrinsics {
                        fx: 1.0,
                        fy: 1.0,
                        cx: 0.5,
                        cy: 0.0,
                    },
                    depth_scale_mm: Some(1.0),
                    device: "counting test source".into(),
                },
                next: 0,
                count,
                fail_at_end,
            }
        }
    }

    impl FrameSource for Counting {
        fn info(&self) -> &StreamInfo {
            &self.info
        }
        fn next_frame(&mut self) -> Result<Option<Frame>, CaptureError> {
            if self.next == self.count {
                return if self.fail_at_end {
                    Err(CaptureError::Device {
                        device: "counting test source".into(),
                        reason: "unplugged".into(),
                    })
                } else {
                    Ok(None)
                };
            }
            let index = self.next;
            self.next += 1;
            Ok(Some(Frame {
                index,
                timestamp_ns: index as i64,
                width: 2,
                height: 1,
                data: FrameData::Depth16(vec![index as u16, 0].into()),
            }))
        }
    }

    #[test]
    fn waiting_stream_delivers_every_frame_in_order() {
        let stream =
            LiveStream::start(|| Ok(Counting::new(500, false)), 3, WhenFull::Wait).unwrap();
        let indices: Vec<u64> = std::iter::from_fn(|| stream.recv())
            .map(|f| f.index)
            .collect();
        assert_eq!(indices, (0..500).collect::<Vec<_>>());
        let counters = stream.finish().unwrap();
        assert_eq!(
            counters,
            StreamCounters {
                produced: 500,
                dropped: 0
            }
        );
    }

    #[test]
    fn dropping_stream_never_holds_more_than_its_capacity() {
        let stream =
            LiveStream::start(|| Ok(Counting::new(5_000, false)), 4, WhenFull::DropNewest).unwrap();
        let mut received = 0;
        // A slow consumer: the source outruns it by far.
        while let Some(_frame) = stream.recv() {
            assert!(stream.queued() <= 4);
            received += 1;
            std::thread::sleep(Duration::from_micros(200));
        }
        let counters = stream.finish().unwrap();
        assert_eq!(counters.produced, 5_000);
        assert!(counters.dropped > 0);
        assert_eq!(received + counters.dropped, 5_000);
    }

    #[test]
    fn source_errors_are_reported_by_finish_and_open_errors_by_start() {
        let stream = LiveStream::start(|| Ok(Counting::new(2, true)), 8, WhenFull::Wait).unwrap();
        assert_eq!(std::iter::from_fn(|| stream.recv()).count(), 2);
        let error = stream.finish().unwrap_err();
        assert!(error.to_string().contains("unplugged"), "{error}");

        let error = LiveStream::start(
            || -> Result<Counting, CaptureError> {
                Err(CaptureError::DeviceNotFound {
                    device: "cam9".into(),
                    available: "no cameras found".into(),
                })
            },
            8,
            WhenFull::DropNewest,
        )
        .err()
        .unwrap();
        assert!(error.to_string().contains("cam9"));
    }

    #[test]
    fn capture_clock_is_monotonic_and_near_wall_time() {
        let a = capture_clock_ns();
        let b = capture_clock_ns();
        assert!(b >= a);
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        assert!((wall - b).abs() < 5_000_000_000);
    }
}
