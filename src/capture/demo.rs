//! Builds the demo recording shipped in `ui-assets/demo/recording`, which the booth replays
//! (looping) whenever no camera is configured.
//!
//! The frontal stream is derived from one real, public-domain portrait (NASA's photograph of
//! astronaut Eileen Collins, distributed with scikit-image as `skimage/data/astronaut.png`):
//! a short clip in which the still portrait is moved by documented, synthetic sub-pixel shifts
//! and a slight rotation, so that tracking and the stillness gate have motion to measure. The
//! depth stream comes from the synthetic sensor (a procedural head, not the astronaut). No
//! frames are invented for poses the portrait does not show (mouth open, tongue out, profile,
//! head rotation): the demo has no profile stream; see `ui-assets/demo/README.md`.

use std::path::Path;
use std::sync::Arc;

use super::error::CaptureError;
use super::frame::{Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole};
use super::recording::create_recording;
use super::replay::Pace;
use super::source::FrameSource;
use super::synthetic::{
    head_mesh, HeadMotion, HeadShape, KinectNoise, SyntheticCamera, SyntheticScene, SyntheticSource,
};

/// Capture time of the demo's first frame: 2026-01-01T00:00:00Z, fixed so that rebuilding the
/// demo gives the same frames and timestamps.
pub const DEMO_START_NS: i64 = 1_767_225_600_000_000_000;

/// The depth stream's phase offset to the colour stream: independent devices are never in
/// phase, and the offset gives stream synchronisation something to do.
pub const DEMO_DEPTH_OFFSET_NS: i64 = 11_000_000;

/// Largest portrait file accepted (the scikit-image portrait is 0.8 MB).
const MAX_PORTRAIT_BYTES: u64 = 64 << 20;

/// How the demo is built.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOptions {
    pub seconds: f64,
    pub fps: f64,
    /// JPEG quality of the frontal frames (the portrait is re-encoded once, as a camera would
    /// have delivered it).
    pub jpeg_quality: u8,
    /// Seed of the depth noise.
    pub seed: u64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            seconds: 3.0,
            fps: 15.0,
            jpeg_quality: 88,
            seed: 2017,
        }
    }
}

/// Synthetic motion applied to the still portrait at time `t_s`: shift (px) and rotation
/// (radians) about the image centre. Amplitudes stay below 1.5 px and 0.6°, the order of a
/// seated patient's involuntary sway at 40 cm.
pub fn portrait_motion(t_s: f64) -> (f64, f64, f64) {
    use std::f64::consts::TAU;
    let dx = 1.2 * (TAU * t_s / 3.0).sin();
    let dy = 0.8 * (TAU * t_s / 2.2 + 0.7).sin();
    let angle = 0.6f64.to_radians() * (TAU * t_s / 3.7).sin();
    (dx, dy, angle)
}

/// Resamples `image` moved by `(dx, dy)` and rotated by `angle` about its centre (bilinear,
/// edges clamped).
pub fn move_image(image: &image::RgbImage, dx: f64, dy: f64, angle: f64) -> image::RgbImage {
    let (width, height) = image.dimensions();
    let cx = (f64::from(width) - 1.0) / 2.0;
    let cy = (f64::from(height) - 1.0) / 2.0;
    let (sin, cos) = angle.sin_cos();
    let max_x = f64::from(width) - 1.0;
    let max_y = f64::from(height) - 1.0;
    image::RgbImage::from_fn(width, height, |x, y| {
        // Inverse map: output pixel -> source position.
        let ox = f64::from(x) - cx - dx;
        let oy = f64::from(y) - cy - dy;
        let sx = (cos * ox + sin * oy + cx).clamp(0.0, max_x);
        let sy = (-sin * ox + cos * oy + cy).clamp(0.0, max_y);
        let (x0, y0) = (sx.floor(), sy.floor());
        let (fx, fy) = (sx - x0, sy - y0);
        let (x0, y0) = (x0 as u32, y0 as u32);
        let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
        let p = |x: u32, y: u32, c: usize| f64::from(image.get_pixel(x, y)[c]);
        image::Rgb(std::array::from_fn(|c| {
            let top = p(x0, y0, c) * (1.0 - fx) + p(x1, y0, c) * fx;
            let bottom = p(x0, y1, c) * (1.0 - fx) + p(x1, y1, c) * fx;
            (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8
        }))
    })
}

/// Frame counts of a built demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DemoSummary {
    pub frontal_frames: u64,
    pub depth_frames: u64,
}

/// Builds the demo recording in `out` from the portrait PNG at `portrait`.
pub fn build_demo(
    portrait: &Path,
    out: &Path,
    options: &DemoOptions,
) -> Result<DemoSummary, CaptureError> {
    if !(options.seconds > 0.0 && options.fps > 0.0 && options.seconds * options.fps <= 10_000.0) {
        return Err(CaptureError::InvalidParameter {
            name: "demo seconds/fps",
            reason: "must be positive and give at most 10000 frames".into(),
        });
    }
    let bytes = super::recording::read_bounded(portrait, MAX_PORTRAIT_BYTES)?;
    let image = image::load_from_memory(&bytes)
        .map_err(|e| CaptureError::bad_frame(portrait, format!("portrait does not decode: {e}")))?
        .to_rgb8();
    let (width, height) = image.dimensions();
    let frame_count = (options.seconds * options.fps).round() as u64;

    let depth_camera = SyntheticCamera {
        fps: options.fps,
        ..SyntheticCamera::booth(StreamRole::Depth, Some(KinectNoise::default()))
    };
    let scene = SyntheticScene {
        mesh: Arc::new(head_mesh(&HeadShape::default())?),
        motion: HeadMotion {
            yaw_amplitude_rad: 15f64.to_radians(),
            period_s: options.seconds,
        },
        camera: depth_camera,
    };
    let mut depth_source = SyntheticSource::new(
        scene,
        DEMO_START_NS + DEMO_DEPTH_OFFSET_NS,
        Some(frame_count),
        Pace::AsFastAsPossible,
        options.seed,
    )?;
    let frontal = StreamInfo {
        role: StreamRole::Frontal,
        width,
        height,
        pixel_format: PixelFormat::Mjpeg,
        nominal_fps: options.fps,
        intrinsics: Intrinsics::from_horizontal_fov(width, height, 70f64.to_radians()),
        depth_scale_mm: None,
        device: "derived from NASA public-domain portrait of Eileen Collins (scikit-image \
                 astronaut.png) with synthetic sub-pixel motion; nominal intrinsics"
            .into(),
    };
    let mut depth_info = depth_source.info().clone();
    depth_info.device = format!(
        "{} (not the person in the colour stream)",
        depth_info.device
    );
    let mut writers = create_recording(out, &[frontal, depth_info], "airway-booth demo build")?;
    let mut depth_writer = writers
        .pop()
        .ok_or_else(|| CaptureError::InvalidParameter {
            name: "streams",
            reason: "no depth writer".into(),
        })?;
    let mut frontal_writer = writers
        .pop()
        .ok_or_else(|| CaptureError::InvalidParameter {
            name: "streams",
            reason: "no frontal writer".into(),
        })?;
    for index in 0..frame_count {
        let t_s = index as f64 / options.fps;
        let (dx, dy, angle) = portrait_motion(t_s);
        let moved = move_image(&image, dx, dy, angle);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, options.jpeg_quality)
            .encode(
                moved.as_raw(),
                width,
                height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| CaptureError::bad_frame(out, format!("JPEG encoding failed: {e}")))?;
        frontal_writer.write(&Frame {
            index,
            timestamp_ns: DEMO_START_NS + (t_s * 1e9).round() as i64,
            width,
            height,
            data: FrameData::Jpeg(jpeg.into()),
        })?;
        if let Some(depth) = depth_source.next_frame()? {
            depth_writer.write(&depth)?;
        }
    }
    Ok(DemoSummary {
        frontal_frames: frontal_writer.finish()?,
        depth_frames: depth_writer.finish()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pure_shift_moves_content_by_the_shift() {
        let image =
            image::RgbImage::from_fn(32, 32, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, 0]));
        let moved = move_image(&image, 2.0, 1.0, 0.0);
        // Content at (10, 10) appears at (12, 11).
        assert_eq!(moved.get_pixel(12, 11), image.get_pixel(10, 10));
        // Half-pixel shift interpolates linearly between neighbours.
        let half = move_image(&image, 0.5, 0.0, 0.0);
        let expected =
            (f64::from(image.get_pixel(9, 5)[0]) + f64::from(image.get_pixel(10, 5)[0])) / 2.0;
        assert!((f64::from(half.get_pixel(10, 5)[0]) - expected).abs() <= 0.5);
    }

    #[test]
    fn motion_stays_within_documented_amplitudes() {
        for k in 0..300 {
            let (dx, dy, angle) = portrait_motion(f64::from(k) * 0.01);
            assert!(dx.abs() <= 1.2 + 1e-12 && dy.abs() <= 0.8 + 1e-12);
            assert!(angle.abs() <= 0.6f64.to_radians() + 1e-12);
        }
    }
}
