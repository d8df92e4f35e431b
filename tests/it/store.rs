//! Store integration tests: round trips of every entity, migrations, WAL snapshots, audit
//! atomicity, media checks, online backup under load, the SIGKILL crash test, and rejection
//! of malformed or out-of-range input with the field named.

use std::collections::HashSet;
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use chrono::NaiveDate;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use airway_booth::cli::db::{self as db_cli, DbCommand};
use airway_booth::cli::export::{self as export_cli, ExportCommand};
use airway_booth::cli::patients::{self as patients_cli, PatientsCommand};
use airway_booth::domain::CaptureSource;
use airway_booth::domain::{
    Accessory, AlternativeTechnique, BedsideAssessment, BedsideMeasurements, Blade, BladeKind,
    Centimetres, Consent, Consultation, CormackLehane, Degrees, GroundTruthLabel, History,
    Identity, IntubationRecord, Kilograms, LaryngealPressure, LiftingForce, MallampatiClass,
    MandibularSubluxation, MaskVentilationGrade, Patient, PreviousDifficultIntubation, Severity,
    Sex, StudyId, UpperLipBiteClass, VocalCords,
};
use airway_booth::protocol::StepOutcome;
use airway_booth::store::audit::{entries_for_row, AuditAction};
use airway_booth::store::captures::{NewCapture, NewScan};
use airway_booth::store::check::{check, remove_orphans};
use airway_booth::store::landmarks::{
    LandmarkPoint, LandmarkSource, NewLandmarkSet, ReviewVerdict, Visibility,
};
use airway_booth::store::models::{ModelFile, NewModel, NewPrediction};
use airway_booth::store::schema::latest_version;
use airway_booth::store::{DataDir, MediaHash, RowId, Store, StoreError};

const ACTOR: &str = "dr.martin";

pub(crate) fn date(y: i32, m: u32, d: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(y, m, d).unwrap()
}

fn temp_store() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&DataDir::at(dir.path())).unwrap();
    (dir, store)
}

pub(crate) fn patient(study_id: StudyId, name: &str) -> Patient {
    Patient {
        study_id,
        identity: Identity {
            full_name: name.into(),
            date_of_birth: Some(date(1961, 3, 9)),
            hospital_record_number: Some("H-770012".into()),
        },
        sex: Some(Sex::Female),
        consent: Consent {
            given: true,
            date: Some(date(2016, 4, 1)),
            recorded_by: Some("Dr Martin".into()),
        },
    }
}

/// A consultation whose scores are worked out by hand in `cohort_export_*` below.
pub(crate) fn consultation() -> Consultation {
    Consultation {
        visit_date: date(2016, 4, 12),
        operator: "Dr Martin".into(),
        stated_age_years: None,
        dentures: Some(false),
        beard: Some(true),
        assessment: BedsideAssessment {
            height_cm: Some(Centimetres(170.0)),
            weight_kg: Some(Kilograms(95.0)),
            history: History {
                previous_difficult_intubation: Some(PreviousDifficultIntubation::None),
                diseases_associated_with_difficult_intubation: Some(false),
                airway_pathology_symptoms: Some(false),
            },
            measurements: BedsideMeasurements {
                mallampati_class: Some(MallampatiClass::Class3),
                thyromental_distance_cm: Some(Centimetres(6.0)),
                interincisor_gap_cm: Some(Centimetres(4.0)),
                mandibular_subluxation: Some(MandibularSubluxation::EdgeToEdge),
                head_neck_movement_deg: Some(Degrees(90.0)),
                upper_lip_bite_class: Some(UpperLipBiteClass::ClassII),
                neck_circumference_cm: Some(Centimetres(40.0)),
                thyrosternal_distance_cm: Some(Centimetres(7.0)),
                receding_mandible: Some(Severity::Moderate),
                buck_teeth: Some(Severity::Normal),
            },
        },
    }
}

/// IDS by thesis Table 2.1: N1 = 1 (2 attempts), N2 = 0, N3 = 1 (one technique), N4 = 1
/// (grade 2b counts as 2), N5 = 1 (increased force), N6 = 1 (pressure), N7 = 0 → IDS 5.
pub(crate) fn intubation() -> IntubationRecord {
    IntubationRecord {
        intubation_date: Some(date(2016, 4, 20)),
        intubation_time: airway_booth::domain::intubation::parse_time("07:40").ok(),
        intubator: Some("Dr Resident".into()),
        attempts: Some(2),
        operators: Some(1),
        alternative_techniques: Some(vec![AlternativeTechnique::BougieAdded]),
        cormack_lehane_grade: Some(CormackLehane::Grade2b),
        blind_intubation_success: false,
        lifting_force: Some(LiftingForce::Increased),
        laryngeal_pressure: Some(LaryngealPressure::Applied),
        vocal_cords: Some(VocalCords::Abducted),
        impossible_intubation: false,
        mask_ventilation: Some(MaskVentilationGrade::WithAdjuvant),
        blade: Some(Blade {
            kind: BladeKind::Macintosh,
            size: 3,
        }),
        intubator_training_years: Some(4),
        accessories: vec![Accessory::ExternalLaryngealManipulation, Accessory::Bougie],
        airway_injuries: vec![],
        notes: Some("first attempt by resident".into()),
    }
}

pub(crate) fn png(width: u32, height: u32, seed: u8) -> Vec<u8> {
    let image = image::RgbImage::from_fn(width, height, |x, y| {
        image::Rgb([seed, (x % 256) as u8, (y % 256) as u8])
    });
    let mut bytes = Vec::new();
    image
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
    bytes
}

pub(crate) fn count(store: &Store, table: &str) -> i64 {
    store
        .connection()
        .query_row(&format!("SELECT count(*) FROM {table}"), [], |row| {
            row.get(0)
        })
        .unwrap()
}

fn enrol(store: &mut Store, name: &str) -> (RowId, RowId) {
    store
        .write(ACTOR, |w| {
            let study_id = w.new_study_id()?;
            let patient_id = w.create_patient(&patient(study_id, name))?;
            let consultation_id = w.add_consultation(patient_id, &consultation())?;
            Ok((patient_id, consultation_id))
        })
        .unwrap()
}

#[test]
fn every_entity_round_trips() {
    let (_dir, mut store) = temp_store();
    let study_id = StudyId::parse("AB-0123456789").unwrap();
    let original = patient(study_id.clone(), "Jane Doe");
    let patient_id = store.create_patient(ACTOR, &original).unwrap();
    let stored = store.patient(patient_id).unwrap().unwrap();
    assert_eq!(stored.patient, original);
    assert_eq!(stored.site_id, store.local_site());
    assert_eq!(stored.created_by, ACTOR);
    assert_eq!(
        store.patient_by_study_id(&study_id).unwrap().unwrap().id,
        patient_id
    );

    let mut corrected = original.clone();
    corrected.identity.full_name = "Jane Doe-Smith".into();
    corrected.sex = Some(Sex::Other);
    corrected.consent = Consent {
        given: false,
        date: None,
        recorded_by: None,
    };
    store
        .update_patient("nurse.k", patient_id, &corrected)
        .unwrap();
    assert_eq!(
        store.patient(patient_id).unwrap().unwrap().patient,
        corrected
    );
    assert_eq!(
        store.consent_history(patient_id).unwrap(),
        vec![original.consent.clone(), corrected.consent.clone()]
    );

    let consultation_id = store
        .add_consultation(ACTOR, patient_id, &consultation())
        .unwrap();
    let record = store.consultation(consultation_id).unwrap().unwrap();
    assert_eq!(record.consultation, consultation());
    assert_eq!(record.patient_id, patient_id);
    let mut revised = consultation();
    revised.assessment.measurements.mallampati_class = Some(MallampatiClass::Class4);
    revised.assessment.measurements.neck_circumference_cm = None;
    store
        .update_consultation(ACTOR, consultation_id, &revised)
        .unwrap();
    assert_eq!(store.consultations_of(patient_id).unwrap().len(), 1);
    assert_eq!(
        store
            .consultation(consultation_id)
            .unwrap()
            .unwrap()
            .consultation,
        revised
    );

    let (first_id, first_version) = store
        .record_intubation(ACTOR, consultation_id, &intubation())
        .unwrap();
    let mut second = intubation();
    second.cormack_lehane_grade = Some(CormackLehane::Grade3);
    second.blade = None;
    second.alternative_techniques = None;
    // A second record without a reason is refused: a correction says why.
    let refused = store
        .record_intubation("dr.b", consultation_id, &second)
        .unwrap_err();
    assert!(refused.to_string().contains("needs a reason"), "{refused}");
    let (second_id, second_version) = store
        .correct_intubation(
            "dr.b",
            consultation_id,
            &second,
            "grade re-read from the video",
        )
        .unwrap();
    assert_eq!((first_version, second_version), (1, 2));
    let current = store.current_intubation(consultation_id).unwrap().unwrap();
    assert_eq!(
        (current.id, current.supersedes, &current.record),
        (second_id, Some(first_id), &second)
    );
    let history = store.intubation_history(consultation_id).unwrap();
    assert_eq!(
        history.iter().map(|v| &v.record).collect::<Vec<_>>(),
        vec![&intubation(), &second]
    );
    assert_eq!(
        history
            .iter()
            .map(|v| v.correction_reason.as_deref())
            .collect::<Vec<_>>(),
        [None, Some("grade re-read from the video")]
    );

    let frame = png(64, 48, 1);
    let (hash, depth_hash) = store
        .write(ACTOR, |w| {
            Ok((
                w.put_media(&frame, "image/png", None)?,
                w.put_media(&[7u8; 640 * 2], "image/x-depth16", Some((40, 16)))?,
            ))
        })
        .unwrap();
    let info = store.media_info(&hash).unwrap().unwrap();
    assert_eq!(
        (info.mime.as_str(), info.size_bytes, info.dimensions),
        ("image/png", frame.len() as u64, Some((64, 48)))
    );
    assert_eq!(store.read_media(&hash).unwrap(), frame);
    assert_eq!(
        store.media_info(&depth_hash).unwrap().unwrap().dimensions,
        Some((40, 16))
    );

    let mut quality = serde_json::Map::new();
    quality.insert("sharpness".into(), serde_json::json!(0.82));
    quality.insert("yaw_deg".into(), serde_json::json!(-3.5));
    let capture = NewCapture {
        consultation_id,
        protocol_step: "neutral_frontal".into(),
        stream_role: "frontal".into(),
        media: hash,
        frame_time_us: 1_250_000,
        quality,
        step_outcome_id: None,
        source: test_camera(),
    };
    let depth_capture = NewCapture {
        stream_role: "depth".into(),
        media: depth_hash,
        ..capture.clone()
    };
    let capture_id = store.write(ACTOR, |w| w.add_capture(&capture)).unwrap();
    let depth_capture_id = store
        .write(ACTOR, |w| w.add_capture(&depth_capture))
        .unwrap();
    assert_eq!(store.capture(capture_id).unwrap().unwrap().capture, capture);
    assert_eq!(store.captures_of(consultation_id).unwrap().len(), 2);

    let scan = NewScan {
        consultation_id,
        media: depth_hash,
        method: "kinect_fusion".into(),
        parameters: serde_json::Map::from_iter([("voxel_mm".to_owned(), serde_json::json!(1.5))]),
        source_captures: vec![depth_capture_id],
    };
    store.write(ACTOR, |w| w.add_scan(&scan)).unwrap();
    assert_eq!(store.scans_of(consultation_id).unwrap()[0].scan, scan);

    let model_file = store
        .write(ACTOR, |w| {
            w.put_media(b"trained regressor bytes", "application/octet-stream", None)
        })
        .unwrap();
    let landmark_model = NewModel {
        kind: "landmarks_ert".into(),
        parameters: serde_json::Map::from_iter([("cascades".to_owned(), serde_json::json!(10))]),
        metrics: serde_json::Map::from_iter([("nrmse".to_owned(), serde_json::json!(0.041))]),
        file: ModelFile::Media(model_file),
    };
    let (model_id, v1) = store.register_model(ACTOR, &landmark_model).unwrap();
    let dlib = NewModel {
        file: ModelFile::External("/usr/share/dlib/shape_predictor_68_face_landmarks.dat".into()),
        ..landmark_model.clone()
    };
    let (dlib_id, v2) = store.register_model(ACTOR, &dlib).unwrap();
    assert_eq!((v1, v2), (1, 2));
    assert_eq!(
        store.model(model_id).unwrap().unwrap().model,
        landmark_model
    );
    assert_eq!(
        store.latest_model("landmarks_ert").unwrap().unwrap().id,
        dlib_id
    );
    assert_eq!(store.list_models().unwrap().len(), 2);

    let points: Vec<LandmarkPoint> = (0..68)
        .map(|i| LandmarkPoint {
            x: 10.0 + f64::from(i) * 0.5,
            y: 20.25,
            visibility: if i < 60 {
                Visibility::Visible
            } else {
                Visibility::Occluded
            },
        })
        .collect();
    let auto = NewLandmarkSet {
        capture_id,
        scheme: "multipie68".into(),
        source: LandmarkSource::Auto { model_id },
        supersedes: None,
        points: points.clone(),
    };
    let auto_id = store.add_landmark_set(ACTOR, &auto).unwrap();
    let mut moved = points.clone();
    moved[8].y += 3.0;
    moved[67].visibility = Visibility::Absent;
    let manual = NewLandmarkSet {
        source: LandmarkSource::Manual {
            annotator: "annotator.a".into(),
        },
        supersedes: Some(auto_id),
        points: moved,
        ..auto.clone()
    };
    let manual_id = store.add_landmark_set("annotator.a", &manual).unwrap();
    assert_eq!(store.landmark_set(auto_id).unwrap().unwrap().set, auto);
    assert_eq!(store.landmark_set(manual_id).unwrap().unwrap().set, manual);
    assert_eq!(store.landmark_sets_of(capture_id).unwrap().len(), 2);
    let current: Vec<RowId> = store
        .current_landmark_sets(capture_id)
        .unwrap()
        .iter()
        .map(|s| s.id)
        .collect();
    assert_eq!(current, vec![manual_id]);
    store
        .write("reviewer.r", |w| {
            w.review_landmark_set(manual_id, ReviewVerdict::Accepted, Some("chin fixed"))
        })
        .unwrap();
    let reviews = store.reviews_of(manual_id).unwrap();
    assert_eq!(
        (reviews[0].reviewer.as_str(), reviews[0].verdict),
        ("reviewer.r", ReviewVerdict::Accepted)
    );

    let prediction = NewPrediction {
        consultation_id,
        model_id,
        predicted_label: Some(GroundTruthLabel::Difficult),
        score: Some(0.73),
        outputs: serde_json::Map::from_iter([("p_easy".to_owned(), serde_json::json!(0.27))]),
        input_captures: vec![capture_id],
    };
    store.add_prediction(ACTOR, &prediction).unwrap();
    assert_eq!(
        store.predictions_of(consultation_id).unwrap()[0].prediction,
        prediction
    );
    assert!(check(&store).unwrap().is_ok(), "{}", check(&store).unwrap());
}

#[test]
fn migrations_run_from_empty_and_reopening_is_idempotent() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path().join("fresh"));
    let mut store = Store::open(&data).unwrap();
    assert_eq!(store.migration_report().from_version, 0);
    assert_eq!(store.schema_version().unwrap(), latest_version());
    let site = store.local_site();
    let (patient_id, _) = enrol(&mut store, "Ann Example");
    let tables_before = count(&store, "sqlite_schema");
    drop(store);
    for _ in 0..2 {
        let store = Store::open(&data).unwrap();
        assert!(store.migration_report().applied.is_empty());
        assert_eq!(store.migration_report().from_version, latest_version());
        assert_eq!(store.local_site(), site, "one site per installation");
        assert_eq!(count(&store, "sqlite_schema"), tables_before);
        assert!(store.patient(patient_id).unwrap().is_some());
        let mode: String = store
            .connection()
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        let foreign_keys: i64 = store
            .connection()
            .query_row("PRAGMA foreign_keys", [], |r| r.get(0))
            .unwrap();
        let synchronous: i64 = store
            .connection()
            .query_row("PRAGMA synchronous", [], |r| r.get(0))
            .unwrap();
        assert_eq!(
            (mode.as_str(), foreign_keys, synchronous),
            ("wal", 1, 2),
            "WAL, foreign keys, synchronous=FULL"
        );
    }
}

#[test]
fn a_database_from_a_newer_version_is_refused_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    drop(Store::open(&data).unwrap());
    let future = latest_version() + 1;
    {
        let conn = rusqlite::Connection::open(data.database_path()).unwrap();
        conn.pragma_update(None, "user_version", future).unwrap();
        conn.pragma_update(None, "journal_mode", "DELETE").unwrap();
    }
    let before = std::fs::read(data.database_path()).unwrap();
    let error = Store::open(&data).unwrap_err();
    let message = error.to_string();
    assert!(
        matches!(error, StoreError::NewerSchema { found, supported, .. } if found == future && supported == latest_version())
    );
    assert!(
        message.contains(&data.database_path().display().to_string()),
        "{message}"
    );
    assert!(
        message.contains(&format!("version {future}"))
            && message.contains(&format!("version {}", latest_version())),
        "{message}"
    );
    assert_eq!(
        std::fs::read(data.database_path()).unwrap(),
        before,
        "the newer database was modified"
    );
    let cli = db_cli::run(
        &DbCommand::Migrate { encrypt: false },
        &data,
        &mut Vec::new(),
    )
    .unwrap_err();
    assert!(
        format!("{cli:#}").contains(&format!("version {future}")),
        "{cli:#}"
    );
}

/// A reader's transaction sees one snapshot while another connection keeps committing, and
/// every snapshot holds only whole transactions (1 patient, 1 consultation, 3 captures each).
#[test]
fn a_reader_sees_a_consistent_snapshot_while_a_writer_commits() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    let mut writer_store = Store::open(&data).unwrap();
    let reader = Store::open(&data).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let writer = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut batches = 0u32;
            while !stop.load(Ordering::Relaxed) || batches < 20 {
                batches += 1;
                writer_batch(&mut writer_store, batches, 3, 256);
            }
            batches
        })
    };
    let mut snapshots = 0;
    let mut last_seen = 0;
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        let tx = reader.connection().unchecked_transaction().unwrap();
        let patients: i64 = tx
            .query_row("SELECT count(*) FROM patients", [], |r| r.get(0))
            .unwrap();
        std::thread::sleep(Duration::from_millis(15));
        let consultations: i64 = tx
            .query_row("SELECT count(*) FROM consultations", [], |r| r.get(0))
            .unwrap();
        let captures: i64 = tx
            .query_row("SELECT count(*) FROM captures", [], |r| r.get(0))
            .unwrap();
        let patients_again: i64 = tx
            .query_row("SELECT count(*) FROM patients", [], |r| r.get(0))
            .unwrap();
        tx.finish().unwrap();
        assert_eq!(
            patients, patients_again,
            "the snapshot moved inside one read transaction"
        );
        assert_eq!(consultations, patients);
        assert_eq!(captures, 3 * patients);
        assert!(patients >= last_seen);
        last_seen = patients;
        snapshots += 1;
    }
    stop.store(true, Ordering::Relaxed);
    let committed = writer.join().unwrap();
    assert!(
        last_seen > 0 && i64::from(committed) >= last_seen,
        "reader saw {last_seen} of {committed}"
    );
    assert!(snapshots > 10);
    assert_eq!(count(&reader, "patients"), i64::from(committed));
}

#[test]
fn audit_rows_commit_and_roll_back_with_their_change() {
    let (_dir, mut store) = temp_store();
    let failed: Result<(), StoreError> = store.write(ACTOR, |w| {
        let study_id = w.new_study_id()?;
        w.create_patient(&patient(study_id, "Rolled Back"))?;
        Err(StoreError::Invalid {
            field: "test".into(),
            reason: "abort after the insert".into(),
        })
    });
    assert!(failed.is_err());
    assert_eq!(
        (count(&store, "patients"), count(&store, "audit_log")),
        (0, 0)
    );

    let (patient_id, consultation_id) = enrol(&mut store, "Audited Person");
    let inserted =
        entries_for_row(store.connection(), "patients", &patient_id.to_string()).unwrap();
    assert_eq!(inserted.len(), 1);
    assert_eq!(
        (
            inserted[0].actor.as_str(),
            inserted[0].action,
            &inserted[0].old_value
        ),
        (ACTOR, AuditAction::Insert, &None)
    );

    let mut revised = consultation();
    revised.assessment.weight_kg = Some(Kilograms(101.5));
    store
        .update_consultation("nurse.k", consultation_id, &revised)
        .unwrap();
    let entries = entries_for_row(
        store.connection(),
        "consultations",
        &consultation_id.to_string(),
    )
    .unwrap();
    let update = entries.last().unwrap();
    assert_eq!(
        (update.actor.as_str(), update.action),
        ("nurse.k", AuditAction::Update)
    );
    let weight = |value: &Option<serde_json::Value>| {
        value.as_ref().unwrap()["consultation"]["assessment"]["weight_kg"].as_f64()
    };
    assert_eq!(
        (weight(&update.old_value), weight(&update.new_value)),
        (Some(95.0), Some(101.5))
    );
    store
        .update_consultation("nurse.k", consultation_id, &revised)
        .unwrap();
    assert_eq!(
        entries_for_row(
            store.connection(),
            "consultations",
            &consultation_id.to_string()
        )
        .unwrap()
        .len(),
        entries.len(),
        "unchanged save is not logged"
    );

    let blank_actor = store.create_patient(
        "  ",
        &patient(StudyId::parse("AB-0000000001").unwrap(), "X"),
    );
    assert!(matches!(blank_actor, Err(StoreError::Invalid { ref field, .. }) if field == "actor"));
    let tamper = store
        .connection()
        .execute("UPDATE audit_log SET actor = 'someone else'", []);
    assert!(tamper.unwrap_err().to_string().contains("append-only"));
}

#[test]
fn intubation_records_are_never_overwritten() {
    let (_dir, mut store) = temp_store();
    let (_, consultation_id) = enrol(&mut store, "Versioned Person");
    let (id, _) = store
        .record_intubation(ACTOR, consultation_id, &intubation())
        .unwrap();
    for statement in [
        format!("UPDATE intubation_records SET attempts = 1 WHERE id = '{id}'"),
        format!("DELETE FROM intubation_records WHERE id = '{id}'"),
    ] {
        let error = store.connection().execute(&statement, []).unwrap_err();
        assert!(error.to_string().contains("append-only"), "{error}");
    }
    assert_eq!(
        store
            .current_intubation(consultation_id)
            .unwrap()
            .unwrap()
            .record,
        intubation()
    );
}

#[test]
fn db_check_reports_deleted_tampered_and_orphaned_files() {
    let (dir, mut store) = temp_store();
    let data = DataDir::at(dir.path());
    let (_, consultation_id) = enrol(&mut store, "Checked Person");
    let hashes: Vec<MediaHash> = store
        .write(ACTOR, |w| {
            (0..3)
                .map(|i| w.put_media(&png(8, 8, i), "image/png", None))
                .collect()
        })
        .unwrap();
    for hash in &hashes {
        let capture = NewCapture {
            consultation_id,
            protocol_step: "mouth_open".into(),
            stream_role: "frontal".into(),
            media: *hash,
            frame_time_us: 0,
            quality: serde_json::Map::new(),
            step_outcome_id: None,
            source: test_camera(),
        };
        store.write(ACTOR, |w| w.add_capture(&capture)).unwrap();
    }
    let mut out = Vec::new();
    db_cli::run(
        &DbCommand::Check {
            remove_orphans: false,
            json: false,
        },
        &data,
        &mut out,
    )
    .unwrap();
    assert!(String::from_utf8(out).unwrap().contains("result: ok"));

    std::fs::remove_file(store.media().path_of(&hashes[0])).unwrap();
    let tampered = store.media().path_of(&hashes[1]);
    let mut permissions = std::fs::metadata(&tampered).unwrap().permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    permissions.set_readonly(false);
    std::fs::set_permissions(&tampered, permissions).unwrap();
    std::fs::OpenOptions::new()
        .append(true)
        .open(&tampered)
        .unwrap()
        .write_all(b"!")
        .unwrap();
    let orphan = store.media().put(b"a file no row refers to").unwrap();

    let report = check(&store).unwrap();
    assert_eq!(report.media_rows, 3);
    assert_eq!(report.missing_files, vec![hashes[0]]);
    assert_eq!(report.corrupt_files.len(), 1);
    assert_eq!(report.corrupt_files[0].sha256, hashes[1]);
    assert_eq!(report.orphaned_files, vec![store.media().path_of(&orphan)]);
    assert!(report.integrity_problems.is_empty() && report.foreign_key_violations.is_empty());
    assert!(!report.is_ok() && !report.data_intact());

    let mut out = Vec::new();
    let error = db_cli::run(
        &DbCommand::Check {
            remove_orphans: false,
            json: false,
        },
        &data,
        &mut out,
    )
    .unwrap_err();
    let printed = String::from_utf8(out).unwrap();
    assert!(error.to_string().contains("db check found problems"));
    assert!(
        printed.contains("missing files: 1")
            && printed.contains("corrupt files: 1")
            && printed.contains("orphaned files: 1"),
        "{printed}"
    );
    assert!(printed.contains(&hashes[0].to_string()), "{printed}");
}

#[test]
fn orphan_removal_deletes_only_unreferenced_files() {
    let (_dir, mut store) = temp_store();
    let kept = store
        .write(ACTOR, |w| {
            w.put_media(b"referenced", "application/octet-stream", None)
        })
        .unwrap();
    let orphan = store.media().put(b"unreferenced").unwrap();
    let temp = store.media().dir().join("ab");
    std::fs::create_dir_all(&temp).unwrap();
    std::fs::write(temp.join(".tmp-42"), b"interrupted").unwrap();
    let second_orphan = store.media().put(b"also unreferenced").unwrap();
    let removed = remove_orphans(&mut store).unwrap();
    assert_eq!(removed.len(), 3);
    assert!(
        removed.contains(&store.media().path_of(&orphan))
            && removed.contains(&temp.join(".tmp-42"))
    );
    let report = check(&store).unwrap();
    assert!(report.is_ok(), "{report}");
    assert_eq!(store.read_media(&kept).unwrap(), b"referenced");

    let third_orphan = store.media().put(b"left by a crash").unwrap();
    let mut out = Vec::new();
    let data = store.data_dir().clone();
    db_cli::run(
        &DbCommand::Check {
            remove_orphans: true,
            json: false,
        },
        &data,
        &mut out,
    )
    .unwrap();
    let printed = String::from_utf8(out).unwrap();
    assert!(
        printed.contains(&format!(
            "removed {}",
            store.media().path_of(&third_orphan).display()
        )),
        "{printed}"
    );
    assert!(printed.contains("result: ok"), "{printed}");
    assert!(!store.media().path_of(&second_orphan).exists());
}

/// One whole transaction of the writer streams: a patient, its consultation and intubation
/// record, a protocol step outcome, and `frames` captures of that step each with its own
/// media file. Batch `n` is recognisable by
/// the consultation's operator, so a partial batch would be detectable.
fn writer_batch(store: &mut Store, batch: u32, frames: u32, frame_bytes: usize) {
    store
        .write("crash.writer", |w| {
            let study_id = w.new_study_id()?;
            let patient_id = w.create_patient(&patient(study_id, &format!("Batch {batch}")))?;
            let mut visit = consultation();
            visit.operator = format!("batch-{batch}");
            let consultation_id = w.add_consultation(patient_id, &visit)?;
            w.record_intubation(consultation_id, &intubation())?;
            let outcome =
                w.record_step_outcome(consultation_id, "neutral_frontal", &StepOutcome::Captured)?;
            for frame in 0..frames {
                let bytes = frame_payload(batch, frame, frame_bytes);
                let media = w.put_media(&bytes, "application/octet-stream", None)?;
                w.add_capture(&NewCapture {
                    consultation_id,
                    protocol_step: "neutral_frontal".into(),
                    stream_role: "frontal".into(),
                    media,
                    frame_time_us: u64::from(frame) * 33_333,
                    quality: serde_json::Map::from_iter([(
                        "batch".to_owned(),
                        serde_json::json!(batch),
                    )]),
                    step_outcome_id: Some(outcome),
                    source: test_camera(),
                })?;
            }
            Ok(())
        })
        .unwrap();
}

fn frame_payload(batch: u32, frame: u32, size: usize) -> Vec<u8> {
    let tag = format!("batch {batch} frame {frame};");
    tag.bytes().cycle().take(size.max(tag.len())).collect()
}

const CRASH_FRAMES: u32 = 4;
const CRASH_FRAME_BYTES: usize = 32 * 1024;
/// Audit rows per batch: patient, identity, consent, consultation, intubation record, step
/// outcome, and per frame one media row and one capture.
const CRASH_AUDIT_ROWS: i64 = 6 + 2 * CRASH_FRAMES as i64;
const CRASH_CHILD_ENV: &str = "AIRWAY_BOOTH_STORE_CRASH_CHILD_DIR";
/// Set for the encrypted run of the crash test: the child unlocks its directory with it.
const CRASH_PASSPHRASE_ENV: &str = "AIRWAY_BOOTH_STORE_CRASH_CHILD_PASSPHRASE";
/// Milliseconds the writer child rests after each commit. SQLite's busy handler polls, it does
/// not queue: a writer that begins its next transaction the instant it commits can starve
/// another process's writer past the busy timeout on a loaded machine (seen in CI: the backup's
/// audit entry failed with "database is locked"). The booth's writer commits at most one capture
/// per frame, so the backup tests give the lock a gap as the booth does; the crash tests keep
/// the tight loop, where every kill should land inside a transaction as often as possible.
const WRITER_PAUSE_ENV: &str = "AIRWAY_BOOTH_STORE_CRASH_CHILD_PAUSE_MS";
/// One booth frame at 30 frames/s.
const WRITER_PAUSE: Duration = Duration::from_millis(33);
const CRASH_PASSPHRASE: &str = "crash test passphrase";

/// What the database of a crash test holds after a kill.
#[derive(Debug, Default)]
struct CrashState {
    batches: u32,
    orphans: usize,
    temporary: usize,
}

/// Verifies that the store holds exactly batches 1..=n, each whole, with intact media.
fn verify_whole_batches(data: &DataDir) -> CrashState {
    let store = Store::open(data).unwrap();
    let report = check(&store).unwrap();
    assert!(report.data_intact(), "damaged after a kill:\n{report}");
    let mut statement = store
        .connection()
        .prepare(
            "SELECT c.operator, (SELECT count(*) FROM captures k WHERE k.consultation_id = c.id),
                    (SELECT count(*) FROM intubation_records r WHERE r.consultation_id = c.id)
             FROM consultations c",
        )
        .unwrap();
    let batches: Vec<(String, i64, i64)> = statement
        .query_map([], |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let mut numbers = HashSet::new();
    for (operator, captures, intubations) in &batches {
        assert_eq!(
            (*captures, *intubations),
            (i64::from(CRASH_FRAMES), 1),
            "partial batch {operator}"
        );
        let number: u32 = operator.strip_prefix("batch-").unwrap().parse().unwrap();
        assert!(numbers.insert(number), "batch {number} stored twice");
    }
    let n = batches.len() as u32;
    assert_eq!(
        numbers,
        (1..=n).collect::<HashSet<_>>(),
        "batches are not contiguous"
    );
    let n64 = i64::from(n);
    assert_eq!(count(&store, "patients"), n64);
    assert_eq!(count(&store, "patient_identities"), n64);
    assert_eq!(count(&store, "consents"), n64);
    assert_eq!(count(&store, "bedside_measurements"), n64);
    assert_eq!(count(&store, "protocol_step_outcomes"), n64);
    assert_eq!(count(&store, "media"), n64 * i64::from(CRASH_FRAMES));
    assert_eq!(
        count(&store, "audit_log"),
        n64 * CRASH_AUDIT_ROWS,
        "audit rows are not whole"
    );
    for (number, frame) in (1..=n).flat_map(|b| (0..CRASH_FRAMES).map(move |f| (b, f))) {
        let hash = MediaHash::of_bytes(&frame_payload(number, frame, CRASH_FRAME_BYTES));
        assert!(
            store.media_info(&hash).unwrap().is_some(),
            "batch {number} frame {frame} lost its media row"
        );
    }
    CrashState {
        batches: n,
        orphans: report.orphaned_files.len(),
        temporary: report.temporary_files.len(),
    }
}

/// Child mode of the crash test (selected by the environment variable): appends batches to
/// the given data directory forever, printing each committed batch number. Run normally, it
/// writes three batches to a fresh directory and verifies them, which checks the writer and
/// the verifier the crash test relies on.
#[test]
fn crash_writer_child() {
    match std::env::var_os(CRASH_CHILD_ENV) {
        Some(dir) => {
            let data = match std::env::var(CRASH_PASSPHRASE_ENV) {
                Ok(passphrase) => DataDir::at(dir).unlock(&passphrase).unwrap(),
                Err(_) => DataDir::at(dir),
            };
            let mut store = Store::open(&data).unwrap();
            let mut next = count(&store, "consultations") as u32 + 1;
            let pause = std::env::var(WRITER_PAUSE_ENV)
                .ok()
                .and_then(|ms| ms.parse().ok())
                .map(Duration::from_millis);
            let stdout = std::io::stdout();
            loop {
                writer_batch(&mut store, next, CRASH_FRAMES, CRASH_FRAME_BYTES);
                writeln!(stdout.lock(), "COMMITTED {next}").unwrap();
                stdout.lock().flush().unwrap();
                next += 1;
                if let Some(pause) = pause {
                    std::thread::sleep(pause);
                }
            }
        }
        None => {
            let dir = tempfile::tempdir().unwrap();
            let data = DataDir::at(dir.path());
            let mut store = Store::open(&data).unwrap();
            for batch in 1..=3 {
                writer_batch(&mut store, batch, CRASH_FRAMES, CRASH_FRAME_BYTES);
            }
            drop(store);
            let state = verify_whole_batches(&data);
            assert_eq!((state.batches, state.orphans, state.temporary), (3, 0, 0));
        }
    }
}

/// SIGKILLs a writer process at random points, 40 times, and checks after each kill that the
/// database is intact, holds only whole batches, and lost no batch the child had reported as
/// committed (synchronous=FULL: a returned commit is durable).
#[test]
fn sigkill_during_a_stream_of_inserts_leaves_only_whole_transactions() {
    crash_test(false);
}

/// The same crash test on an encrypted store (SQLCipher database, sealed media; issue 11).
#[test]
fn sigkill_on_an_encrypted_store_leaves_only_whole_transactions() {
    crash_test(true);
}

fn crash_test(encrypted: bool) {
    const KILLS: u32 = 40;
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path().join("crash"));
    let data = if encrypted {
        data.create_encrypted(CRASH_PASSPHRASE).unwrap()
    } else {
        data
    };
    let exe = std::env::current_exe().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED_2017);
    let mut committed_per_run = Vec::new();
    let mut losses = 0u32;
    let mut before = 0u32;
    let mut leftovers = 0usize;
    let mut kills_inside_a_transaction = 0u32;
    let started = Instant::now();
    for kill in 0..KILLS {
        let mut child = Command::new(&exe)
            .args([
                "--exact",
                "store::crash_writer_child",
                "--nocapture",
                "--test-threads=1",
                "-q",
            ])
            .env(CRASH_CHILD_ENV, data.root())
            .envs(encrypted.then_some((CRASH_PASSPHRASE_ENV, CRASH_PASSPHRASE)))
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let reported = Arc::new(Mutex::new(0u32));
        let (first_commit, first_commit_seen) = std::sync::mpsc::channel();
        let reader = {
            let reported = Arc::clone(&reported);
            let stdout = child.stdout.take().unwrap();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    if let Some(number) = line.strip_prefix("COMMITTED ") {
                        *reported.lock().unwrap() = number.trim().parse().unwrap();
                        let _ = first_commit.send(());
                    }
                }
            })
        };
        // Even kills land anywhere from process start-up (the first run may die while
        // migrating) onwards; odd kills wait for the child's first commit, so at least half
        // land inside the stream however slow the machine is.
        if kill % 2 == 1 {
            let _ = first_commit_seen.recv_timeout(Duration::from_secs(20));
            std::thread::sleep(Duration::from_millis(rng.random_range(0..300)));
        } else {
            std::thread::sleep(Duration::from_millis(rng.random_range(5..600)));
        }
        child.kill().unwrap();
        let status = child.wait().unwrap();
        reader.join().unwrap();
        assert!(
            !status.success(),
            "kill {kill}: the child exited on its own: {status}"
        );
        let last_reported = *reported.lock().unwrap();
        let state = verify_whole_batches(&data);
        if last_reported > state.batches {
            losses += last_reported - state.batches;
        }
        committed_per_run.push(state.batches - before);
        before = state.batches;
        // New leftover files mean the kill hit a transaction after it had written media
        // and before it committed: the case the whole-transaction check is about.
        if state.orphans + state.temporary > leftovers {
            kills_inside_a_transaction += 1;
        }
        leftovers = state.orphans + state.temporary;
    }
    let total: u32 = committed_per_run.iter().sum();
    println!(
        "crash test{}: {KILLS} SIGKILLs in {:.1} s, {total} whole transactions committed \
         (per run: min {}, max {}, runs with none: {}), {kills_inside_a_transaction} kills inside an \
         open transaction after its media were written, losses {losses}, partial transactions 0, \
         {leftovers} leftover media files; per run: {committed_per_run:?}",
        if encrypted { " (encrypted store)" } else { "" },
        started.elapsed().as_secs_f64(),
        committed_per_run.iter().min().unwrap(),
        committed_per_run.iter().max().unwrap(),
        committed_per_run.iter().filter(|&&n| n == 0).count(),
    );
    assert_eq!(losses, 0, "batches reported committed were lost");
    let runs_with_commits = committed_per_run.iter().filter(|&&n| n > 0).count();
    assert!(
        runs_with_commits >= KILLS as usize / 2,
        "only {runs_with_commits} runs committed anything"
    );
    let mut store = Store::open(&data).unwrap();
    remove_orphans(&mut store).unwrap();
    assert!(check(&store).unwrap().is_ok());
}

#[test]
fn online_backup_is_consistent_while_another_thread_writes() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path().join("live"));
    let mut writer_store = Store::open(&data).unwrap();
    writer_batch(&mut writer_store, 1, 2, 1024);
    let stop = Arc::new(AtomicBool::new(false));
    let writer = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut batch = 1;
            while !stop.load(Ordering::Relaxed) {
                batch += 1;
                writer_batch(&mut writer_store, batch, 2, 1024);
                std::thread::sleep(WRITER_PAUSE);
            }
            batch
        })
    };
    let reader = Store::open(&data).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let mut backed_up = Vec::new();
    for index in 0..3 {
        let target = dir.path().join(format!("backup-{index}.sqlite"));
        let mut out = Vec::new();
        db_cli::run(
            &DbCommand::Backup {
                file: target.clone(),
            },
            &data,
            &mut out,
        )
        .unwrap();
        assert!(String::from_utf8(out).unwrap().contains("integrity ok"));
        backed_up.push(target);
        std::thread::sleep(Duration::from_millis(50));
    }
    stop.store(true, Ordering::Relaxed);
    let written = writer.join().unwrap();
    let mut counts = Vec::new();
    for target in &backed_up {
        let copy = rusqlite::Connection::open(target).unwrap();
        let integrity: String = copy
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        let mode: String = copy
            .query_row("PRAGMA journal_mode", [], |r| r.get(0))
            .unwrap();
        let patients: i64 = copy
            .query_row("SELECT count(*) FROM patients", [], |r| r.get(0))
            .unwrap();
        let captures: i64 = copy
            .query_row("SELECT count(*) FROM captures", [], |r| r.get(0))
            .unwrap();
        // The earlier backups' own audit entries aside (each is logged after its copy).
        let audit: i64 = copy
            .query_row(
                "SELECT count(*) FROM audit_log WHERE table_name <> 'backups'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        let version: i64 = copy
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(
            (integrity.as_str(), mode.as_str(), version),
            ("ok", "delete", latest_version())
        );
        assert_eq!(
            captures,
            2 * patients,
            "the backup holds a partial transaction"
        );
        assert_eq!(audit, patients * 10, "the backup's audit log is not whole");
        counts.push(patients);
    }
    assert!(counts.windows(2).all(|w| w[0] <= w[1]));
    assert!(i64::from(written) >= *counts.last().unwrap() && counts[0] >= 1);
    let existing = reader.backup_to(&backed_up[0]).unwrap_err();
    assert!(
        existing.to_string().contains("already exists"),
        "{existing}"
    );
}

#[test]
fn out_of_range_values_are_rejected_naming_the_field() {
    let (_dir, mut store) = temp_store();
    let (patient_id, consultation_id) = enrol(&mut store, "Range Person");
    let mut bad = consultation();
    bad.assessment.weight_kg = Some(Kilograms(0.0));
    bad.assessment.measurements.thyromental_distance_cm = Some(Centimetres(-6.0));
    bad.visit_date = date(1950, 1, 1);
    match store.add_consultation(ACTOR, patient_id, &bad).unwrap_err() {
        StoreError::Validation(errors) => assert_eq!(
            errors.fields(),
            [
                "consultation.visit_date",
                "consultation.assessment.measurements.thyromental_distance_cm",
                "consultation.assessment.weight_kg"
            ]
        ),
        other => panic!("unexpected {other}"),
    }
    let mut later_birth = store.patient(patient_id).unwrap().unwrap().patient;
    later_birth.identity.date_of_birth = Some(date(2016, 5, 1));
    later_birth.consent = Consent::not_given();
    match store
        .update_patient(ACTOR, patient_id, &later_birth)
        .unwrap_err()
    {
        StoreError::Validation(errors) => {
            assert_eq!(errors.fields(), ["patient.identity.date_of_birth"])
        }
        other => panic!("unexpected {other}"),
    }
    let mut record = intubation();
    record.attempts = Some(0);
    let error = store
        .record_intubation(ACTOR, consultation_id, &record)
        .unwrap_err();
    assert!(
        error
            .to_string()
            .contains("intubation.attempts: must be at least 1, got 0"),
        "{error}"
    );
    let early = IntubationRecord {
        intubation_date: Some(date(2016, 4, 11)),
        ..intubation()
    };
    match store
        .record_intubation(ACTOR, consultation_id, &early)
        .unwrap_err()
    {
        StoreError::Validation(errors) => {
            assert_eq!(errors.fields(), ["intubation.intubation_date"])
        }
        other => panic!("unexpected {other}"),
    }
    assert_eq!(count(&store, "consultations"), 1);
    assert_eq!(count(&store, "intubation_records"), 0);

    // Second line of defence: the schema refuses what validation would have caught.
    for (statement, column) in [
        (format!("UPDATE consultations SET weight_kg = 0 WHERE id = '{consultation_id}'"), "weight_kg"),
        (format!("UPDATE bedside_measurements SET mallampati_class = 5 WHERE consultation_id = '{consultation_id}'"), "mallampati_class"),
        (format!("UPDATE patients SET sex = 'unknown' WHERE id = '{patient_id}'"), "sex"),
    ] {
        let error = store.connection().execute(&statement, []).unwrap_err().to_string();
        assert!(error.contains("CHECK constraint failed") && error.contains(column), "{error}");
    }

    let capture = NewCapture {
        consultation_id,
        protocol_step: "Neutral Frontal".into(),
        stream_role: "frontal".into(),
        media: MediaHash::of_bytes(b"never stored"),
        frame_time_us: 0,
        quality: serde_json::Map::new(),
        step_outcome_id: None,
        source: test_camera(),
    };
    let error = store.write(ACTOR, |w| w.add_capture(&capture)).unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "capture.protocol_step"),
        "{error}"
    );
    let error = store
        .write(ACTOR, |w| {
            w.add_capture(&NewCapture {
                protocol_step: "neutral".into(),
                ..capture.clone()
            })
        })
        .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "capture.media"),
        "{error}"
    );
    let error = store
        .write(ACTOR, |w| w.put_media(b"not a png", "image/png", None))
        .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "media"),
        "{error}"
    );
    let error = store
        .write(ACTOR, |w| {
            w.put_media(&png(4, 4, 0), "image/png", Some((5, 4)))
        })
        .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "media.dimensions"),
        "{error}"
    );
}

#[test]
fn malformed_json_is_rejected_naming_the_field() {
    let bad_class = r#"{"visit_date": "2016-04-12", "operator": "Dr M", "stated_age_years": null, "dentures": null,
        "beard": null, "assessment": {"measurements": {"mallampati_class": 7}}}"#;
    let error = serde_json::from_str::<Consultation>(bad_class)
        .unwrap_err()
        .to_string();
    assert!(error.contains("measurements.mallampati_class"), "{error}");

    let capture_id = RowId::new();
    let valid = format!(
        r#"{{"capture_id": "{capture_id}", "scheme": "multipie68", "source": {{"kind": "manual", "annotator": "a"}},
            "supersedes": null, "points": [{{"x": 1.5, "y": 2.0, "visibility": "visible"}}]}}"#
    );
    assert_eq!(NewLandmarkSet::from_json(&valid).unwrap().points.len(), 1);
    for (text, field) in [
        (
            valid.replace("\"visibility\": \"visible\"", "\"visibility\": \"hidden\""),
            "landmark_set.points[0].visibility",
        ),
        (valid.replace("\"y\": 2.0,", ""), "landmark_set.points[0].y"),
        (
            valid.replace("\"x\": 1.5", "\"x\": \"left\""),
            "landmark_set.points[0].x",
        ),
        (
            valid.replace("\"scheme\"", "\"schema\""),
            "landmark_set.schema",
        ),
        (
            valid.replace(&capture_id.to_string(), "42"),
            "landmark_set.capture_id",
        ),
        (
            valid.replace("[{", "{").replace("}]}", "}}"),
            "landmark_set.points",
        ),
        (
            valid.replace("multipie68", "Multi PIE"),
            "landmark_set.scheme",
        ),
        (
            valid.replace(r#""annotator": "a""#, r#""annotator": " ""#),
            "landmark_set.annotator",
        ),
        (
            valid.replace(r#""kind": "manual""#, r#""kind": "crowd""#),
            "landmark_set.source",
        ),
        (valid.replace("}]}", "}]"), "landmark_set"),
    ] {
        match NewLandmarkSet::from_json(&text) {
            Err(StoreError::Invalid {
                field: named,
                reason,
            }) => assert_eq!(named, field, "{reason}"),
            other => panic!("expected {field} to be rejected, got {other:?}"),
        }
    }
}

/// Hand-worked scores for `consultation()` (thesis Tables 2.3, 2.4 and section 2.2.6):
/// - Wilson: weight 95 kg → 1, head/neck 90° → 1, IG 4 cm with SLux = 0 → 1, receding
///   mandible moderate → 1, buck teeth normal → 0: total 4.
/// - Arné: history 0 + 0 + 0, 3.5 < IG < 5 with SLux = 0 → 3, TMD 6 < 6.5 → 4, 90° → 2,
///   Mallampati 3 → 6: total 15.
/// - Naguib I: 4.9504 + 1.1003·7 − 2.6076·3 + 0.9684·6 − 0.3966·40 = −5.2239.
/// - Naguib II: 0.2262 − 0.4621·6 + 2.5516·3 − 1.1461·4 + 0.0433·170 = 7.8850.
/// - IDS 5 with grade 2b → slight difficulty, label intermediate (section 4.3.3).
#[test]
fn cohort_export_has_scores_and_labels_but_no_identifying_field() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    let mut store = Store::open(&data).unwrap();
    let mut empty = Vec::new();
    export_cli::run(&ExportCommand::Cohort { out: None }, &data, &mut empty).unwrap();

    let (_, first) = enrol(&mut store, "Zelda Quartermain");
    store
        .record_intubation(ACTOR, first, &intubation())
        .unwrap();
    let patient_id = store.list_patients().unwrap()[0].id;
    let (refusing, _) = enrol(&mut store, "Refusing Person");
    let mut refused = store.patient(refusing).unwrap().unwrap().patient;
    refused.consent = Consent::not_given();
    store.update_patient(ACTOR, refusing, &refused).unwrap();
    store
        .create_patient(
            ACTOR,
            &Patient {
                consent: Consent::not_given(),
                ..patient(StudyId::parse("AB-0000000009").unwrap(), "No Visit")
            },
        )
        .unwrap();
    assert_eq!(store.cohort_export().unwrap().patients_without_consent, 2);
    let mut later = consultation();
    later.visit_date = date(2017, 1, 5);
    store.add_consultation(ACTOR, patient_id, &later).unwrap();

    let out_file = dir.path().join("cohort.csv");
    let mut message = Vec::new();
    export_cli::run(
        &ExportCommand::Cohort {
            out: Some(out_file.clone()),
        },
        &data,
        &mut message,
    )
    .unwrap();
    assert!(String::from_utf8(message)
        .unwrap()
        .contains("exported 2 consultation(s)"));
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(
        !text.contains(refused.study_id.as_str()),
        "a patient without consent was exported"
    );
    for identifying in ["Zelda", "Quartermain", "1961", "H-770012", "2016-04-12"] {
        assert!(
            !text.contains(identifying),
            "{identifying:?} leaked into the export:\n{text}"
        );
    }
    assert_eq!(
        String::from_utf8(empty).unwrap().lines().next(),
        text.lines().next(),
        "an empty export must have the same header"
    );

    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader.headers().unwrap().clone();
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(
        rows.len(),
        2,
        "only the consenting patient's two consultations"
    );
    let field = |row: &csv::StringRecord, name: &str| {
        row.get(header.iter().position(|h| h == name).unwrap())
            .unwrap()
            .to_owned()
    };
    let number = |row: &csv::StringRecord, name: &str| field(row, name).parse::<f64>().unwrap();
    let first_row = &rows[0];
    assert_eq!(field(first_row, "consultation_number"), "1");
    assert_eq!(field(first_row, "age_years"), "55");
    assert_eq!(number(first_row, "wilson_risk_sum"), 4.0);
    assert_eq!(number(first_row, "arne_score"), 15.0);
    assert!((number(first_row, "naguib_i") - -5.2239).abs() < 1e-3);
    assert!((number(first_row, "naguib_ii") - 7.8850).abs() < 1e-3);
    assert_eq!(field(first_row, "ids"), "5");
    assert_eq!(field(first_row, "cormack_lehane_grade"), "2b");
    assert_eq!(field(first_row, "label"), "intermediate");
    assert_eq!(field(&rows[1], "consultation_number"), "2");
    assert_eq!(field(&rows[1], "ids"), "");
    assert_eq!(field(&rows[1], "label"), "unlabeled");
}

#[test]
fn cli_lists_patients_and_refuses_a_missing_database() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path().join("typo"));
    let error = patients_cli::run(
        &PatientsCommand::List { json: false },
        &data,
        &mut Vec::new(),
    )
    .unwrap_err();
    assert!(format!("{error:#}").contains("db init"), "{error:#}");
    assert!(
        !data.database_path().exists(),
        "a missing database must not be created by a read command"
    );

    let mut out = Vec::new();
    db_cli::run(&DbCommand::Init { admin: None }, &data, &mut out).unwrap();
    assert!(String::from_utf8(out)
        .unwrap()
        .contains(&format!("schema version {}", latest_version())));
    let mut store = Store::open(&data).unwrap();
    enrol(&mut store, "Listed Person");
    enrol(&mut store, "Other Person");
    let mut out = Vec::new();
    patients_cli::run(&PatientsCommand::List { json: true }, &data, &mut out).unwrap();
    let listed: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(listed.as_array().unwrap().len(), 2);
    assert_eq!(listed[0]["consultations"], 1);
    assert_eq!(listed[0]["consent_given"], true);
    let mut table = Vec::new();
    patients_cli::run(&PatientsCommand::List { json: false }, &data, &mut table).unwrap();
    let table = String::from_utf8(table).unwrap();
    assert!(
        table.contains("2 patient(s)") && !table.contains("Listed Person"),
        "{table}"
    );
    let mut migrate = Vec::new();
    db_cli::run(&DbCommand::Migrate { encrypt: false }, &data, &mut migrate).unwrap();
    assert!(String::from_utf8(migrate)
        .unwrap()
        .contains("nothing to migrate"));
}

#[test]
fn db_check_reports_rows_whose_parent_is_missing() {
    let (dir, mut store) = temp_store();
    let (_, consultation_id) = enrol(&mut store, "Parent Person");
    drop(store);
    let data = DataDir::at(dir.path());
    {
        // A hand edit with foreign keys off (the only way past the store's own checks).
        let conn = rusqlite::Connection::open(data.database_path()).unwrap();
        conn.pragma_update(None, "foreign_keys", false).unwrap();
        conn.execute(
            "DELETE FROM bedside_measurements WHERE consultation_id = ?1",
            [consultation_id.to_string()],
        )
        .unwrap();
        conn.execute(
            "DELETE FROM consultations WHERE id = ?1",
            [consultation_id.to_string()],
        )
        .unwrap();
        conn.execute(
            "INSERT INTO bedside_measurements (consultation_id) VALUES (?1)",
            [consultation_id.to_string()],
        )
        .unwrap();
    }
    let store = Store::open(&data).unwrap();
    let report = check(&store).unwrap();
    assert_eq!(report.foreign_key_violations.len(), 1, "{report}");
    assert_eq!(
        (
            report.foreign_key_violations[0].table.as_str(),
            report.foreign_key_violations[0].parent.as_str()
        ),
        ("bedside_measurements", "consultations")
    );
    assert!(!report.data_intact());
}

#[test]
fn a_file_that_is_not_a_database_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    std::fs::write(
        data.database_path(),
        b"these are not the pages you are looking for, not at all",
    )
    .unwrap();
    let message = Store::open(&data).unwrap_err().to_string();
    assert!(
        message.contains(&data.database_path().display().to_string())
            && message.contains("not a database"),
        "{message}"
    );
}

/// `db backup` while another process streams inserts: every backup is a whole-transaction
/// snapshot (the writer is the crash test's child, killed afterwards).
#[test]
fn online_backup_is_consistent_while_another_process_writes() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path().join("shared"));
    drop(Store::open(&data).unwrap());
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "store::crash_writer_child",
            "--nocapture",
            "--test-threads=1",
            "-q",
        ])
        .env(CRASH_CHILD_ENV, data.root())
        .env(WRITER_PAUSE_ENV, WRITER_PAUSE.as_millis().to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok);
    let mut committed_beyond = move |count: i64| {
        lines.by_ref().any(|line| {
            line.strip_prefix("COMMITTED ")
                .and_then(|n| n.trim().parse::<i64>().ok())
                .is_some_and(|n| n > count)
        })
    };
    assert!(committed_beyond(0), "the writer process never committed");
    let store = Store::open(&data).unwrap();
    let mut targets = Vec::new();
    for index in 0..4 {
        let target = dir.path().join(format!("during-{index}.sqlite"));
        store.backup_to(&target).unwrap();
        let copied: i64 = rusqlite::Connection::open(&target)
            .unwrap()
            .query_row("SELECT count(*) FROM consultations", [], |r| r.get(0))
            .unwrap();
        targets.push(target);
        // The next backup starts only after the writer committed beyond this copy.
        assert!(committed_beyond(copied), "the writer process stopped");
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let mut previous = 0;
    for target in &targets {
        let copy = rusqlite::Connection::open(target).unwrap();
        let integrity: String = copy
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .unwrap();
        let consultations: i64 = copy
            .query_row("SELECT count(*) FROM consultations", [], |r| r.get(0))
            .unwrap();
        let captures: i64 = copy
            .query_row("SELECT count(*) FROM captures", [], |r| r.get(0))
            .unwrap();
        // The earlier backups' own audit entries aside (each is logged after its copy).
        let audit: i64 = copy
            .query_row(
                "SELECT count(*) FROM audit_log WHERE table_name <> 'backups'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(integrity, "ok");
        assert!(
            consultations >= 1 && consultations > previous,
            "{target:?}: {consultations} after {previous}"
        );
        assert_eq!(
            (captures, audit),
            (
                consultations * i64::from(CRASH_FRAMES),
                consultations * CRASH_AUDIT_ROWS
            ),
            "{target:?}"
        );
        previous = consultations;
    }
}

/// The protocol session resumes from stored outcomes; a retake supersedes the earlier outcome
/// and its captures stop being current, but both stay on record.
#[test]
fn step_outcomes_resume_a_session_and_retakes_supersede() {
    let (_dir, mut store) = temp_store();
    let (_, consultation_id) = enrol(&mut store, "Booth Person");
    let frame = |store: &mut Store, outcome: RowId, seed: u8| {
        store
            .write(ACTOR, |w| {
                let media = w.put_media(&png(8, 8, seed), "image/png", None)?;
                w.add_capture(&NewCapture {
                    consultation_id,
                    protocol_step: "frontal_neutral".into(),
                    stream_role: "frontal".into(),
                    media,
                    frame_time_us: u64::from(seed),
                    quality: serde_json::Map::new(),
                    step_outcome_id: Some(outcome),
                    source: test_camera(),
                })
            })
            .unwrap()
    };
    let first = store
        .write(ACTOR, |w| {
            w.record_step_outcome(consultation_id, "frontal_neutral", &StepOutcome::Captured)
        })
        .unwrap();
    let first_frame = frame(&mut store, first, 1);
    let skip = StepOutcome::Skipped {
        reason: "patient cannot open the mouth".into(),
    };
    store
        .write(ACTOR, |w| {
            w.record_step_outcome(consultation_id, "mouth_open", &skip)
        })
        .unwrap();
    let manual = StepOutcome::CapturedManually {
        reason: "glasses reflect".into(),
    };
    let retake = store
        .write("nurse.k", |w| {
            w.record_step_outcome(consultation_id, "frontal_neutral", &manual)
        })
        .unwrap();
    let retake_frame = frame(&mut store, retake, 2);

    assert_eq!(
        store.step_outcomes(consultation_id).unwrap(),
        vec![
            ("mouth_open".to_owned(), skip.clone()),
            ("frontal_neutral".to_owned(), manual)
        ]
    );
    let current = store.current_step_outcomes(consultation_id).unwrap();
    assert_eq!(current[1].supersedes, Some(first));
    let current_frames: Vec<RowId> = store
        .current_captures(consultation_id)
        .unwrap()
        .iter()
        .map(|c| c.id)
        .collect();
    assert_eq!(current_frames, vec![retake_frame]);
    assert!(
        store.capture(first_frame).unwrap().is_some(),
        "the retaken frame stays on record"
    );

    let skipped_id = current[0].id;
    let error = store
        .write(ACTOR, |w| {
            let media = w.put_media(&png(8, 8, 3), "image/png", None)?;
            w.add_capture(&NewCapture {
                consultation_id,
                protocol_step: "mouth_open".into(),
                stream_role: "frontal".into(),
                media,
                frame_time_us: 0,
                quality: serde_json::Map::new(),
                step_outcome_id: Some(skipped_id),
                source: test_camera(),
            })
        })
        .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "capture.step_outcome_id"),
        "{error}"
    );
    let error = store
        .write(ACTOR, |w| {
            w.record_step_outcome(
                consultation_id,
                "profile",
                &StepOutcome::Skipped { reason: " ".into() },
            )
        })
        .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "step_outcome.reason"),
        "{error}"
    );
}

/// The source the store tests' captures claim: a webcam as the booth describes one.
fn test_camera() -> CaptureSource {
    CaptureSource::Device {
        spec: "/dev/video0".into(),
        description: "HD Pro Webcam C920 (usb-0000:00:14.0-1)".into(),
    }
}
