//! `airway-booth landmarks` (68 points, head pose, gate metrics and timings for one image) and
//! `airway-booth bench vision` (ERT, tracking-mode frame and detector timings, with dlib's own
//! shape_predictor timed on the same model, image and boxes when Python's dlib is installed).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use image::{GrayImage, RgbImage};
use nalgebra::Point2;
use serde::Serialize;

use crate::cli::detect::{bench_detectors, print_detector_timings, DetectorTiming};
use crate::cli::ert_vs_dlib::{compare, ComparisonSetup, ErtComparison, Spread};
use crate::vision::detect::{DlibRect, FaceBox, FaceDetector};
use crate::vision::ert::{
    dlib_gray, FitScratch, FittedShape, ShapePredictor, DEFAULT_DLIB_MODEL_PATH,
};
use crate::vision::gates::GateMetrics;
use crate::vision::haar::{HaarDetector, HaarParams};
use crate::vision::pose::{CameraIntrinsics, HeadPose, HeadPoseEstimator};

/// Horizontal field of view assumed for images of unknown cameras (typical webcams: 55–70°).
const DEFAULT_FOV_DEG: f64 = 60.0;

/// Vision commands on single images.
#[derive(Debug, clap::Subcommand)]
pub enum VisionCommand {
    /// Fit the 68 facial landmarks on an image and print them with head pose, gate metrics and
    /// timings.
    Landmarks(LandmarksArgs),
}

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct LandmarksArgs {
    /// Train or test a landmark model on a dlib imglab XML data set instead.
    #[command(subcommand)]
    pub model_command: Option<crate::cli::landmarks::LandmarksModelCommand>,
    /// Image file (PNG or JPEG).
    #[arg(required = true)]
    pub image: Option<PathBuf>,
    /// Shape-predictor model: dlib `.dat` or this application's native format.
    #[arg(long, default_value = DEFAULT_DLIB_MODEL_PATH)]
    pub model: PathBuf,
    /// Face box `x,y,w,h` in pixels (default: the best face of the Viola-Jones frontal detector).
    #[arg(long = "box", value_parser = parse_box)]
    pub face_box: Option<FaceBox>,
    /// Horizontal field of view of the camera, degrees, for the head pose.
    #[arg(long, default_value_t = DEFAULT_FOV_DEG)]
    pub fov_deg: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `bench vision`: timings printed as figures (the detector part is
/// [`crate::cli::detect::bench_detectors`]).
#[derive(Debug, clap::Args)]
pub struct BenchVisionArgs {
    /// Shape-predictor model (the same file is given to dlib).
    #[arg(long, default_value = DEFAULT_DLIB_MODEL_PATH)]
    pub model: PathBuf,
    /// Golden cases whose untransformed-image boxes are timed (image and boxes shared with dlib).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/vision/goldens/ert_dlib68.json"))]
    pub goldens: PathBuf,
    /// Script timing dlib's shape_predictor (needs `python3` with the `dlib` module).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/vision/scripts/bench_dlib.py"))]
    pub dlib_script: PathBuf,
    /// Python interpreter for the dlib comparison.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Fits per box (each side of the comparison runs the same number).
    #[arg(long, default_value_t = 300)]
    pub iterations: u32,
    /// Rounds the ERT comparison alternates between ours and dlib's (each runs
    /// iterations / rounds fits per box per round).
    #[arg(long, default_value_t = 20)]
    pub rounds: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(command: &VisionCommand) -> anyhow::Result<()> {
    match command {
        VisionCommand::Landmarks(args) => match (&args.model_command, &args.image) {
            (Some(command), _) => crate::cli::landmarks::run(command),
            (None, Some(image)) => run_landmarks(args, image),
            (None, None) => bail!("landmarks: give an IMAGE, or `train` or `test`"),
        },
    }
}

fn parse_box(text: &str) -> Result<FaceBox, String> {
    let values: Vec<f32> = text
        .split(',')
        .map(|v| v.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("box must be x,y,w,h numbers: {e}"))?;
    match values[..] {
        [x, y, w, h] if values.iter().all(|v| v.is_finite()) && w >= 1.0 && h >= 1.0 => {
            Ok(FaceBox::new(x, y, w, h, 0.0))
        }
        _ => Err(format!("box must be x,y,w,h with w, h ≥ 1 (got {text:?})")),
    }
}

fn millis(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn load_image(path: &Path) -> anyhow::Result<RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .to_rgb8())
}

fn points2(shape: &FittedShape) -> Vec<Point2<f64>> {
    shape
        .points
        .iter()
        .map(|p| Point2::new(p[0], p[1]))
        .collect()
}

#[derive(Serialize)]
struct LandmarksReport {
    image: String,
    width: u32,
    height: u32,
    model: String,
    box_source: &'static str,
    face_box: FaceBox,
    rect: DlibRect,
    /// Sub-pixel points.
    points: Vec<[f64; 2]>,
    /// dlib's integer parts.
    points_rounded: Vec<[i64; 2]>,
    shape_residual: Option<f64>,
    pose: Option<HeadPose>,
    pose_error: Option<String>,
    gates: Option<GateMetrics>,
    gates_error: Option<String>,
    timings_ms: LandmarkTimings,
}

#[derive(Serialize)]
struct LandmarkTimings {
    model_load: f64,
    grayscale: f64,
    detection: Option<f64>,
    landmarks: f64,
    pose_and_gates: f64,
}

fn run_landmarks(args: &LandmarksArgs, image: &Path) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let rgb = load_image(image)?;
    let start = Instant::now();
    let model = ShapePredictor::load(&args.model)?;
    let model_load = start.elapsed();

    let start = Instant::now();
    let gray = dlib_gray(&rgb);
    let grayscale = start.elapsed();

    let (face_box, box_source, detection) = match args.face_box {
        Some(b) => (b, "--box", None),
        None => {
            let detector = HaarDetector::frontal(HaarParams::default())
                .context("loading the Viola-Jones frontal detector (install opencv-data)")?;
            let start = Instant::now();
            let faces = detector.detect(&gray)?;
            let elapsed = start.elapsed();
            let Some(best) = faces.first().copied() else {
                bail!(
                    "no face found in {} by the frontal detector; give one with --box x,y,w,h",
                    image.display()
                );
            };
            (best, "haar-frontal detector", Some(elapsed))
        }
    };
    let rect = face_box.to_dlib_rect();

    let start = Instant::now();
    let shape = model.fit(&gray, rect);
    let landmarks = start.elapsed();

    let start = Instant::now();
    let points = points2(&shape);
    let (pose, pose_error) = if model.num_parts() == 68 {
        match CameraIntrinsics::from_horizontal_fov(rgb.width(), rgb.height(), args.fov_deg)
            .and_then(|camera| HeadPoseEstimator::generic()?.estimate(&points, &camera))
        {
            Ok(p) => (Some(p), None),
            Err(e) => (None, Some(e.to_string())),
        }
    } else {
        (
            None,
            Some(format!(
                "head pose needs the 68 iBUG points; the model has {}",
                model.num_parts()
            )),
        )
    };
    let (gates, gates_error) = match GateMetrics::compute(&points, pose.as_ref(), None) {
        Ok(g) => (Some(g), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let pose_and_gates = start.elapsed();

    let report = LandmarksReport {
        image: image.display().to_string(),
        width: rgb.width(),
        height: rgb.height(),
        model: args.model.display().to_string(),
        box_source,
        face_box,
        rect,
        points_rounded: shape.rounded(),
        shape_residual: model.shape_residual(&shape),
        points: shape.points,
        pose,
        pose_error,
        gates,
        gates_error,
        timings_ms: LandmarkTimings {
            model_load: millis(model_load),
            grayscale: millis(grayscale),
            detection: detection.map(millis),
            landmarks: millis(landmarks),
            pose_and_gates: millis(pose_and_gates),
        },
    };
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    writeln!(
        stdout,
        "{} ({}×{}), model {}",
        report.image, report.width, report.height, report.model
    )?;
    writeln!(
        stdout,
        "face box ({}): x {:.0} y {:.0} w {:.0} h {:.0} → dlib rect [{}, {}, {}, {}]",
        report.box_source,
        face_box.x,
        face_box.y,
        face_box.width,
        face_box.height,
        rect.left,
        rect.top,
        rect.right,
        rect.bottom
    )?;
    for (i, (p, r)) in report.points.iter().zip(&report.points_rounded).enumerate() {
        writeln!(
            stdout,
            "{i:3}  {:8.2} {:8.2}   ({}, {})",
            p[0], p[1], r[0], r[1]
        )?;
    }
    if let Some(residual) = report.shape_residual {
        writeln!(stdout, "shape residual vs mean face: {residual:.3}")?;
    }
    match (&report.pose, &report.pose_error) {
        (Some(p), _) => writeln!(
            stdout,
            "head pose: yaw {:.1}°, pitch {:.1}°, roll {:.1}° (fov {}°)",
            p.yaw_deg, p.pitch_deg, p.roll_deg, args.fov_deg
        )?,
        (None, Some(e)) => writeln!(stdout, "head pose: unavailable ({e})")?,
        (None, None) => {}
    }
    match (&report.gates, &report.gates_error) {
        (Some(g), _) => {
            if let Some(f) = g.frontalness_deg {
                writeln!(stdout, "frontalness: {f:.1}° from frontal")?;
            }
            writeln!(
                stdout,
                "inter-ocular {:.1} px, mouth opening {:.3}, eye openness R {:.3} L {:.3}",
                g.inter_ocular_px, g.mouth_opening, g.eye_openness_right, g.eye_openness_left
            )?;
        }
        (None, Some(e)) => writeln!(stdout, "gate metrics: unavailable ({e})")?,
        (None, None) => {}
    }
    let t = &report.timings_ms;
    writeln!(
            stdout,
        "timings: model load {:.0} ms, grayscale {:.3} ms, detection {}, landmarks {:.3} ms, pose+gates {:.3} ms",
        t.model_load,
        t.grayscale,
        t.detection.map_or("–".to_string(), |d| format!("{d:.2} ms")),
        t.landmarks,
        t.pose_and_gates
    )?;
    Ok(())
}

#[derive(serde::Deserialize)]
struct GoldenFile {
    source_image: String,
    cases: Vec<GoldenCase>,
}

#[derive(serde::Deserialize)]
struct GoldenCase {
    ops: Vec<serde_json::Value>,
    rect: DlibRect,
}

/// Timing statistics over repeated runs, milliseconds.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
struct Timing {
    mean_ms: f64,
    median_ms: f64,
    min_ms: f64,
    runs: usize,
}

impl Timing {
    fn from_samples(mut samples: Vec<f64>) -> Option<Timing> {
        if samples.is_empty() {
            return None;
        }
        samples.sort_by(f64::total_cmp);
        Some(Timing {
            mean_ms: samples.iter().sum::<f64>() / samples.len() as f64,
            median_ms: samples[samples.len() / 2],
            min_ms: samples[0],
            runs: samples.len(),
        })
    }
}

#[derive(Serialize)]
struct BenchReport {
    model: String,
    model_load_ms: f64,
    image: String,
    boxes: usize,
    /// Ours and dlib's per-face times, interleaved in one run (`ert_vs_dlib`).
    ert_vs_dlib: ErtComparison,
    tracking_frame_640x480: Timing,
    /// The detector engineer's detector benchmark (with OpenCV's time on the same cascade).
    detectors_640x480: Vec<DetectorTiming>,
    detectors_error: Option<String>,
}

/// Times `run` `iterations` times per item, one sample per call.
fn time_each<T>(items: &[T], iterations: u32, mut run: impl FnMut(&T)) -> Vec<f64> {
    let mut samples = Vec::with_capacity(items.len() * iterations as usize);
    for _ in 0..iterations {
        for item in items {
            let start = Instant::now();
            run(item);
            samples.push(millis(start.elapsed()));
        }
    }
    samples
}

/// A 640×480 frame with `face` pasted at its centre (grey elsewhere): the booth camera's
/// resolution with the face at the scale of the golden image.
fn frame_640x480(face: &RgbImage) -> (RgbImage, i64, i64) {
    let mut frame = RgbImage::from_pixel(640, 480, image::Rgb([128, 128, 128]));
    let dx = (640 - i64::from(face.width().min(640))) / 2;
    let dy = (480 - i64::from(face.height().min(480))) / 2;
    image::imageops::overlay(&mut frame, face, dx, dy);
    (frame, dx, dy)
}

pub fn run_bench(args: &BenchVisionArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    if args.iterations == 0 {
        bail!("--iterations must be at least 1");
    }
    let golden: GoldenFile = serde_json::from_slice(
        &std::fs::read(&args.goldens)
            .with_context(|| format!("cannot read goldens {}", args.goldens.display()))?,
    )
    .with_context(|| format!("goldens {} are not valid JSON", args.goldens.display()))?;
    let image_path = args
        .goldens
        .parent()
        .unwrap_or(Path::new("."))
        .join(&golden.source_image);
    let rgb = load_image(&image_path)?;
    let rects: Vec<DlibRect> = golden
        .cases
        .iter()
        .filter(|c| c.ops.is_empty())
        .map(|c| c.rect)
        .collect();
    if rects.is_empty() {
        bail!(
            "goldens {} have no case on the untransformed image",
            args.goldens.display()
        );
    }

    let start = Instant::now();
    let model = ShapePredictor::load(&args.model)?;
    let model_load_ms = millis(start.elapsed());

    if args.rounds == 0 {
        bail!("--rounds must be at least 1");
    }
    let gray = dlib_gray(&rgb);
    let mut scratch = FitScratch::default();
    let setup = ComparisonSetup {
        python: &args.python,
        script: &args.dlib_script,
        model_path: &args.model,
        image_path: &image_path,
        rounds: args.rounds,
        iterations_per_round: (args.iterations / args.rounds as u32).max(1),
    };
    let ert_vs_dlib = compare(&setup, &model, &gray, &rects).context("no ERT timings")?;

    // Tracking-mode frame: grey conversion, ERT on the previous frame's box, next box, head
    // pose and gate metrics, on a 640×480 frame.
    let (frame, dx, dy) = frame_640x480(&rgb);
    let first = rects[0];
    let moved = DlibRect {
        left: first.left + dx,
        top: first.top + dy,
        right: first.right + dx,
        bottom: first.bottom + dy,
    };
    let camera = CameraIntrinsics::from_horizontal_fov(640, 480, DEFAULT_FOV_DEG)?;
    let estimator = HeadPoseEstimator::generic()?;
    let mut previous = moved;
    let tracking_samples = time_each(&[()], args.iterations, |_| {
        let frame_gray: GrayImage = dlib_gray(&frame);
        let shape = model.fit_with(&frame_gray, previous, &mut scratch);
        if let Some(next) = model.tracking_rect(&shape) {
            previous = next;
        }
        let points = points2(&shape);
        let pose = estimator.estimate(&points, &camera).ok();
        std::hint::black_box(GateMetrics::compute(&points, pose.as_ref(), None).ok());
    });
    let tracking_frame_640x480 =
        Timing::from_samples(tracking_samples).context("no tracking timings")?;

    let detector_repetitions = (args.iterations as usize / 10).max(3);
    let (detectors_640x480, detectors_error) = match bench_detectors(detector_repetitions) {
        Ok(timings) => (timings, None),
        Err(e) => (Vec::new(), Some(format!("{e:#}"))),
    };

    let report = BenchReport {
        model: args.model.display().to_string(),
        model_load_ms,
        image: image_path.display().to_string(),
        boxes: rects.len(),
        ert_vs_dlib,
        tracking_frame_640x480,
        detectors_640x480,
        detectors_error,
    };
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    let fmt = |t: &Timing| {
        format!(
            "mean {:.3} ms, median {:.3} ms, min {:.3} ms ({} runs)",
            t.mean_ms, t.median_ms, t.min_ms, t.runs
        )
    };
    writeln!(
        stdout,
        "model {} (load {:.0} ms)",
        report.model, report.model_load_ms
    )?;
    let c = &report.ert_vs_dlib;
    writeln!(
        stdout,
        "image {}, {} boxes, {} rounds × {} fits per box per side, interleaved",
        report.image, report.boxes, c.rounds, c.iterations_per_round
    )?;
    let spread = |s: &Spread| {
        format!(
            "median {:.3} ms (quartiles {:.3}–{:.3}, min {:.3}, {} fits)",
            s.median, s.p25, s.p75, s.min, s.samples
        )
    };
    writeln!(stdout, "ERT per face (ours):   {}", spread(&c.ours_ms))?;
    match (&c.dlib_ms, &c.dlib_version) {
        (Some(d), Some(v)) => writeln!(stdout, "ERT per face (dlib {v}): {}", spread(d))?,
        _ => writeln!(stdout, "ERT per face (dlib):   {}", c.dlib_status)?,
    }
    if let Some(r) = &c.ratio_per_round {
        writeln!(stdout,
            "ratio ours / dlib, per round: median {:.3} (range {:.3}–{:.3} over {} rounds; goal ≤ 0.5)",
            r.median, r.min, r.max, r.samples
        )?;
    }
    writeln!(
        stdout,
        "tracking-mode frame 640×480 (grey + ERT + next box + pose + gates): {} (goal ≤ 3 ms)",
        fmt(&report.tracking_frame_640x480)
    )?;
    match &report.detectors_error {
        Some(e) => writeln!(stdout, "detectors: {e}")?,
        None => print_detector_timings(&mut stdout, &report.detectors_640x480)?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_argument_parses_and_rejects_bad_input() {
        let b = parse_box("10,20.5,100,120").unwrap();
        assert_eq!((b.x, b.y, b.width, b.height), (10.0, 20.5, 100.0, 120.0));
        for bad in [
            "",
            "1,2,3",
            "1,2,3,4,5",
            "a,b,c,d",
            "0,0,0,10",
            "0,0,inf,10",
            "0,0,NaN,5",
        ] {
            assert!(parse_box(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn timing_statistics() {
        let t = Timing::from_samples(vec![3.0, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!((t.min_ms, t.median_ms, t.runs), (1.0, 3.0, 4));
        assert!((t.mean_ms - 4.0).abs() < 1e-12);
        assert!(Timing::from_samples(Vec::new()).is_none());
    }
}
