//! The recording folder format (docs/recording-format.md): the writer used by live capture and
//! imports, and the reader used by replay, `replay --info` and `replay --validate`.
//!
//! ```text
//! DIR/manifest.json          format name and version, one entry per stream
//! DIR/<role>/timestamps.csv  "frame_index,capture_time_ns", one line per frame
//! DIR/<role>/<index>.jpg     JPEG exactly as the camera delivered it, or
//! DIR/<role>/<index>.png     8-bit RGB PNG (colour) or 16-bit gray PNG in millimetres (depth)
//! ```

use std::fs::{self, File};
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::calibration::{CalibrationInForce, IntrinsicsOrigin};
use super::error::CaptureError;
use super::frame::{
    check_jpeg_markers, decode_jpeg, decode_png, encode_depth_png, encode_rgb_png, DecodedPng,
    Frame, FrameData, Intrinsics, PixelFormat, StreamInfo, StreamKind, StreamRole, RECORDING_PNG,
};

/// Value of the manifest's `format` field.
pub const FORMAT_NAME: &str = "airway-booth-recording";
/// The manifest version this program writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// File name of the manifest inside a recording folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of each stream's timestamps file.
pub const TIMESTAMPS_FILE: &str = "timestamps.csv";
const TIMESTAMPS_HEADER: &str = "frame_index,capture_time_ns";

/// Upper bounds on what a recording may declare, so that a corrupt manifest cannot make the
/// reader allocate without bound: 8K frames and files far larger than any real frame.
const MAX_DIMENSION: u32 = 8192;
const MAX_MANIFEST_BYTES: u64 = 1 << 20;
const MAX_FRAME_FILE_BYTES: u64 = 256 << 20;
const MAX_TIMESTAMPS_BYTES: u64 = 512 << 20;
/// Latest capture time a recording may hold: half of `i64`'s range (the year 2116 in
/// nanoseconds since the Unix epoch, which is what cameras stamp), so that the difference and
/// the sum of any two times — frame intervals, spans, synchronisation offsets — cannot
/// overflow. Times before 0 are refused too: no clock the booth reads starts below zero.
pub const MAX_TIMESTAMP_NS: i64 = i64::MAX / 2;
/// Largest frame index, for the same reason (the count of missing indices is a difference).
pub const MAX_FRAME_INDEX: u64 = i64::MAX as u64 / 2;

/// Why a frame's index or capture time cannot be stored in a recording, if it cannot.
fn out_of_range(index: u64, time_ns: i64) -> Option<String> {
    if index > MAX_FRAME_INDEX {
        Some(format!(
            "frame index {index} is beyond the largest allowed, {MAX_FRAME_INDEX}"
        ))
    } else if !(0..=MAX_TIMESTAMP_NS).contains(&time_ns) {
        Some(format!(
            "time {time_ns} ns is outside 0..={MAX_TIMESTAMP_NS} ns (Unix epoch to 2116)"
        ))
    } else {
        None
    }
}

/// How a stream's frames are stored on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameEncoding {
    Jpeg,
    Png,
}

impl FrameEncoding {
    /// File extension of the frame files.
    pub fn extension(self) -> &'static str {
        match self {
            FrameEncoding::Jpeg => "jpg",
            FrameEncoding::Png => "png",
        }
    }

    /// The only encoding each pixel format is stored with: JPEG stays as delivered, raw RGB
    /// and depth go to lossless PNG.
    pub fn for_pixel_format(format: PixelFormat) -> FrameEncoding {
        match format {
            PixelFormat::Mjpeg => FrameEncoding::Jpeg,
            PixelFormat::Rgb8 | PixelFormat::Depth16 => FrameEncoding::Png,
        }
    }
}

/// One stream's entry in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestStream {
    pub role: StreamRole,
    pub kind: StreamKind,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    pub encoding: FrameEncoding,
    pub nominal_fps: f64,
    pub intrinsics: Intrinsics,
    pub depth_scale_mm: Option<f64>,
    pub device: String,
}

impl ManifestStream {
    fn from_info(info: &StreamInfo) -> ManifestStream {
        ManifestStream {
            role: info.role,
            kind: info.role.kind(),
            width: info.width,
            height: info.height,
            pixel_format: info.pixel_format,
            encoding: FrameEncoding::for_pixel_format(info.pixel_format),
            nominal_fps: info.nominal_fps,
            intrinsics: info.intrinsics,
            depth_scale_mm: info.depth_scale_mm,
            device: info.device.clone(),
        }
    }

    /// The stream description replay reports for this entry.
    pub fn info(&self) -> StreamInfo {
        StreamInfo {
            role: self.role,
            width: self.width,
            height: self.height,
            pixel_format: self.pixel_format,
            nominal_fps: self.nominal_fps,
            intrinsics: self.intrinsics,
            depth_scale_mm: self.depth_scale_mm,
            device: self.device.clone(),
        }
    }

    fn check(&self) -> Result<(), String> {
        let role = self.role;
        if self.kind != role.kind() || self.pixel_format.kind() != role.kind() {
            return Err(format!(
                "stream '{role}': kind {:?} / pixel format {:?} do not fit the role",
                self.kind, self.pixel_format
            ));
        }
        if self.encoding != FrameEncoding::for_pixel_format(self.pixel_format) {
            return Err(format!(
                "stream '{role}': encoding {:?} cannot hold {:?} frames",
                self.encoding, self.pixel_format
            ));
        }
        if self.width == 0
            || self.height == 0
            || self.width > MAX_DIMENSION
            || self.height > MAX_DIMENSION
        {
            return Err(format!(
                "stream '{role}': size {}x{} outside 1..={MAX_DIMENSION}",
                self.width, self.height
            ));
        }
        if !(self.nominal_fps.is_finite() && self.nominal_fps > 0.0) {
            return Err(format!("stream '{role}': nominal_fps must be positive"));
        }
        self.intrinsics
            .check("intrinsics")
            .map_err(|e| format!("stream '{role}': {e}"))?;
        match (self.kind, self.depth_scale_mm) {
            (StreamKind::Depth, Some(scale)) if scale.is_finite() && scale > 0.0 => {}
            (StreamKind::Depth, _) => {
                return Err(format!(
                    "stream '{role}': depth_scale_mm must be a positive number"
                ))
            }
            (StreamKind::Colour, None) => {}
            (StreamKind::Colour, Some(_)) => {
                return Err(format!(
                    "stream '{role}': colour streams have no depth_scale_mm"
                ))
            }
        }
        Ok(())
    }
}

/// The manifest of a recording folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    /// When the recording was created (UTC).
    pub created: chrono::DateTime<chrono::Utc>,
    /// What produced the recording ("airway-booth record", "TUM RGB-D import of ...", ...).
    pub origin: String,
    pub streams: Vec<ManifestStream>,
    /// The booth calibration in force when the recording was made (version, date, author and
    /// values, issue 14). Absent in recordings made before it and by uncalibrated booths: their
    /// streams' intrinsics are the nominal ones and every millimetre derived is marked so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationInForce>,
}

impl Manifest {
    /// Reads and checks `dir/manifest.json`.
    pub fn read(dir: &Path) -> Result<Manifest, CaptureError> {
        let path = dir.join(MANIFEST_FILE);
        let text = match read_bounded(&path, MAX_MANIFEST_BYTES) {
            Ok(bytes) => bytes,
            Err(CaptureError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::NotFound =>
            {
                return Err(CaptureError::ManifestMissing { path });
            }
            Err(e) => return Err(e),
        };
        let invalid = |reason: String| CaptureError::ManifestInvalid {
            path: path.clone(),
            reason,
        };
        // Check the version before the schema: a newer version may have other fields.
        let loose: serde_json::Value =
            serde_json::from_slice(&text).map_err(|e| invalid(e.to_string()))?;
        if loose.get("format").and_then(|f| f.as_str()) != Some(FORMAT_NAME) {
            return Err(invalid(format!("field 'format' must be \"{FORMAT_NAME}\"")));
        }
        let version = loose
            .get("format_version")
            .and_then(|v| v.as_u64())
            .ok_or_else(|| invalid("field 'format_version' missing or not an integer".into()))?;
        if version != u64::from(FORMAT_VERSION) {
            return Err(CaptureError::UnsupportedFormatVersion {
                path,
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let manifest: Manifest =
            serde_json::from_value(loose).map_err(|e| invalid(e.to_string()))?;
        if manifest.streams.is_empty() {
            return Err(invalid("no streams".into()));
        }
        for (i, stream) in manifest.streams.iter().enumerate() {
            stream.check().map_err(&invalid)?;
            if manifest.streams[..i].iter().any(|s| s.role == stream.role) {
                return Err(invalid(format!("stream '{}' listed twice", stream.role)));
            }
        }
        if let Some(calibration) = &manifest.calibration {
            calibration
                .calibration
                .validate()
                .map_err(|reason| invalid(format!("calibration.{reason}")))?;
        }
        Ok(manifest)
    }

    /// The intrinsics of stream `role` and what they are: the calibrated camera's when the
    /// manifest's calibration covers the stream at the stream's image size, else the nominal
    /// ones of the stream entry. `None` when the recording has no such stream.
    pub fn stream_intrinsics(&self, role: StreamRole) -> Option<(Intrinsics, IntrinsicsOrigin)> {
        let stream = self.streams.iter().find(|s| s.role == role)?;
        let calibrated = self.calibration.as_ref().and_then(|c| {
            let camera = c.calibration.stream(role)?.camera;
            ((camera.width, camera.height) == (stream.width, stream.height))
                .then(|| (camera.intrinsics(), IntrinsicsOrigin::Calibrated(c.version)))
        });
        Some(calibrated.unwrap_or((stream.intrinsics, IntrinsicsOrigin::Nominal)))
    }
}

/// Reads a whole file, refusing files larger than `max_bytes`.
pub(crate) fn read_bounded(path: &Path, max_bytes: u64) -> Result<Vec<u8>, CaptureError> {
    let file = File::open(path).map_err(|e| CaptureError::io(path, e))?;
    let len = file
        .metadata()
        .map_err(|e| CaptureError::io(path, e))?
        .len();
    if len > max_bytes {
        return Err(CaptureError::FileTooLarge {
            path: path.to_path_buf(),
            bytes: len,
            limit: max_bytes,
        });
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes)
        .read_to_end(&mut bytes)
        .map_err(|e| CaptureError::io(path, e))?;
    Ok(bytes)
}

/// Folder of a stream's frames inside a recording.
pub fn stream_dir(recording: &Path, role: StreamRole) -> PathBuf {
    recording.join(role.name())
}

/// File name of frame `index` (at least six digits, so that files sort by index).
pub fn frame_file_name(index: u64, encoding: FrameEncoding) -> String {
    format!("{index:06}.{}", encoding.extension())
}

/// Creates a recording folder for `streams` and returns one writer per stream, in the same
/// order. Writers are independent so that each stream can be written from its own thread.
/// The folder must not exist yet or be empty, so that a recording is never mixed with another.
pub fn create_recording(
    dir: &Path,
    streams: &[StreamInfo],
    origin: &str,
) -> Result<Vec<StreamWriter>, CaptureError> {
    create_calibrated_recording(dir, streams, origin, None)
}

/// [`create_recording`] with the booth calibration in force written into the manifest
/// (`None`: an uncalibrated booth, the manifest says nothing and readers use nominal
/// intrinsics).
pub fn create_calibrated_recording(
    dir: &Path,
    streams: &[StreamInfo],
    origin: &str,
    calibration: Option<&CalibrationInForce>,
) -> Result<Vec<StreamWriter>, CaptureError> {
    if let Some(c) = calibration {
        c.calibration
            .validate()
            .map_err(|reason| CaptureError::InvalidParameter {
                name: "calibration",
                reason,
            })?;
    }
    if streams.is_empty() {
        return Err(CaptureError::InvalidParameter {
            name: "streams",
            reason: "a recording needs at least one stream".into(),
        });
    }
    for (i, info) in streams.iter().enumerate() {
        if streams[..i].iter().any(|s| s.role == info.role) {
            return Err(CaptureError::InvalidParameter {
                name: "streams",
                reason: format!("stream '{}' given twice", info.role),
            });
        }
    }
    if dir.exists() {
        let mut entries = fs::read_dir(dir).map_err(|e| CaptureError::io(dir, e))?;
        if entries.next().is_some() {
            return Err(CaptureError::io(
                dir,
                std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "output folder exists and is not empty",
                ),
            ));
        }
    }
    fs::create_dir_all(dir).map_err(|e| CaptureError::io(dir, e))?;
    let manifest = Manifest {
        format: FORMAT_NAME.to_string(),
        format_version: FORMAT_VERSION,
        created: chrono::Utc::now(),
        origin: origin.to_string(),
        streams: streams.iter().map(ManifestStream::from_info).collect(),
        calibration: calibration.cloned(),
    };
    let manifest_path = dir.join(MANIFEST_FILE);
    for entry in &manifest.streams {
        entry
            .check()
            .map_err(|reason| CaptureError::InvalidParameter {
                name: "streams",
                reason,
            })?;
    }
    let json = serde_json::to_vec_pretty(&manifest).map_err(|e| CaptureError::ManifestInvalid {
        path: manifest_path.clone(),
        reason: e.to_string(),
    })?;
    fs::write(&manifest_path, json).map_err(|e| CaptureError::io(&manifest_path, e))?;

    streams
        .iter()
        .map(|info| StreamWriter::create(stream_dir(dir, info.role), info.clone()))
        .collect()
}

/// Appends the frames of one stream to a recording.
#[derive(Debug)]
pub struct StreamWriter {
    info: StreamInfo,
    dir: PathBuf,
    encoding: FrameEncoding,
    timestamps_path: PathBuf,
    timestamps: BufWriter<File>,
    last: Option<(u64, i64)>,
    frames_written: u64,
}

impl StreamWriter {
    fn create(dir: PathBuf, info: StreamInfo) -> Result<StreamWriter, CaptureError> {
        fs::create_dir_all(&dir).map_err(|e| CaptureError::io(&dir, e))?;
        let timestamps_path = dir.join(TIMESTAMPS_FILE);
        let file =
            File::create(&timestamps_path).map_err(|e| CaptureError::io(&timestamps_path, e))?;
        let mut timestamps = BufWriter::new(file);
        writeln!(timestamps, "{TIMESTAMPS_HEADER}")
            .map_err(|e| CaptureError::io(&timestamps_path, e))?;
        Ok(StreamWriter {
            encoding: FrameEncoding::for_pixel_format(info.pixel_format),
            info,
            dir,
            timestamps_path,
            timestamps,
            last: None,
            frames_written: 0,
        })
    }

    /// The stream this writer records.
    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// Writes one frame: JPEG bytes unchanged, raw colour and depth as PNG. Indices must
    /// increase and timestamps must not go back, which is what the reader checks.
    pub fn write(&mut self, frame: &Frame) -> Result<(), CaptureError> {
        frame.check_matches(&self.info)?;
        if let Some(reason) = out_of_range(frame.index, frame.timestamp_ns) {
            return Err(CaptureError::StreamMismatch {
                stream: self.info.role.name().to_string(),
                reason,
            });
        }
        if let Some((index, timestamp)) = self.last {
            if frame.index <= index || frame.timestamp_ns < timestamp {
                return Err(CaptureError::StreamMismatch {
                    stream: self.info.role.name().to_string(),
                    reason: format!(
                        "frame {} at {} ns comes after frame {index} at {timestamp} ns",
                        frame.index, frame.timestamp_ns
                    ),
                });
            }
        }
        let path = self.dir.join(frame_file_name(frame.index, self.encoding));
        let encode_error = |e: image::ImageError| CaptureError::bad_frame(&path, e.to_string());
        match &frame.data {
            FrameData::Jpeg(bytes) => write_file(&path, bytes)?,
            FrameData::Rgb8(rgb) => {
                let png = encode_rgb_png(rgb, frame.width, frame.height, RECORDING_PNG)
                    .map_err(encode_error)?;
                write_file(&path, &png)?;
            }
            FrameData::Depth16(depth) => {
                let png = encode_depth_png(depth, frame.width, frame.height, RECORDING_PNG)
                    .map_err(encode_error)?;
                write_file(&path, &png)?;
            }
        }
        writeln!(self.timestamps, "{},{}", frame.index, frame.timestamp_ns)
            .map_err(|e| CaptureError::io(&self.timestamps_path, e))?;
        self.last = Some((frame.index, frame.timestamp_ns));
        self.frames_written += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames_written(&self) -> u64 {
        self.frames_written
    }

    /// Flushes the timestamps file to disk and returns the number of frames written.
    pub fn finish(mut self) -> Result<u64, CaptureError> {
        self.timestamps
            .flush()
            .map_err(|e| CaptureError::io(&self.timestamps_path, e))?;
        self.timestamps
            .get_ref()
            .sync_all()
            .map_err(|e| CaptureError::io(&self.timestamps_path, e))?;
        Ok(self.frames_written)
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CaptureError> {
    fs::write(path, bytes).map_err(|e| CaptureError::io(path, e))
}

/// A recording opened for reading.
#[derive(Debug, Clone)]
pub struct Recording {
    dir: PathBuf,
    manifest: Manifest,
    streams: Vec<Arc<RecordedStream>>,
}

/// One stream of an opened recording: its description and frame list.
#[derive(Debug)]
pub struct RecordedStream {
    pub info: StreamInfo,
    pub encoding: FrameEncoding,
    pub dir: PathBuf,
    /// `(frame index, capture time ns)` in recording order.
    pub frames: Vec<(u64, i64)>,
}

impl Recording {
    /// Opens a recording: reads the manifest and every timestamps file. Frame files are only
    /// opened when read (or by [`Recording::validate`]).
    pub fn open(dir: &Path) -> Result<Recording, CaptureError> {
        let manifest = Manifest::read(dir)?;
        let mut streams = Vec::with_capacity(manifest.streams.len());
        for entry in &manifest.streams {
            let stream_dir = stream_dir(dir, entry.role);
            let timestamps_path = stream_dir.join(TIMESTAMPS_FILE);
            let frames = read_timestamps(&timestamps_path)?;
            if frames.is_empty() {
                return Err(CaptureError::NoFrames {
                    stream: entry.role.name().to_string(),
                    path: timestamps_path,
                });
            }
            // Replay hands downstream the calibrated intrinsics where the manifest has them.
            let mut info = entry.info();
            if let Some((intrinsics, _)) = manifest.stream_intrinsics(entry.role) {
                info.intrinsics = intrinsics;
            }
            streams.push(Arc::new(RecordedStream {
                info,
                encoding: entry.encoding,
                dir: stream_dir,
                frames,
            }));
        }
        Ok(Recording {
            dir: dir.to_path_buf(),
            manifest,
            streams,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// All streams in manifest order.
    pub fn streams(&self) -> &[Arc<RecordedStream>] {
        &self.streams
    }

    /// The stream with `role`, if recorded.
    pub fn stream(&self, role: StreamRole) -> Option<&Arc<RecordedStream>> {
        self.streams.iter().find(|s| s.info.role == role)
    }

    /// Earliest and latest capture time over all streams.
    pub fn time_span_ns(&self) -> (i64, i64) {
        let first = self
            .streams
            .iter()
            .map(|s| s.frames[0].1)
            .min()
            .unwrap_or(0);
        let last = self
            .streams
            .iter()
            .filter_map(|s| s.frames.last().map(|f| f.1))
            .max()
            .unwrap_or(first);
        (first, last)
    }

    /// Decodes every frame of every stream; the first bad one is returned as an error naming
    /// its file. Returns the number of frames checked.
    pub fn validate(&self) -> Result<u64, CaptureError> {
        let mut checked = 0;
        for stream in &self.streams {
            for position in 0..stream.frames.len() {
                let frame = stream.read_frame(position)?;
                if let FrameData::Jpeg(bytes) = &frame.data {
                    decode_jpeg(
                        bytes,
                        frame.width,
                        frame.height,
                        &stream.frame_path(position),
                    )?;
                }
                checked += 1;
            }
        }
        Ok(checked)
    }
}

impl RecordedStream {
    /// Path of the frame at `position` in the frame list.
    pub fn frame_path(&self, position: usize) -> PathBuf {
        let index = self.frames.get(position).map_or(0, |f| f.0);
        self.dir.join(frame_file_name(index, self.encoding))
    }

    /// Reads the frame at `position`. JPEG frames are returned as stored (bit-identical to
    /// what the camera delivered) after a marker check; PNG frames are decoded.
    pub fn read_frame(&self, position: usize) -> Result<Frame, CaptureError> {
        let Some(&(index, timestamp_ns)) = self.frames.get(position) else {
            return Err(CaptureError::InvalidParameter {
                name: "position",
                reason: format!(
                    "stream '{}' has {} frames, asked for {position}",
                    self.info.role,
                    self.frames.len()
                ),
            });
        };
        let path = self.frame_path(position);
        let bytes = read_bounded(&path, MAX_FRAME_FILE_BYTES)?;
        let (width, height) = (self.info.width, self.info.height);
        let data = match (self.encoding, self.info.pixel_format) {
            (FrameEncoding::Jpeg, _) => {
                check_jpeg_markers(&bytes, &path)?;
                FrameData::Jpeg(bytes.into())
            }
            (FrameEncoding::Png, format) => {
                match (decode_png(&bytes, width, height, &path, false)?, format) {
                    (DecodedPng::Rgb8(rgb), PixelFormat::Rgb8) => FrameData::Rgb8(rgb.into()),
                    (DecodedPng::Gray16(depth), PixelFormat::Depth16) => {
                        FrameData::Depth16(depth.into())
                    }
                    (_, format) => {
                        return Err(CaptureError::bad_frame(
                            &path,
                            format!(
                                "PNG colour type does not match the stream's {format:?} frames"
                            ),
                        ))
                    }
                }
            }
        };
        Ok(Frame {
            index,
            timestamp_ns,
            width,
            height,
            data,
        })
    }
}

/// Parses a timestamps file: header, then `index,time_ns` lines with strictly increasing
/// indices and non-decreasing times, each within [`MAX_FRAME_INDEX`] and
/// `0..=`[`MAX_TIMESTAMP_NS`].
fn read_timestamps(path: &Path) -> Result<Vec<(u64, i64)>, CaptureError> {
    let file = File::open(path).map_err(|e| CaptureError::io(path, e))?;
    let len = file
        .metadata()
        .map_err(|e| CaptureError::io(path, e))?
        .len();
    if len > MAX_TIMESTAMPS_BYTES {
        return Err(CaptureError::TimestampsInvalid {
            path: path.to_path_buf(),
            line: 0,
            reason: format!("file is {len} bytes, more than the {MAX_TIMESTAMPS_BYTES} allowed"),
        });
    }
    let invalid = |line: usize, reason: String| CaptureError::TimestampsInvalid {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut frames: Vec<(u64, i64)> = Vec::new();
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line_no = i + 1;
        let line = line.map_err(|e| CaptureError::io(path, e))?;
        if line_no == 1 {
            if line.trim() != TIMESTAMPS_HEADER {
                return Err(invalid(1, format!("header must be '{TIMESTAMPS_HEADER}'")));
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let (index, time) = line
            .split_once(',')
            .ok_or_else(|| invalid(line_no, "expected 'frame_index,capture_time_ns'".into()))?;
        let index: u64 = index
            .trim()
            .parse()
            .map_err(|_| invalid(line_no, format!("frame index '{index}' is not an integer")))?;
        let time: i64 = time
            .trim()
            .parse()
            .map_err(|_| invalid(line_no, format!("time '{time}' is not an integer")))?;
        if let Some(reason) = out_of_range(index, time) {
            return Err(invalid(line_no, reason));
        }
        if let Some(&(last_index, last_time)) = frames.last() {
            if index <= last_index {
                return Err(invalid(
                    line_no,
                    format!("frame index {index} does not increase"),
                ));
            }
            if time < last_time {
                return Err(invalid(line_no, format!("time {time} goes back")));
            }
        }
        frames.push((index, time));
    }
    Ok(frames)
}

/// Summary of one stream for `replay --info`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamSummary {
    pub role: StreamRole,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    pub device: String,
    pub frames: usize,
    pub duration_s: f64,
    /// Frames per second measured from the timestamps.
    pub measured_fps: f64,
    /// Frame indices missing from the sequence (frames the source produced but dropped).
    pub missing_indices: u64,
    /// Intervals longer than 1.5 times the median interval: `(after frame index, seconds)`.
    pub gaps: Vec<(u64, f64)>,
}

/// Summaries of every stream, in manifest order.
pub fn summarize(recording: &Recording) -> Vec<StreamSummary> {
    recording
        .streams()
        .iter()
        .map(|stream| {
            let frames = &stream.frames;
            let first = frames[0];
            let last = frames[frames.len() - 1];
            let duration_s = (last.1 - first.1) as f64 * 1e-9;
            let mut intervals: Vec<i64> = frames.windows(2).map(|w| w[1].1 - w[0].1).collect();
            let gaps = if intervals.is_empty() {
                Vec::new()
            } else {
                let mut sorted = intervals.clone();
                sorted.sort_unstable();
                let median = sorted[sorted.len() / 2];
                frames
                    .windows(2)
                    .zip(intervals.drain(..))
                    .filter(|(_, dt)| (*dt as f64) > 1.5 * median as f64)
                    .map(|(w, dt)| (w[0].0, dt as f64 * 1e-9))
                    .collect()
            };
            StreamSummary {
                role: stream.info.role,
                width: stream.info.width,
                height: stream.info.height,
                pixel_format: stream.info.pixel_format,
                device: stream.info.device.clone(),
                frames: frames.len(),
                duration_s,
                measured_fps: if duration_s > 0.0 {
                    (frames.len() - 1) as f64 / duration_s
                } else {
                    0.0
                },
                missing_indices: (last.0 - first.0 + 1) - frames.len() as u64,
                gaps,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn depth_info() -> StreamInfo {
        StreamInfo {
            role: StreamRole::Depth,
            width: 3,
            height: 2,
            pixel_format: PixelFormat::Depth16,
            nominal_fps: 30.0,
            intrinsics: Intrinsics {
                fx: 3.0,
                fy: 3.0,
                cx: 1.0,
                cy: 0.5,
            },
            depth_scale_mm: Some(1.0),
            device: "unit test".into(),
        }
    }

    fn depth_frame(index: u64, timestamp_ns: i64) -> Frame {
        Frame {
            index,
            timestamp_ns,
            width: 3,
            height: 2,
            data: FrameData::Depth16(vec![index as u16, 0, 1, 2, 3, u16::MAX].into()),
        }
    }

    #[test]
    fn info_reports_missing_indices_and_gaps() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("take");
        let mut writers = create_recording(&out, &[depth_info()], "unit test").unwrap();
        let mut writer = writers.pop().unwrap();
        let ms = 1_000_000;
        // 33 ms spacing; frames 3 and 4 dropped (a 100 ms interval), then 200 ms of silence.
        for (index, t) in [
            (0, 0),
            (1, 33),
            (2, 66),
            (5, 166),
            (6, 200),
            (7, 400),
            (8, 433),
        ] {
            writer.write(&depth_frame(index, t * ms)).unwrap();
        }
        assert_eq!(writer.finish().unwrap(), 7);
        let recording = Recording::open(&out).unwrap();
        let summary = &summarize(&recording)[0];
        assert_eq!(summary.frames, 7);
        assert_eq!(summary.missing_indices, 2);
        assert!((summary.duration_s - 0.433).abs() < 1e-9);
        let gaps: Vec<u64> = summary.gaps.iter().map(|g| g.0).collect();
        assert_eq!(gaps, vec![2, 6]);
        assert!((summary.gaps[1].1 - 0.2).abs() < 1e-9);
        // The extreme depth value survives the PNG round trip.
        assert_eq!(
            recording.streams()[0].read_frame(6).unwrap(),
            depth_frame(8, 433 * ms)
        );
    }

    /// A recording of two depth frames whose files `summarize` and `read_frame` can use.
    fn two_frame_recording(dir: &Path) -> PathBuf {
        let out = dir.join("take");
        let mut writers = create_recording(&out, &[depth_info()], "unit test").unwrap();
        let mut writer = writers.pop().unwrap();
        writer.write(&depth_frame(0, 0)).unwrap();
        writer.write(&depth_frame(1, 33_000_000)).unwrap();
        writer.finish().unwrap();
        out
    }

    #[test]
    fn out_of_range_times_and_indices_are_refused_with_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let out = two_frame_recording(dir.path());
        let timestamps = stream_dir(&out, StreamRole::Depth).join(TIMESTAMPS_FILE);
        for (body, line) in [
            (format!("0,{}\n1,{}\n", i64::MIN, i64::MAX), 2),
            ("0,-1\n".to_string(), 2),
            (format!("0,0\n1,{}\n", MAX_TIMESTAMP_NS + 1), 3),
            (format!("0,0\n{},5\n", u64::MAX), 3),
        ] {
            std::fs::write(&timestamps, format!("{TIMESTAMPS_HEADER}\n{body}")).unwrap();
            let error = Recording::open(&out).unwrap_err().to_string();
            assert!(
                error.contains("depth/timestamps.csv") && error.contains(&format!("line {line}")),
                "{error}"
            );
        }
        // The writer refuses what the reader would.
        let mut writers =
            create_recording(&dir.path().join("other"), &[depth_info()], "unit test").unwrap();
        assert!(writers[0].write(&depth_frame(0, -5)).is_err());
        assert!(writers[0].write(&depth_frame(u64::MAX, 5)).is_err());
    }

    /// Values at and around the edges of the integer types and of the accepted ranges.
    fn edge_u64() -> impl proptest::strategy::Strategy<Value = u64> {
        use proptest::prelude::*;
        prop_oneof![
            0u64..50,
            Just(MAX_FRAME_INDEX),
            Just(MAX_FRAME_INDEX + 1),
            Just(u64::MAX),
            any::<u64>(),
        ]
    }

    fn edge_i64() -> impl proptest::strategy::Strategy<Value = i64> {
        use proptest::prelude::*;
        prop_oneof![
            -5i64..5_000_000_000,
            Just(MAX_TIMESTAMP_NS),
            Just(MAX_TIMESTAMP_NS + 1),
            Just(i64::MIN),
            Just(i64::MAX),
            any::<i64>(),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(100))]

        /// Any timestamps file — sorted extreme values, with an occasional malformed line —
        /// opens or fails with an error naming the file, and whatever opens can be summarised,
        /// spanned and read without panicking.
        #[test]
        fn any_timestamps_file_opens_or_names_its_line(
            mut indices in proptest::collection::vec(edge_u64(), 1..8),
            mut times in proptest::collection::vec(edge_i64(), 1..8),
            junk in proptest::option::of((0usize..8, "[ -~]{0,12}")),
        ) {
            indices.sort_unstable();
            times.sort_unstable();
            let dir = tempfile::tempdir().unwrap();
            let out = two_frame_recording(dir.path());
            let timestamps = stream_dir(&out, StreamRole::Depth).join(TIMESTAMPS_FILE);
            let mut lines: Vec<String> = indices
                .iter()
                .zip(&times)
                .map(|(i, t)| format!("{i},{t}"))
                .collect();
            if let Some((at, text)) = junk {
                lines.insert(at.min(lines.len()), text);
            }
            std::fs::write(&timestamps, format!("{TIMESTAMPS_HEADER}\n{}\n", lines.join("\n")))
                .unwrap();
            match Recording::open(&out) {
                Ok(recording) => {
                    let (first, last) = recording.time_span_ns();
                    proptest::prop_assert!(first <= last);
                    let summary = &summarize(&recording)[0];
                    proptest::prop_assert!(summary.duration_s >= 0.0);
                    let _ = recording.streams()[0].read_frame(0);
                }
                Err(error) => {
                    let text = error.to_string();
                    proptest::prop_assert!(text.contains("timestamps.csv"), "{}", text);
                }
            }
        }

        /// Any edit of a valid manifest reads or fails with an error naming the manifest.
        #[test]
        fn any_edited_manifest_reads_or_names_the_file(
            edits in proptest::collection::vec((0usize..4_000, proptest::char::range(' ', '~')), 1..6),
            cut in proptest::option::of(0usize..4_000),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let out = two_frame_recording(dir.path());
            let path = out.join(MANIFEST_FILE);
            let mut text: Vec<char> = std::fs::read_to_string(&path).unwrap().chars().collect();
            for (at, c) in edits {
                let at = at % text.len();
                text[at] = c;
            }
            if let Some(cut) = cut {
                text.truncate(cut % (text.len() + 1));
            }
            std::fs::write(&path, text.into_iter().collect::<String>()).unwrap();
            match Recording::open(&out) {
                Ok(recording) => {
                    let _ = summarize(&recording);
                    let _ = recording.validate();
                }
                Err(error) => {
                    let text = error.to_string();
                    proptest::prop_assert!(
                        text.contains("manifest.json") || text.contains("take"),
                        "{}",
                        text
                    );
                }
            }
        }
    }

    #[test]
    fn writer_rejects_frames_that_do_not_fit_the_stream() {
        let dir = tempfile::tempdir().unwrap();
        let mut writers =
            create_recording(&dir.path().join("take"), &[depth_info()], "unit test").unwrap();
        let writer = &mut writers[0];
        writer.write(&depth_frame(4, 100)).unwrap();
        // Index not increasing, time going back, wrong size.
        assert!(writer.write(&depth_frame(4, 200)).is_err());
        assert!(writer.write(&depth_frame(5, 50)).is_err());
        let mut wrong = depth_frame(6, 300);
        wrong.width = 2;
        let error = writer.write(&wrong).unwrap_err();
        assert!(error.to_string().contains("depth"), "{error}");
        // A non-empty folder is never reused.
        let error =
            create_recording(&dir.path().join("take"), &[depth_info()], "again").unwrap_err();
        assert!(error.to_string().contains("not empty"), "{error}");
    }
}
