//! The booth's stored calibration (issue 14): versions with date and author, audited,
//! append-only; recordings' manifests carry the calibration in force and replay reads it back;
//! a manifest without one stays valid and is nominal; `calibrate --save` stores a version.

use std::path::Path;

use airway_booth::capture::calibration::{
    Board, BoothCalibration, CameraModel, Distortion, IntrinsicsOrigin, Pose, StreamCalibration,
    StreamExtrinsics,
};
use airway_booth::capture::recording::{create_calibrated_recording, create_recording, Manifest};
use airway_booth::capture::{
    Frame, FrameData, Intrinsics, PixelFormat, Recording, StreamInfo, StreamRole,
};
use airway_booth::store::{DataDir, Store, StoreError};

fn camera(fx: f64) -> CameraModel {
    CameraModel {
        width: 64,
        height: 48,
        fx,
        fy: fx + 1.0,
        cx: 31.0,
        cy: 24.5,
        distortion: Distortion {
            k1: -0.1,
            ..Distortion::default()
        },
    }
}

fn stream(role: StreamRole, fx: f64) -> StreamCalibration {
    StreamCalibration {
        role,
        camera: camera(fx),
        rms_px: 0.15,
        views_used: 12,
        board: Board::new(9, 6, 25.0).unwrap(),
    }
}

fn depth_info(width: u32) -> StreamInfo {
    StreamInfo {
        role: StreamRole::Depth,
        width,
        height: 48,
        pixel_format: PixelFormat::Depth16,
        nominal_fps: 30.0,
        intrinsics: Intrinsics {
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
        },
        depth_scale_mm: Some(1.0),
        device: "synthetic".into(),
    }
}

fn write_one_frame(
    dir: &Path,
    info: &StreamInfo,
    calibration: Option<&airway_booth::capture::calibration::CalibrationInForce>,
) {
    let mut writers =
        create_calibrated_recording(dir, std::slice::from_ref(info), "test", calibration).unwrap();
    let frame = Frame {
        index: 0,
        timestamp_ns: 1,
        width: info.width,
        height: info.height,
        data: FrameData::Depth16(vec![600u16; info.pixel_count()].into()),
    };
    writers[0].write(&frame).unwrap();
    writers.pop().unwrap().finish().unwrap();
}

#[test]
fn calibrations_are_versioned_audited_and_append_only() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    assert_eq!(store.calibration_in_force().unwrap(), None);
    let first = BoothCalibration {
        streams: vec![stream(StreamRole::Frontal, 60.0)],
        extrinsics: vec![],
    };
    let v1 = store
        .save_calibration("dr.cal", &first, "first board")
        .unwrap();
    assert_eq!(v1.version, 1);
    assert_eq!(v1.created_by, "dr.cal");
    let mut second = first.clone();
    second.streams.push(stream(StreamRole::Depth, 50.5));
    second.extrinsics.push(StreamExtrinsics {
        from: StreamRole::Depth,
        to: StreamRole::Frontal,
        pose: Pose {
            rvec: [0.0, 0.01, 0.0],
            tvec: [25.0, 0.0, 0.0],
        },
        rms_px: 0.3,
        views: 6,
    });
    let v2 = store.save_calibration("dr.cal", &second, "").unwrap();
    assert_eq!(v2.version, 2);
    let in_force = store.calibration_in_force().unwrap().unwrap();
    assert_eq!(in_force, v2);
    assert_eq!(in_force.calibration, second);
    assert_eq!(
        store.calibration_version(1).unwrap().unwrap().calibration,
        first
    );
    let history = store.calibration_history().unwrap();
    assert_eq!(
        history.iter().map(|h| h.version).collect::<Vec<_>>(),
        vec![2, 1]
    );
    assert_eq!(history[1].note, "first board");
    assert_eq!(history[0].streams, vec!["frontal", "depth"]);

    // Audited in the same transaction, with the values.
    let audited: i64 = store
        .connection()
        .query_row(
            "SELECT count(*) FROM audit_log WHERE table_name = 'booth_calibrations'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(audited, 2);
    // Append-only: an old version cannot be rewritten.
    let update = store.connection().execute(
        "UPDATE booth_calibrations SET note = 'x' WHERE version = 1",
        [],
    );
    assert!(update.unwrap_err().to_string().contains("append-only"));

    // A camera with a non-finite focal length is refused, naming the stream; nothing stored.
    let mut bad = first.clone();
    bad.streams[0].camera.fx = f64::INFINITY;
    match store.save_calibration("dr.cal", &bad, "") {
        Err(StoreError::Invalid { field, reason }) => {
            assert_eq!(field, "calibration");
            assert!(reason.contains("streams[0] (frontal)"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(store.calibration_history().unwrap().len(), 2);
}

#[test]
fn manifests_carry_the_calibration_and_replay_reads_it_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path().join("site"))).unwrap();
    let cal = BoothCalibration {
        streams: vec![stream(StreamRole::Depth, 52.0)],
        extrinsics: vec![],
    };
    let in_force = store.save_calibration("dr.cal", &cal, "").unwrap();

    // Calibrated: the manifest holds version and values; replay's stream info has the
    // calibrated intrinsics instead of the nominal 50/50/31.5/23.5.
    let calibrated = dir.path().join("calibrated");
    write_one_frame(&calibrated, &depth_info(64), Some(&in_force));
    let recording = Recording::open(&calibrated).unwrap();
    assert_eq!(recording.manifest().calibration.as_ref(), Some(&in_force));
    let (k, origin) = recording
        .manifest()
        .stream_intrinsics(StreamRole::Depth)
        .unwrap();
    assert_eq!(origin, IntrinsicsOrigin::Calibrated(1));
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (52.0, 53.0, 31.0, 24.5));
    assert_eq!(
        recording.stream(StreamRole::Depth).unwrap().info.intrinsics,
        k
    );

    // A stream whose size differs from the calibrated camera's keeps its nominal intrinsics.
    let other_size = dir.path().join("other-size");
    write_one_frame(&other_size, &depth_info(80), Some(&in_force));
    let (k, origin) = Manifest::read(&other_size)
        .unwrap()
        .stream_intrinsics(StreamRole::Depth)
        .unwrap();
    assert_eq!(origin, IntrinsicsOrigin::Nominal);
    assert_eq!(k.fx, 50.0);

    // Uncalibrated (and every recording made before issue 14): no field, valid, nominal.
    let nominal = dir.path().join("nominal");
    let info = depth_info(64);
    let mut writers = create_recording(&nominal, std::slice::from_ref(&info), "test").unwrap();
    writers[0]
        .write(&Frame {
            index: 0,
            timestamp_ns: 1,
            width: 64,
            height: 48,
            data: FrameData::Depth16(vec![0u16; 64 * 48].into()),
        })
        .unwrap();
    writers.pop().unwrap().finish().unwrap();
    let text = std::fs::read_to_string(nominal.join("manifest.json")).unwrap();
    assert!(!text.contains("calibration"), "{text}");
    let recording = Recording::open(&nominal).unwrap();
    assert_eq!(recording.manifest().calibration, None);
    assert_eq!(
        recording
            .manifest()
            .stream_intrinsics(StreamRole::Depth)
            .unwrap()
            .1,
        IntrinsicsOrigin::Nominal
    );

    // A manifest whose calibration is damaged is refused, naming the field.
    let manifest_path = calibrated.join("manifest.json");
    let text = std::fs::read_to_string(&manifest_path).unwrap();
    std::fs::write(
        &manifest_path,
        text.replacen("\"fx\": 52.0", "\"fx\": -52.0", 1),
    )
    .unwrap();
    let error = Recording::open(&calibrated).unwrap_err().to_string();
    assert!(error.contains("calibration.streams[0] (depth)"), "{error}");
}

/// `calibrate --save` on a signed-in site stores the frontal camera as version 1 (the
/// fixture's OpenCV fx within 0.5 %, the tolerance), and a second save of the profile
/// keeps the frontal one in version 2.
#[test]
fn calibrate_save_stores_a_new_version() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("site");
    let data = DataDir::at(&root);
    let mut first = Store::open(&data).unwrap();
    first
        .create_first_administrator("admin", "admin password")
        .unwrap();
    drop(first);
    Store::sign_in(&data, "admin", "admin password")
        .unwrap()
        .create_account(
            "admin",
            "dr.cal",
            airway_booth::store::roles::Role::Clinician,
            "dr.cal password",
        )
        .unwrap();
    let views = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/calibration/views");
    let run = |stream: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_airway-booth"))
            .args(["--data-dir", root.to_str().unwrap(), "--user", "dr.cal"])
            .args([
                "calibrate",
                "--images",
                views,
                "--board",
                "9x6",
                "--square-mm",
                "25",
            ])
            .args(["--save", "--stream", stream, "--note", "fixture views"])
            .env("AIRWAY_BOOTH_PASSWORD", "dr.cal password")
            .output()
            .unwrap()
    };
    let out = run("frontal");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("saved as booth calibration v1 (frontal stream) by dr.cal"),
        "{stdout}"
    );
    assert!(run("profile").status.success());
    let store = Store::sign_in(&data, "dr.cal", "dr.cal password").unwrap();
    let in_force = store.calibration_in_force().unwrap().unwrap();
    assert_eq!(in_force.version, 2);
    assert_eq!(in_force.created_by, "dr.cal");
    let roles: Vec<_> = in_force
        .calibration
        .streams
        .iter()
        .map(|s| s.role)
        .collect();
    assert_eq!(roles, vec![StreamRole::Frontal, StreamRole::Profile]);
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/calibration/opencv_reference.json"
    ))
    .unwrap();
    let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
    let fx = in_force.calibration.streams[0].camera.fx;
    let expected = reference["fx"].as_f64().unwrap();
    assert!(
        (fx - expected).abs() / expected < 0.005,
        "fx {fx} vs OpenCV {expected}"
    );
    assert_eq!(
        store.calibration_history().unwrap()[1].note,
        "fixture views"
    );
}

/// `fuse` of a recording made under a calibration integrates with the calibrated depth camera
/// (not the manifest's nominal one, here deliberately 10 % off) and its report names the
/// version.
#[test]
fn fusion_of_a_calibrated_recording_uses_the_calibrated_depth_camera() {
    use airway_booth::capture::calibration::CalibrationInForce;
    use airway_booth::recon::clip::{fuse_recording, IntrinsicsSource};
    use airway_booth::recon::fusion::FusionSettings;
    use airway_booth::recon::sequence::SyntheticSequence;
    let sequence = SyntheticSequence::head_turn(3, 5.0, false, 6).unwrap();
    let camera = &sequence.camera;
    let truth = camera.intrinsics;
    let info = StreamInfo {
        role: StreamRole::Depth,
        width: camera.width,
        height: camera.height,
        pixel_format: PixelFormat::Depth16,
        nominal_fps: 30.0,
        intrinsics: Intrinsics {
            fx: truth.fx * 1.1,
            fy: truth.fy * 1.1,
            ..truth
        },
        depth_scale_mm: Some(1.0),
        device: "synthetic depth sensor".into(),
    };
    let calibration = CalibrationInForce {
        version: 4,
        created_at: "2026-12-17T07:00:00.000Z".into(),
        created_by: "dr.cal".into(),
        calibration: BoothCalibration {
            streams: vec![StreamCalibration {
                role: StreamRole::Depth,
                camera: CameraModel {
                    width: camera.width,
                    height: camera.height,
                    fx: truth.fx,
                    fy: truth.fy,
                    cx: truth.cx,
                    cy: truth.cy,
                    distortion: Distortion::default(),
                },
                rms_px: 0.2,
                views_used: 10,
                board: Board::new(9, 6, 25.0).unwrap(),
            }],
            extrinsics: vec![],
        },
    };
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take");
    let mut writers = create_calibrated_recording(
        &take,
        std::slice::from_ref(&info),
        "test",
        Some(&calibration),
    )
    .unwrap();
    for (k, frame) in sequence.frames.iter().enumerate() {
        writers[0]
            .write(&Frame {
                index: k as u64,
                timestamp_ns: 1 + k as i64 * 33_000_000,
                width: camera.width,
                height: camera.height,
                data: FrameData::Depth16(
                    frame
                        .mm
                        .iter()
                        .map(|&d| d as u16)
                        .collect::<Vec<_>>()
                        .into(),
                ),
            })
            .unwrap();
    }
    writers.pop().unwrap().finish().unwrap();
    let fused = fuse_recording(&take, None, FusionSettings::default(), &mut |_, _| true).unwrap();
    assert_eq!(
        fused.report.intrinsics_source,
        IntrinsicsSource::Calibrated(4)
    );
    assert_eq!(fused.report.intrinsics, truth);
    assert!(fused.report.frames_used >= 2);
}
