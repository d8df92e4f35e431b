//! The patients screen driven like a user would, with egui_kittest.

use airway_booth::domain::{Consent, Identity, Patient, Sex, StudyId};
use airway_booth::predict::cohort::DEMO_BANNER;
use airway_booth::predict::protocol::{KGrid, ProtocolConfig};
use airway_booth::predict::service;
use airway_booth::store::{DataDir, Store};
use airway_booth::ui::prediction_panel::NO_MODEL_TEXT;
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
pub(crate) fn window(store: Store, operator: &str, width: f32, height: f32) -> Harness<'static> {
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
pub(crate) fn replace_text(harness: &mut Harness<'_>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    settle(harness);
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.get_by_label(label).type_text(text);
    settle(harness);
}

/// Focuses the text field labelled `label` and types `text` into it.
fn type_into(harness: &mut Harness<'_>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    settle(harness);
    harness.get_by_label(label).type_text(text);
    settle(harness);
}

/// Runs frames until the window settles or kittest's step budget is spent. While the booth
/// runs, live frames keep resizing the scroll area and so ask for immediate repaints; on a
/// loaded machine they may never stop within the budget, which is not a failure: the callers
/// then query the window for what they wait for.
pub(crate) fn settle(harness: &mut Harness<'_>) {
    harness.run_ok();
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
/// until `done` holds. The bounds are generous (a loaded machine lands the demo's frames
/// slowly): they catch a hang, they are no speed target.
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
    harness.run();
    // The demo settings replay the demo recording: the booth asks before capturing.
    harness.get_by_label("Capture from the demo anyway").click();
    // The closed dialog still holds the input for one frame (egui's modal layer).
    harness.run_steps(3);

    // frontal_neutral captures itself on the demo portrait; the snapshot waits until the
    // panel's worker has answered.
    step_until(
        &mut harness,
        120.0,
        "automatic capture of the neutral pose",
        |h| {
            h.query_by_label("NOW: Mouth wide open").is_some()
                && h.query_by_label(NO_MODEL_TEXT).is_some()
        },
    );
    // The gates of the new step show once its first frames have been landmarked.
    step_until(&mut harness, 20.0, "the mouth-open gates", |h| {
        h.query_by_label("Open your mouth wider").is_some()
    });
    // The snapshot shows the neutral pose stored, not the writer's transient "saving".
    step_until(&mut harness, 60.0, "the neutral capture committed", |h| {
        h.query_by_label_contains("Saving ").is_none()
            && h.query_by_label_contains("saving: ").is_none()
    });
    harness.run_steps(3);
    // No calibration stored: the screen says its millimetres rest on nominal intrinsics.
    harness.get_by_label_contains("uncalibrated: nominal intrinsics");
    capture_snapshot(&mut harness);
    // The other poses are not in the demo recording: capture them by hand, with the reason.
    capture_the_other_steps_by_hand(&mut harness, &data_dir, steps);
    harness.run_steps(3);
    step_until(&mut harness, 20.0, "the review's prediction panel", |h| {
        h.query_by_label(NO_MODEL_TEXT).is_some()
    });
    super::ui_provenance::until_frames_loaded(&mut harness);
    harness.snapshot_options("review", &review_of_live_frames(0));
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
    // Stored without a calibration: marked nominal.
    assert_eq!(
        best.capture.quality["intrinsics"],
        serde_json::json!({ "kind": "nominal" })
    );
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

/// The capture screen compared strictly except where it shows live data: the camera images
/// (the demo recording plays in real time, so which frame is on screen differs between runs),
/// the frame-rate line above each, and the temporary data folder in the top bar. Those
/// rectangles, read from the accessibility tree (text lines widened to the space their
/// changing text can take), are painted one flat colour in the rendered
/// window before it is compared with `tests/snapshots/capture.png`, pixel for pixel (the
/// default per-pixel colour threshold, no differing pixel allowed).
fn capture_snapshot(harness: &mut Harness<'_>) {
    let mut live: Vec<egui::Rect> = Vec::new();
    live.extend(
        harness
            .get_all_by_label_contains(" camera live image")
            .map(|n| n.rect()),
    );
    assert!(
        !live.is_empty(),
        "no live camera image on the capture screen"
    );
    // The live figures' text changes length: each line is masked across its whole column
    // (to the right edge of the image below it), the data folder across the free space of
    // the top bar between the last tab and the operator's name.
    let images = live.clone();
    for line in harness
        .get_all_by_label_contains(" fps, ")
        .map(|n| n.rect())
    {
        let column = images
            .iter()
            .find(|image| image.x_range().contains(line.min.x))
            .expect("a frame-rate line above every live image");
        live.push(egui::Rect::from_min_max(
            line.min,
            egui::pos2(column.max.x, line.max.y),
        ));
    }
    let folder = harness.get_by_label_contains("data: /").rect();
    let (tabs_end, operator_start) = (
        harness.get_by_label("Settings").rect().max.x,
        harness.get_by_label_contains("operator: ").rect().min.x,
    );
    live.push(egui::Rect::from_min_max(
        egui::pos2(tabs_end, folder.min.y),
        egui::pos2(operator_start, folder.max.y),
    ));
    let mut image = harness.render().unwrap();
    let (width, height) = (image.width() as f32, image.height() as f32);
    for rect in &live {
        let (x0, y0) = (rect.min.x.floor().max(0.0), rect.min.y.floor().max(0.0));
        let (x1, y1) = (rect.max.x.ceil().min(width), rect.max.y.ceil().min(height));
        for y in y0 as u32..y1 as u32 {
            for x in x0 as u32..x1 as u32 {
                image.put_pixel(x, y, image::Rgba([255, 0, 255, 255]));
            }
        }
    }
    egui_kittest::try_image_snapshot_options(
        &image,
        "capture",
        &egui_kittest::SnapshotOptions::new().max_failed_pixels(0),
    )
    .unwrap();
}

/// The study id is random and the visit is dated today: their text (two short labels of
/// about 120 × 16 px each, plus the temporary data folder in the top bar) may differ between
/// runs, nothing else may.
fn varying_ids_and_dates() -> egui_kittest::SnapshotOptions {
    egui_kittest::SnapshotOptions::new().max_failed_pixels(3 * 130 * 18)
}

/// The review of frames the booth captured live from the demo recording: which frames were
/// kept, and so the gate metrics line of each visible step (3 × 900 × 16 px) and its
/// thumbnails (4 × 150 × 150 px), differ between runs, beside the data folder (3 × 130 × 18
/// px) and `extra` pixels the caller names. The banners, the layout and the controls may not.
fn review_of_live_frames(extra: usize) -> egui_kittest::SnapshotOptions {
    egui_kittest::SnapshotOptions::new()
        .max_failed_pixels(3 * 900 * 16 + 4 * 150 * 150 + 3 * 130 * 18 + extra)
}

/// Captures steps 1.. of the protocol by hand (the demo recording has only the neutral pose),
/// each with its reason, until the review screen shows.
fn capture_the_other_steps_by_hand(harness: &mut Harness<'_>, data_dir: &DataDir, steps: usize) {
    use egui_kittest::kittest::NodeT;
    const REASON: &str = "Reason (needed to capture by hand or skip):";
    let reason_field = harness.get_by_label(REASON).accesskit_node().id();
    for index in 1..steps {
        // The field keeps its identity (and so its focus and text) on every step, also where
        // the Confirm button appears before it (seen: the typed reason lost, its letters
        // taken as shortcuts).
        assert_eq!(
            harness.get_by_label(REASON).accesskit_node().id(),
            reason_field,
            "step {index}"
        );
        type_into(harness, REASON, "pose not in the demo recording");
        harness.get_by_label("Capture now (Space)").click();
        harness.step();
        // A depth-scan clip is a few hundred frames to encode and fsync before the review.
        let outcomes = || {
            Store::open(data_dir)
                .unwrap()
                .step_outcomes(first_consultation(data_dir))
                .unwrap()
                .len()
        };
        let start = std::time::Instant::now();
        while !(if index + 1 < steps {
            outcomes() > index && harness.query_by_label_contains("NOW: ").is_some()
        } else {
            harness.query_by_label("Review").is_some()
        }) {
            if start.elapsed().as_secs() >= 180 {
                let picture = std::env::temp_dir().join(format!("stuck-step-{index}.png"));
                let saved = harness.render().map(|image| image.save(&picture));
                panic!(
                    "step {index} of {steps}: the next step did not happen within 180 s \
                     ({} outcomes stored, reason field {:?}, picture {picture:?}: {saved:?})",
                    outcomes(),
                    harness
                        .query_by_label(REASON)
                        .and_then(|n| n.accesskit_node().value())
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(30));
            harness.step();
        }
    }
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
    harness.get_by_label("Capture from the demo anyway").click();
    harness.run();
    harness.get_by_label_contains("Cannot start the booth: the protocol needs a frontal stream");
}

/// Clicks the top-bar tab `name`.
fn open_tab(harness: &mut Harness<'_>, name: &str) {
    harness.get_by_label(name).click();
    settle(harness);
}

/// Sets the Models screen's partition count (R of the protocol) through its drag value.
fn set_partitions(harness: &mut Harness<'_>, partitions: usize) {
    harness
        .get_by_label("Partitions")
        .set_value_accesskit(partitions as f64);
    settle(harness);
}

/// The demo cohort has 966 patients (thesis Table 4.1c); R = 5 partitions of the quick
/// protocol keep a training run through the window short on a debug build.
const DEMO_TEST_PARTITIONS: usize = 5;

/// Wall-clock allowance for one quick demo training run on a shared 2-core machine.
const DEMO_TRAINING_SECONDS: f64 = 300.0;

/// The thesis protocol with smaller forests and a single k (the thesis grid of 17 k × 4
/// split sizes takes minutes per partition in a debug build); the UI shows the same stages.
fn quick_protocol() -> ProtocolConfig {
    ProtocolConfig {
        n_trees: 40,
        k_grid: KGrid {
            start: 20,
            stop: 20,
            step: 10,
        },
        max_features_factors: vec![1.0],
        ..ProtocolConfig::default()
    }
}

/// The application window training with [`quick_protocol`].
fn models_window(store: Store, width: f32, height: f32) -> Harness<'static> {
    let mut app = BoothApp::new(
        store,
        "nurse".into(),
        airway_booth::booth::BoothSettings::demo().unwrap(),
    )
    .with_training_protocol(quick_protocol());
    Harness::builder()
        .with_size(egui::vec2(width, height))
        .build_ui(move |ui| app.ui(ui))
}

#[test]
fn models_screen_on_an_empty_store_says_what_is_missing_and_offers_the_demo() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&DataDir::at(dir.path())).unwrap();
    let mut harness = window(store, "nurse", 1400.0, 900.0);
    harness.run();
    open_tab(&mut harness, "Models");
    harness.get_by_label(
        "0 consultation(s) in the store; feature set not yet determined (no usable landmarks).",
    );
    // 80/20 partitions with 4-fold cross-validation need 5 patients per class (thesis 4.3.3).
    harness.get_by_label_contains(
        "at least 5 difficult and 5 control patients with ground truth and landmarks are \
         needed, the store has 0 difficult and 0 control",
    );
    harness.get_by_label_contains("train the demo model on synthetic data");
    harness.get_by_label("Train demo model (synthetic)");
    harness.get_by_label("Train on stored cohort");
    harness.get_by_label("No difficulty model is stored yet.");

    // Training on the empty store fails with the reason, and stores nothing.
    harness.get_by_label("Train on stored cohort").click();
    harness.step();
    step_until(&mut harness, 60.0, "the refusal", |h| {
        h.query_by_label_contains("Training failed:").is_some()
    });
    harness.get_by_label_contains("no labelled consultation has landmarks");
    let reader = Store::open(&DataDir::at(dir.path())).unwrap();
    assert!(reader.list_models().unwrap().is_empty());
}

#[test]
fn a_demo_model_trains_through_the_models_screen_and_gets_a_card() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let store = Store::open(&data_dir).unwrap();
    // Tall enough for the whole screen, the model card's histograms included.
    let mut harness = models_window(store, 1400.0, 1800.0);
    harness.run();
    open_tab(&mut harness, "Models");
    set_partitions(&mut harness, DEMO_TEST_PARTITIONS);
    harness.get_by_label("Train demo model (synthetic)").click();
    harness.step();
    harness.get_by_label_contains("Training on the synthetic demo cohort:");
    step_until(
        &mut harness,
        DEMO_TRAINING_SECONDS,
        "training of the demo model",
        |h| {
            h.query_by_label_contains("Stored difficulty model version 1")
                .is_some()
        },
    );
    harness.run();
    // The banner frames the evaluation just shown and the stored model's card.
    assert_eq!(harness.get_all_by_label(DEMO_BANNER).count(), 2);
    harness.get_by_label("Difficulty model version 1 — difficult tracheal intubation");
    harness.get_by_label_contains(&format!(
        "Evaluation over {DEMO_TEST_PARTITIONS} stratified 80/20 partitions"
    ));
    harness.get_by_label_contains("by nurse");
    harness.get_by_label("Feature histograms per class:");
    assert!(harness
        .query_by_label("No difficulty model is stored yet.")
        .is_none());

    let reader = Store::open(&data_dir).unwrap();
    let models = service::difficulty_models(&reader).unwrap();
    assert_eq!(models.len(), 1);
    let model = &models[0].model;
    assert_eq!(model.banner.as_deref(), Some(DEMO_BANNER));
    assert_eq!(
        model.evaluation.as_ref().map(|e| e.partitions),
        Some(DEMO_TEST_PARTITIONS)
    );
    // The card shows the stored threshold with its method, as stored.
    harness.get_by_label(&format!(
        "{:.3}, class imbalance (eq. 4.5)",
        model.threshold.value
    ));
    harness
        .try_snapshot_options(
            "models_after_training",
            // The temporary data folder in the top bar and the creation time on the card
            // differ between runs (two labels of at most 600 × 18 px).
            &egui_kittest::SnapshotOptions::new().max_failed_pixels(2 * 600 * 18),
        )
        .unwrap();

    // Next session: the card offers the histograms, recomputed from the data it records.
    drop(harness);
    let mut harness = models_window(Store::open(&data_dir).unwrap(), 1400.0, 1500.0);
    harness.run();
    open_tab(&mut harness, "Models");
    assert!(harness
        .query_by_label("Feature histograms per class:")
        .is_none());
    harness
        .get_by_label("Show feature histograms per class")
        .click();
    harness.step();
    step_until(&mut harness, 120.0, "the stored model's histograms", |h| {
        h.query_by_label("Feature histograms per class:").is_some()
    });
    harness.get_by_label(
        "Over the synthetic demo cohort (seed 7) version 1 was trained on: 966 patients.",
    );
}

#[test]
fn cancelling_a_training_run_stores_no_model() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let store = Store::open(&data_dir).unwrap();
    let mut harness = models_window(store, 1400.0, 900.0);
    harness.run();
    open_tab(&mut harness, "Models");
    // 100 partitions: far longer than the cancel takes.
    harness.get_by_label("Train demo model (synthetic)").click();
    harness.step();
    harness.get_by_label("Cancel training").click();
    harness.step();
    step_until(&mut harness, 120.0, "the cancellation", |h| {
        h.query_by_label("Training cancelled; no model was stored.")
            .is_some()
    });
    harness.run();
    harness.get_by_label("No difficulty model is stored yet.");
    assert!(harness.query_by_label("Cancel training").is_none());
    let reader = Store::open(&data_dir).unwrap();
    assert!(reader.list_models().unwrap().is_empty());
}

/// The live panel through a booth session on the demo recording: no model at first (and no
/// made-up prediction), then, once a demo model is trained from the Models tab, the demo
/// prediction framed by its banner with the bedside scores and the features behind it.
#[test]
fn the_prediction_panel_shows_no_model_then_a_framed_demo_prediction() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = DataDir::at(dir.path());
    let mut store = Store::open(&data_dir).unwrap();
    enrol(&mut store, "Eileen Demo");
    let settings = airway_booth::booth::BoothSettings::demo().unwrap();
    let steps = settings.protocol.steps.len();
    let mut app =
        BoothApp::new(store, "nurse".into(), settings).with_training_protocol(quick_protocol());
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1400.0, 900.0))
        .build_ui(move |ui| app.ui(ui));
    harness.run();
    let study_id = Store::open(&data_dir).unwrap().list_patients().unwrap()[0]
        .study_id
        .to_string();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    type_into(&mut harness, "Weight", "68");
    type_into(&mut harness, "Height", "166");
    harness.get_by_label("Save consultation").click();
    harness.run();
    harness.get_by_label("Start booth capture").click();
    harness.run();
    // The demo settings replay the demo recording: the booth asks before capturing.
    harness.get_by_label("Capture from the demo anyway").click();
    // The closed dialog still holds the input for one frame (egui's modal layer).
    harness.run_steps(3);
    step_until(&mut harness, 10.0, "the capture screen's panel", |h| {
        h.query_by_label(NO_MODEL_TEXT).is_some()
    });
    assert!(harness.query_by_label_contains("P(difficult)").is_none());

    open_tab(&mut harness, "Models");
    set_partitions(&mut harness, DEMO_TEST_PARTITIONS);
    harness.get_by_label("Train demo model (synthetic)").click();
    harness.step();
    step_until(
        &mut harness,
        DEMO_TRAINING_SECONDS,
        "training of the demo model",
        |h| {
            h.query_by_label_contains("Stored difficulty model version 1")
                .is_some()
        },
    );
    open_tab(&mut harness, "Capture");
    harness.step();
    assert!(harness.query_by_label(NO_MODEL_TEXT).is_none());

    // Capture what the demo recording cannot pose by hand, as in the protocol test.
    step_until(
        &mut harness,
        120.0,
        "automatic capture of the neutral pose",
        |h| h.query_by_label("NOW: Mouth wide open").is_some(),
    );
    capture_the_other_steps_by_hand(&mut harness, &data_dir, steps);
    harness.run_steps(3);
    super::ui_provenance::until_frames_loaded(&mut harness);
    // The review screen: the demo prediction (computed on the panel's worker), framed above
    // and below by the banner.
    step_until(&mut harness, 30.0, "the demo prediction", |h| {
        h.query_by_label_contains("P(difficult) = ").is_some()
    });
    assert_eq!(harness.get_all_by_label(DEMO_BANNER).count(), 2);
    harness.get_by_label_contains("Predicted ");
    harness.get_by_label("What pushed this prediction");
    harness.get_by_label("Bedside scores");
    harness.get_by_label("Wilson risk sum");
    let reader = Store::open(&data_dir).unwrap();
    match service::predict_consultation(&reader, first_consultation(&data_dir)).unwrap() {
        service::PredictionAvailability::Ready(prediction) => {
            harness.get_by_label(&format!(
                "P(difficult) = {:.2}",
                prediction.prediction.probability_difficult
            ));
            // The five largest effects, each beside its feature; forest probabilities are
            // multiples of 1/trees, so several rows may show the same effect (and a negative
            // effect the same text as some row's value): each text appears exactly as often
            // as the rows give it.
            let shown = &prediction.contributions[..prediction.contributions.len().min(5)];
            let texts: Vec<String> = shown
                .iter()
                .flat_map(|c| [format!("{:+.3}", c.effect), format!("{:.3}", c.value)])
                .collect();
            for contribution in shown {
                harness.get_by_label(&contribution.feature);
                let effect = format!("{:+.3}", contribution.effect);
                assert_eq!(
                    harness.get_all_by_label(&effect).count(),
                    texts.iter().filter(|t| **t == effect).count(),
                    "{effect} of {}",
                    contribution.feature
                );
            }
        }
        other => panic!("expected a demo prediction, got {other:?}"),
    }
    harness.snapshot_options(
        "prediction_review",
        // The demo recording runs in real time, so the frames captured (and with them the
        // landmarks, the probability and the ranking of the five contributions) differ between
        // runs: the probability (about 110 × 30 px), the five feature rows (5 × 380 × 18 px)
        // and the frame counts of the nine steps (9 × 20 × 16 px) may change, beside the data
        // folder. The frame, the banners and the layout may not.
        &review_of_live_frames(110 * 30 + 5 * 380 * 18),
    );
}
