//! Registered depth in the stored consultation's features (issue 14): the synthetic booth rig
//! (`capture::synthetic`: a frontal webcam at 0.40 m and a Kinect-class depth sensor at
//! 0.70 m in front of the procedural head) stored as the booth's writer stores it, with a
//! booth calibration whose depth → frontal transform is the rig's. `predict::service` takes
//! the depth frame nearest the colour frame, registers it into the frontal camera and the
//! millimetre features appear, each marked with the calibration it rests on. The truth is the
//! head mesh itself: each landmark's ray cast against the mesh (`TriangleMesh::first_hit`,
//! independent of the depth renderer and of the registration).

use nalgebra::{Isometry3, Point2, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use airway_booth::booth::fuser::{DEPTH_INTRINSICS_KEY, DEPTH_SCALE_KEY};
use airway_booth::capture::calibration::{
    Board, BoothCalibration, CameraModel, Distortion, IntrinsicsOrigin, Pose, StreamCalibration,
    StreamExtrinsics,
};
use airway_booth::capture::frame::{encode_depth_png, RECORDING_PNG};
use airway_booth::capture::synthetic::{
    head_mesh, render_depth, sensor_depth_mm, HeadShape, KinectNoise, SyntheticCamera, TriangleMesh,
};
use airway_booth::capture::StreamRole;
use airway_booth::domain::CaptureSource;
use airway_booth::morphometry::{builtin_scheme, distance_features, FeatureSetId};
use airway_booth::predict::service::{self};
use airway_booth::predict::stored_depth::{MAX_DEPTH_GAP_US, NOMINAL_INTRINSICS_KEY};
use airway_booth::protocol::StepOutcome;
use airway_booth::store::captures::NewCapture;
use airway_booth::store::landmarks::{LandmarkPoint, LandmarkSource, NewLandmarkSet, Visibility};
use airway_booth::store::{DataDir, RowId, Store};
use airway_booth::vision::scheme::BuiltinScheme;

use crate::store::{consultation, patient};

const ACTOR: &str = "dr.martin";
const STEP: &str = "frontal_neutral";
/// Colour frame time on the session clock (µs); the depth frame is stored 12 ms later.
const COLOUR_US: u64 = 5_000_000;
const DEPTH_GAP_US: u64 = 12_000;

pub(crate) fn synthetic(what: &str) -> CaptureSource {
    CaptureSource::Synthetic {
        description: format!("synthetic {what} (procedural head)"),
    }
}

fn pinhole(camera: &SyntheticCamera) -> CameraModel {
    CameraModel {
        width: camera.width,
        height: camera.height,
        fx: camera.intrinsics.fx,
        fy: camera.intrinsics.fy,
        cx: camera.intrinsics.cx,
        cy: camera.intrinsics.cy,
        distortion: Distortion::default(),
    }
}

/// p_frontal = T_f⁻¹ · T_d · p_depth, in millimetres.
fn depth_to_frontal(frontal: &SyntheticCamera, depth: &SyntheticCamera) -> Pose {
    let relative: Isometry3<f64> = frontal.rig.inverse() * depth.rig;
    Pose::from_rotation(
        &relative.rotation.to_rotation_matrix(),
        &(relative.translation.vector * 1000.0),
    )
}

/// The booth calibration of the synthetic rig: the depth camera, the depth → frontal
/// transform and, when `with_frontal`, the frontal camera too.
pub(crate) fn rig_calibration(
    frontal: &SyntheticCamera,
    depth: &SyntheticCamera,
    with_frontal: bool,
) -> BoothCalibration {
    let stream = |role, camera: &SyntheticCamera| StreamCalibration {
        role,
        camera: pinhole(camera),
        rms_px: 0.2,
        views_used: 15,
        board: Board::new(9, 6, 25.0).unwrap(),
    };
    let mut streams = vec![stream(StreamRole::Depth, depth)];
    if with_frontal {
        streams.push(stream(StreamRole::Frontal, frontal));
    }
    BoothCalibration {
        streams,
        extrinsics: vec![StreamExtrinsics {
            from: StreamRole::Depth,
            to: StreamRole::Frontal,
            pose: depth_to_frontal(frontal, depth),
            rms_px: 0.3,
            views: 10,
        }],
    }
}

/// The ibug68 template (mm) scaled by 0.8 onto the plane 95 mm in front of the head centre
/// (the ellipsoid's front), eyes 20 mm above the centre, seen by the frontal camera: pixel
/// landmarks that lie on the face.
pub(crate) fn landmarks(frontal: &SyntheticCamera) -> Vec<Point2<f64>> {
    let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
    let template: Vec<Point2<f64>> = scheme.points().iter().map(|p| p.template).collect();
    landmarks_of(frontal, &template)
}

/// [`landmarks`] of a face given in template millimetres.
pub(crate) fn landmarks_of(frontal: &SyntheticCamera, face_mm: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let to_camera = frontal.rig.inverse();
    face_mm
        .iter()
        .map(|p| {
            let world = Point3::new(0.8 * p.x / 1000.0, (-20.0 + 0.8 * p.y) / 1000.0, -0.095);
            let (u, v) = frontal.intrinsics.project(&(to_camera * world));
            Point2::new(u, v)
        })
        .collect()
}

/// Where a landmark's ray meets the head, in the frontal camera's frame (mm), with the
/// surface normal there.
fn truth_point(
    mesh: &TriangleMesh,
    frontal: &SyntheticCamera,
    pixel: &Point2<f64>,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let origin = frontal.rig * Point3::origin();
    let direction = frontal.rig.rotation * frontal.intrinsics.ray(pixel.x, pixel.y);
    let (t, triangle) = mesh.first_hit(&origin, &direction)?;
    let world = origin + direction * t;
    let to_camera = frontal.rig.inverse();
    Some((
        (to_camera * world) * 1000.0,
        to_camera.rotation * mesh.triangle_normal(triangle),
    ))
}

/// The error bound (mm) of one landmark's back-projected point, from the sensor and the
/// pixels:
/// - the depth sensor's axial noise, 3σ of Nguyen et al.'s model at the point's distance and
///   incidence from the depth camera (`KinectNoise::sigma_m`), with no credit for the
///   window's median (a 5×5 colour window sees only about two 1.3 mm depth pixels);
/// - 1 mm quantisation of the sensor and 1 mm of the registered map (0.5 mm each);
/// - the relief under the lateral reach of the reading: the window (2 px), the landmark
///   rounded to its pixel (0.5 px), the depth pixel's footprint in the colour image (half of
///   fx_f·z_d/(fx_d·z_f) px) and its margin (0.25 px), converted to mm at the point's depth
///   and multiplied by the surface slope tan θ seen from the frontal camera;
/// scaled by the ray's length per unit depth (X = z·(x, y, 1)).
fn point_bound_mm(
    point: &Point3<f64>,
    normal: &Vector3<f64>,
    frontal: &SyntheticCamera,
    depth: &SyntheticCamera,
) -> f64 {
    let frontal_to_depth = depth.rig.inverse() * frontal.rig;
    let in_depth = frontal_to_depth * (point / 1000.0);
    let depth_ray = in_depth.coords.normalize();
    let theta_d = (frontal_to_depth.rotation * normal)
        .dot(&-depth_ray)
        .clamp(-1.0, 1.0)
        .acos();
    let sigma_mm = KinectNoise::sigma_m(in_depth.z, theta_d) * 1000.0;
    let frontal_ray = point.coords.normalize();
    let theta_f = normal.dot(&-frontal_ray).clamp(-1.0, 1.0).acos();
    let footprint_px =
        0.5 * frontal.intrinsics.fx * in_depth.z * 1000.0 / (depth.intrinsics.fx * point.z);
    let reach_px = 2.0 + 0.5 + footprint_px + 0.25;
    let reach_mm = reach_px * point.z / frontal.intrinsics.fx;
    let per_depth = point.coords.norm() / point.z;
    (3.0 * sigma_mm + 1.0 + theta_f.tan() * reach_mm) * per_depth
}

/// One consultation of the synthetic rig: a frontal capture of `step` with the 68 landmarks
/// and a depth capture `gap_us` later, both stored under `origin` as the writer stores them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn stored_step(
    store: &mut Store,
    step: &str,
    frontal: &SyntheticCamera,
    depth: &SyntheticCamera,
    depth_mm: &[u16],
    points: &[Point2<f64>],
    origin: IntrinsicsOrigin,
    gap_us: u64,
) -> (RowId, RowId, RowId) {
    let png = encode_depth_png(depth_mm, depth.width, depth.height, RECORDING_PNG).unwrap();
    let mut jpeg = Vec::new();
    image::RgbImage::from_pixel(frontal.width, frontal.height, image::Rgb([120, 110, 100]))
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    store
        .write(ACTOR, |w| {
            let study_id = w.new_study_id()?;
            let p = w.create_patient(&patient(study_id, "Synthetic Head"))?;
            let c = w.add_consultation(p, &consultation())?;
            let outcome = w.record_step_outcome(c, step, &StepOutcome::Captured)?;
            let colour_media =
                w.put_media(&jpeg, "image/jpeg", Some((frontal.width, frontal.height)))?;
            let depth_media = w.put_media(&png, "image/png", Some((depth.width, depth.height)))?;
            let mut quality = serde_json::Map::new();
            quality.insert("best_frame".into(), true.into());
            quality.insert("intrinsics".into(), serde_json::to_value(origin).unwrap());
            let mut colour_quality = quality.clone();
            colour_quality.insert(
                NOMINAL_INTRINSICS_KEY.into(),
                serde_json::to_value(frontal.intrinsics).unwrap(),
            );
            let colour = w.add_capture(&NewCapture {
                consultation_id: c,
                protocol_step: step.into(),
                stream_role: "frontal".into(),
                media: colour_media,
                frame_time_us: COLOUR_US,
                quality: colour_quality,
                step_outcome_id: Some(outcome),
                source: synthetic("colour camera"),
            })?;
            let mut depth_quality = quality;
            depth_quality.insert(
                DEPTH_INTRINSICS_KEY.into(),
                serde_json::to_value(depth.intrinsics).unwrap(),
            );
            depth_quality.insert(DEPTH_SCALE_KEY.into(), 1.0.into());
            let depth_capture = w.add_capture(&NewCapture {
                consultation_id: c,
                protocol_step: step.into(),
                stream_role: "depth".into(),
                media: depth_media,
                frame_time_us: COLOUR_US + gap_us,
                quality: depth_quality,
                step_outcome_id: Some(outcome),
                source: synthetic("depth sensor"),
            })?;
            w.add_landmark_set(&NewLandmarkSet {
                capture_id: colour,
                scheme: "ibug68".into(),
                source: LandmarkSource::Manual {
                    annotator: "annotator".into(),
                },
                supersedes: None,
                points: points
                    .iter()
                    .map(|p| LandmarkPoint {
                        x: p.x,
                        y: p.y,
                        visibility: Visibility::Visible,
                    })
                    .collect(),
            })?;
            Ok((c, colour, depth_capture))
        })
        .unwrap()
}

/// The frontal-neutral measurements of the 68-point set whose millimetre versions are checked.
const MEASUREMENTS: [(&str, &str, &str); 4] = [
    ("face_height", "nose_bridge_0", "jaw_08"),
    ("nose_to_upper_lip", "nose_base_2", "outer_lip_03"),
    ("lower_lip_to_chin", "outer_lip_09", "jaw_08"),
    ("face_width", "jaw_00", "jaw_16"),
];

#[test]
fn registered_depth_gives_millimetre_features_within_the_sensor_and_pixel_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    let mesh = head_mesh(&HeadShape::default()).unwrap();
    let frontal = SyntheticCamera::booth(StreamRole::Frontal, None);
    let noise = KinectNoise::default();
    let depth_camera = SyntheticCamera::booth(StreamRole::Depth, Some(noise.clone()));
    let render = render_depth(
        &mesh,
        &depth_camera.intrinsics,
        depth_camera.width,
        depth_camera.height,
        &depth_camera.rig,
    );
    let depth_mm = sensor_depth_mm(&render, Some(&noise), &mut ChaCha8Rng::seed_from_u64(14));
    let points = landmarks(&frontal);
    let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
    let index = |id: &str| scheme.points().iter().position(|p| p.id == id).unwrap();

    // Calibration v1 covers the depth camera and the transform, not the frontal camera; v2
    // covers both. A capture keeps the version in force when it was stored.
    store
        .save_calibration(
            ACTOR,
            &rig_calibration(&frontal, &depth_camera, false),
            "rig",
        )
        .unwrap();
    let (under_v1, _, _) = stored_step(
        &mut store,
        STEP,
        &frontal,
        &depth_camera,
        &depth_mm,
        &points,
        IntrinsicsOrigin::Calibrated(1),
        DEPTH_GAP_US,
    );
    store
        .save_calibration(
            ACTOR,
            &rig_calibration(&frontal, &depth_camera, true),
            "rig",
        )
        .unwrap();
    let (calibrated, colour, depth_capture) = stored_step(
        &mut store,
        STEP,
        &frontal,
        &depth_camera,
        &depth_mm,
        &points,
        IntrinsicsOrigin::Calibrated(2),
        DEPTH_GAP_US,
    );

    let stored = service::consultation_shapes(&store, calibrated).unwrap();
    let provenance = &stored.depth[STEP];
    assert_eq!(provenance.colour_capture, colour);
    assert_eq!(provenance.depth_capture, depth_capture);
    assert_eq!(provenance.gap_us, DEPTH_GAP_US);
    assert_eq!(provenance.origin, IntrinsicsOrigin::Calibrated(2));
    assert!(stored.captures.contains(&depth_capture));
    let features = distance_features(&stored.shapes, FeatureSetId::Ibug68V1);
    for (measurement, from, to) in MEASUREMENTS {
        let name = format!("{STEP}.{measurement}_mm");
        let (a, na) = truth_point(&mesh, &frontal, &points[index(from)]).unwrap();
        let (b, nb) = truth_point(&mesh, &frontal, &points[index(to)]).unwrap();
        let truth = (b - a).norm();
        let bound = point_bound_mm(&a, &na, &frontal, &depth_camera)
            + point_bound_mm(&b, &nb, &frontal, &depth_camera);
        let Some(&measured) = features.values.get(&name) else {
            let reason = features.missing.iter().find(|m| m.name == name);
            panic!("{name} missing: {reason:?}");
        };
        eprintln!("{name}: {measured:.2} mm, truth {truth:.2} mm, bound {bound:.2} mm");
        assert!(
            (measured - truth).abs() <= bound,
            "{name}: {measured:.2} mm, truth {truth:.2} mm, bound {bound:.2} mm"
        );
        assert_eq!(
            features.millimetre_origins.get(&name),
            Some(&IntrinsicsOrigin::Calibrated(2)),
            "{name}"
        );
    }
    // The image-plane features carry no origin: only millimetres do.
    assert!(features
        .millimetre_origins
        .keys()
        .all(|name| name.ends_with("_mm")));

    // Under v1 the frontal camera was not calibrated: the same millimetres (the nominal
    // intrinsics are the synthetic camera's own) marked nominal.
    let nominal = service::consultation_shapes(&store, under_v1).unwrap();
    assert_eq!(nominal.depth[STEP].origin, IntrinsicsOrigin::Nominal);
    let nominal_features = distance_features(&nominal.shapes, FeatureSetId::Ibug68V1);
    let name = format!("{STEP}.face_height_mm");
    assert_eq!(
        nominal_features.values.get(&name),
        features.values.get(&name)
    );
    assert_eq!(
        nominal_features.millimetre_origins.get(&name),
        Some(&IntrinsicsOrigin::Nominal)
    );
}

#[test]
fn depth_is_not_registered_without_a_transform_or_from_another_moment() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    let frontal = SyntheticCamera::booth(StreamRole::Frontal, None);
    let depth_camera = SyntheticCamera::booth(StreamRole::Depth, None);
    let depth_mm = vec![700u16; (depth_camera.width * depth_camera.height) as usize];
    let points = landmarks(&frontal);
    let name = format!("{STEP}.face_height_mm");
    let reason_of = |store: &Store, consultation| {
        let stored = service::consultation_shapes(store, consultation).unwrap();
        assert!(stored.depth.is_empty());
        let features = distance_features(&stored.shapes, FeatureSetId::Ibug68V1);
        assert!(!features.values.contains_key(&name));
        features
            .missing
            .into_iter()
            .find(|m| m.name == name)
            .unwrap()
            .reason
    };

    // An uncalibrated booth: the depth camera's pose relative to the webcam is unknown.
    let (uncalibrated, colour, _) = stored_step(
        &mut store,
        STEP,
        &frontal,
        &depth_camera,
        &depth_mm,
        &points,
        IntrinsicsOrigin::Nominal,
        DEPTH_GAP_US,
    );
    let reason = reason_of(&store, uncalibrated);
    assert!(
        reason.contains("not calibrated") && reason.contains(&format!("capture {colour}")),
        "{reason}"
    );

    // A depth frame from another moment of the step is not used.
    store
        .save_calibration(
            ACTOR,
            &rig_calibration(&frontal, &depth_camera, true),
            "rig",
        )
        .unwrap();
    let (late, _, depth_capture) = stored_step(
        &mut store,
        STEP,
        &frontal,
        &depth_camera,
        &depth_mm,
        &points,
        IntrinsicsOrigin::Calibrated(1),
        MAX_DEPTH_GAP_US + 1_000,
    );
    let reason = reason_of(&store, late);
    assert!(
        reason.contains(&format!("capture {depth_capture}")) && reason.contains("101 ms"),
        "{reason}"
    );

    // The measured bedside values say why they are absent too.
    let measured = service::measured_bedside(&store, late).unwrap();
    assert!(measured.thyromental_distance().is_none());
    assert!(measured.interincisor_gap().is_none());
}
