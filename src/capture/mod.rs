//! Capture: the booth's cameras and depth sensor, consultation recordings, and the replay and
//! synthetic sources that stand in for devices.
//!
//! The booth films the patient with a frontal and a profile HD webcam (the profile one on the
//! patient's left at about 40 cm) and records depth with a Kinect (thesis 4.2.1, 5.3).
//! Everything downstream sees a [`FrameSource`] (usually running in a [`LiveStream`]) and does
//! not care whether frames come from a device, a recording or the synthetic sensor.
//!
//! - [`frame`]: stream descriptions, frames, pixel formats, intrinsics;
//! - [`source`]: the source trait and its background thread with a bounded, dropping queue;
//! - [`webcam`], [`openni2`] (feature `openni2`): device backends;
//! - [`recording`], [`replay`], [`tum`]: the recording format, replay and TUM RGB-D import;
//! - [`synthetic`]: the synthetic depth sensor with its ground truth;
//! - [`sync`]: grouping frames of the three streams by timestamp, offline or live;
//! - [`devices`]: device strings, recording a take, the demo recording's location;
//! - [`demo`], [`bench`]: building the demo recording; the capture benchmark.

pub mod bench;
pub mod calibration;
pub mod demo;
pub mod devices;
pub mod error;
pub mod frame;
#[cfg(feature = "openni2")]
pub mod openni2;
pub mod provenance;
pub mod recording;
pub mod replay;
pub mod source;
pub mod sync;
pub mod synthetic;
pub mod tum;
pub mod webcam;

pub use error::CaptureError;
pub use frame::{Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamKind, StreamRole};
pub use recording::Recording;
pub use replay::{Pace, ReplaySource};
pub use source::{FrameSource, LiveStream, StreamCounters, WhenFull};
