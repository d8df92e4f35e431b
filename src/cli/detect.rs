//! `airway-booth detect IMAGE [--detector seeta|haar-frontal|haar-profile] [--json]`, and the
//! detector part of `airway-booth bench vision` ([`bench_detectors`]).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use image::GrayImage;

use crate::vision::detect::{FaceBox, FaceDetector, BOOTH_MIN_FACE};
use crate::vision::haar::{
    opencv_gray, HaarDetector, HaarParams, Mirroring, FRONTAL_CASCADE_PATH, PROFILE_CASCADE_PATH,
};
use crate::vision::seeta::{SeetaDetector, SeetaParams};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DetectorKind {
    /// SeetaFace frontal cascade (model embedded in the binary).
    Seeta,
    /// Viola-Jones on Debian's haarcascade_frontalface_alt2.xml.
    HaarFrontal,
    /// Viola-Jones on Debian's haarcascade_profileface.xml, both facing directions.
    HaarProfile,
}

/// Detect faces in one image file.
#[derive(Debug, clap::Args)]
pub struct DetectArgs {
    /// Image file (PNG or JPEG). Colour images are converted to grey as OpenCV does.
    pub image: PathBuf,
    #[arg(long, value_enum, default_value_t = DetectorKind::Seeta)]
    pub detector: DetectorKind,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Haar only: ratio between successive window sizes (OpenCV scaleFactor).
    #[arg(long, default_value_t = 1.1)]
    pub scale_factor: f64,
    /// Haar only: a face needs more than this many grouped raw hits (OpenCV minNeighbors).
    #[arg(long, default_value_t = 3)]
    pub min_neighbors: u32,
    /// Haar only: smallest face side in pixels (0: the cascade window).
    #[arg(long, default_value_t = 0)]
    pub min_size: u32,
    /// Haar only: another OpenCV cascade XML instead of the Debian default.
    #[arg(long)]
    pub cascade: Option<PathBuf>,
}

/// What `detect` prints (as text, or as JSON with `--json`).
#[derive(Debug, serde::Serialize)]
pub struct DetectReport {
    pub image: PathBuf,
    pub detector: DetectorKind,
    pub width: u32,
    pub height: u32,
    /// Best first; scores are SeetaFace's MLP score or Viola-Jones' neighbour count.
    pub boxes: Vec<FaceBox>,
    pub detect_ms: f64,
}

/// Builds the requested detector with the given Haar settings.
fn build_detector(
    kind: DetectorKind,
    params: HaarParams,
    cascade: Option<&Path>,
) -> anyhow::Result<Box<dyn FaceDetector>> {
    let haar = |default: &str, mirroring| -> anyhow::Result<Box<dyn FaceDetector>> {
        let cascade = match cascade {
            Some(path) => crate::vision::haar::HaarCascade::load(path)?,
            None => crate::vision::haar::HaarCascade::load(Path::new(default))
                .context("Debian's opencv-data package provides the stock cascades")?,
        };
        Ok(Box::new(HaarDetector::new(cascade, params, mirroring)?))
    };
    match kind {
        DetectorKind::Seeta => Ok(Box::new(SeetaDetector::new(SeetaParams::default())?)),
        DetectorKind::HaarFrontal => haar(FRONTAL_CASCADE_PATH, Mirroring::AsTrained),
        DetectorKind::HaarProfile => haar(PROFILE_CASCADE_PATH, Mirroring::BothSides),
    }
}

/// Reads the image, runs the chosen detector once and times it.
pub fn detect_report(args: &DetectArgs) -> anyhow::Result<DetectReport> {
    let decoded = image::open(&args.image)
        .with_context(|| format!("cannot read image {}", args.image.display()))?;
    let gray = match decoded {
        image::DynamicImage::ImageLuma8(gray) => gray,
        other => opencv_gray(&other.to_rgb8()),
    };
    let params = HaarParams {
        scale_factor: args.scale_factor,
        min_neighbors: args.min_neighbors,
        min_size: (args.min_size, args.min_size),
        max_size: None,
    };
    let detector = build_detector(args.detector, params, args.cascade.as_deref())?;
    let start = Instant::now();
    let boxes = detector.detect(&gray)?;
    let detect_ms = start.elapsed().as_secs_f64() * 1e3;
    Ok(DetectReport {
        image: args.image.clone(),
        detector: args.detector,
        width: gray.width(),
        height: gray.height(),
        boxes,
        detect_ms,
    })
}

pub fn run(args: &DetectArgs) -> anyhow::Result<()> {
    let report = detect_report(args)?;
    // Write through a locked handle so a closed pipe is an error, not a panic.
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(
            out,
            "{}: {}×{}, {} face(s) in {:.1} ms ({:?})",
            report.image.display(),
            report.width,
            report.height,
            report.boxes.len(),
            report.detect_ms,
            report.detector
        )?;
        for b in &report.boxes {
            writeln!(
                out,
                "  x {:.0} y {:.0} w {:.0} h {:.0} score {:.2}",
                b.x, b.y, b.width, b.height, b.score
            )?;
        }
    }
    Ok(())
}

/// One detector configuration timed on the benchmark frame.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DetectorTiming {
    pub detector: DetectorKind,
    /// Scan settings in words (OpenCV parameter names).
    pub settings: String,
    pub frame: String,
    /// How the Haar scan evaluates windows ("AVX2, 8 windows per batch" or "one window at a
    /// time"); `None` for SeetaFace.
    pub scan: Option<&'static str>,
    pub repetitions: usize,
    /// Wall time per frame.
    pub median_ms: f64,
    pub min_ms: f64,
    /// Thread CPU time per frame (Linux), robust to other processes sharing the cores.
    pub median_cpu_ms: Option<f64>,
    pub faces: usize,
    /// OpenCV's `detectMultiScale` on the same cascade, frame and settings, one thread, timed in
    /// the same run by tests/data/vision/scripts/opencv_haar_timing.py; `None` when Python with
    /// OpenCV 4 is not available (or for SeetaFace, which OpenCV does not implement).
    pub opencv_median_ms: Option<f64>,
    pub opencv_median_cpu_ms: Option<f64>,
    pub opencv_faces: Option<usize>,
    /// Our median time over OpenCV's: CPU times when both are known, wall times otherwise.
    pub ratio_to_opencv: Option<f64>,
}

/// The 640×480 benchmark frame: the committed grey astronaut portrait (NASA, public domain)
/// pasted at (64, −16) on mid-grey, the frame of the `astronaut vga` goldens.
pub fn bench_frame() -> anyhow::Result<GrayImage> {
    static ASTRONAUT: &[u8] = include_bytes!("../../tests/data/vision/opencv_astronaut_gray.png");
    let portrait = image::load_from_memory(ASTRONAUT)
        .context("embedded astronaut portrait")?
        .to_luma8();
    Ok(GrayImage::from_fn(640, 480, |x, y| {
        let (sx, sy) = (i64::from(x) - 64, i64::from(y) + 16);
        if sx >= 0
            && sy >= 0
            && sx < i64::from(portrait.width())
            && sy < i64::from(portrait.height())
        {
            *portrait.get_pixel(sx as u32, sy as u32)
        } else {
            image::Luma([128])
        }
    }))
}

/// CPU time consumed so far by the calling thread, in milliseconds. The benchmark machine may be
/// shared: wall time then measures the load, thread CPU time still measures the detector.
#[cfg(target_os = "linux")]
fn thread_cpu_ms() -> Option<f64> {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec passed to it, which lives on this stack.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut now) };
    (status == 0).then(|| now.tv_sec as f64 * 1e3 + now.tv_nsec as f64 / 1e6)
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_ms() -> Option<f64> {
    None
}

struct Measured {
    median_ms: f64,
    min_ms: f64,
    median_cpu_ms: Option<f64>,
    faces: usize,
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn time_detector(
    detector: &dyn FaceDetector,
    frame: &GrayImage,
    repetitions: usize,
) -> anyhow::Result<Measured> {
    let faces = detector.detect(frame)?.len();
    let mut wall = Vec::with_capacity(repetitions);
    let mut cpu = Vec::with_capacity(repetitions);
    for _ in 0..repetitions.max(1) {
        let (start, cpu_start) = (Instant::now(), thread_cpu_ms());
        detector.detect(frame)?;
        wall.push(start.elapsed().as_secs_f64() * 1e3);
        if let (Some(before), Some(after)) = (cpu_start, thread_cpu_ms()) {
            cpu.push(after - before);
        }
    }
    let min_ms = wall.iter().copied().fold(f64::INFINITY, f64::min);
    let median_cpu_ms = (cpu.len() == wall.len()).then(|| median(&mut cpu));
    Ok(Measured {
        median_ms: median(&mut wall),
        min_ms,
        median_cpu_ms,
        faces,
    })
}

#[derive(serde::Deserialize)]
struct OpenCvTiming {
    median_ms: f64,
    median_cpu_ms: Option<f64>,
    boxes: usize,
}

/// Runs the OpenCV timing script; `None` (with a log line saying why) when it cannot run.
fn opencv_timing(
    frame_path: &Path,
    cascade: &str,
    params: &HaarParams,
    mirror: bool,
    repetitions: usize,
) -> Option<OpenCvTiming> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/vision/scripts/opencv_haar_timing.py");
    let mut command = Command::new("python3");
    command
        .arg(&script)
        .arg("--image")
        .arg(frame_path)
        .args(["--cascade", cascade])
        .args(["--scale-factor", &params.scale_factor.to_string()])
        .args(["--min-neighbors", &params.min_neighbors.to_string()])
        .args(["--min-size", &params.min_size.0.to_string()])
        .args(["--repetitions", &repetitions.to_string()]);
    if mirror {
        command.arg("--mirror");
    }
    match command.output() {
        Ok(out) if out.status.success() => match serde_json::from_slice(&out.stdout) {
            Ok(timing) => Some(timing),
            Err(e) => {
                log::warn!("OpenCV timing script printed unexpected output: {e}");
                None
            }
        },
        Ok(out) => {
            log::warn!(
                "OpenCV timing unavailable: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
            None
        }
        Err(e) => {
            log::warn!("OpenCV timing unavailable: cannot run python3: {e}");
            None
        }
    }
}

/// Times every detector on the 640×480 benchmark frame on the calling thread (one core), each
/// Haar configuration next to OpenCV's own detector in the same run.
pub fn bench_detectors(repetitions: usize) -> anyhow::Result<Vec<DetectorTiming>> {
    let frame = bench_frame()?;
    let frame_path = std::env::temp_dir().join(format!(
        "airway-booth-detect-bench-{}.png",
        std::process::id()
    ));
    frame
        .save(&frame_path)
        .with_context(|| format!("cannot write {}", frame_path.display()))?;
    let frame_name = format!("{}×{} astronaut", frame.width(), frame.height());
    let mut timings = Vec::new();

    for min_face_size in [SeetaParams::default().min_face_size, BOOTH_MIN_FACE] {
        let seeta = SeetaDetector::new(SeetaParams {
            min_face_size,
            ..SeetaParams::default()
        })?;
        let measured = time_detector(&seeta, &frame, repetitions)?;
        let p = seeta.params();
        timings.push(DetectorTiming {
            detector: DetectorKind::Seeta,
            settings: format!(
                "score ≥ {}, pyramid {}, step {}, min face {}",
                p.score_threshold, p.pyramid_scale_factor, p.window_step, p.min_face_size
            ),
            frame: frame_name.clone(),
            scan: None,
            repetitions,
            median_ms: measured.median_ms,
            min_ms: measured.min_ms,
            median_cpu_ms: measured.median_cpu_ms,
            faces: measured.faces,
            opencv_median_ms: None,
            opencv_median_cpu_ms: None,
            opencv_faces: None,
            ratio_to_opencv: None,
        });
    }

    let booth = HaarParams {
        min_size: (BOOTH_MIN_FACE, BOOTH_MIN_FACE),
        ..HaarParams::default()
    };
    let configurations = [
        (
            DetectorKind::HaarFrontal,
            FRONTAL_CASCADE_PATH,
            HaarParams::default(),
            Mirroring::AsTrained,
        ),
        (
            DetectorKind::HaarFrontal,
            FRONTAL_CASCADE_PATH,
            booth,
            Mirroring::AsTrained,
        ),
        (
            DetectorKind::HaarProfile,
            PROFILE_CASCADE_PATH,
            HaarParams::default(),
            Mirroring::BothSides,
        ),
        (
            DetectorKind::HaarProfile,
            PROFILE_CASCADE_PATH,
            booth,
            Mirroring::BothSides,
        ),
        // The booth's profile camera sits on the patient's left (thesis 4.2.1), so the face
        // looks towards the image's left: the cascade's trained side, one pass.
        (
            DetectorKind::HaarProfile,
            PROFILE_CASCADE_PATH,
            booth,
            Mirroring::AsTrained,
        ),
    ];
    for (kind, cascade_path, params, mirroring) in configurations {
        let cascade = crate::vision::haar::HaarCascade::load(Path::new(cascade_path))
            .context("Debian's opencv-data package provides the stock cascades")?;
        let detector = HaarDetector::new(cascade, params, mirroring)?;
        let measured = time_detector(&detector, &frame, repetitions)?;
        let both_sides = mirroring == Mirroring::BothSides;
        let opencv = opencv_timing(&frame_path, cascade_path, &params, both_sides, repetitions);
        let cascade_name = Path::new(cascade_path)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        timings.push(DetectorTiming {
            detector: kind,
            settings: format!(
                "{cascade_name}, scaleFactor {}, minNeighbors {}, minSize {}{}",
                params.scale_factor,
                params.min_neighbors,
                params.min_size.0,
                if both_sides {
                    ", image and its mirror"
                } else {
                    ""
                }
            ),
            frame: frame_name.clone(),
            scan: Some(if detector.uses_batched_scan() {
                "AVX2, 8 windows per batch"
            } else {
                "one window at a time"
            }),
            repetitions,
            median_ms: measured.median_ms,
            min_ms: measured.min_ms,
            median_cpu_ms: measured.median_cpu_ms,
            faces: measured.faces,
            opencv_median_ms: opencv.as_ref().map(|o| o.median_ms),
            opencv_median_cpu_ms: opencv.as_ref().and_then(|o| o.median_cpu_ms),
            opencv_faces: opencv.as_ref().map(|o| o.boxes),
            ratio_to_opencv: opencv.as_ref().map(|o| {
                match (measured.median_cpu_ms, o.median_cpu_ms) {
                    (Some(ours), Some(theirs)) => ours / theirs,
                    _ => measured.median_ms / o.median_ms,
                }
            }),
        });
    }
    // Best effort: a stale temporary frame is harmless.
    let _ = std::fs::remove_file(&frame_path);
    Ok(timings)
}

/// Prints [`bench_detectors`] results as a table.
pub fn print_detector_timings(
    stdout: &mut dyn Write,
    timings: &[DetectorTiming],
) -> std::io::Result<()> {
    writeln!(
        stdout,
        "face detection, {} (median of {} runs, one thread; wall / thread CPU time)",
        timings.first().map_or("", |t| t.frame.as_str()),
        timings.first().map_or(0, |t| t.repetitions)
    )?;
    let cpu = |ms: Option<f64>| ms.map_or("n/a".to_string(), |ms| format!("{ms:.1}"));
    for t in timings {
        let opencv = match (t.opencv_median_ms, t.ratio_to_opencv) {
            (Some(ms), Some(ratio)) => format!(
                "OpenCV {ms:.1} / {} ms, ratio {ratio:.2}",
                cpu(t.opencv_median_cpu_ms)
            ),
            _ => "OpenCV n/a".to_string(),
        };
        writeln!(
            stdout,
            "  {:<12} {:.1} / {} ms, {} face(s); {opencv}  [{}{}]",
            format!("{:?}", t.detector),
            t.median_ms,
            cpu(t.median_cpu_ms),
            t.faces,
            t.settings,
            t.scan
                .map_or(String::new(), |scan| format!("; scan: {scan}"))
        )?;
    }
    Ok(())
}
