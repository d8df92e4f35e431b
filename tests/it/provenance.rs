//! Provenance of captures on a real SQLite store (migration 0005): the source of a device, a
//! recording and the demo is stored and read back, a capture without a source is refused, a
//! retake on a camera clears the consultation's DEMO mark, and the cohort export's `source`
//! column marks a demo-sourced consultation.

use chrono::NaiveDate;

use airway_booth::cli::export::{self as export_cli, ExportCommand};
use airway_booth::domain::{
    BedsideAssessment, CaptureSource, Consent, Consultation, Identity, Patient, SourceKind,
};
use airway_booth::protocol::StepOutcome;
use airway_booth::store::captures::NewCapture;
use airway_booth::store::{DataDir, RowId, Store, StoreError};

const ACTOR: &str = "dr.martin";

fn consenting_consultation(store: &mut Store, name: &str) -> RowId {
    store
        .write(ACTOR, |w| {
            let patient = Patient {
                study_id: w.new_study_id()?,
                identity: Identity {
                    full_name: name.into(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: None,
                consent: Consent {
                    given: true,
                    date: NaiveDate::from_ymd_opt(2026, 12, 1),
                    recorded_by: Some("Dr Martin".into()),
                },
            };
            let patient = w.create_patient(&patient)?;
            w.add_consultation(
                patient,
                &Consultation {
                    visit_date: NaiveDate::from_ymd_opt(2026, 12, 1).unwrap(),
                    operator: "Dr Martin".into(),
                    stated_age_years: Some(40),
                    dentures: None,
                    beard: None,
                    assessment: BedsideAssessment::default(),
                },
            )
        })
        .unwrap()
}

/// Stores one frame of `step` from `source`; returns the capture id.
fn capture(
    store: &mut Store,
    consultation: RowId,
    step: &str,
    source: &CaptureSource,
) -> Result<RowId, StoreError> {
    store.write(ACTOR, |w| {
        let outcome = w.record_step_outcome(consultation, step, &StepOutcome::Captured)?;
        let media = w.put_media(
            format!("{step} {source:?}").as_bytes(),
            "application/octet-stream",
            None,
        )?;
        w.add_capture(&NewCapture {
            consultation_id: consultation,
            protocol_step: step.into(),
            stream_role: "frontal".into(),
            media,
            frame_time_us: 0,
            quality: serde_json::Map::new(),
            step_outcome_id: Some(outcome),
            source: source.clone(),
        })
    })
}

fn webcam() -> CaptureSource {
    CaptureSource::Device {
        spec: "/dev/video2".into(),
        description: "HD Pro Webcam C920 (usb-0000:00:14.0-2)".into(),
    }
}

fn demo() -> CaptureSource {
    CaptureSource::Demo {
        path: "/opt/airway-booth/ui-assets/demo/recording".into(),
        sha256: "0f".repeat(32),
    }
}

#[test]
fn device_recording_and_demo_sources_are_stored_and_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(&DataDir::at(dir.path())).unwrap();
    let consultation = consenting_consultation(&mut store, "Source Patient");
    let recording = CaptureSource::Recording {
        path: "/data/takes/2026-11-30".into(),
        sha256: "a1".repeat(32),
        description: "Intel RealSense D435 serial 843112071234".into(),
    };
    let sources = [
        ("frontal_neutral", webcam()),
        ("frontal_mouth_open", recording.clone()),
        ("frontal_tongue_out", demo()),
    ];
    for (step, source) in &sources {
        let id = capture(&mut store, consultation, step, source).unwrap();
        let stored = store.capture(id).unwrap().unwrap();
        assert_eq!(&stored.capture.source, source);
    }
    // The kind column agrees with the JSON description, as the schema checks.
    let kinds: Vec<(String, String)> = store
        .connection()
        .prepare("SELECT source_kind, json_extract(source, '$.kind') FROM captures ORDER BY rowid")
        .unwrap()
        .query_map([], |row| Ok((row.get(0)?, row.get(1)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(
        kinds,
        [
            ("device", "device"),
            ("recording", "recording"),
            ("demo", "demo")
        ]
        .map(|(a, b)| (a.to_string(), b.to_string()))
    );
    let error = store
        .connection()
        .execute(
            "UPDATE captures SET source_kind = 'device' WHERE source_kind = 'demo'",
            [],
        )
        .unwrap_err()
        .to_string();
    assert!(error.contains("CHECK constraint failed"), "{error}");

    let summary = store.consultation_source(consultation).unwrap();
    assert_eq!(summary.column_text(), "device+recording+demo");
    assert_eq!(summary.mark(), Some("DEMO"));
    assert!(!summary.is_patient_data());

    // Retaking the demo step with the camera supersedes the demo frame: the consultation's
    // captures in force are then all patient data, though the demo frame stays on record.
    capture(&mut store, consultation, "frontal_tongue_out", &webcam()).unwrap();
    let summary = store.consultation_source(consultation).unwrap();
    assert_eq!(summary.column_text(), "device+recording");
    assert_eq!(summary.mark(), Some("RECORDING"));
    assert!(summary.is_patient_data());
    assert_eq!(store.captures_of(consultation).unwrap().len(), 4);

    // A new capture must name its source.
    let error = capture(
        &mut store,
        consultation,
        "upper_lip_bite",
        &CaptureSource::Unknown,
    )
    .unwrap_err();
    assert!(
        matches!(error, StoreError::Invalid { ref field, .. } if field == "capture.source"),
        "{error}"
    );
}

#[test]
fn a_demo_sourced_consultation_is_marked_in_the_export_source_column() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    let mut store = Store::open(&data).unwrap();
    let real = consenting_consultation(&mut store, "Camera Patient");
    capture(&mut store, real, "frontal_neutral", &webcam()).unwrap();
    let replayed = consenting_consultation(&mut store, "Demo Patient");
    capture(&mut store, replayed, "frontal_neutral", &demo()).unwrap();
    capture(&mut store, replayed, "frontal_mouth_open", &webcam()).unwrap();
    let _no_captures = consenting_consultation(&mut store, "Not Yet Captured");
    let study_of = |store: &Store, consultation: RowId| {
        let patient = store
            .consultation(consultation)
            .unwrap()
            .unwrap()
            .patient_id;
        store
            .patient(patient)
            .unwrap()
            .unwrap()
            .patient
            .study_id
            .to_string()
    };
    let (real_id, replayed_id) = (study_of(&store, real), study_of(&store, replayed));
    assert_eq!(
        store.patient_sources().unwrap()
            [&store.consultation(replayed).unwrap().unwrap().patient_id]
            .mark(),
        Some("DEMO")
    );

    let out = dir.path().join("cohort.csv");
    let mut message = Vec::new();
    export_cli::run(
        &ExportCommand::Cohort {
            out: Some(out.clone()),
        },
        &data,
        &mut message,
    )
    .unwrap();
    let mut reader = csv::Reader::from_path(&out).unwrap();
    let header = reader.headers().unwrap().clone();
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<(String, String)> = reader
        .records()
        .map(Result::unwrap)
        .map(|r| {
            (
                r[column("study_id")].to_string(),
                r[column("source")].to_string(),
            )
        })
        .collect();
    assert_eq!(rows.len(), 3);
    let source_of = |study: &str| {
        rows.iter()
            .find(|(s, _)| s == study)
            .map(|(_, source)| source.as_str())
            .unwrap()
    };
    assert_eq!(source_of(&real_id), "device");
    assert_eq!(source_of(&replayed_id), "device+demo");
    assert_eq!(
        rows.iter().filter(|(_, source)| source.is_empty()).count(),
        1,
        "the consultation without captures has an empty source"
    );
    assert!(SourceKind::Demo.as_str() == "demo" && !SourceKind::Demo.may_be_patient_data());
}
