//! Import of TUM RGB-D benchmark sequences (Sturm et al., "A Benchmark for the Evaluation of
//! RGB-D SLAM Systems", IROS 2012) as booth recordings, so that public Kinect recordings can be
//! replayed wherever a consultation recording is expected.
//!
//! A TUM sequence folder holds `rgb.txt` and `depth.txt` (lines `timestamp filename`, `#`
//! comments, timestamps in seconds), 8-bit colour PNGs and 16-bit depth PNGs scaled by 5000
//! (a value of 5000 is one metre, so one unit is 0.2 mm). The colour stream becomes the
//! frontal stream, depth is converted to millimetres.

use std::fs;
use std::path::{Path, PathBuf};

use super::error::CaptureError;
use super::frame::{
    decode_png, DecodedPng, Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamRole,
};
use super::recording::create_recording;

/// TUM depth units per metre.
pub const TUM_DEPTH_UNITS_PER_METRE: f64 = 5000.0;

/// Intrinsics of the TUM sequences' Kinect when the sequence's own calibration is not known:
/// the ROS default for 640×480 that the TUM benchmark documents for its raw images.
pub const TUM_DEFAULT_INTRINSICS: Intrinsics = Intrinsics {
    fx: 525.0,
    fy: 525.0,
    cx: 319.5,
    cy: 239.5,
};

/// Nominal frame rate of the TUM Kinect recordings.
const TUM_FPS: f64 = 30.0;

/// Counts of frames imported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TumImportSummary {
    pub colour_frames: u64,
    pub depth_frames: u64,
}

/// Converts the TUM sequence in `src` into a recording in `out`.
pub fn import_tum(
    src: &Path,
    out: &Path,
    intrinsics: Intrinsics,
) -> Result<TumImportSummary, CaptureError> {
    intrinsics.check("intrinsics")?;
    let rgb_list = read_index(&src.join("rgb.txt"))?;
    let depth_list = read_index(&src.join("depth.txt"))?;
    let first_rgb = load_png(src, &rgb_list[0])?;
    let first_depth = load_png(src, &depth_list[0])?;
    let (rgb_size, depth_size) = (first_rgb.1, first_depth.1);
    let device = format!("TUM RGB-D sequence {}", src.display());
    let streams = [
        StreamInfo {
            role: StreamRole::Frontal,
            width: rgb_size.0,
            height: rgb_size.1,
            pixel_format: PixelFormat::Rgb8,
            nominal_fps: TUM_FPS,
            intrinsics,
            depth_scale_mm: None,
            device: device.clone(),
        },
        StreamInfo {
            role: StreamRole::Depth,
            width: depth_size.0,
            height: depth_size.1,
            pixel_format: PixelFormat::Depth16,
            nominal_fps: TUM_FPS,
            intrinsics,
            depth_scale_mm: Some(1.0),
            device,
        },
    ];
    let mut writers = create_recording(
        out,
        &streams,
        &format!("TUM RGB-D import of {}", src.display()),
    )?;
    let mut depth_writer = writers
        .pop()
        .ok_or_else(|| CaptureError::InvalidParameter {
            name: "streams",
            reason: "recording has no depth writer".into(),
        })?;
    let mut rgb_writer = writers
        .pop()
        .ok_or_else(|| CaptureError::InvalidParameter {
            name: "streams",
            reason: "recording has no colour writer".into(),
        })?;

    for (index, entry) in rgb_list.iter().enumerate() {
        let (data, size, path) = load_png(src, entry)?;
        let DecodedPng::Rgb8(rgb) = data else {
            return Err(CaptureError::bad_frame(
                path,
                "expected an 8-bit colour PNG",
            ));
        };
        check_size(&path, size, rgb_size)?;
        rgb_writer.write(&Frame {
            index: index as u64,
            timestamp_ns: entry.timestamp_ns,
            width: size.0,
            height: size.1,
            data: FrameData::Rgb8(rgb.into()),
        })?;
    }
    for (index, entry) in depth_list.iter().enumerate() {
        let (data, size, path) = load_png(src, entry)?;
        let DecodedPng::Gray16(raw) = data else {
            return Err(CaptureError::bad_frame(path, "expected a 16-bit depth PNG"));
        };
        check_size(&path, size, depth_size)?;
        let millimetres: Vec<u16> = raw
            .iter()
            .map(|&v| (f64::from(v) * 1000.0 / TUM_DEPTH_UNITS_PER_METRE).round() as u16)
            .collect();
        depth_writer.write(&Frame {
            index: index as u64,
            timestamp_ns: entry.timestamp_ns,
            width: size.0,
            height: size.1,
            data: FrameData::Depth16(millimetres.into()),
        })?;
    }
    Ok(TumImportSummary {
        colour_frames: rgb_writer.finish()?,
        depth_frames: depth_writer.finish()?,
    })
}

fn check_size(path: &Path, size: (u32, u32), expected: (u32, u32)) -> Result<(), CaptureError> {
    if size != expected {
        return Err(CaptureError::bad_frame(
            path,
            format!(
                "frame is {}x{}, the sequence's first frame is {}x{}",
                size.0, size.1, expected.0, expected.1
            ),
        ));
    }
    Ok(())
}

/// One line of `rgb.txt` / `depth.txt`.
#[derive(Debug, Clone, PartialEq, Eq)]
struct IndexEntry {
    timestamp_ns: i64,
    file: String,
}

fn read_index(path: &Path) -> Result<Vec<IndexEntry>, CaptureError> {
    let text = fs::read_to_string(path).map_err(|e| CaptureError::io(path, e))?;
    let invalid = |line: usize, reason: String| CaptureError::ImportInvalid {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut entries: Vec<IndexEntry> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut fields = line.split_whitespace();
        let (Some(time), Some(file), None) = (fields.next(), fields.next(), fields.next()) else {
            return Err(invalid(line_no, "expected 'timestamp filename'".into()));
        };
        let timestamp_ns = parse_seconds_ns(time)
            .ok_or_else(|| invalid(line_no, format!("'{time}' is not a time in seconds")))?;
        if file.starts_with('/') || file.split('/').any(|part| part == "..") {
            return Err(invalid(
                line_no,
                format!("'{file}' leaves the sequence folder"),
            ));
        }
        if entries
            .last()
            .is_some_and(|last| last.timestamp_ns > timestamp_ns)
        {
            return Err(invalid(line_no, "timestamps go back".into()));
        }
        entries.push(IndexEntry {
            timestamp_ns,
            file: file.to_string(),
        });
    }
    if entries.is_empty() {
        return Err(invalid(0, "lists no frames".into()));
    }
    Ok(entries)
}

/// Parses `seconds[.fraction]` exactly (no floating point: TUM times have microsecond digits
/// that an f64 of ~1.3e9 s would round).
fn parse_seconds_ns(text: &str) -> Option<i64> {
    let (seconds, fraction) = text.split_once('.').unwrap_or((text, ""));
    if seconds.is_empty()
        || !seconds.bytes().all(|b| b.is_ascii_digit())
        || fraction.len() > 9
        || !fraction.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let seconds: i64 = seconds.parse().ok()?;
    let fraction_ns: i64 = if fraction.is_empty() {
        0
    } else {
        fraction.parse::<i64>().ok()? * 10_i64.pow(9 - fraction.len() as u32)
    };
    seconds.checked_mul(1_000_000_000)?.checked_add(fraction_ns)
}

/// Largest frame file an import reads.
const MAX_IMPORT_FILE_BYTES: u64 = 64 << 20;

fn load_png(
    src: &Path,
    entry: &IndexEntry,
) -> Result<(DecodedPng, (u32, u32), PathBuf), CaptureError> {
    let path = src.join(&entry.file);
    let len = fs::metadata(&path)
        .map_err(|e| CaptureError::io(&path, e))?
        .len();
    if len > MAX_IMPORT_FILE_BYTES {
        return Err(CaptureError::bad_frame(
            &path,
            format!("file is {len} bytes, too large for a frame"),
        ));
    }
    let bytes = fs::read(&path).map_err(|e| CaptureError::io(&path, e))?;
    let (width, height) =
        image::ImageReader::with_format(std::io::Cursor::new(&bytes), image::ImageFormat::Png)
            .into_dimensions()
            .map_err(|e| CaptureError::bad_frame(&path, format!("PNG does not decode: {e}")))?;
    if width > 8192 || height > 8192 {
        return Err(CaptureError::bad_frame(
            &path,
            format!("{width}x{height} is too large for a frame"),
        ));
    }
    let decoded = decode_png(&bytes, width, height, &path, true)?;
    Ok((decoded, (width, height), path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_parse_exactly_to_nanoseconds() {
        assert_eq!(
            parse_seconds_ns("1305031102.175304"),
            Some(1_305_031_102_175_304_000)
        );
        assert_eq!(parse_seconds_ns("12"), Some(12_000_000_000));
        assert_eq!(parse_seconds_ns("0.000000001"), Some(1));
        assert_eq!(parse_seconds_ns("1.0000000001"), None);
        assert_eq!(parse_seconds_ns("-1.5"), None);
        assert_eq!(parse_seconds_ns("1e9"), None);
    }
}
