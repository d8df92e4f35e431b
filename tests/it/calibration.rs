//! Booth calibration (issue 14) on rendered chessboard views with known intrinsics and
//! distortion: corner detection, sub-pixel refinement, the solve, rejection of bad views,
//! coverage, stereo extrinsics; and the peer comparison with OpenCV's findChessboardCorners +
//! cornerSubPix + calibrateCamera on the same committed images
//! (`tests/data/calibration/opencv_reference.py` made `opencv_reference.json`).

use std::path::PathBuf;

use airway_booth::capture::calibration::render::{render_board, true_corners, RenderOptions};
use airway_booth::capture::calibration::{
    calibrate_camera, calibrate_stereo, find_chessboard_corners, Board, CalibrationError,
    CalibrationOptions, CameraModel, Coverage, DetectOptions, Distortion, GreyImage, Pose,
};
use nalgebra::{Point2, Rotation3, Vector3};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/calibration")
}

/// The camera the fixture views are rendered through (a 640×480 webcam, barrel distortion).
pub fn truth_camera() -> CameraModel {
    CameraModel {
        width: 640,
        height: 480,
        fx: 610.0,
        fy: 604.0,
        cx: 327.4,
        cy: 236.1,
        distortion: Distortion {
            k1: -0.21,
            k2: 0.07,
            p1: 0.0012,
            p2: -0.0009,
            k3: -0.008,
        },
    }
}

pub fn board() -> Board {
    Board::new(9, 6, 25.0).unwrap()
}

/// Board → camera pose from Euler angles (degrees) and the board centre in the camera (mm).
fn pose(rx: f64, ry: f64, rz: f64, centre: [f64; 3]) -> Pose {
    let b = board();
    let r = Rotation3::from_euler_angles(rx.to_radians(), ry.to_radians(), rz.to_radians());
    let mid = Vector3::new(
        (b.cols - 1) as f64 * b.square_mm / 2.0,
        (b.rows - 1) as f64 * b.square_mm / 2.0,
        0.0,
    );
    let t = Vector3::from(centre) - r * mid;
    Pose::from_rotation(&r, &t)
}

/// The twelve fixture poses: frontal, turned both ways about both axes, spread over the image.
pub fn fixture_poses() -> Vec<Pose> {
    [
        (0.0, 0.0, 0.0, [0.0, 0.0, 450.0]),
        (20.0, 0.0, 5.0, [-90.0, -60.0, 480.0]),
        (-20.0, 10.0, -5.0, [90.0, -60.0, 480.0]),
        (15.0, -25.0, 0.0, [-90.0, 60.0, 460.0]),
        (-15.0, 25.0, 3.0, [90.0, 60.0, 460.0]),
        (0.0, 35.0, 0.0, [0.0, 0.0, 500.0]),
        (30.0, 0.0, 0.0, [0.0, -20.0, 500.0]),
        (-30.0, -10.0, 10.0, [0.0, 20.0, 520.0]),
        (10.0, 20.0, 30.0, [-60.0, 0.0, 420.0]),
        (0.0, -35.0, -20.0, [60.0, 10.0, 430.0]),
        (25.0, 25.0, 0.0, [-20.0, -70.0, 550.0]),
        (-25.0, -20.0, 0.0, [30.0, 70.0, 540.0]),
    ]
    .iter()
    .map(|&(rx, ry, rz, c)| pose(rx, ry, rz, c))
    .collect()
}

fn fixture_path(k: usize) -> PathBuf {
    data_dir().join(format!("views/view_{k:02}.png"))
}

/// The committed views are exactly what the renderer makes (so the OpenCV reference was run on
/// images of known truth); `AIRWAY_BOOTH_WRITE_CALIBRATION_VIEWS=1` rewrites them.
#[test]
fn committed_views_are_the_rendered_fixture() {
    let cam = truth_camera();
    let write = std::env::var_os("AIRWAY_BOOTH_WRITE_CALIBRATION_VIEWS").is_some();
    for (k, p) in fixture_poses().iter().enumerate() {
        for c in true_corners(&cam, &board(), p) {
            assert!(
                c.x > 20.0 && c.y > 20.0 && c.x < 620.0 && c.y < 460.0,
                "view {k}: corner {c} near the border"
            );
        }
        let img = render_board(&cam, &board(), p, &RenderOptions::default());
        if write {
            img.to_luma8().save(fixture_path(k)).unwrap();
        }
        let committed = GreyImage::open(&fixture_path(k)).unwrap();
        let worst = img
            .data
            .iter()
            .zip(&committed.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 1.0,
            "view {k} differs from the committed image by {worst} grey levels"
        );
    }
}

fn fixture_views() -> Vec<GreyImage> {
    (0..fixture_poses().len())
        .map(|k| GreyImage::open(&fixture_path(k)).unwrap())
        .collect()
}

/// Largest distance from each detected corner to the true one, in board order.
fn worst_error(found: &[Point2<f64>], truth: &[Point2<f64>]) -> f64 {
    found
        .iter()
        .zip(truth)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max)
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (a - b).abs() / b.abs()
}

/// Detection on the fixture finds every corner, in board order, within 0.2 px of the truth
/// (anti-aliased, blurred render through the distortion: the gradient-orthogonality estimate
/// is biased by up to about a tenth of a pixel on these junctions, OpenCV's alike — its
/// reprojection RMS on view 0 is 0.07 px), and the solve recovers the rendering camera: focal lengths and
/// principal point within 0.5 %, distortion close enough that every pixel the views cover maps
/// within 0.3 px of where the true camera maps it (the corners themselves carry up to 0.2 px of
/// estimator bias, which the fitted camera absorbs; OpenCV's fit is the same to 0.001 %).
#[test]
fn rendered_views_calibrate_to_the_true_camera() {
    let cam = truth_camera();
    let b = board();
    let mut views = Vec::new();
    for (k, (img, p)) in fixture_views().iter().zip(fixture_poses()).enumerate() {
        let found = find_chessboard_corners(img, &b, &DetectOptions::default())
            .unwrap_or_else(|e| panic!("view {k}: {e}"));
        let err = worst_error(&found, &true_corners(&cam, &b, &p));
        assert!(err < 0.2, "view {k}: worst corner error {err} px");
        views.push(found);
    }
    let cal = calibrate_camera(&b, &views, 640, 480, &CalibrationOptions::default()).unwrap();
    let c = cal.camera;
    for (name, got, want) in [
        ("fx", c.fx, cam.fx),
        ("fy", c.fy, cam.fy),
        ("cx", c.cx, cam.cx),
        ("cy", c.cy, cam.cy),
    ] {
        assert!(pct(got, want) < 0.5, "{name} = {got}, truth {want}");
    }
    assert_eq!(cal.views_used(), 12);
    assert!(cal.rms_px < 0.1, "RMS {}", cal.rms_px);
    // Where the views put corners, the fitted and the true camera send each pixel's ray to
    // the same place (outside them the distortion polynomial is extrapolated).
    let mut worst = 0.0f64;
    for p in fixture_poses() {
        for t in true_corners(&cam, &b, &p) {
            let (x, y) = cam.normalise(t.x, t.y);
            let q = c.project(&nalgebra::Point3::new(x, y, 1.0));
            worst = worst.max((q - t).norm());
        }
    }
    assert!(
        worst < 0.3,
        "fitted camera maps a pixel {worst} px away from the true one"
    );
}

#[derive(serde::Deserialize)]
struct Reference {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    distortion: Vec<f64>,
    rms_px: f64,
    views: Vec<ReferenceView>,
}

#[derive(serde::Deserialize)]
struct ReferenceView {
    file: String,
    found: bool,
    corners: Option<Vec<[f64; 2]>>,
    rms_px: Option<f64>,
}

/// The peer goals of issue 14 against OpenCV 4 on the same images: corners within 0.05 px of
/// OpenCV's (matched by position: OpenCV may number a view from the opposite end), intrinsics
/// within 0.5 %, total RMS within 0.02 px.
#[test]
fn corners_intrinsics_and_rms_match_opencv() {
    let text = std::fs::read_to_string(data_dir().join("opencv_reference.json")).unwrap();
    let reference: Reference = serde_json::from_str(&text).unwrap();
    let b = board();
    let mut views = Vec::new();
    let mut worst = 0.0f64;
    let mut sum = 0.0;
    let mut count = 0;
    for rv in &reference.views {
        assert!(rv.found, "OpenCV found no board in {}", rv.file);
        let img = GreyImage::open(&data_dir().join("views").join(&rv.file)).unwrap();
        let found = find_chessboard_corners(&img, &b, &DetectOptions::default()).unwrap();
        let theirs = rv.corners.as_ref().unwrap();
        assert_eq!(theirs.len(), found.len());
        for p in &found {
            let d = theirs
                .iter()
                .map(|q| (p - Point2::new(q[0], q[1])).norm())
                .fold(f64::MAX, f64::min);
            worst = worst.max(d);
            sum += d;
            count += 1;
        }
        views.push(found);
    }
    let cal = calibrate_camera(&b, &views, 640, 480, &CalibrationOptions::default()).unwrap();
    let c = cal.camera;
    eprintln!(
        "vs OpenCV: corners worst {worst:.4} px mean {:.4} px; fx {:.3}% fy {:.3}% cx {:.3}% cy {:.3}%; RMS {:.4} vs {:.4} px; dist {:?} vs {:?}",
        sum / count as f64,
        pct(c.fx, reference.fx),
        pct(c.fy, reference.fy),
        pct(c.cx, reference.cx),
        pct(c.cy, reference.cy),
        cal.rms_px,
        reference.rms_px,
        c.distortion.as_array(),
        reference.distortion
    );
    assert!(worst < 0.05, "a corner is {worst} px from OpenCV's");
    for (name, got, want) in [
        ("fx", c.fx, reference.fx),
        ("fy", c.fy, reference.fy),
        ("cx", c.cx, reference.cx),
        ("cy", c.cy, reference.cy),
    ] {
        assert!(pct(got, want) < 0.5, "{name} = {got}, OpenCV {want}");
    }
    assert!(
        (cal.rms_px - reference.rms_px).abs() < 0.02,
        "RMS {} vs OpenCV {}",
        cal.rms_px,
        reference.rms_px
    );
    for (mine, theirs) in cal.views.iter().zip(&reference.views) {
        let r = theirs.rms_px.unwrap();
        assert!(
            (mine.rms_px - r).abs() < 0.02,
            "{}: view RMS {} vs OpenCV {r}",
            theirs.file,
            mine.rms_px
        );
    }
}

fn render(p: &Pose, opts: RenderOptions) -> GreyImage {
    render_board(&truth_camera(), &board(), p, &opts)
}

/// Sensor noise (σ = 6 grey levels) and optical blur (σ = 2 px) still give every corner within
/// 0.25 px of the truth.
#[test]
fn noise_and_blur_are_tolerated() {
    let poses = fixture_poses();
    for (k, opts) in [
        RenderOptions {
            noise_sigma: 6.0,
            seed: 7,
            ..Default::default()
        },
        RenderOptions {
            blur_sigma: 2.0,
            ..Default::default()
        },
        RenderOptions {
            blur_sigma: 1.5,
            noise_sigma: 4.0,
            seed: 9,
            ..Default::default()
        },
    ]
    .into_iter()
    .enumerate()
    {
        for &v in &[1usize, 6, 9] {
            let img = render(&poses[v], opts);
            let found = find_chessboard_corners(&img, &board(), &DetectOptions::default())
                .unwrap_or_else(|e| panic!("setting {k}, view {v}: {e}"));
            let err = worst_error(&found, &true_corners(&truth_camera(), &board(), &poses[v]));
            assert!(
                err < 0.25,
                "setting {k}, view {v}: worst corner error {err} px"
            );
        }
    }
}

/// A hand over part of the board, a board leaving the image, a blank or noisy image: "board
/// not found", never wrong corners.
#[test]
fn partly_hidden_or_absent_boards_are_not_found() {
    let cam = truth_camera();
    let p = fixture_poses()[0];
    let corners = true_corners(&cam, &board(), &p);
    let c = corners[22];
    let hidden = render(
        &p,
        RenderOptions {
            occluder: Some((c.x, c.y, 18.0)),
            ..Default::default()
        },
    );
    let shifted = pose(0.0, 0.0, 0.0, [-230.0, 0.0, 450.0]);
    let leaving = render(&shifted, RenderOptions::default());
    let blank = GreyImage::new(640, 480, 128.0);
    let noise = render(
        &pose(0.0, 0.0, 0.0, [0.0, 0.0, -450.0]),
        RenderOptions {
            noise_sigma: 30.0,
            ..Default::default()
        },
    );
    for (name, img) in [
        ("occluded", &hidden),
        ("leaving the image", &leaving),
        ("blank", &blank),
        ("noise", &noise),
    ] {
        match find_chessboard_corners(img, &board(), &DetectOptions::default()) {
            Err(CalibrationError::BoardNotFound(_)) => {}
            other => panic!("{name}: expected board not found, got {other:?}"),
        }
    }
    // A 9×6 detector does not accept a 7×6 board, nor the reverse.
    let small = Board::new(7, 6, 25.0).unwrap();
    let img = &fixture_views()[0];
    assert!(matches!(
        find_chessboard_corners(img, &small, &DetectOptions::default()),
        Err(CalibrationError::BoardNotFound(_))
    ));
}

/// A view whose corners were misdetected (every corner off by ~2 px at random) is rejected and
/// the others still give the true camera.
#[test]
fn a_bad_view_is_rejected() {
    use rand::{Rng, SeedableRng};
    let cam = truth_camera();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut views: Vec<Vec<Point2<f64>>> = fixture_poses()
        .iter()
        .map(|p| {
            true_corners(&cam, &board(), p)
                .into_iter()
                .map(|c| {
                    c + nalgebra::Vector2::new(
                        rng.random_range(-0.05..0.05),
                        rng.random_range(-0.05..0.05),
                    )
                })
                .collect()
        })
        .collect();
    for c in views[4].iter_mut() {
        *c += nalgebra::Vector2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
    }
    let cal = calibrate_camera(&board(), &views, 640, 480, &CalibrationOptions::default()).unwrap();
    assert!(!cal.views[4].used, "{:?}", cal.views[4]);
    assert_eq!(cal.views_used(), 11);
    assert!(cal.views[4].rms_px > 1.0);
    assert!(
        pct(cal.camera.fx, cam.fx) < 0.2 && pct(cal.camera.cy, cam.cy) < 0.2,
        "{:?}",
        cal.camera
    );
    assert!(cal.rms_px < 0.05, "RMS {}", cal.rms_px);
}

/// Central frontal views leave the image border and the tilts missing; the fixture covers all.
#[test]
fn coverage_names_what_is_missing() {
    let cam = truth_camera();
    let nominal = CameraModel {
        fx: 600.0,
        fy: 600.0,
        cx: 319.5,
        cy: 239.5,
        distortion: Distortion::default(),
        ..cam
    };
    let mut central = Coverage::new(640, 480);
    central.add(
        &true_corners(&cam, &board(), &fixture_poses()[0]),
        &board(),
        &nominal,
    );
    let r = central.report();
    assert!(!r.complete());
    assert!(r.missing_regions.contains(&"top-left".to_string()), "{r:?}");
    assert!(!r.missing_regions.contains(&"centre".to_string()), "{r:?}");
    assert_eq!(r.missing_tilts.len(), 4, "{r:?}");
    let mut all = Coverage::new(640, 480);
    for p in fixture_poses() {
        all.add(&true_corners(&cam, &board(), &p), &board(), &nominal);
    }
    let r = all.report();
    assert!(r.complete(), "{r:?}");
}

/// Two rendered cameras (a frontal webcam and a profile one turned 40° about the vertical axis,
/// 300 mm to the side) seeing the board together: the stereo solve recovers the relative pose
/// to 0.1° and 0.5 mm.
#[test]
fn stereo_extrinsics_from_rendered_pairs() {
    let cam_a = truth_camera();
    let cam_b = CameraModel {
        fx: 640.0,
        fy: 640.0,
        cx: 318.0,
        cy: 242.0,
        distortion: Distortion {
            k1: -0.12,
            k2: 0.03,
            p1: 0.0,
            p2: 0.0005,
            k3: 0.0,
        },
        ..cam_a
    };
    let rel = Pose::from_rotation(
        &Rotation3::from_euler_angles(0.02, (-40f64).to_radians(), 0.01),
        &Vector3::new(300.0, 5.0, 110.0),
    );
    let mut pairs = Vec::new();
    for (rx, ry, rz, c) in [
        (0.0, 20.0, 0.0, [40.0, 0.0, 480.0]),
        (15.0, 25.0, 5.0, [10.0, -40.0, 500.0]),
        (-15.0, 15.0, -5.0, [60.0, 40.0, 460.0]),
        (5.0, 30.0, 10.0, [80.0, 20.0, 520.0]),
        (-10.0, 10.0, 0.0, [0.0, -10.0, 440.0]),
    ] {
        let pa = pose(rx, ry, rz, c);
        let pb = rel.compose(&pa);
        let ia = render_board(&cam_a, &board(), &pa, &RenderOptions::default());
        let ib = render_board(&cam_b, &board(), &pb, &RenderOptions::default());
        let ca = find_chessboard_corners(&ia, &board(), &DetectOptions::default()).unwrap();
        let cb = find_chessboard_corners(&ib, &board(), &DetectOptions::default()).unwrap();
        // Both cameras number the physical corners alike (cols + rows odd).
        let eb = worst_error(&cb, &true_corners(&cam_b, &board(), &pb));
        assert!(eb < 0.15, "camera B: worst corner error {eb} px");
        pairs.push((ca, cb));
    }
    let st = calibrate_stereo(&cam_a, &cam_b, &board(), &pairs).unwrap();
    let dr = (st.a_to_b.rotation() * rel.rotation().inverse())
        .angle()
        .to_degrees();
    let dt = (st.a_to_b.translation() - rel.translation()).norm();
    assert!(
        dr < 0.1 && dt < 0.5,
        "rotation off by {dr}°, translation by {dt} mm"
    );
    assert!(st.rms_px < 0.1, "RMS {}", st.rms_px);
}

/// `airway-booth calibrate` on the fixture folder: the JSON has OpenCV's intrinsics (0.5 %) and
/// a per-view RMS for every image; a malformed board and an empty folder are named errors.
#[test]
fn calibrate_command_prints_intrinsics_and_rms() {
    let bin = env!("CARGO_BIN_EXE_airway-booth");
    let views = data_dir().join("views");
    let out = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(&views)
        .args(["--board", "9x6", "--square-mm", "25", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let text = std::fs::read_to_string(data_dir().join("opencv_reference.json")).unwrap();
    let reference: Reference = serde_json::from_str(&text).unwrap();
    let fx = json["calibration"]["camera"]["fx"].as_f64().unwrap();
    assert!(pct(fx, reference.fx) < 0.5, "fx {fx}");
    assert_eq!(json["views_found"], 12);
    let per_image = json["per_image"].as_array().unwrap();
    assert_eq!(per_image.len(), 12);
    assert!(per_image
        .iter()
        .all(|v| v["rms_px"].as_f64().unwrap() < 0.2));
    let text_out = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(&views)
        .args(["--board", "9x6", "--square-mm", "25"])
        .output()
        .unwrap();
    let text_out = String::from_utf8_lossy(&text_out.stdout);
    assert!(
        text_out.contains("intrinsics: fx")
            && text_out.contains("view_11.png: RMS")
            && text_out.contains("total RMS"),
        "{text_out}"
    );
    let bad = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(&views)
        .args(["--board", "nine", "--square-mm", "25"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("board 'nine'"));
    let empty = tempfile::tempdir().unwrap();
    let none = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(empty.path())
        .args(["--board", "9x6", "--square-mm", "25"])
        .output()
        .unwrap();
    assert!(!none.status.success());
    assert!(String::from_utf8_lossy(&none.stderr).contains("no PNG or JPEG images"));
}

/// `airway-booth calibrate --images A --images-b B`: two folders of the rendered two-camera
/// rig (`BoardRig::demo`), images of one name showing one pose; both cameras are calibrated
/// and the extrinsics solved from the pairs both found: the rig's frontal → profile rotation
/// within 0.2° and translation within 0.5 % of the board's distance plus 0.5 mm. With the true
/// intrinsics the stereo solve is within 0.5 mm (`stereo_extrinsics_from_rendered_pairs`);
/// with solved ones a focal length off by δf/f places the board, and so the second camera,
/// off by about that fraction of the distance — the issue holds intrinsics to 0.5 %.
#[test]
fn calibrate_command_solves_stereo_extrinsics_from_two_folders() {
    use airway_booth::capture::calibration::board_views::BoardRig;
    use airway_booth::capture::calibration::render::{render_board, RenderOptions};
    use airway_booth::capture::StreamRole;
    let rig = BoardRig::demo(board());
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("frontal"), dir.path().join("profile"));
    std::fs::create_dir(&a).unwrap();
    std::fs::create_dir(&b).unwrap();
    for view in 0..rig.poses.len() {
        for (folder, role) in [(&a, StreamRole::Frontal), (&b, StreamRole::Profile)] {
            let camera = rig.camera(role).unwrap();
            let image = render_board(
                camera,
                &rig.board,
                &rig.pose(role, view).unwrap(),
                &RenderOptions::default(),
            );
            image
                .to_luma8()
                .save(folder.join(format!("view_{view:02}.png")))
                .unwrap();
        }
    }
    let bin = env!("CARGO_BIN_EXE_airway-booth");
    let out = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(&a)
        .arg("--images-b")
        .arg(&b)
        .args(["--board", "9x6", "--square-mm", "25", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stereo = &json["stereo"];
    assert_eq!(stereo["stream"], "profile");
    let fx = stereo["calibration"]["camera"]["fx"].as_f64().unwrap();
    assert!(pct(fx, rig.profile.fx) < 0.5, "profile fx {fx}");
    let pose: airway_booth::capture::calibration::Pose =
        serde_json::from_value(stereo["extrinsics"]["pose"].clone()).unwrap();
    let dt = (pose.translation() - rig.frontal_to_profile.translation()).norm();
    let dr = (pose.rotation() * rig.frontal_to_profile.rotation().inverse())
        .angle()
        .to_degrees();
    // A focal length off by δf/f (at most 0.5 %) misplaces the board by that fraction of its
    // distance from the cameras, and the second camera with it.
    let farthest = rig
        .poses
        .iter()
        .map(|p| p.translation().norm())
        .fold(0.0, f64::max);
    let bound = 0.005 * farthest + 0.5;
    assert!(
        dt < bound && dr < 0.2,
        "translation off by {dt} mm (bound {bound:.2}), rotation by {dr}°"
    );
    assert!(stereo["extrinsics"]["views"].as_u64().unwrap() >= 3);

    // The same stream twice is two cameras named alike: refused by name.
    let same = std::process::Command::new(bin)
        .args(["calibrate", "--images"])
        .arg(&a)
        .arg("--images-b")
        .arg(&b)
        .args([
            "--board",
            "9x6",
            "--square-mm",
            "25",
            "--stream-b",
            "frontal",
        ])
        .output()
        .unwrap();
    assert!(!same.status.success());
    assert!(String::from_utf8_lossy(&same.stderr).contains("--stream and --stream-b"));
}
