//! The ERT landmarker against dlib's own `shape_predictor` on the committed goldens
//! (tests/data/vision/goldens/ert_dlib68.json, made by
//! tests/data/vision/scripts/make_goldens.py), the native format on the real 68-point model,
//! and the live pipeline's tracker on the golden face.
//!
//! Needs Debian's `libdlib-data` (/usr/share/dlib/shape_predictor_68_face_landmarks.dat).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use airway_booth::vision::detect::{DetectError, DlibRect, FaceBox, FaceDetector};
use airway_booth::vision::ert::{
    dlib_gray, FitScratch, FittedShape, ShapePredictor, DEFAULT_DLIB_MODEL_PATH,
};
use airway_booth::vision::pipeline::{FaceSource, FaceTracker, Frame, LivePipeline, TrackerConfig};
use image::{GrayImage, RgbImage};
use sha2::{Digest, Sha256};

fn goldens_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/vision/goldens")
}

fn dlib_model() -> &'static Arc<ShapePredictor> {
    static MODEL: OnceLock<Arc<ShapePredictor>> = OnceLock::new();
    MODEL.get_or_init(|| {
        let model = ShapePredictor::load(Path::new(DEFAULT_DLIB_MODEL_PATH))
            .unwrap_or_else(|e| panic!("{e} (install Debian's libdlib-data)"));
        Arc::new(model)
    })
}

#[derive(serde::Deserialize)]
struct Golden {
    model_sha256: String,
    source_image: String,
    cases: Vec<GoldenCase>,
}

#[derive(serde::Deserialize)]
struct GoldenCase {
    name: String,
    ops: Vec<serde_json::Value>,
    width: u32,
    height: u32,
    rgb_sha256: String,
    rect: DlibRect,
    parts: Vec<[i64; 2]>,
}

fn op_i64(op: &serde_json::Value, key: &str) -> i64 {
    op[key]
        .as_i64()
        .unwrap_or_else(|| panic!("golden op {op} lacks integer field {key}"))
}

/// The integer-only augmentations of make_goldens.py, step for step.
fn augment(source: &RgbImage, ops: &[serde_json::Value]) -> RgbImage {
    let mut img = source.clone();
    for op in ops {
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        img = match op["op"].as_str() {
            Some("mirror") => image::imageops::flip_horizontal(&img),
            Some("brightness") => {
                let (num, den) = (op_i64(op, "num"), op_i64(op, "den"));
                let mut out = img.clone();
                for v in out.iter_mut() {
                    *v = (i64::from(*v) * num / den).min(255) as u8;
                }
                out
            }
            Some("scale") => {
                let (num, den) = (op_i64(op, "num"), op_i64(op, "den"));
                let (nw, nh) = (w * num / den, h * num / den);
                RgbImage::from_fn(nw as u32, nh as u32, |x, y| {
                    let sx = i64::from(x) * den / num;
                    let sy = i64::from(y) * den / num;
                    *img.get_pixel(sx as u32, sy as u32)
                })
            }
            Some("rotate") => {
                let (c, s, hyp) = (op_i64(op, "c"), op_i64(op, "s"), op_i64(op, "h"));
                RgbImage::from_fn(w as u32, h as u32, |x, y| {
                    let dx = 2 * i64::from(x) + 1 - w;
                    let dy = 2 * i64::from(y) + 1 - h;
                    let sx = (c * dx - s * dy + w * hyp).div_euclid(2 * hyp);
                    let sy = (s * dx + c * dy + h * hyp).div_euclid(2 * hyp);
                    if (0..w).contains(&sx) && (0..h).contains(&sy) {
                        *img.get_pixel(sx as u32, sy as u32)
                    } else {
                        image::Rgb([0, 0, 0])
                    }
                })
            }
            Some("crop") => image::imageops::crop_imm(
                &img,
                op_i64(op, "x") as u32,
                op_i64(op, "y") as u32,
                op_i64(op, "w") as u32,
                op_i64(op, "h") as u32,
            )
            .to_image(),
            other => panic!("unknown golden op {other:?}"),
        };
    }
    img
}

fn hex_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Issue 4 acceptance: compared rounded to rounded, every point identical on at least 95% of
/// the golden faces and no point ever more than 1 px from dlib's.
#[test]
fn ert_reproduces_dlib_shape_predictor_on_goldens() {
    let dir = goldens_dir();
    let golden: Golden = serde_json::from_slice(
        &std::fs::read(dir.join("ert_dlib68.json")).expect("read ert_dlib68.json"),
    )
    .expect("parse ert_dlib68.json");
    let model_bytes = std::fs::read(DEFAULT_DLIB_MODEL_PATH).expect("read the dlib model");
    assert_eq!(
        hex_sha256(&model_bytes),
        golden.model_sha256,
        "{DEFAULT_DLIB_MODEL_PATH} is not the model the goldens were made with"
    );
    let source = image::open(dir.join(&golden.source_image))
        .expect("open golden source image")
        .to_rgb8();
    assert!(
        golden.cases.len() >= 20,
        "issue 4 asks for at least 20 cases"
    );

    let model = dlib_model();
    let mut identical_faces = 0;
    let mut worst = 0i64;
    let mut report = Vec::new();
    for case in &golden.cases {
        let rgb = augment(&source, &case.ops);
        assert_eq!(
            (rgb.width(), rgb.height()),
            (case.width, case.height),
            "{}",
            case.name
        );
        assert_eq!(
            hex_sha256(rgb.as_raw()),
            case.rgb_sha256,
            "{}: augmented pixels differ",
            case.name
        );
        let fit = model.fit(&dlib_gray(&rgb), case.rect);
        let ours = fit.rounded();
        assert_eq!(ours.len(), case.parts.len(), "{}", case.name);
        let max_diff = ours
            .iter()
            .zip(&case.parts)
            .map(|(a, b)| (a[0] - b[0]).abs().max((a[1] - b[1]).abs()))
            .max()
            .unwrap_or(0);
        worst = worst.max(max_diff);
        if max_diff == 0 {
            identical_faces += 1;
        } else {
            report.push(format!("{}: max {max_diff} px", case.name));
        }
    }
    let n = golden.cases.len();
    eprintln!("ERT vs dlib: {identical_faces}/{n} faces identical, worst {worst} px {report:?}");
    assert!(worst <= 1, "a point is {worst} px from dlib's: {report:?}");
    assert!(
        identical_faces * 100 >= 95 * n,
        "only {identical_faces}/{n} faces identical: {report:?}"
    );
}

/// dlib's file decodes and re-encodes byte for byte, and survives the native format unchanged.
#[test]
fn dlib_model_round_trips_through_both_formats() {
    let model = dlib_model();
    assert_eq!(model.num_parts(), 68);
    assert_eq!(model.num_cascades(), 15);
    assert_eq!(model.num_trees(), 15 * 500);
    let original = std::fs::read(DEFAULT_DLIB_MODEL_PATH).expect("read the dlib model");
    assert!(
        model.to_dlib_bytes() == original,
        "re-encoded dlib bytes differ"
    );

    let native = model.to_native_bytes();
    let back = ShapePredictor::from_native_bytes(&native).expect("decode native");
    assert!(back == **model, "native round trip changed the model");
}

fn golden_original() -> (RgbImage, DlibRect) {
    let dir = goldens_dir();
    let golden: Golden =
        serde_json::from_slice(&std::fs::read(dir.join("ert_dlib68.json")).unwrap()).unwrap();
    let case = golden
        .cases
        .iter()
        .find(|c| c.name == "original")
        .expect("golden case 'original'");
    let image = image::open(dir.join(&golden.source_image))
        .unwrap()
        .to_rgb8();
    (image, case.rect)
}

/// The fits of the golden faces look like faces by the tracker's own criteria, so tracking
/// keeps them: residual under the degradation threshold, sampled contrast above the flat limit.
#[test]
fn real_face_fits_pass_the_tracking_checks() {
    let dir = goldens_dir();
    let golden: Golden =
        serde_json::from_slice(&std::fs::read(dir.join("ert_dlib68.json")).unwrap()).unwrap();
    let source = image::open(dir.join(&golden.source_image))
        .unwrap()
        .to_rgb8();
    let config = TrackerConfig::default();
    let model = dlib_model();
    let mut worst_residual: f64 = 0.0;
    let mut lowest_contrast = f64::INFINITY;
    for case in &golden.cases {
        let gray = dlib_gray(&augment(&source, &case.ops));
        let mut scratch = FitScratch::default();
        let fit = model.fit_with(&gray, case.rect, &mut scratch);
        worst_residual = worst_residual.max(model.shape_residual(&fit).unwrap());
        lowest_contrast = lowest_contrast.min(scratch.sampled_contrast());
    }
    eprintln!(
        "golden fits: worst residual {worst_residual:.4}, lowest contrast {lowest_contrast:.1}"
    );
    assert!(
        worst_residual < config.max_shape_residual,
        "{worst_residual}"
    );
    assert!(
        lowest_contrast > config.min_sampled_contrast,
        "{lowest_contrast}"
    );
}

/// Test double for the detector dependency: reports `face` on any frame with texture (grey-level
/// spread), nothing on flat frames, and counts its calls.
struct FaceWhereTextured {
    face: FaceBox,
    calls: Arc<AtomicUsize>,
}

impl FaceDetector for FaceWhereTextured {
    fn detect(&self, image: &GrayImage) -> Result<Vec<FaceBox>, DetectError> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        let (lo, hi) = image
            .pixels()
            .fold((255u8, 0u8), |(lo, hi), p| (lo.min(p.0[0]), hi.max(p.0[0])));
        Ok(if hi - lo > 20 {
            vec![self.face]
        } else {
            Vec::new()
        })
    }
}

fn tracker(face: DlibRect, config: TrackerConfig) -> (FaceTracker, Arc<AtomicUsize>) {
    let calls = Arc::new(AtomicUsize::new(0));
    let detector = FaceWhereTextured {
        face: FaceBox::from_dlib_rect(face, 1.0),
        calls: Arc::clone(&calls),
    };
    let model = Arc::clone(dlib_model());
    (FaceTracker::new(Box::new(detector), model, config), calls)
}

fn max_point_distance(a: &FittedShape, b: &FittedShape) -> f64 {
    a.points
        .iter()
        .zip(&b.points)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

fn eye_distance(s: &FittedShape) -> f64 {
    let centre = |r: std::ops::Range<usize>| {
        let n = r.len() as f64;
        let (x, y) = r.fold((0.0, 0.0), |(x, y), i| {
            (x + s.points[i][0], y + s.points[i][1])
        });
        (x / n, y / n)
    };
    let (l, r) = (centre(36..42), centre(42..48));
    (l.0 - r.0).hypot(l.1 - r.1)
}

/// On a still face the tracker detects on frames 0, N, 2N… and tracks in between, and the
/// tracked shape stays within 5% of the inter-ocular distance of the detected one (about the
/// ERT's own error on 300-W, so tracking adds no visible jitter).
#[test]
fn tracker_redetects_every_n_frames_on_a_still_face() {
    let (image, rect) = golden_original();
    let gray = dlib_gray(&image);
    let config = TrackerConfig {
        redetect_every: 5,
        ..TrackerConfig::default()
    };
    let (mut tracker, calls) = tracker(rect, config);
    let mut detected_on = Vec::new();
    let first = tracker.step(&gray).unwrap().face.expect("face on frame 0");
    let iod = eye_distance(&first.shape);
    for frame in 1..12 {
        let step = tracker.step(&gray).unwrap();
        let face = step.face.expect("face on a still frame");
        if step.detection_ran {
            detected_on.push(frame);
            assert_eq!(face.source, FaceSource::Detected);
        } else {
            assert_eq!(face.source, FaceSource::Tracked);
        }
        let drift = max_point_distance(&face.shape, &first.shape);
        assert!(
            drift <= 0.05 * iod,
            "frame {frame}: {drift:.2} px of {iod:.1} px IOD"
        );
    }
    assert_eq!(detected_on, vec![5, 10]);
    assert_eq!(calls.load(Ordering::SeqCst), 3);
}

/// A face moving 6 px per frame is followed without the detector: each tracked shape's
/// centroid moves by the image shift within 1.5 px.
#[test]
fn tracker_follows_a_moving_face() {
    let (face, rect) = golden_original();
    let frame_at = |shift: i64| {
        let mut frame = RgbImage::from_pixel(520, 360, image::Rgb([100, 100, 100]));
        image::imageops::overlay(&mut frame, &face, shift, 20);
        dlib_gray(&frame)
    };
    let start = DlibRect {
        top: rect.top + 20,
        bottom: rect.bottom + 20,
        ..rect
    };
    let config = TrackerConfig {
        redetect_every: 1000,
        ..TrackerConfig::default()
    };
    let (mut tracker, calls) = tracker(start, config);
    let centroid = |s: &FittedShape| {
        let n = s.points.len() as f64;
        let (x, y) = s
            .points
            .iter()
            .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        (x / n, y / n)
    };
    let mut previous = centroid(&tracker.step(&frame_at(0)).unwrap().face.unwrap().shape);
    for k in 1..=12 {
        let step = tracker.step(&frame_at(6 * k)).unwrap();
        assert!(!step.detection_ran, "frame {k} needed the detector");
        let c = centroid(&step.face.unwrap().shape);
        assert!(
            (c.0 - previous.0 - 6.0).abs() <= 1.5 && (c.1 - previous.1).abs() <= 1.5,
            "frame {k}: centroid moved by ({:.2}, {:.2})",
            c.0 - previous.0,
            c.1 - previous.1
        );
        previous = c;
    }
    assert_eq!(calls.load(Ordering::SeqCst), 1);
}

/// When the face leaves (a flat frame), the very next result has no face, and the tracker
/// keeps asking the detector until a face is back.
#[test]
fn tracker_drops_a_lost_face_at_once() {
    let (image, rect) = golden_original();
    let gray = dlib_gray(&image);
    let flat = GrayImage::from_pixel(gray.width(), gray.height(), image::Luma([90]));
    let (mut tracker, calls) = tracker(rect, TrackerConfig::default());
    assert!(tracker.step(&gray).unwrap().face.is_some());
    assert!(tracker.step(&gray).unwrap().face.is_some());
    for _ in 0..3 {
        let step = tracker.step(&flat).unwrap();
        assert!(step.face.is_none() && step.detection_ran);
    }
    let back = tracker.step(&gray).unwrap();
    assert_eq!(back.face.map(|f| f.source), Some(FaceSource::Detected));
    assert_eq!(calls.load(Ordering::SeqCst), 5);
}

/// The worker thread processes frames from the channel and publishes results with timings.
#[test]
fn live_pipeline_publishes_the_latest_result() {
    let (image, rect) = golden_original();
    let (tracker, _) = tracker(rect, TrackerConfig::default());
    let (sender, frames) = crossbeam_channel::unbounded();
    let pipeline = LivePipeline::spawn("ert-test", tracker, frames).unwrap();
    let mut last_index = None;
    for _ in 0..3 {
        sender
            .send(Frame {
                image: image.clone(),
                captured_at: Instant::now(),
            })
            .unwrap();
        let result = pipeline
            .wait_for_result(last_index, Duration::from_secs(30))
            .expect("a result within 30 s");
        let face = result.face.as_ref().expect("face found");
        assert_eq!(face.shape.points.len(), 68);
        assert!(result.timings.total >= result.timings.landmarks);
        assert!(result.timings.landmarks > Duration::ZERO);
        assert_eq!(
            (result.width, result.height),
            (image.width(), image.height())
        );
        last_index = Some(result.frame_index);
    }
    assert_eq!(last_index, Some(2));
    drop(sender);
    pipeline.join().unwrap();
}

/// `airway-booth landmarks IMAGE --box … --json` end to end: dlib's parts for the golden box,
/// plus a head pose and gate metrics for the 68 points.
#[test]
fn landmarks_command_prints_dlib_parts_pose_and_gates() {
    let dir = goldens_dir();
    let golden: Golden =
        serde_json::from_slice(&std::fs::read(dir.join("ert_dlib68.json")).unwrap()).unwrap();
    let case = golden.cases.iter().find(|c| c.name == "original").unwrap();
    let r = case.rect;
    let face_box = format!(
        "{},{},{},{}",
        r.left,
        r.top,
        r.right - r.left + 1,
        r.bottom - r.top + 1
    );
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .arg("landmarks")
        .arg(dir.join(&golden.source_image))
        .args(["--box", &face_box, "--json"])
        .output()
        .expect("run airway-booth");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON report");
    let parts: Vec<[i64; 2]> = serde_json::from_value(report["points_rounded"].clone()).unwrap();
    assert_eq!(parts, case.parts);
    assert_eq!(report["rect"]["left"], r.left);
    // The astronaut looks almost straight at the camera: within 15° of frontal.
    let frontalness = report["gates"]["frontalness_deg"]
        .as_f64()
        .expect("frontalness");
    assert!(frontalness < 15.0, "{frontalness}");
    assert!(report["pose"]["yaw_deg"].is_f64());

    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .args(["landmarks", "/nonexistent/face.png"])
        .output()
        .expect("run airway-booth");
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/face.png"));
}
