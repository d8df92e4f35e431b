//! `airway-booth bench capture`: can the recorder keep up with the booth (two 1280×720 MJPEG
//! colour streams and one 640×480 depth stream, all at 30 fps) on the target 2-core machine,
//! and how fast does replay decode?
//!
//! Frames are generated beforehand (JPEGs of textured renders sized like real 720p webcam
//! MJPEG frames, noisy synthetic depth maps of the procedural head), so that only the writer
//! (file writes and 16-bit PNG encoding) and the reader/decoder are measured.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use image::codecs::png::{CompressionType, FilterType};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::error::CaptureError;
use super::frame::{
    decode_jpeg, encode_depth_png, Frame, FrameData, Intrinsics, PixelFormat, PngSettings,
    StreamInfo, StreamRole,
};
use super::recording::{create_recording, Recording};
use super::replay::Pace;
use super::source::FrameSource;
use super::synthetic::{
    head_mesh, HeadMotion, HeadShape, KinectNoise, SyntheticCamera, SyntheticScene, SyntheticSource,
};

/// Frames per stream per second the booth needs.
pub const BOOTH_FPS: f64 = 30.0;

/// Size and speed of one PNG setting on depth maps.
#[derive(Debug, Clone, Serialize)]
pub struct PngChoice {
    pub compression: String,
    pub filter: String,
    pub encode_ms_per_frame: f64,
    pub kib_per_frame: f64,
}

/// Throughput of writing or decoding one kind of frame.
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    pub what: String,
    pub frames: u64,
    pub frames_per_s: f64,
    pub cpu_ms_per_frame: f64,
    /// Mean size of the frames on disk.
    pub kib_per_frame: f64,
}

/// Everything `bench capture` measures.
#[derive(Debug, Clone, Serialize)]
pub struct CaptureBench {
    pub png_depth_settings: Vec<PngChoice>,
    /// All three booth streams written concurrently, one thread per stream as `record` does.
    pub writer_booth: Throughput,
    /// Writer throughput divided by the 90 frames/s the booth produces (must exceed 1).
    pub writer_realtime_factor: f64,
    pub replay_decode: Vec<Throughput>,
}

/// Process CPU time (user + system) in seconds.
fn cpu_seconds() -> f64 {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage fills the struct; RUSAGE_SELF is always valid.
    let status = unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) };
    if status != 0 {
        return f64::NAN;
    }
    // SAFETY: initialised by the successful call above.
    let usage = unsafe { usage.assume_init() };
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    seconds(usage.ru_utime) + seconds(usage.ru_stime)
}

/// Runs `work` and returns (wall seconds, CPU seconds).
fn measure(work: impl FnOnce() -> Result<(), CaptureError>) -> Result<(f64, f64), CaptureError> {
    let cpu = cpu_seconds();
    let wall = Instant::now();
    work()?;
    Ok((wall.elapsed().as_secs_f64(), cpu_seconds() - cpu))
}

fn scratch_dir() -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    std::env::temp_dir().join(format!("airway-booth-bench-{}-{nanos}", std::process::id()))
}

/// Removes the scratch folder when the benchmark ends, however it ends.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        // Best effort: a leftover folder in the temp dir is harmless.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Noisy depth maps of the procedural head turning, as the Kinect would deliver them.
fn depth_frames(count: u64) -> Result<(StreamInfo, Vec<Frame>), CaptureError> {
    let scene = SyntheticScene {
        mesh: Arc::new(head_mesh(&HeadShape::default())?),
        motion: HeadMotion {
            yaw_amplitude_rad: 20f64.to_radians(),
            period_s: 2.0,
        },
        camera: SyntheticCamera::booth(StreamRole::Depth, Some(KinectNoise::default())),
    };
    let mut source = SyntheticSource::new(scene, 0, Some(count), Pace::AsFastAsPossible, 7)?;
    let mut frames = Vec::new();
    while let Some(frame) = source.next_frame()? {
        frames.push(frame);
    }
    Ok((source.info().clone(), frames))
}

/// 720p JPEGs with per-pixel texture, so that their size (~100-200 KiB) is that of real
/// webcam MJPEG frames rather than of a flat synthetic render.
fn colour_jpegs(distinct: usize, width: u32, height: u32) -> Result<Vec<Arc<[u8]>>, CaptureError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    (0..distinct)
        .map(|k| {
            let image = image::RgbImage::from_fn(width, height, |x, y| {
                let base = ((x / 8 + y / 8 + k as u32) % 2) as i32 * 60 + 90;
                let noise: i32 = rng.random_range(-10..=10);
                let v = (base + noise).clamp(0, 255) as u8;
                image::Rgb([v, v.wrapping_add(20), v / 2 + 40])
            });
            let mut jpeg = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
                .encode(
                    image.as_raw(),
                    width,
                    height,
                    image::ExtendedColorType::Rgb8,
                )
                .map_err(|e| CaptureError::bad_frame("<bench>", e.to_string()))?;
            Ok(jpeg.into())
        })
        .collect()
}

/// Runs the capture benchmark on `frames_per_stream` frames of each booth stream.
pub fn run_capture_bench(frames_per_stream: u64) -> Result<CaptureBench, CaptureError> {
    if frames_per_stream == 0 {
        return Err(CaptureError::InvalidParameter {
            name: "frames",
            reason: "must be at least 1".into(),
        });
    }
    let (depth_info, depth) = depth_frames(frames_per_stream.min(30))?;
    let png_depth_settings = compare_png_settings(&depth)?;

    let jpegs = colour_jpegs(8, 1280, 720)?;
    let colour_info = |role: StreamRole| StreamInfo {
        role,
        width: 1280,
        height: 720,
        pixel_format: PixelFormat::Mjpeg,
        nominal_fps: BOOTH_FPS,
        intrinsics: Intrinsics::from_horizontal_fov(1280, 720, 70f64.to_radians()),
        depth_scale_mm: None,
        device: "benchmark frames".into(),
    };
    let scratch = Scratch(scratch_dir());
    let dir = scratch.0.join("booth");
    let streams = [
        colour_info(StreamRole::Frontal),
        colour_info(StreamRole::Profile),
        depth_info,
    ];
    let writers = create_recording(&dir, &streams, "airway-booth bench capture")?;
    let (wall, cpu) = measure(|| {
        let handles: Vec<_> = writers
            .into_iter()
            .map(|mut writer| {
                let jpegs = jpegs.clone();
                let depth = depth.clone();
                std::thread::spawn(move || -> Result<(), CaptureError> {
                    for index in 0..frames_per_stream {
                        let position = index as usize;
                        let mut frame = if writer.info().role == StreamRole::Depth {
                            depth[position % depth.len()].clone()
                        } else {
                            Frame {
                                index,
                                timestamp_ns: 0,
                                width: 1280,
                                height: 720,
                                data: FrameData::Jpeg(jpegs[position % jpegs.len()].clone()),
                            }
                        };
                        frame.index = index;
                        frame.timestamp_ns = (index as f64 / BOOTH_FPS * 1e9) as i64;
                        writer.write(&frame)?;
                    }
                    writer.finish().map(|_| ())
                })
            })
            .collect();
        for handle in handles {
            handle.join().map_err(|_| CaptureError::ThreadPanicked {
                stream: "bench writer".into(),
            })??;
        }
        Ok(())
    })?;
    let total = frames_per_stream * 3;
    let writer_booth = Throughput {
        what: "write 2 x 1280x720 MJPEG + 640x480 depth PNG (3 threads)".into(),
        frames: total,
        frames_per_s: total as f64 / wall,
        cpu_ms_per_frame: cpu * 1e3 / total as f64,
        kib_per_frame: folder_bytes(&dir)? as f64 / 1024.0 / total as f64,
    };
    let writer_realtime_factor = writer_booth.frames_per_s / (3.0 * BOOTH_FPS);
    let replay_decode = measure_replay(&dir)?;
    Ok(CaptureBench {
        png_depth_settings,
        writer_booth,
        writer_realtime_factor,
        replay_decode,
    })
}

fn compare_png_settings(depth: &[Frame]) -> Result<Vec<PngChoice>, CaptureError> {
    let candidates = [
        (CompressionType::Uncompressed, FilterType::NoFilter),
        (CompressionType::Fast, FilterType::NoFilter),
        (CompressionType::Fast, FilterType::Sub),
        (CompressionType::Fast, FilterType::Up),
        (CompressionType::Fast, FilterType::Paeth),
        (CompressionType::Fast, FilterType::Adaptive),
        (CompressionType::Default, FilterType::Up),
        (CompressionType::Default, FilterType::Adaptive),
    ];
    let mut choices = Vec::new();
    for (compression, filter) in candidates {
        let settings = PngSettings {
            compression,
            filter,
        };
        let mut bytes = 0usize;
        let (_, cpu) = measure(|| {
            for frame in depth {
                let values = frame.depth().unwrap_or(&[]);
                let png = encode_depth_png(values, frame.width, frame.height, settings)
                    .map_err(|e| CaptureError::bad_frame("<bench>", e.to_string()))?;
                bytes += png.len();
            }
            Ok(())
        })?;
        let n = depth.len() as f64;
        choices.push(PngChoice {
            compression: format!("{compression:?}"),
            filter: format!("{filter:?}"),
            encode_ms_per_frame: cpu * 1e3 / n,
            kib_per_frame: bytes as f64 / 1024.0 / n,
        });
    }
    Ok(choices)
}

fn measure_replay(dir: &Path) -> Result<Vec<Throughput>, CaptureError> {
    let recording = Recording::open(dir)?;
    let mut results = Vec::new();
    for role in [StreamRole::Frontal, StreamRole::Depth] {
        let Some(stream) = recording.stream(role) else {
            continue;
        };
        let count = stream.frames.len();
        let (wall, cpu) = measure(|| {
            for position in 0..count {
                let frame = stream.read_frame(position)?;
                if let FrameData::Jpeg(bytes) = &frame.data {
                    decode_jpeg(
                        bytes,
                        frame.width,
                        frame.height,
                        &stream.frame_path(position),
                    )?;
                }
            }
            Ok(())
        })?;
        results.push(Throughput {
            what: match role {
                StreamRole::Depth => "read + decode 640x480 16-bit depth PNG".into(),
                _ => "read + decode 1280x720 JPEG to RGB".into(),
            },
            frames: count as u64,
            frames_per_s: count as f64 / wall,
            cpu_ms_per_frame: cpu * 1e3 / count as f64,
            kib_per_frame: folder_bytes(&stream.dir)? as f64 / 1024.0 / count as f64,
        });
    }
    Ok(results)
}

/// Total size of the files under `dir`.
fn folder_bytes(dir: &Path) -> Result<u64, CaptureError> {
    let mut total = 0;
    for entry in std::fs::read_dir(dir).map_err(|e| CaptureError::io(dir, e))? {
        let entry = entry.map_err(|e| CaptureError::io(dir, e))?;
        let metadata = entry
            .metadata()
            .map_err(|e| CaptureError::io(entry.path(), e))?;
        total += if metadata.is_dir() {
            folder_bytes(&entry.path())?
        } else {
            metadata.len()
        };
    }
    Ok(total)
}
