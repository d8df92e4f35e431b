//! Face detectors against OpenCV's own `CascadeClassifier::detectMultiScale2` on the committed
//! goldens (tests/data/vision/opencv_haar_goldens.json, made by
//! tests/data/vision/scripts/opencv_haar_goldens.py): same cascade file, same parameters, same
//! pixels. Issue 4's criterion is IoU ≥ 0.9 for every face OpenCV finds; the scan replicates
//! OpenCV's arithmetic, so the raw (ungrouped) hits are also required to be identical.
//!
//! Needs Debian's `opencv-data` (/usr/share/opencv4/haarcascades/).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use airway_booth::vision::detect::{FaceBox, FaceDetector};
use airway_booth::vision::haar::{HaarCascade, HaarDetector, HaarParams, Mirroring, PixelRect};
use airway_booth::vision::seeta::{SeetaDetector, SeetaParams};
use image::GrayImage;
use sha2::{Digest, Sha256};

const CASCADE_DIR: &str = "/usr/share/opencv4/haarcascades";

#[derive(serde::Deserialize)]
struct Goldens {
    cases: Vec<Case>,
}

#[derive(serde::Deserialize, Clone)]
struct Case {
    name: String,
    source: String,
    steps: Vec<Vec<serde_json::Value>>,
    width: u32,
    height: u32,
    sha256: String,
    cascade: String,
    params: Params,
    opencv: Vec<OpenCvBox>,
}

#[derive(serde::Deserialize, Clone, Copy)]
struct Params {
    scale_factor: f64,
    min_neighbors: u32,
    min_size: [u32; 2],
    max_size: [u32; 2],
}

#[derive(serde::Deserialize, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct OpenCvBox {
    x: i32,
    y: i32,
    width: i32,
    height: i32,
    neighbors: u32,
}

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/vision")
}

fn goldens() -> &'static [Case] {
    static GOLDENS: OnceLock<Vec<Case>> = OnceLock::new();
    GOLDENS.get_or_init(|| {
        let path = data_dir().join("opencv_haar_goldens.json");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let goldens: Goldens =
            serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        goldens.cases
    })
}

fn case(name: &str) -> &'static Case {
    goldens()
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no golden case {name:?}"))
}

fn cascade(file: &str) -> HaarCascade {
    static CACHE: OnceLock<std::sync::Mutex<BTreeMap<String, HaarCascade>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    let mut cache = cache.lock().unwrap_or_else(|p| p.into_inner());
    cache
        .entry(file.to_string())
        .or_insert_with(|| {
            HaarCascade::load(&Path::new(CASCADE_DIR).join(file))
                .unwrap_or_else(|e| panic!("{e} (install Debian's opencv-data)"))
        })
        .clone()
}

fn step_number(value: &serde_json::Value) -> i64 {
    value
        .as_i64()
        .unwrap_or_else(|| panic!("step argument {value} is not an integer"))
}

/// Rebuilds a golden's frame with the script's integer-only operations.
fn frame(case: &Case) -> GrayImage {
    let path = data_dir().join(&case.source);
    let mut img = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8();
    for step in &case.steps {
        let op = step[0].as_str().expect("step name");
        let args: Vec<i64> = step[1..].iter().map(step_number).collect();
        img = match op {
            "mirror" => image::imageops::flip_horizontal(&img),
            "scale" => {
                let (num, den) = (args[0] as u32, args[1] as u32);
                let (w, h) = (img.width() * num / den, img.height() * num / den);
                GrayImage::from_fn(w, h, |x, y| *img.get_pixel(x * den / num, y * den / num))
            }
            "canvas" => {
                let (w, h, fill, dx, dy) = (
                    args[0] as u32,
                    args[1] as u32,
                    args[2] as u8,
                    args[3],
                    args[4],
                );
                GrayImage::from_fn(w, h, |x, y| {
                    let (sx, sy) = (i64::from(x) - dx, i64::from(y) - dy);
                    if sx >= 0
                        && sy >= 0
                        && sx < i64::from(img.width())
                        && sy < i64::from(img.height())
                    {
                        *img.get_pixel(sx as u32, sy as u32)
                    } else {
                        image::Luma([fill])
                    }
                })
            }
            other => panic!("unknown step {other}"),
        };
    }
    assert_eq!(
        (img.width(), img.height()),
        (case.width, case.height),
        "{}",
        case.name
    );
    let digest = Sha256::digest(img.as_raw());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(
        hex, case.sha256,
        "{}: rebuilt frame differs from the one OpenCV saw",
        case.name
    );
    img
}

fn haar_params(p: Params) -> HaarParams {
    HaarParams {
        scale_factor: p.scale_factor,
        min_neighbors: p.min_neighbors,
        min_size: (p.min_size[0], p.min_size[1]),
        max_size: (p.max_size != [0, 0]).then_some((p.max_size[0], p.max_size[1])),
    }
}

fn ours(case: &Case, mirroring: Mirroring) -> Vec<OpenCvBox> {
    let detector = HaarDetector::new(cascade(&case.cascade), haar_params(case.params), mirroring)
        .unwrap_or_else(|e| panic!("{}: {e}", case.name));
    let mut found: Vec<OpenCvBox> = detector
        .detect_with_neighbors(&frame(case))
        .unwrap_or_else(|e| panic!("{}: {e}", case.name))
        .into_iter()
        .map(|(r, n)| OpenCvBox {
            x: r.x,
            y: r.y,
            width: r.width,
            height: r.height,
            neighbors: n,
        })
        .collect();
    found.sort();
    found
}

fn iou(a: &OpenCvBox, b: &OpenCvBox) -> f32 {
    let fa = FaceBox::new(a.x as f32, a.y as f32, a.width as f32, a.height as f32, 0.0);
    fa.iou(&FaceBox::new(
        b.x as f32,
        b.y as f32,
        b.width as f32,
        b.height as f32,
        0.0,
    ))
}

#[test]
fn haar_boxes_match_opencv_on_every_golden() {
    let mut compared = 0;
    for case in goldens() {
        let found = ours(case, Mirroring::AsTrained);
        // Issue 4's criterion: every OpenCV face has one of ours with IoU ≥ 0.9, and no extras.
        assert_eq!(
            found.len(),
            case.opencv.len(),
            "{}: we found {found:?}, OpenCV {:?}",
            case.name,
            case.opencv
        );
        for reference in &case.opencv {
            let best = found
                .iter()
                .map(|f| iou(f, reference))
                .fold(0.0f32, f32::max);
            assert!(
                best >= 0.9,
                "{}: OpenCV box {reference:?} best IoU {best} among {found:?}",
                case.name
            );
        }
        // Stronger: the scan replicates OpenCV's arithmetic, so boxes and neighbour counts are
        // identical — including the ungrouped hits of the `raw hits` cases, which expose every
        // window decision (pyramid pixels, integral sums, variance normalisation, stage sums).
        let mut expected = case.opencv.clone();
        expected.sort();
        assert_eq!(found, expected, "{}", case.name);
        compared += case.opencv.len();
    }
    assert!(
        compared >= 100,
        "the goldens hold {compared} OpenCV boxes; expected the full set"
    );
}

#[test]
fn tilted_feature_cascade_is_exercised_and_goldens_cover_faces_and_non_faces() {
    assert!(cascade("haarcascade_frontalcatface_extended.xml").has_tilted_features());
    assert!(!cascade("haarcascade_frontalface_alt2.xml").is_stump_based());
    assert!(cascade("haarcascade_profileface.xml").is_stump_based());
    // The general tree walk (three-split trees) and two-split trees of another shape.
    let three_split = cascade("haarcascade_eye_tree_eyeglasses.xml");
    assert!(three_split
        .stages
        .iter()
        .flat_map(|s| &s.trees)
        .all(|t| t.nodes.len() == 3));
    assert!(!case("astronaut eyes three-split trees raw hits")
        .opencv
        .is_empty());
    assert_eq!(case("astronaut eyes three-split trees").opencv.len(), 2);
    assert!(!case("astronaut left eye two-split trees raw hits")
        .opencv
        .is_empty());
    assert!(!case("chelsea tilted cat cascade").opencv.is_empty());
    assert!(case("coffee no face").opencv.is_empty());
    assert!(case("uniform grey").opencv.is_empty());
    assert_eq!(case("astronaut vga shifted").opencv.len(), 1);
}

#[test]
fn shifting_the_frame_shifts_the_face_box() {
    // The astronaut pasted at (100, −40) and at (37, −13): OpenCV's pyramid rounds differently,
    // but the face must move with the image to within the 2-pixel scan step (scaled by the
    // pyramid level, ≈ 5 pixels at this face size).
    let a = ours(case("astronaut vga shifted"), Mirroring::AsTrained)[0];
    let b = ours(case("astronaut vga shifted odd"), Mirroring::AsTrained)[0];
    let (dx, dy) = ((a.x - b.x) - (100 - 37), (a.y - b.y) - (-40 + 13));
    assert!(
        dx.abs() <= 6 && dy.abs() <= 6,
        "box moved by ({}, {}) instead of (63, −27)",
        a.x - b.x,
        a.y - b.y
    );
}

#[test]
fn profile_detector_finds_both_facing_directions() {
    let plain = case("camera profile vga");
    let mirrored = case("camera profile vga mirrored");
    let width = plain.width as i32;
    let back: Vec<OpenCvBox> = mirrored
        .opencv
        .iter()
        .map(|b| OpenCvBox {
            x: width - b.x - b.width,
            ..*b
        })
        .collect();
    // The mirrored pass run by the detector equals OpenCV on the mirrored frame, mapped back.
    assert_eq!(ours(plain, Mirroring::Mirrored), back);
    // Both passes find the same profile face; the merged result keeps the better-supported box.
    let both = ours(plain, Mirroring::BothSides);
    assert_eq!(both.len(), 1, "{both:?}");
    let (as_trained, other_side) = (plain.opencv[0], back[0]);
    let expected = if as_trained.neighbors >= other_side.neighbors {
        as_trained
    } else {
        other_side
    };
    assert_eq!(both[0], expected);
}

#[test]
fn face_detector_trait_orders_boxes_and_reports_neighbor_scores() {
    let case = case("astronaut vga 3/4");
    let detector = HaarDetector::new(
        cascade(&case.cascade),
        haar_params(case.params),
        Mirroring::AsTrained,
    )
    .expect("valid parameters");
    let boxes = detector.detect(&frame(case)).expect("detects");
    assert_eq!(boxes.len(), 1);
    let reference = case.opencv[0];
    assert_eq!(boxes[0].score, reference.neighbors as f32);
    assert_eq!(
        PixelRect {
            x: boxes[0].x as i32,
            y: boxes[0].y as i32,
            width: boxes[0].width as i32,
            height: boxes[0].height as i32
        },
        PixelRect {
            x: reference.x,
            y: reference.y,
            width: reference.width,
            height: reference.height
        }
    );
}

#[test]
fn seeta_finds_the_faces_opencv_finds_and_nothing_in_faceless_frames() {
    let detector = SeetaDetector::new(SeetaParams::default()).expect("embedded model");
    // SeetaFace and Viola-Jones draw their boxes with different margins around the same face,
    // so agreement is judged with the PASCAL VOC criterion for "same object" (IoU ≥ 0.5).
    for name in [
        "astronaut",
        "astronaut vga shifted",
        "astronaut vga 3/4",
        "astronaut vga 5/4",
        "astronaut mirrored",
    ] {
        let case = case(name);
        let found = detector.detect(&frame(case)).expect("detects");
        let reference = case.opencv[0];
        let reference = FaceBox::new(
            reference.x as f32,
            reference.y as f32,
            reference.width as f32,
            reference.height as f32,
            0.0,
        );
        assert!(!found.is_empty(), "{name}: SeetaFace found no face");
        assert!(
            found[0].iou(&reference) >= 0.5,
            "{name}: SeetaFace {:?} vs OpenCV {reference:?}",
            found[0]
        );
        assert_eq!(
            found.len(),
            1,
            "{name}: one face in the frame, SeetaFace found {found:?}"
        );
    }
    for name in ["coffee no face", "uniform grey"] {
        assert!(
            detector
                .detect(&frame(case(name)))
                .expect("detects")
                .is_empty(),
            "{name}"
        );
    }
    // A minimum face size shrinks the frame first; the ~100-pixel face is still found, in
    // full-frame coordinates.
    let shrinking = SeetaDetector::new(SeetaParams {
        min_face_size: 80,
        ..SeetaParams::default()
    })
    .expect("valid parameters");
    let case = case("astronaut vga shifted");
    let r = case.opencv[0];
    let reference = FaceBox::new(r.x as f32, r.y as f32, r.width as f32, r.height as f32, 0.0);
    let found = shrinking.detect(&frame(case)).expect("detects");
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(
        found[0].iou(&reference) >= 0.5,
        "{:?} vs OpenCV {reference:?}",
        found[0]
    );
}

#[derive(clap::Parser)]
struct DetectCli {
    #[command(flatten)]
    args: airway_booth::cli::detect::DetectArgs,
}

fn parse_detect(argv: &[&str]) -> airway_booth::cli::detect::DetectArgs {
    use clap::Parser;
    DetectCli::try_parse_from(std::iter::once("detect").chain(argv.iter().copied()))
        .unwrap_or_else(|e| panic!("{e}"))
        .args
}

#[test]
fn detect_command_finds_the_golden_face_and_names_unreadable_files() {
    use airway_booth::cli::detect::detect_report;
    use clap::Parser;
    let image = data_dir().join("opencv_astronaut_gray.png");
    let image = image.to_str().expect("UTF-8 path");
    let report = detect_report(&parse_detect(&[
        image,
        "--detector",
        "haar-frontal",
        "--json",
    ]))
    .expect("detects");
    let reference = case("astronaut").opencv[0];
    assert_eq!(report.boxes.len(), 1);
    assert_eq!(
        (
            report.boxes[0].x,
            report.boxes[0].y,
            report.boxes[0].width,
            report.boxes[0].score
        ),
        (
            reference.x as f32,
            reference.y as f32,
            reference.width as f32,
            reference.neighbors as f32
        )
    );
    let seeta = detect_report(&parse_detect(&[image])).expect("default detector runs");
    assert_eq!(
        seeta.boxes.len(),
        1,
        "SeetaFace is the default detector and finds the face"
    );

    let error = detect_report(&parse_detect(&["/nonexistent/face.png"])).expect_err("missing file");
    assert!(
        format!("{error:#}").contains("/nonexistent/face.png"),
        "{error:#}"
    );
    let error = detect_report(&parse_detect(&[
        image,
        "--detector",
        "haar-frontal",
        "--cascade",
        image,
    ]))
    .expect_err("a PNG is not a cascade");
    assert!(
        format!("{error:#}").contains("opencv_astronaut_gray.png"),
        "{error:#}"
    );
    assert!(DetectCli::try_parse_from(["detect", image, "--detector", "hog"]).is_err());
}

#[test]
fn truncated_stock_cascades_are_rejected_with_the_file_named() {
    let full = std::fs::read(Path::new(CASCADE_DIR).join("haarcascade_frontalface_alt2.xml"))
        .expect("Debian's opencv-data is installed");
    let dir = tempfile::tempdir().expect("temporary directory");
    let path = dir.path().join("truncated_alt2.xml");
    for fraction in [0.0, 0.01, 0.2, 0.5, 0.9, 0.999] {
        let cut = (full.len() as f64 * fraction) as usize;
        std::fs::write(&path, &full[..cut]).expect("write truncated copy");
        let error = HaarCascade::load(&path).expect_err("a truncated cascade is invalid");
        assert!(error.to_string().contains("truncated_alt2.xml"), "{error}");
    }
}
