//! The patients screen driven like a user would, with egui_kittest.

use airway_booth::domain::{Consent, Identity, Patient, Sex, StudyId};
use airway_booth::store::{DataDir, Store};
use airway_booth::ui::BoothApp;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;

fn enrol(store: &mut Store, name: &str) {
    store
        .write("test-operator", |writer| {
            let patient = Patient {
                study_id: writer.new_study_id()?,
                identity: Identity {
                    full_name: name.to_string(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: Some(Sex::Female),
                consent: Consent::not_given(),
            };
            writer.create_patient(&patient)
        })
        .unwrap();
}

/// The application window on `store` with the demo settings, driven by kittest.
fn window(store: Store, operator: &str, width: f32, height: f32) -> Harness<'static> {
    let mut app = BoothApp::new(
        store,
        operator.into(),
        airway_booth::booth::BoothSettings::demo().unwrap(),
    );
    Harness::builder()
        .with_size(egui::vec2(width, height))
        .build_ui(move |ui| app.ui(ui))
}

/// Replaces the whole content of the text field labelled `label` by `text`.
fn replace_text(harness: &mut Harness<'_>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    harness.run();
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.get_by_label(label).type_text(text);
    harness.run();
}

/// Focuses the text field labelled `label` and types `text` into it.
fn type_into(harness: &mut Harness<'_>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    harness.run();
    harness.get_by_label(label).type_text(text);
    harness.run();
}

#[test]
fn patients_screen_lists_searches_and_enrols() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let mut store = Store::open(&data_dir).unwrap();
    enrol(&mut store, "Ada Lovelace");
    enrol(&mut store, "Grace Hopper");
    let mut harness = window(store, "test-operator", 1200.0, 800.0);
    harness.run();
    harness.get_by_label("Ada Lovelace");
    harness.get_by_label("2 of 2 patients");

    type_into(&mut harness, "Search:", "hopp");
    harness.run();
    harness.get_by_label("1 of 2 patients");
    assert!(harness.query_by_label("Ada Lovelace").is_none());

    harness.get_by_label("New patient").click();
    harness.run();
    type_into(&mut harness, "Full name", "Marie Curie");
    type_into(&mut harness, "Date of birth", "1867-13-07");
    harness.run();
    harness.get_by_label("Save patient").click();
    harness.run();
    // The impossible month is rejected inline and nothing is saved.
    harness.get_by_label("expected a date as YYYY-MM-DD, got \"1867-13-07\"");
    let reader = Store::open(&data_dir).unwrap();
    assert_eq!(reader.list_patients().unwrap().len(), 2);

    replace_text(&mut harness, "Date of birth", "1867-11-07");
    harness.run();
    harness.get_by_label("Save patient").click();
    harness.run();
    let patients = reader.list_patients().unwrap();
    assert_eq!(patients.len(), 3);
    let names: Vec<String> = patients
        .iter()
        .map(|p| {
            reader
                .patient(p.id)
                .unwrap()
                .unwrap()
                .patient
                .identity
                .full_name
        })
        .collect();
    assert!(names.contains(&"Marie Curie".to_string()));
    assert!(patients
        .iter()
        .all(|p| StudyId::parse(p.study_id.as_str()).is_ok()));

    // Correcting a patient keeps the study id and records the change.
    let marie = patients
        .iter()
        .find(|p| {
            reader
                .patient(p.id)
                .unwrap()
                .unwrap()
                .patient
                .identity
                .full_name
                == "Marie Curie"
        })
        .unwrap();
    harness.get_by_label("Search:").focus();
    harness.run();
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.key_press(egui::Key::Backspace);
    harness.run();
    harness.get_by_label(marie.study_id.as_str()).click();
    harness.run();
    harness.get_by_label("Edit patient").click();
    harness.run();
    harness.get_by_label(&format!("Edit patient {}", marie.study_id));
    replace_text(&mut harness, "Full name", "Maria Sklodowska-Curie");
    harness.run();
    harness.get_by_label("Save patient").click();
    harness.run();
    let corrected = reader.patient(marie.id).unwrap().unwrap();
    assert_eq!(
        corrected.patient.identity.full_name,
        "Maria Sklodowska-Curie"
    );
    assert_eq!(corrected.patient.study_id, marie.study_id);
    assert_eq!(reader.list_patients().unwrap().len(), 3);
}

#[test]
fn consultation_form_validates_inline_and_scores_live() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let mut store = Store::open(&data_dir).unwrap();
    enrol(&mut store, "Ada Lovelace");
    let mut harness = window(store, "test-operator", 1400.0, 1000.0);
    harness.run();
    let study_id = Store::open(&data_dir).unwrap().list_patients().unwrap()[0]
        .study_id
        .to_string();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    harness.get_by_label(&format!("Consultation — patient {study_id}"));

    // Wilson needs weight, head-neck movement, jaw, receding mandible and buck teeth.
    assert_eq!(
        harness
            .get_all_by_label_contains("incomplete: needs")
            .count(),
        5
    );
    type_into(&mut harness, "Weight", "0");
    harness.get_by_label("Save consultation").click();
    harness.run();
    harness.get_by_label("must be between 2 and 500 kg, got 0 kg");
    harness.get_by_label("Not saved: correct the fields marked in red.");
    let reader = Store::open(&data_dir).unwrap();
    let patient = reader.list_patients().unwrap()[0].id;
    assert!(
        reader.consultations_of(patient).unwrap().is_empty(),
        "an invalid visit was saved"
    );

    replace_text(&mut harness, "Weight", "120");
    type_into(&mut harness, "Height", "170");
    type_into(&mut harness, "Interincisor gap", "4.5");
    type_into(&mut harness, "Head and neck movement", "95");
    harness.run();
    harness.get_by_label("BMI 41.5 kg/m²");
    harness.get_by_label("Save consultation").click();
    harness.run();
    let visits = reader.consultations_of(patient).unwrap();
    assert_eq!(visits.len(), 1);
    assert_eq!(
        visits[0].consultation.assessment.weight_kg.map(|w| w.0),
        Some(120.0)
    );
}

/// Steps the UI for `seconds` of real time (the booth runs on its own thread in real time)
/// until `done` holds.
fn step_until(
    harness: &mut Harness<'_>,
    seconds: f64,
    what: &str,
    done: impl Fn(&Harness<'_>) -> bool,
) {
    let start = std::time::Instant::now();
    while !done(harness) {
        assert!(
            start.elapsed().as_secs_f64() < seconds,
            "{what} did not happen within {seconds} s"
        );
        std::thread::sleep(std::time::Duration::from_millis(30));
        harness.step();
    }
}

/// The whole protocol through the window on the demo recording: enrol, consult, capture
/// (automatically where the recording lets the gates hold, by hand with a reason where it
/// cannot), review, and find everything in SQLite. Snapshots of each screen are checked in.
#[test]
fn whole_booth_protocol_through_the_window() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let store = Store::open(&data_dir).unwrap();
    let settings = airway_booth::booth::BoothSettings::demo().unwrap();
    let steps = settings.protocol.steps.len();
    let mut app = BoothApp::new(store, "nurse".into(), settings);
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1400.0, 900.0))
        .build_ui(move |ui| app.ui(ui));
    harness.run();
    harness.get_by_label("New patient").click();
    harness.run();
    type_into(&mut harness, "Full name", "Eileen Demo");
    harness.get_by_label("Save patient").click();
    harness.run();
    harness.snapshot_options("patients", &varying_ids_and_dates());
    let reader = Store::open(&data_dir).unwrap();
    let study_id = reader.list_patients().unwrap()[0].study_id.to_string();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    type_into(&mut harness, "Weight", "68");
    type_into(&mut harness, "Height", "166");
    harness.get_by_label("Save consultation").click();
    harness.run();
    harness.snapshot_options("consultation", &varying_ids_and_dates());
    harness.get_by_label("Start booth capture").click();
    harness.step();

    // frontal_neutral captures itself on the demo portrait.
    step_until(
        &mut harness,
        40.0,
        "automatic capture of the neutral pose",
        |h| h.query_by_label("NOW: Mouth wide open").is_some(),
    );
    harness
        .try_snapshot_options(
            "capture",
            // The live frame and the fps figures differ between runs; the 1400×900 layout
            // (panels, instruction, gates, controls) must not. The stream area is at most
            // 3 × 390 × 390 px.
            &egui_kittest::SnapshotOptions::new().max_failed_pixels(3 * 390 * 390),
        )
        .unwrap();
    // The other poses are not in the demo recording: capture them by hand, with the reason.
    for index in 1..steps {
        type_into(
            &mut harness,
            "Reason (needed to capture by hand or skip):",
            "pose not in the demo recording",
        );
        harness.get_by_label("Capture now (Space)").click();
        harness.step();
        step_until(&mut harness, 10.0, "the next step", |h| {
            if index + 1 < steps {
                Store::open(&data_dir)
                    .unwrap()
                    .step_outcomes(first_consultation(&data_dir))
                    .unwrap()
                    .len()
                    > index
                    && h.query_by_label_contains("NOW: ").is_some()
            } else {
                h.query_by_label("Review").is_some()
            }
        });
    }
    harness.run_steps(3);
    harness.snapshot_options("review", &varying_ids_and_dates());
    harness.get_all_by_label("Accept").next().unwrap().click();
    harness.run_steps(3);
    harness.get_by_label("frontal_neutral: saved.");

    let consultation = first_consultation(&data_dir);
    let reader = Store::open(&data_dir).unwrap();
    let outcomes = reader.step_outcomes(consultation).unwrap();
    assert_eq!(outcomes.len(), steps);
    assert_eq!(outcomes[0].1, airway_booth::protocol::StepOutcome::Captured);
    assert!(outcomes[1..].iter().all(|(_, o)| matches!(
        o,
        airway_booth::protocol::StepOutcome::CapturedManually { .. }
    )));
    let captures = reader.current_captures(consultation).unwrap();
    let best = captures
        .iter()
        .find(|c| {
            c.capture.protocol_step == "frontal_neutral" && c.capture.stream_role == "frontal"
        })
        .unwrap();
    assert!(
        best.capture.quality["gate_metrics"]["inter_ocular_px"]
            .as_f64()
            .unwrap()
            > 20.0
    );
    assert_eq!(
        reader.landmark_sets_of(best.id).unwrap()[0]
            .set
            .points
            .len(),
        68
    );
    assert_eq!(
        reader.step_verdicts(consultation).unwrap(),
        vec![(
            "frontal_neutral".to_string(),
            airway_booth::store::steps::StepVerdict::Accepted
        )]
    );
}

/// The study id is random and the visit is dated today: their text (two short labels of
/// about 120 × 16 px each, plus the temporary data folder in the top bar) may differ between
/// runs, nothing else may.
fn varying_ids_and_dates() -> egui_kittest::SnapshotOptions {
    egui_kittest::SnapshotOptions::new().max_failed_pixels(3 * 130 * 18)
}

fn first_consultation(data_dir: &DataDir) -> airway_booth::store::RowId {
    let store = Store::open(data_dir).unwrap();
    let patient = store.list_patients().unwrap()[0].id;
    store.consultations_of(patient).unwrap()[0].id
}

#[test]
fn settings_are_validated_saved_and_used_by_the_next_capture() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let mut store = Store::open(&data_dir).unwrap();
    enrol(&mut store, "Ada Lovelace");
    let mut harness = window(store, "nurse", 1400.0, 900.0);
    harness.run();
    harness.get_by_label("Settings").click();
    harness.run();
    type_into(&mut harness, "Protocol file", "/nonexistent/protocol.json");
    harness.get_by_label("Save settings").click();
    harness.run();
    harness
        .get_by_label_contains("Not saved: cannot read protocol file /nonexistent/protocol.json");
    assert!(
        !dir.path().join("settings.json").exists(),
        "invalid settings were saved"
    );

    harness.get_by_label("Protocol file").focus();
    harness.run();
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.key_press(egui::Key::Backspace);
    replace_text(&mut harness, "Frontal camera", "off");
    harness.run();
    harness.get_by_label("Save settings").click();
    harness.run();
    harness.get_by_label("Saved. The next capture uses these settings.");
    let saved = airway_booth::booth::settings::SettingsFile::load(dir.path()).unwrap();
    assert_eq!(saved.frontal, "off");
    assert_eq!(saved.protocol_file, None);

    // The protocol's gates read the frontal camera: the booth refuses to start without it.
    harness.get_by_label("Patients").click();
    harness.run();
    let study_id = Store::open(&data_dir).unwrap().list_patients().unwrap()[0]
        .study_id
        .to_string();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    harness.get_by_label("Save consultation").click();
    harness.run();
    harness.get_by_label("Start booth capture").click();
    harness.run();
    harness.get_by_label_contains("Cannot start the booth: the protocol needs a frontal stream");
}
