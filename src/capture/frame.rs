//! Frames and the description of the stream they belong to.
//!
//! The booth has three streams (thesis 4.2.1): a frontal and a profile HD colour camera, the
//! profile one on the patient's left at about 40 cm, and a depth sensor (a Kinect in the thesis,
//! 5.3). Downstream code only sees [`StreamInfo`] and [`Frame`], whether frames come from a
//! device, a recording or the synthetic sensor.

use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageDecoder, ImageEncoder, ImageReader};
use serde::{Deserialize, Serialize};

use super::error::CaptureError;

/// Which booth stream a frame belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamRole {
    /// Colour camera facing the patient.
    Frontal,
    /// Colour camera on the patient's left side, about 40 cm away (thesis 4.2.1).
    Profile,
    /// Depth sensor (Kinect class, thesis 5.3).
    Depth,
}

impl StreamRole {
    /// All roles in the booth's canonical order.
    pub const ALL: [StreamRole; 3] = [StreamRole::Frontal, StreamRole::Profile, StreamRole::Depth];

    /// Lower-case name used in file names, the manifest and the CLI.
    pub fn name(self) -> &'static str {
        match self {
            StreamRole::Frontal => "frontal",
            StreamRole::Profile => "profile",
            StreamRole::Depth => "depth",
        }
    }

    /// Whether the role carries colour or depth frames.
    pub fn kind(self) -> StreamKind {
        match self {
            StreamRole::Frontal | StreamRole::Profile => StreamKind::Colour,
            StreamRole::Depth => StreamKind::Depth,
        }
    }
}

impl std::fmt::Display for StreamRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Colour or depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamKind {
    Colour,
    Depth,
}

/// How the pixels of a frame are carried in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelFormat {
    /// A complete JPEG image exactly as the camera delivered it (MJPEG webcams). Kept compressed
    /// so that recording never re-encodes; decoded only when a consumer needs pixels.
    Mjpeg,
    /// Packed 8-bit RGB, row-major, no padding.
    Rgb8,
    /// 16-bit depth, one value per pixel, in units of the stream's depth scale (millimetres for
    /// everything this program writes); 0 means "no measurement" (a hole).
    Depth16,
}

impl PixelFormat {
    /// The kind of stream that can carry this pixel format.
    pub fn kind(self) -> StreamKind {
        match self {
            PixelFormat::Mjpeg | PixelFormat::Rgb8 => StreamKind::Colour,
            PixelFormat::Depth16 => StreamKind::Depth,
        }
    }
}

/// Pinhole intrinsics in pixels, OpenCV convention: pixel centres have integer coordinates,
/// `u = fx·x/z + cx`, `v = fy·y/z + cy` with the camera looking along +z, x right and y down.
/// This is the calibration matrix K of thesis equation (5.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Nominal intrinsics of an uncalibrated camera with square pixels, principal point at the
    /// image centre and the given horizontal field of view.
    pub fn from_horizontal_fov(width: u32, height: u32, horizontal_fov_rad: f64) -> Self {
        let fx = f64::from(width) / 2.0 / (horizontal_fov_rad / 2.0).tan();
        Intrinsics {
            fx,
            fy: fx,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        }
    }

    /// Direction (not normalised, z = 1) of the ray through pixel `(u, v)`: K⁻¹·(u, v, 1)ᵀ,
    /// thesis equation (5.1).
    pub fn ray(&self, u: f64, v: f64) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Pixel coordinates of a camera-frame point in front of the camera.
    pub fn project(&self, p: &nalgebra::Point3<f64>) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    pub(crate) fn check(&self, what: &'static str) -> Result<(), CaptureError> {
        let all_finite = [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite());
        if !all_finite || self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CaptureError::InvalidParameter {
                name: what,
                reason: format!("focal lengths must be positive and finite, got {self:?}"),
            });
        }
        Ok(())
    }
}

/// Everything a consumer needs to interpret a stream's frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamInfo {
    pub role: StreamRole,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    /// Frame rate the device was configured for (frames per second); actual timing is in the
    /// frame timestamps.
    pub nominal_fps: f64,
    pub intrinsics: Intrinsics,
    /// Millimetres per depth unit for depth streams (1.0: values are millimetres, as OpenNI's
    /// `DEPTH_1_MM` mode delivers them); `None` for colour streams.
    pub depth_scale_mm: Option<f64>,
    /// Human-readable device description (product name and bus path, recording path, or
    /// "synthetic ...").
    pub device: String,
}

impl StreamInfo {
    /// Number of bytes (Rgb8) or values (Depth16) a decoded frame of this stream has.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Pixel payload of a frame; shared so that a frame can go to the recorder and to the GUI
/// without copying.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameData {
    /// A complete JPEG file as delivered by the camera.
    Jpeg(Arc<[u8]>),
    /// Packed RGB, `3·width·height` bytes.
    Rgb8(Arc<[u8]>),
    /// Depth values, `width·height` values, 0 = hole.
    Depth16(Arc<[u16]>),
}

impl FrameData {
    /// The pixel format this payload carries.
    pub fn pixel_format(&self) -> PixelFormat {
        match self {
            FrameData::Jpeg(_) => PixelFormat::Mjpeg,
            FrameData::Rgb8(_) => PixelFormat::Rgb8,
            FrameData::Depth16(_) => PixelFormat::Depth16,
        }
    }
}

/// One timestamped frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Index assigned by the source, increasing by one per frame the device produced; a jump
    /// in a recording means frames were dropped before they reached the writer.
    pub index: u64,
    /// Capture time in nanoseconds since the Unix epoch on the capturing machine's clock (see
    /// [`super::source::capture_clock_ns`]); streams of one recording share the clock.
    pub timestamp_ns: i64,
    pub width: u32,
    pub height: u32,
    pub data: FrameData,
}

impl Frame {
    /// Decodes the frame to an RGB image (colour frames only).
    pub fn to_rgb(&self) -> Result<image::RgbImage, CaptureError> {
        let context = Path::new("<frame in memory>");
        match &self.data {
            FrameData::Jpeg(bytes) => decode_jpeg(bytes, self.width, self.height, context),
            FrameData::Rgb8(bytes) => {
                image::RgbImage::from_raw(self.width, self.height, bytes.to_vec()).ok_or_else(
                    || CaptureError::bad_frame(context, "RGB buffer does not match frame size"),
                )
            }
            FrameData::Depth16(_) => Err(CaptureError::bad_frame(
                context,
                "a depth frame has no colour pixels",
            )),
        }
    }

    /// Depth values of a depth frame.
    pub fn depth(&self) -> Option<&[u16]> {
        match &self.data {
            FrameData::Depth16(values) => Some(values),
            _ => None,
        }
    }

    /// Checks that the frame is what `info` promises (pixel format and size).
    pub fn check_matches(&self, info: &StreamInfo) -> Result<(), CaptureError> {
        let mismatch = |reason: String| CaptureError::StreamMismatch {
            stream: info.role.name().to_string(),
            reason,
        };
        if self.data.pixel_format() != info.pixel_format {
            return Err(mismatch(format!(
                "frame {} is {:?}, stream is {:?}",
                self.index,
                self.data.pixel_format(),
                info.pixel_format
            )));
        }
        if (self.width, self.height) != (info.width, info.height) {
            return Err(mismatch(format!(
                "frame {} is {}x{}, stream is {}x{}",
                self.index, self.width, self.height, info.width, info.height
            )));
        }
        let expected = info.pixel_count();
        let ok = match &self.data {
            FrameData::Jpeg(bytes) => !bytes.is_empty(),
            FrameData::Rgb8(bytes) => bytes.len() == expected * 3,
            FrameData::Depth16(values) => values.len() == expected,
        };
        if !ok {
            return Err(mismatch(format!(
                "frame {} payload size does not match {}x{}",
                self.index, self.width, self.height
            )));
        }
        Ok(())
    }
}

/// PNG settings used by the recorder, chosen with `airway-booth bench capture`, which compares
/// zlib levels and filters on noisy 640×480 head depth maps: the fdeflate-based `Fast` level
/// with the `Up` filter costs about as much CPU as storing the data uncompressed (2.1 ms per
/// frame) at 1/43 of the size, 1.6× less than the adaptive filter and 3.5× less than zlib's
/// default level, for under 12 % larger files (table in docs/recording-format.md).
pub const RECORDING_PNG: PngSettings = PngSettings {
    compression: CompressionType::Fast,
    filter: FilterType::Up,
};

/// A PNG compression level and filter pair.
#[derive(Debug, Clone, Copy)]
pub struct PngSettings {
    pub compression: CompressionType,
    pub filter: FilterType,
}

/// Encodes 16-bit depth values as a grayscale 16-bit PNG.
pub fn encode_depth_png(
    values: &[u16],
    width: u32,
    height: u32,
    settings: PngSettings,
) -> Result<Vec<u8>, image::ImageError> {
    let mut bytes: Vec<u8> = Vec::with_capacity(values.len() * 2);
    for v in values {
        bytes.extend_from_slice(&v.to_ne_bytes());
    }
    encode_png(
        &bytes,
        width,
        height,
        image::ExtendedColorType::L16,
        settings,
    )
}

/// Encodes packed RGB bytes as an 8-bit RGB PNG.
pub fn encode_rgb_png(
    rgb: &[u8],
    width: u32,
    height: u32,
    settings: PngSettings,
) -> Result<Vec<u8>, image::ImageError> {
    encode_png(rgb, width, height, image::ExtendedColorType::Rgb8, settings)
}

fn encode_png(
    bytes: &[u8],
    width: u32,
    height: u32,
    colour: image::ExtendedColorType,
    settings: PngSettings,
) -> Result<Vec<u8>, image::ImageError> {
    let expected = u64::from(width) * u64::from(height) * u64::from(colour.bits_per_pixel() / 8);
    if expected != bytes.len() as u64 {
        return Err(image::ImageError::Parameter(
            image::error::ParameterError::from_kind(
                image::error::ParameterErrorKind::DimensionMismatch,
            ),
        ));
    }
    let mut out = Vec::with_capacity(bytes.len() / 2);
    PngEncoder::new_with_quality(&mut out, settings.compression, settings.filter)
        .write_image(bytes, width, height, colour)?;
    Ok(out)
}

/// Image decoding limits for a frame of `width`×`height`: a corrupt header cannot make the
/// decoder allocate more than the declared frame needs.
fn frame_limits(width: u32, height: u32) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (1 << 20));
    limits
}

/// Decodes a JPEG and checks it has the declared size. `path` only labels errors.
pub fn decode_jpeg(
    bytes: &[u8],
    width: u32,
    height: u32,
    path: &Path,
) -> Result<image::RgbImage, CaptureError> {
    let mut reader = ImageReader::with_format(Cursor::new(bytes), image::ImageFormat::Jpeg);
    reader.limits(frame_limits(width, height));
    let image = reader
        .decode()
        .map_err(|e| CaptureError::bad_frame(path, format!("JPEG does not decode: {e}")))?;
    if (image.width(), image.height()) != (width, height) {
        return Err(CaptureError::bad_frame(
            path,
            format!(
                "JPEG is {}x{}, stream declares {width}x{height}",
                image.width(),
                image.height()
            ),
        ));
    }
    Ok(image.to_rgb8())
}

/// Cheap structural check of a JPEG file as delivered by a camera: it must start with the SOI
/// marker and its last marker must be EOI, which catches truncated files without decoding
/// them. Bytes after the EOI are accepted when they are padding (0x00 or 0xFF fill): webcams
/// deliver MJPEG frames in fixed-size driver buffers and some pad the rest of the buffer.
pub fn check_jpeg_markers(bytes: &[u8], path: &Path) -> Result<(), CaptureError> {
    if bytes.len() < 4 || bytes[..2] != [0xFF, 0xD8] {
        return Err(CaptureError::bad_frame(
            path,
            "not a JPEG file (no SOI marker)",
        ));
    }
    let data_end = bytes
        .iter()
        .rposition(|&b| b != 0x00 && b != 0xFF)
        .map_or(0, |last| last + 1);
    if data_end < 4 || bytes[data_end - 2..data_end] != [0xFF, 0xD9] {
        return Err(CaptureError::bad_frame(
            path,
            "JPEG is truncated (no EOI marker before the end or its padding)",
        ));
    }
    Ok(())
}

/// What a PNG frame decodes to.
pub enum DecodedPng {
    Rgb8(Vec<u8>),
    Gray16(Vec<u16>),
}

/// Decodes a PNG frame, requiring exactly `width`×`height` pixels, and returns RGB8 or
/// 16-bit gray samples. Other colour types are converted only when `convert` is true (used by
/// imports); recorded frames must already be in their stream's format.
pub fn decode_png(
    bytes: &[u8],
    width: u32,
    height: u32,
    path: &Path,
    convert: bool,
) -> Result<DecodedPng, CaptureError> {
    let bad = |reason: String| CaptureError::bad_frame(path, reason);
    let mut decoder = image::codecs::png::PngDecoder::new(Cursor::new(bytes))
        .map_err(|e| bad(format!("PNG does not decode: {e}")))?;
    let (w, h) = decoder.dimensions();
    if (w, h) != (width, height) {
        return Err(bad(format!(
            "PNG is {w}x{h}, stream declares {width}x{height}"
        )));
    }
    decoder
        .set_limits(frame_limits(width, height))
        .map_err(|e| bad(format!("PNG exceeds frame limits: {e}")))?;
    let colour = decoder.color_type();
    let image = image::DynamicImage::from_decoder(decoder)
        .map_err(|e| bad(format!("PNG does not decode: {e}")))?;
    match (colour, image) {
        (image::ColorType::Rgb8, image::DynamicImage::ImageRgb8(rgb)) => {
            Ok(DecodedPng::Rgb8(rgb.into_raw()))
        }
        (image::ColorType::L16, image::DynamicImage::ImageLuma16(gray)) => {
            Ok(DecodedPng::Gray16(gray.into_raw()))
        }
        (image::ColorType::L8 | image::ColorType::Rgba8 | image::ColorType::La8, other)
            if convert =>
        {
            Ok(DecodedPng::Rgb8(other.to_rgb8().into_raw()))
        }
        (other, _) => Err(bad(format!(
            "PNG has colour type {other:?}; expected 8-bit RGB or 16-bit gray"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(width: u32, height: u32) -> Vec<u8> {
        let image = image::RgbImage::from_fn(width, height, |x, y| {
            image::Rgb([(x * 7) as u8, (y * 5) as u8, ((x + y) * 3) as u8])
        });
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
            .encode_image(&image)
            .unwrap();
        bytes
    }

    #[test]
    fn padding_after_the_eoi_is_accepted_and_a_missing_eoi_is_not() {
        let path = Path::new("frame_000001.jpg");
        let plain = jpeg(32, 24);
        assert_eq!(plain[plain.len() - 2..], [0xFF, 0xD9]);
        check_jpeg_markers(&plain, path).unwrap();
        // A driver buffer padded with zeros, or with 0xFF fill bytes, after the EOI.
        for fill in [0x00, 0xFF] {
            let mut padded = plain.clone();
            padded.extend(std::iter::repeat_n(fill, 4096));
            check_jpeg_markers(&padded, path).unwrap();
            let decoded = decode_jpeg(&padded, 32, 24, path).unwrap();
            assert_eq!(decoded, decode_jpeg(&plain, 32, 24, path).unwrap());
        }
        // Truncated: the EOI is gone, with or without padding behind the cut.
        let cut = &plain[..plain.len() - 40];
        let mut cut_padded = cut.to_vec();
        cut_padded.extend([0u8; 512]);
        let mut eoi_only_byte = plain[..plain.len() - 1].to_vec();
        eoi_only_byte.extend([0u8; 16]);
        for broken in [cut, &cut_padded[..], &eoi_only_byte[..]] {
            let error = check_jpeg_markers(broken, path).unwrap_err().to_string();
            assert!(error.contains("truncated"), "{error}");
            assert!(error.contains("frame_000001.jpg"), "{error}");
        }
        // Data after the EOI that is not padding is refused too.
        let mut trailing = plain.clone();
        trailing.extend(b"garbage");
        assert!(check_jpeg_markers(&trailing, path).is_err());
        let error = check_jpeg_markers(b"\x89PNG\r\n", path)
            .unwrap_err()
            .to_string();
        assert!(error.contains("no SOI"), "{error}");
    }
}
