//! `airway-booth landmarks` (68 points, head pose, gate metrics and timings for one image) and
//! `airway-booth bench vision` (ERT, tracking-mode frame and detector timings, with dlib's own
//! shape_predictor timed on the same model, image and boxes when Python's dlib is installed).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use image::{GrayImage, RgbImage};
use nalgebra::Point2;
use serde::Serialize;

use crate::cli::detect::{bench_detectors, print_detector_timings, DetectorTiming};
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
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{} ({}×{}), model {}",
        report.image, report.width, report.height, report.model
    );
    println!(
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
    );
    for (i, (p, r)) in report.points.iter().zip(&report.points_rounded).enumerate() {
        println!("{i:3}  {:8.2} {:8.2}   ({}, {})", p[0], p[1], r[0], r[1]);
    }
    if let Some(residual) = report.shape_residual {
        println!("shape residual vs mean face: {residual:.3}");
    }
    match (&report.pose, &report.pose_error) {
        (Some(p), _) => println!(
            "head pose: yaw {:.1}°, pitch {:.1}°, roll {:.1}° (fov {}°)",
            p.yaw_deg, p.pitch_deg, p.roll_deg, args.fov_deg
        ),
        (None, Some(e)) => println!("head pose: unavailable ({e})"),
        (None, None) => {}
    }
    match (&report.gates, &report.gates_error) {
        (Some(g), _) => {
            if let Some(f) = g.frontalness_deg {
                println!("frontalness: {f:.1}° from frontal");
            }
            println!(
                "inter-ocular {:.1} px, mouth opening {:.3}, eye openness R {:.3} L {:.3}",
                g.inter_ocular_px, g.mouth_opening, g.eye_openness_right, g.eye_openness_left
            );
        }
        (None, Some(e)) => println!("gate metrics: unavailable ({e})"),
        (None, None) => {}
    }
    let t = &report.timings_ms;
    println!(
        "timings: model load {:.0} ms, grayscale {:.3} ms, detection {}, landmarks {:.3} ms, pose+gates {:.3} ms",
        t.model_load,
        t.grayscale,
        t.detection.map_or("–".to_string(), |d| format!("{d:.2} ms")),
        t.landmarks,
        t.pose_and_gates
    );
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
    ert_per_face: Timing,
    dlib_per_face: Option<Timing>,
    dlib_status: String,
    /// Our median per-face time over dlib's (medians resist other load on the machine).
    ert_to_dlib_ratio: Option<f64>,
    tracking_frame_640x480: Timing,
    /// The detector engineer's detector benchmark (with OpenCV's time on the same cascade).
    detectors_640x480: Vec<DetectorTiming>,
    detectors_error: Option<String>,
}

#[derive(serde::Deserialize)]
struct DlibBenchOutput {
    per_face: Timing,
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

fn run_dlib(args: &BenchVisionArgs, image: &Path, rects: &[DlibRect]) -> Result<Timing, String> {
    if !args.dlib_script.is_file() {
        return Err(format!(
            "dlib bench script {} not found",
            args.dlib_script.display()
        ));
    }
    let boxes = serde_json::to_string(rects).map_err(|e| e.to_string())?;
    let output = Command::new(&args.python)
        .arg(&args.dlib_script)
        .arg("--model")
        .arg(&args.model)
        .arg("--image")
        .arg(image)
        .arg("--boxes")
        .arg(&boxes)
        .arg("--iterations")
        .arg(args.iterations.to_string())
        .output()
        .map_err(|e| format!("dlib not installed ({} cannot run: {e})", args.python))?;
    if output.status.code() == Some(3) {
        return Err("dlib not installed (python module `dlib` missing)".into());
    }
    if !output.status.success() {
        return Err(format!(
            "dlib bench failed: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        ));
    }
    serde_json::from_slice::<DlibBenchOutput>(&output.stdout)
        .map(|o| o.per_face)
        .map_err(|e| format!("unreadable dlib bench output: {e}"))
}

pub fn run_bench(args: &BenchVisionArgs) -> anyhow::Result<()> {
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

    let gray = dlib_gray(&rgb);
    let mut scratch = FitScratch::default();
    // Warm up caches and page in the model once before timing.
    for rect in &rects {
        model.fit_with(&gray, *rect, &mut scratch);
    }
    let ert_samples = time_each(&rects, args.iterations, |rect| {
        std::hint::black_box(model.fit_with(&gray, *rect, &mut scratch));
    });
    let ert_per_face = Timing::from_samples(ert_samples).context("no ERT timings")?;

    let (dlib_per_face, dlib_status) = match run_dlib(args, &image_path, &rects) {
        Ok(t) => (Some(t), "measured in the same run".to_string()),
        Err(status) => (None, status),
    };
    let ert_to_dlib_ratio = dlib_per_face
        .as_ref()
        .map(|d| ert_per_face.median_ms / d.median_ms);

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
        ert_per_face,
        dlib_per_face,
        dlib_status,
        ert_to_dlib_ratio,
        tracking_frame_640x480,
        detectors_640x480,
        detectors_error,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let fmt = |t: &Timing| {
        format!(
            "mean {:.3} ms, median {:.3} ms, min {:.3} ms ({} runs)",
            t.mean_ms, t.median_ms, t.min_ms, t.runs
        )
    };
    println!(
        "model {} (load {:.0} ms)",
        report.model, report.model_load_ms
    );
    println!(
        "image {}, {} boxes, {} iterations",
        report.image, report.boxes, args.iterations
    );
    println!("ERT per face (ours):   {}", fmt(&report.ert_per_face));
    match &report.dlib_per_face {
        Some(d) => println!("ERT per face (dlib):   {}", fmt(d)),
        None => println!("ERT per face (dlib):   {}", report.dlib_status),
    }
    if let Some(r) = report.ert_to_dlib_ratio {
        println!("ratio ours / dlib (median): {r:.3} (goal ≤ 0.5)");
    }
    println!(
        "tracking-mode frame 640×480 (grey + ERT + next box + pose + gates): {} (goal ≤ 3 ms)",
        fmt(&report.tracking_frame_640x480)
    );
    match &report.detectors_error {
        Some(e) => println!("detectors: {e}"),
        None => print_detector_timings(&report.detectors_640x480),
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
