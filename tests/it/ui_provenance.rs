//! Provenance and review in the window (issue 10): settings that fail to load are shown with
//! their file and field and stop the booth; the review of a consultation stored from the demo
//! recording's real frames shows a thumbnail of every stored frame, the landmark overlay and
//! its toggle, the gate metrics at capture time, the operator's reasons, the DEMO mark, and a
//! frame enlarged with zoom.

use std::path::Path;

use airway_booth::booth::BoothSettings;
use airway_booth::domain::{CaptureSource, Consent, Consultation, Identity, Patient};
use airway_booth::protocol::StepOutcome;
use airway_booth::store::captures::NewCapture;
use airway_booth::store::landmarks::{LandmarkPoint, LandmarkSource, NewLandmarkSet, Visibility};
use airway_booth::store::{DataDir, RowId, Store};
use airway_booth::ui::BoothApp;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;

const DEMO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/ui-assets/demo/recording");

/// 68 points on an ellipse over the demo portrait's face (512 × 512 frame): where they are
/// does not matter here, only that the overlay draws them where the set says.
fn ellipse_points() -> Vec<LandmarkPoint> {
    (0..68)
        .map(|i| {
            let t = i as f64 / 68.0 * std::f64::consts::TAU;
            LandmarkPoint {
                x: 232.0 + 62.0 * t.cos(),
                y: 160.0 + 82.0 * t.sin(),
                visibility: Visibility::Visible,
            }
        })
        .collect()
}

/// Every step of the default protocol with an outcome, from the demo's frames: automatic
/// captures with gate metrics and landmarks, a manual capture with its clip and reason, the
/// operator-confirmed lip bite, and the skipped depth scan.
fn reviewed_consultation(data_dir: &DataDir) -> RowId {
    let mut store = Store::open(data_dir).unwrap();
    let protocol = airway_booth::protocol::Protocol::default_booth().unwrap();
    let source = CaptureSource::Demo {
        path: DEMO.into(),
        sha256: airway_booth::capture::provenance::recording_fingerprint(Path::new(DEMO)).unwrap(),
    };
    store
        .write("nurse", |w| {
            let patient = w.create_patient(&Patient {
                study_id: w.new_study_id()?,
                identity: Identity {
                    full_name: "Eileen Review".into(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: None,
                consent: Consent::not_given(),
            })?;
            let consultation = w.add_consultation(
                patient,
                &Consultation {
                    visit_date: chrono::NaiveDate::from_ymd_opt(2026, 12, 16).unwrap(),
                    operator: "nurse".into(),
                    stated_age_years: Some(50),
                    dentures: None,
                    beard: None,
                    assessment: Default::default(),
                },
            )?;
            let model = w.register_model(&airway_booth::store::models::NewModel {
                kind: "landmarks_ert".into(),
                parameters: serde_json::Map::new(),
                metrics: serde_json::Map::new(),
                file: airway_booth::store::models::ModelFile::External(
                    "/usr/share/dlib/shape_predictor_68_face_landmarks.dat".into(),
                ),
            })?;
            for (index, step) in protocol.steps.iter().enumerate() {
                let outcome = match step.id.as_str() {
                    "depth_scan" => StepOutcome::Skipped {
                        reason: "no depth sensor in this room".into(),
                    },
                    "rotation_left" => StepOutcome::CapturedManually {
                        reason: "patient turns only 30 degrees".into(),
                    },
                    _ => StepOutcome::Captured,
                };
                let outcome_id = w.record_step_outcome(consultation, &step.id, &outcome)?;
                if matches!(outcome, StepOutcome::Skipped { .. }) {
                    continue;
                }
                let clip = if step.id == "rotation_left" { 6 } else { 0 };
                for frame in 0..=clip {
                    let file = format!("{DEMO}/frontal/{:06}.jpg", (index * 3 + frame) % 45);
                    let bytes = std::fs::read(&file).unwrap();
                    let media = w.put_media(&bytes, "image/jpeg", None)?;
                    let best = frame == 0;
                    let mut quality = serde_json::Map::new();
                    quality.insert("best_frame".into(), best.into());
                    quality.insert("gate_score".into(), serde_json::json!(0.91));
                    if best {
                        quality.insert(
                            "gate_metrics".into(),
                            serde_json::json!({
                                "frontalness_deg": 3.4, "inter_ocular_px": 96.0,
                                "mouth_opening": 0.04, "eye_openness_right": 0.3,
                                "eye_openness_left": 0.3, "stillness_motion": 0.006
                            }),
                        );
                    }
                    if step.id == "upper_lip_bite" {
                        quality.insert("operator_confirmed".into(), true.into());
                    }
                    let capture = w.add_capture(&NewCapture {
                        consultation_id: consultation,
                        protocol_step: step.id.clone(),
                        stream_role: "frontal".into(),
                        media,
                        frame_time_us: (index * 1_000_000 + frame * 66_000) as u64,
                        quality,
                        step_outcome_id: Some(outcome_id),
                        source: source.clone(),
                    })?;
                    if best {
                        w.add_landmark_set(&NewLandmarkSet {
                            capture_id: capture,
                            scheme: "ibug68".into(),
                            source: LandmarkSource::Auto { model_id: model.0 },
                            supersedes: None,
                            points: ellipse_points(),
                        })?;
                    }
                }
            }
            Ok(consultation)
        })
        .unwrap()
}

/// Runs the window until the review's worker has delivered every visible frame.
pub fn until_frames_loaded(harness: &mut Harness<'_>) {
    // Done when five frames in a row have nothing in hand (a frame may queue new requests
    // after its label was drawn).
    let start = std::time::Instant::now();
    let mut quiet = 0;
    while quiet < 5 {
        assert!(
            start.elapsed().as_secs() < 30,
            "the frames did not load within 30 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
        harness.step();
        quiet = if harness.query_by_label("loading frames…").is_some() {
            0
        } else {
            quiet + 1
        };
    }
}

/// The frontal camera of the demo recording (640×480) as a stored calibration.
fn one_camera_calibration() -> airway_booth::capture::calibration::BoothCalibration {
    use airway_booth::capture::calibration::{
        Board, BoothCalibration, CameraModel, Distortion, StreamCalibration,
    };
    BoothCalibration {
        streams: vec![StreamCalibration {
            role: airway_booth::capture::StreamRole::Frontal,
            camera: CameraModel {
                width: 640,
                height: 480,
                fx: 610.0,
                fy: 604.0,
                cx: 327.4,
                cy: 236.1,
                distortion: Distortion::default(),
            },
            rms_px: 0.18,
            views_used: 12,
            board: Board::new(9, 6, 25.0).unwrap(),
        }],
        extrinsics: vec![],
    }
}

#[test]
fn the_review_shows_every_frame_with_its_landmarks_metrics_and_reasons() {
    assert!(
        super::booth::dlib_model_available(),
        "install libdlib-data (make test does)"
    );
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let consultation = reviewed_consultation(&data_dir);
    let mut store = Store::open(&data_dir).unwrap();
    // A calibrated booth: the screen names the version its cameras' millimetres rest on.
    store
        .save_calibration("nurse", &one_camera_calibration(), "")
        .unwrap();
    let mut app = BoothApp::new(store, "nurse".into(), BoothSettings::demo().unwrap());
    app.start_capture(consultation);
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1400.0, 900.0))
        .build_ui(move |ui| app.ui(ui));
    until_frames_loaded(&mut harness);
    harness.get_by_label("Review");
    harness.get_by_label("Cameras: booth calibration v1");
    // The mark of demo frames, on the review itself and in the banner above it.
    harness.get_by_label_contains("DEMO — captures replayed from the demo recording");
    harness.get_by_label_contains("DEMO — these frames are not photographs of this patient");
    // Outcomes with the operator's reasons, and the gate metrics at capture.
    harness.get_by_label("captured by hand — reason: patient turns only 30 degrees");
    harness.get_by_label("skipped — reason: no depth sensor in this room");
    harness.get_by_label("captured when the operator confirmed the pose");
    assert!(
        harness
            .get_all_by_label_contains("head 3.4° from frontal")
            .count()
            == 8
    );
    // A thumbnail for every stored frame: one best frame per captured step (8 of the 9, the
    // depth scan was skipped), and the six clip frames of the manual rotation.
    assert_eq!(
        harness.get_all_by_label_contains(" frontal frame ").count(),
        8 + 6
    );
    harness.get_by_label("Turn the head left frontal frame 7");
    harness.snapshot_options("review_thumbnails", &temporary_data_folder());

    harness.get_by_label("Show landmarks").click();
    harness.run_steps(2);
    harness.snapshot_options("review_thumbnails_no_landmarks", &temporary_data_folder());
    harness.get_by_label("Show landmarks").click();
    harness.run_steps(2);

    harness
        .get_by_label("Frontal, neutral frontal frame 1 (best)")
        .click();
    until_frames_loaded(&mut harness);
    harness.get_by_label_contains("Frontal, neutral — frontal frame");
    harness.get_by_label_contains("source: the DEMO recording (sha256 ");
    harness.get_by_label("1:1").click();
    harness.run_steps(2);
    harness.snapshot_options("review_enlarged", &temporary_data_folder());
}

#[test]
fn settings_that_fail_to_load_are_shown_with_file_and_field_and_stop_the_booth() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let consultation = reviewed_consultation(&data_dir);
    let file = dir.path().join("settings.json");
    std::fs::write(
        &file,
        r#"{"frontal": "demo", "profile": "demo", "depth": 7, "landmark_model": "/x.dat"}"#,
    )
    .unwrap();
    let settings =
        airway_booth::booth::settings::load_booth_settings(dir.path()).map_err(|e| e.to_string());
    let store = Store::open(&data_dir).unwrap();
    let mut app = BoothApp::with_settings(store, "nurse".into(), settings);
    app.start_capture(consultation);
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1000.0, 700.0))
        .build_ui(move |ui| app.ui(ui));
    harness.run();
    let named = format!("{}: field depth: must be text, found 7", file.display());
    harness.get_by_label_contains(&format!("The booth settings cannot be used, so the booth will not start until they are fixed on the Settings screen: {named}"));
    harness.get_by_label_contains(&format!(
        "Cannot start the booth: the settings cannot be used: {named}"
    ));
    assert!(
        harness.query_by_label("Review").is_none(),
        "the booth started"
    );
    harness.get_by_label("Settings").click();
    harness.run();
    harness.get_by_label_contains("The saved settings cannot be read");
}

/// The temporary data folder's name in the top bar (about 130 × 18 px of text) differs
/// between runs; nothing else may.
fn temporary_data_folder() -> egui_kittest::SnapshotOptions {
    egui_kittest::SnapshotOptions::new().max_failed_pixels(130 * 18)
}
