//! Landmark schemes, head pose and gate metrics end to end: the shipped scheme files, their
//! documentation, pose recovery from synthetic renders, and gates on rendered faces.

use std::path::Path;

use airway_booth::vision::gates::{self, Eye, GateMetrics};
use airway_booth::vision::pose::{
    CameraIntrinsics, HeadPose, HeadPoseEstimator, PoseError, RIGID_LANDMARKS,
};
use airway_booth::vision::scheme::{reflect_points, BuiltinScheme, Scheme, SchemeError, View};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn load(which: BuiltinScheme) -> Scheme {
    which.load().unwrap_or_else(|e| panic!("{e}"))
}

fn repo_path(relative: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

#[test]
fn shipped_scheme_files_match_the_embedded_ones() {
    for which in BuiltinScheme::ALL {
        let from_disk = Scheme::load(&repo_path(&format!(
            "ui-assets/schemes/{}",
            which.file_name()
        )))
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(from_disk, load(which));
    }
}

#[test]
fn mirroring_twice_is_the_identity() {
    for which in [BuiltinScheme::Ibug68, BuiltinScheme::BoothFrontal99] {
        let scheme = load(which);
        // An asymmetric shape: the template displaced by a point-dependent offset.
        let shape: Vec<Point2<f64>> = scheme
            .template_shape()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                Point2::new(
                    p.x * 3.0 + 320.0 + i as f64 * 0.37,
                    p.y * 3.0 + 200.0 - i as f64 * 0.11,
                )
            })
            .collect();
        let axis = 319.5;
        let twice = scheme
            .mirror_shape(&scheme.mirror_shape(&shape, axis).unwrap(), axis)
            .unwrap();
        for (a, b) in shape.iter().zip(&twice) {
            assert!((a - b).norm() < 1e-9, "{}: {a} became {b}", scheme.id);
        }
    }
}

#[test]
fn mirrored_mean_shape_maps_onto_itself() {
    for which in [BuiltinScheme::Ibug68, BuiltinScheme::BoothFrontal99] {
        let scheme = load(which);
        let template = scheme.template_shape();
        let mirrored = scheme.mirror_shape(&template, 0.0).unwrap();
        for (i, (a, b)) in template.iter().zip(&mirrored).enumerate() {
            // Annotators place points to about a millimetre on the face; the template must be
            // symmetric well within that.
            assert!(
                (a - b).norm() < 0.1,
                "{} point {i}: {a} mirrored to {b}",
                scheme.id
            );
        }
        // Midline points are their own mirror and lie on x = 0; paired points do not.
        for (i, p) in scheme.points().iter().enumerate() {
            let own_mirror = scheme.mirror_of(i) == Some(i);
            assert_eq!(
                own_mirror,
                p.template.x.abs() < 1e-9,
                "{} point {}",
                scheme.id,
                p.id
            );
        }
    }
}

#[test]
fn profile_scheme_cannot_be_mirrored_point_by_point() {
    let profile = load(BuiltinScheme::BoothProfile52);
    assert_eq!(profile.view, View::Profile);
    assert!(!profile.is_mirrorable());
    assert!(profile
        .mirror_shape(&profile.template_shape(), 0.0)
        .is_err());
    // A profile fitted on a mirrored 640-pixel-wide image maps back to the original by
    // reflection alone: the nose tip of a left-looking template ends up looking right.
    let axis = 319.5;
    let fitted: Vec<Point2<f64>> = profile
        .template_shape()
        .iter()
        .map(|p| Point2::new(p.x * 2.0 + 100.0, p.y * 2.0 + 200.0))
        .collect();
    let original = reflect_points(&fitted, axis);
    let nose = profile.index_of("nose_tip").unwrap();
    let tragion = profile.index_of("tragion").unwrap();
    assert!(fitted[nose].x < fitted[tragion].x && original[nose].x > original[tragion].x);
    assert_eq!(reflect_points(&original, axis), fitted);
}

#[test]
fn booth_frontal_scheme_extends_ibug68() {
    let ibug = load(BuiltinScheme::Ibug68);
    let frontal = load(BuiltinScheme::BoothFrontal99);
    for (a, b) in ibug.points().iter().zip(frontal.points()) {
        assert_eq!((&a.id, &a.group, a.template), (&b.id, &b.group, b.template));
    }
    assert!(frontal.points()[68..]
        .iter()
        .any(|p| p.group == "left_neck"));
    assert!(frontal.points()[68..]
        .iter()
        .any(|p| p.group == "inner_mouth"));
}

#[test]
fn ibug_template_is_the_frontal_view_of_the_3d_model() {
    let ibug = load(BuiltinScheme::Ibug68);
    for p in ibug.points() {
        let [x, y, _] = p.model_mm.expect("every iBUG point has a model position");
        assert_eq!((p.template.x, p.template.y), (x, y), "{}", p.id);
    }
}

#[test]
fn declared_measurements_are_the_thesis_features() {
    let frontal = load(BuiltinScheme::BoothFrontal99);
    for id in [
        "nose_to_upper_lip",
        "lower_lip_to_chin",
        "neck_width",
        "face_width",
        "face_height",
        "mouth_opening_height",
        "mouth_opening_width",
    ] {
        assert!(
            frontal.measurement(id).is_some(),
            "frontal scheme lacks {id}"
        );
    }
    assert!(frontal.region("mouth_opening").is_some());
    let profile = load(BuiltinScheme::BoothProfile52);
    let template = profile.template_shape();
    let value = |id: &str| {
        profile
            .measurement(id)
            .and_then(|m| m.evaluate(&template))
            .unwrap_or_else(|| panic!("profile scheme lacks {id}"))
    };
    // On the generic adult template the distances must be those of an easy airway: a
    // thyromental distance above the 60 mm screening threshold and below 90 mm.
    let tmd = value("thyromental_distance");
    assert!((60.0..90.0).contains(&tmd), "TMD {tmd} mm");
    for id in [
        "mandible_angle_to_chin",
        "hyoid_to_chin",
        "hyoid_to_thyroid",
    ] {
        let d = value(id);
        assert!((15.0..120.0).contains(&d), "{id} {d} mm");
    }
}

#[test]
fn scheme_file_errors_name_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.json");
    let text = include_str!("../../../ui-assets/schemes/ibug68.json").replacen(
        "\"mirror\": \"jaw_16\"",
        "\"mirror\": \"jaw_15\"",
        1,
    );
    std::fs::write(&path, text).unwrap();
    let err = Scheme::load(&path).unwrap_err();
    let message = err.to_string();
    assert!(
        matches!(err, SchemeError::Invalid { ref field, .. } if field == "points[0].mirror"),
        "{message}"
    );
    assert!(
        message.contains("broken.json") && message.contains("points[0].mirror"),
        "{message}"
    );

    std::fs::write(&path, "{\"format\": ").unwrap();
    let message = Scheme::load(&path).unwrap_err().to_string();
    assert!(message.contains("broken.json"), "{message}");
    let missing = Scheme::load(&dir.path().join("absent.json")).unwrap_err();
    assert!(matches!(missing, SchemeError::Io { .. }));
}

/// Markdown tables of every built-in scheme, as they appear in `docs/landmark-schemes.md`.
fn scheme_tables() -> String {
    let mut out = String::new();
    for which in BuiltinScheme::ALL {
        let s = load(which);
        out.push_str(&format!(
            "### {} (`{}`, {} points)\n\n",
            s.name,
            s.id,
            s.len()
        ));
        out.push_str(&format!(
            "File `ui-assets/schemes/{}`. {}\n\n",
            which.file_name(),
            s.description
        ));
        out.push_str(&format!("Template units: {}.\n\n", s.template_units));
        let with_model = s.points().iter().all(|p| p.model_mm.is_some());
        out.push_str("| # | id | point | group | mirror | template |");
        out.push_str(if with_model {
            " 3D model (mm) |\n"
        } else {
            "\n"
        });
        out.push_str("|---|---|---|---|---|---|");
        out.push_str(if with_model { "---|\n" } else { "\n" });
        for (i, p) in s.points().iter().enumerate() {
            let mirror = match s.mirror_of(i) {
                Some(m) if m == i => "itself".to_owned(),
                Some(m) => format!("`{}`", s.points()[m].id),
                None => "–".to_owned(),
            };
            out.push_str(&format!(
                "| {i} | `{}` | {} | {} | {mirror} | ({}, {}) |",
                p.id, p.name, p.group, p.template.x, p.template.y
            ));
            match p.model_mm {
                Some([x, y, z]) if with_model => out.push_str(&format!(" ({x}, {y}, {z}) |\n")),
                _ => out.push('\n'),
            }
        }
        if !s.measurements().is_empty() {
            out.push_str("\n| measurement | meaning | from | to | kind | thesis |\n|---|---|---|---|---|---|\n");
            for m in s.measurements() {
                out.push_str(&format!(
                    "| `{}` | {} | `{}` | `{}` | {:?} | {} |\n",
                    m.id,
                    m.name,
                    s.points()[m.from].id,
                    s.points()[m.to].id,
                    m.kind,
                    m.reference
                ));
            }
        }
        for r in s.regions() {
            let ids: Vec<String> = r
                .points
                .iter()
                .map(|&i| format!("`{}`", s.points()[i].id))
                .collect();
            out.push_str(&format!(
                "\nRegion `{}`: {} ({}); polygon {}.\n",
                r.id,
                r.name,
                r.reference,
                ids.join(", ")
            ));
        }
        out.push('\n');
    }
    out
}

const BEGIN_TABLES: &str = "<!-- BEGIN GENERATED SCHEME TABLES: edit ui-assets/schemes/*.json, then run the test with AIRWAY_BOOTH_BLESS=1 -->\n";
const END_TABLES: &str = "<!-- END GENERATED SCHEME TABLES -->\n";

#[test]
fn landmark_scheme_documentation_is_up_to_date() {
    let path = repo_path("docs/landmark-schemes.md");
    let doc = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let start = doc.find(BEGIN_TABLES).expect("doc has the begin marker") + BEGIN_TABLES.len();
    let end = doc.find(END_TABLES).expect("doc has the end marker");
    let expected = scheme_tables();
    if doc[start..end] != expected {
        if std::env::var_os("AIRWAY_BOOTH_BLESS").is_some() {
            let updated = format!("{}{expected}{}", &doc[..start], &doc[end..]);
            std::fs::write(&path, updated).unwrap();
        } else {
            panic!(
                "docs/landmark-schemes.md is out of date with ui-assets/schemes; rerun this test \
                 with AIRWAY_BOOTH_BLESS=1 to regenerate its tables"
            );
        }
    }
}

/// A standard normal deviate (Box–Muller), for pixel noise.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn angle_errors(a: &HeadPose, b: &HeadPose) -> [f64; 3] {
    [
        (a.yaw_deg - b.yaw_deg).abs(),
        (a.pitch_deg - b.pitch_deg).abs(),
        (a.roll_deg - b.roll_deg).abs(),
    ]
}

/// Poses a booth patient can take: turned up to 40°, nodding up to 20°, tilted up to 15°, at
/// 0.45–0.9 m from a 640×480 webcam with a 60° field of view (a face of 100–200 px).
fn booth_poses() -> Vec<HeadPose> {
    let mut poses = Vec::new();
    for (k, &yaw) in [-40.0, -20.0, 0.0, 20.0, 40.0].iter().enumerate() {
        for &pitch in &[-20.0, 0.0, 20.0] {
            for &roll in &[-15.0, 0.0, 15.0] {
                let depth = 450.0 + 110.0 * k as f64;
                poses.push(HeadPose::from_angles(
                    yaw,
                    pitch,
                    roll,
                    [40.0 - 20.0 * k as f64, -30.0, depth],
                ));
            }
        }
    }
    poses
}

#[test]
fn pose_of_noise_free_renders_is_recovered_exactly() {
    let estimator = HeadPoseEstimator::generic().unwrap();
    let camera = CameraIntrinsics::from_horizontal_fov(640, 480, 60.0).unwrap();
    for truth in booth_poses() {
        let shape = estimator.render(&truth, &camera);
        let pose = estimator.estimate(&shape, &camera).unwrap();
        let worst = angle_errors(&pose, &truth).into_iter().fold(0.0, f64::max);
        assert!(worst < 1e-3, "truth {truth:?} estimated {pose:?}");
    }
}

#[test]
fn pose_with_one_pixel_noise_is_within_five_degrees() {
    let estimator = HeadPoseEstimator::generic().unwrap();
    let camera = CameraIntrinsics::from_horizontal_fov(640, 480, 60.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut worst = [0.0f64; 3];
    for truth in booth_poses() {
        for _ in 0..5 {
            let shape: Vec<Point2<f64>> = estimator
                .render(&truth, &camera)
                .into_iter()
                .map(|p| Point2::new(p.x + gaussian(&mut rng), p.y + gaussian(&mut rng)))
                .collect();
            let pose = estimator.estimate(&shape, &camera).unwrap();
            for (w, e) in worst.iter_mut().zip(angle_errors(&pose, &truth)) {
                *w = w.max(e);
            }
            // Reprojection error of the right model under 1 px noise is about 1 px.
            assert!(pose.rms_reprojection_px < 2.0, "{pose:?}");
        }
    }
    // Issue 4's tolerance for head pose.
    assert!(
        worst.iter().all(|&e| e < 5.0),
        "worst yaw/pitch/roll errors {worst:?}"
    );
}

#[test]
fn degenerate_landmarks_are_errors() {
    let estimator = HeadPoseEstimator::generic().unwrap();
    let camera = CameraIntrinsics::new(600.0, 600.0, 320.0, 240.0).unwrap();
    let collinear: Vec<Point2<f64>> = (0..68)
        .map(|i| Point2::new(100.0 + 2.0 * i as f64, 50.0 + i as f64))
        .collect();
    assert!(matches!(
        estimator.estimate(&collinear, &camera),
        Err(PoseError::DegenerateLandmarks { .. })
    ));
    let coincident = vec![Point2::new(320.0, 240.0); 68];
    assert!(matches!(
        estimator.estimate(&coincident, &camera),
        Err(PoseError::DegenerateLandmarks { .. })
    ));
    let mut with_nan = estimator.render(
        &HeadPose::from_angles(0.0, 0.0, 0.0, [0.0, 0.0, 600.0]),
        &camera,
    );
    with_nan[12].x = f64::NAN;
    assert!(matches!(
        estimator.estimate(&with_nan, &camera),
        Err(PoseError::NonFiniteLandmark { index: 12, .. })
    ));
    assert!(matches!(
        estimator.estimate(&with_nan[..60], &camera),
        Err(PoseError::PointCount {
            expected: 68,
            actual: 60
        })
    ));
}

/// A pose that puts the centroid of the pose landmarks on the optical axis at `depth` mm, so
/// that the line of sight is the optical axis.
fn centred_pose(
    estimator: &HeadPoseEstimator,
    yaw: f64,
    pitch: f64,
    roll: f64,
    depth: f64,
) -> HeadPose {
    let rotation = HeadPose::from_angles(yaw, pitch, roll, [0.0; 3]);
    let model = estimator.model_points();
    let centroid = RIGID_LANDMARKS
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, &i| a + model[i].coords)
        / RIGID_LANDMARKS.len() as f64;
    let t = nalgebra::Vector3::new(0.0, 0.0, depth) - rotation.rotation_matrix() * centroid;
    HeadPose::from_angles(yaw, pitch, roll, [t.x, t.y, t.z])
}

#[test]
fn gates_on_a_rendered_frontal_face() {
    let estimator = HeadPoseEstimator::generic().unwrap();
    let camera = CameraIntrinsics::from_horizontal_fov(640, 480, 60.0).unwrap();
    let truth = centred_pose(&estimator, 0.0, 0.0, 0.0, 630.0);
    let shape = estimator.render(&truth, &camera);
    let pose = estimator.estimate(&shape, &camera).unwrap();
    let metrics = GateMetrics::compute(&shape, Some(&pose), None).unwrap();
    assert!(metrics.frontalness_deg.unwrap() < 0.01, "{metrics:?}");
    // The model's eye centres are 61 mm apart, about 39 mm behind the nose tip and 9 mm
    // behind the pose landmarks' centroid: at 639 mm depth, seen with f = 554 px, 53 px.
    let model = estimator.model_points();
    let eye_depth = (36..48).map(|i| model[i].z).sum::<f64>() / 12.0;
    let centroid_depth =
        RIGID_LANDMARKS.iter().map(|&i| model[i].z).sum::<f64>() / RIGID_LANDMARKS.len() as f64;
    let expected_iod = 61.0 * camera.fx / (630.0 + eye_depth - centroid_depth);
    assert!(
        (metrics.inter_ocular_px - expected_iod).abs() < 0.01 * expected_iod,
        "{metrics:?}"
    );
    // Closed lips in the model: the inner lips are 2 mm apart, 2/61 of the eye distance.
    assert!(
        (metrics.mouth_opening - 2.0 / 61.0).abs() < 0.005,
        "{metrics:?}"
    );
    // Open eyes: lids 10.5 mm apart, corners 29 mm apart. Each eye is 30 mm off the optical
    // axis and its corners lie 16 mm apart in depth, which at 0.63 m stretches the imaged
    // ratio by about 3%.
    for ear in [metrics.eye_openness_right, metrics.eye_openness_left] {
        assert!((ear / (10.5 / 29.0) - 1.0).abs() < 0.05, "{metrics:?}");
    }

    let turned = centred_pose(&estimator, 30.0, 0.0, 0.0, 630.0);
    let turned_shape = estimator.render(&turned, &camera);
    let turned_pose = estimator.estimate(&turned_shape, &camera).unwrap();
    let angle = gates::frontalness_deg(&turned_pose);
    assert!((angle - 30.0).abs() < 0.01, "frontalness {angle}");
    let nodding = centred_pose(&estimator, 0.0, -25.0, 10.0, 630.0);
    let nodding_pose = estimator
        .estimate(&estimator.render(&nodding, &camera), &camera)
        .unwrap();
    assert!((gates::frontalness_deg(&nodding_pose) - 25.0).abs() < 0.01);
    assert!(gates::eye_aspect_ratio(&turned_shape, Eye::Left).unwrap() > 0.2);
}

/// dlib's landmarks on the astronaut portrait and its mirror image, with the pose OpenCV's
/// `solvePnP` (EPnP + Levenberg–Marquardt) finds against the same generic face, landmarks and
/// intrinsics (`tests/data/vision/scripts/make_pose_golden.py`).
#[test]
fn pose_on_real_landmarks_matches_opencv_solve_pnp() {
    let path = repo_path("tests/data/vision/goldens/pose_opencv.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let golden: serde_json::Value = serde_json::from_str(&text).unwrap();
    let estimator = HeadPoseEstimator::generic().unwrap();
    let cases = golden["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 2);
    for case in cases {
        let number = |v: &serde_json::Value| v.as_f64().unwrap();
        let k = &case["intrinsics"];
        let camera = CameraIntrinsics::new(
            number(&k["fx"]),
            number(&k["fy"]),
            number(&k["cx"]),
            number(&k["cy"]),
        )
        .unwrap();
        let shape: Vec<Point2<f64>> = case["parts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| Point2::new(number(&p[0]), number(&p[1])))
            .collect();
        let pose = estimator.estimate(&shape, &camera).unwrap();
        let expected = [
            number(&case["opencv_yaw_deg"]),
            number(&case["opencv_pitch_deg"]),
            number(&case["opencv_roll_deg"]),
        ];
        let got = [pose.yaw_deg, pose.pitch_deg, pose.roll_deg];
        // Both solvers minimise the same reprojection error from nearby starts, so they must
        // meet at the same minimum; 0.1° allows for their different stopping rules.
        for (g, e) in got.iter().zip(expected) {
            assert!(
                (g - e).abs() < 0.1,
                "{}: ours {got:?}, OpenCV {expected:?}",
                case["name"]
            );
        }
        let rms = number(&case["opencv_rms_reprojection_px"]);
        assert!(
            (pose.rms_reprojection_px - rms).abs() < 0.01 * rms.max(1.0),
            "{}: rms {} vs {rms}",
            case["name"],
            pose.rms_reprojection_px
        );
        // A portrait: near frontal.
        let metrics = GateMetrics::compute(&shape, Some(&pose), None).unwrap();
        assert!(metrics.frontalness_deg.unwrap() < 20.0, "{metrics:?}");
    }
}
