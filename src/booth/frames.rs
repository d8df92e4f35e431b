//! Recent frames of one stream (for the best frame and the clip of a step), previews and the
//! encodings frames are stored in.

use std::collections::VecDeque;
use std::time::Duration;

use crate::capture::frame::{encode_depth_png, encode_rgb_png, RECORDING_PNG};
use crate::capture::{Frame, FrameData};
use crate::store::StoreError;

/// The frames of the last `span` of a stream, by capture time. Bounded by time, not count, so
/// the longest clip of the protocol is always available and memory stays bounded.
#[derive(Debug)]
pub struct FrameRing {
    span_ns: i64,
    frames: VecDeque<Frame>,
}

impl FrameRing {
    pub fn new(span: Duration) -> FrameRing {
        FrameRing {
            span_ns: i64::try_from(span.as_nanos()).unwrap_or(i64::MAX),
            frames: VecDeque::new(),
        }
    }

    /// Adds a frame and forgets the ones older than the span.
    pub fn push(&mut self, frame: Frame) {
        let newest = frame.timestamp_ns;
        self.frames.push_back(frame);
        while self
            .frames
            .front()
            .is_some_and(|f| newest - f.timestamp_ns > self.span_ns)
        {
            self.frames.pop_front();
        }
    }

    pub fn newest_timestamp(&self) -> Option<i64> {
        self.frames.back().map(|f| f.timestamp_ns)
    }

    /// The frame captured closest to `timestamp_ns`.
    pub fn nearest(&self, timestamp_ns: i64) -> Option<&Frame> {
        self.frames
            .iter()
            .min_by_key(|f| (f.timestamp_ns - timestamp_ns).unsigned_abs())
    }

    /// Frames captured in `[start_ns, end_ns]`, oldest first.
    pub fn between(&self, start_ns: i64, end_ns: i64) -> impl Iterator<Item = &Frame> {
        self.frames
            .iter()
            .filter(move |f| f.timestamp_ns >= start_ns && f.timestamp_ns <= end_ns)
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The bytes and MIME type a frame is stored as: JPEG exactly as the camera delivered it (no
/// re-encoding, so the stored pixels are the ones the landmarks were fitted on), raw RGB as
/// PNG, depth as 16-bit PNG in millimetres (the recording format's choice).
pub fn encode_for_store(frame: &Frame) -> Result<(Vec<u8>, &'static str), StoreError> {
    let invalid = |e: image::ImageError| StoreError::Invalid {
        field: "capture.frame".into(),
        reason: e.to_string(),
    };
    match &frame.data {
        FrameData::Jpeg(bytes) => Ok((bytes.to_vec(), "image/jpeg")),
        FrameData::Rgb8(rgb) => Ok((
            encode_rgb_png(rgb, frame.width, frame.height, RECORDING_PNG).map_err(invalid)?,
            "image/png",
        )),
        FrameData::Depth16(depth) => Ok((
            encode_depth_png(depth, frame.width, frame.height, RECORDING_PNG).map_err(invalid)?,
            "image/png",
        )),
    }
}

/// What the screen shows of a non-frontal frame: the colour image, or the depth map as a
/// colour map.
pub fn preview_of(frame: &Frame) -> Option<image::RgbImage> {
    match &frame.data {
        FrameData::Depth16(depth) => Some(depth_preview(depth, frame.width, frame.height)),
        _ => frame.to_rgb().ok(),
    }
}

/// Depth as a colour map over the booth's working range (near = warm, far = cool, holes black),
/// scaled to the valid depths of the frame so a face at any distance shows its relief.
pub fn depth_preview(depth: &[u16], width: u32, height: u32) -> image::RgbImage {
    let valid = depth.iter().copied().filter(|&d| d > 0);
    let (near, far) = valid.fold((u16::MAX, 0u16), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let range = f32::from(far.saturating_sub(near).max(1));
    let mut image = image::RgbImage::new(width, height);
    for (pixel, &d) in image.pixels_mut().zip(depth) {
        if d == 0 {
            continue;
        }
        let t = f32::from(d.saturating_sub(near)) / range;
        // A short "turbo"-like ramp: red → yellow → green → blue.
        let (r, g, b) = if t < 0.33 {
            (1.0, t / 0.33, 0.0)
        } else if t < 0.66 {
            (1.0 - (t - 0.33) / 0.33, 1.0, (t - 0.33) / 0.33)
        } else {
            (0.0, 1.0 - (t - 0.66) / 0.34, 1.0)
        };
        *pixel = image::Rgb([(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]);
    }
    image
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn frame(t_ms: i64) -> Frame {
        Frame {
            index: t_ms as u64,
            timestamp_ns: t_ms * 1_000_000,
            width: 1,
            height: 1,
            data: FrameData::Rgb8(Arc::from(vec![0u8; 3])),
        }
    }

    #[test]
    fn ring_keeps_its_time_span_and_finds_nearest_and_clip_frames() {
        let mut ring = FrameRing::new(Duration::from_millis(1000));
        for t in (0..3000).step_by(33) {
            ring.push(frame(t));
        }
        let newest = ring.newest_timestamp().unwrap();
        assert!(ring.len() <= 32, "{} frames kept", ring.len());
        assert!(ring
            .between(0, i64::MAX)
            .all(|f| newest - f.timestamp_ns <= 1_000_000_000));
        assert_eq!(
            ring.nearest(2_500_000_000).unwrap().timestamp_ns,
            2_508_000_000
        );
        assert_eq!(ring.between(2_500_000_000, 2_600_000_000).count(), 3);
    }

    #[test]
    fn depth_preview_colours_near_warm_far_cool_and_holes_black() {
        let image = depth_preview(&[500, 0, 900], 3, 1);
        assert_eq!(image.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(image.get_pixel(1, 0).0, [0, 0, 0]);
        assert_eq!(image.get_pixel(2, 0).0[2], 255);
    }
}
