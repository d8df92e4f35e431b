//! The Ground truth screen driven like an anaesthetist would, with egui_kittest: open the
//! worklist from its tab, enter a record (IDS and label update as the fields fill in),
//! correct it with a reason, see both versions; the count on the tab drops.

use airway_booth::domain::{CormackLehane, GroundTruthLabel, Ids};
use airway_booth::store::worklist::WorklistFilter;
use airway_booth::store::{DataDir, RowId, Store};
use airway_booth::ui::BoothApp;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;

use super::ground_truth::add_frame;

fn window(store: Store) -> Harness<'static> {
    let mut app = BoothApp::new(
        store,
        "dr.ui".into(),
        airway_booth::booth::BoothSettings::demo().unwrap(),
    );
    Harness::builder()
        .with_size(egui::vec2(1400.0, 900.0))
        .build_ui(move |ui| app.ui(ui))
}

fn type_into(harness: &mut Harness<'_>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    harness.run();
    harness.get_by_label(label).type_text(text);
    harness.run();
}

/// Scrolls the widget labelled `label` into view (the form is taller than the window) and
/// clicks it.
fn click(harness: &mut Harness<'_>, label: &str) {
    harness.get_by_label(label).scroll_to_me();
    harness.run();
    harness.get_by_label(label).click();
    harness.run();
}

/// A patient with one consultation on `visit` and, if `frames`, one stored frame.
fn enrol(store: &mut Store, name: &str, visit: &str, frames: bool) -> (String, RowId) {
    let (study_id, consultation) = store
        .write("dr.test", |w| {
            let study_id = w.new_study_id()?;
            let patient = airway_booth::domain::Patient {
                study_id: study_id.clone(),
                identity: airway_booth::domain::Identity {
                    full_name: name.into(),
                    date_of_birth: None,
                    hospital_record_number: Some(format!("H-{}", name.len())),
                },
                sex: None,
                consent: airway_booth::domain::Consent::not_given(),
            };
            let patient = w.create_patient(&patient)?;
            let consultation = w.add_consultation(
                patient,
                &airway_booth::domain::Consultation {
                    visit_date: visit.parse().unwrap(),
                    operator: "Dr Martin".into(),
                    stated_age_years: Some(50),
                    dentures: None,
                    beard: None,
                    assessment: Default::default(),
                },
            )?;
            Ok((study_id.to_string(), consultation))
        })
        .unwrap();
    if frames {
        add_frame(store, consultation);
    }
    (study_id, consultation)
}

#[test]
fn a_record_is_entered_from_the_worklist_and_corrected_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    let mut store = Store::open(&data).unwrap();
    let (older, consultation) = enrol(&mut store, "Jeanne Martin", "2016-04-12", true);
    let (newer, _) = enrol(&mut store, "Paul Durand", "2016-05-03", true);
    let (not_captured, _) = enrol(&mut store, "Anne Roux", "2016-03-01", false);
    let mut harness = window(store);
    harness.run();
    click(&mut harness, "Ground truth (2)");
    harness.get_by_label("Worklist: 2 consultation(s) with captures await their intubation record");
    assert!(harness.query_by_label(&newer).is_some());
    assert!(
        harness.query_by_label(&not_captured).is_none(),
        "no capture, not on the worklist"
    );

    // The oldest visit first: Jeanne Martin's.
    click(&mut harness, &older);
    harness.get_by_label(&format!(
        "Intubation record \u{2014} {older} Jeanne Martin, visit 2016-04-12"
    ));
    harness.get_by_label("IDS not computable");
    harness.get_by_label(
        "IDS needs Number of attempts, Number of operators, Alternative techniques, Cormack\u{2013}Lehane grade, Lifting force, Laryngeal pressure, Vocal cords",
    );
    harness.get_by_label("Label: unlabeled");

    // Grade III alone already labels it difficult (4.3.3), before any IDS item.
    click(&mut harness, "3");
    harness.get_by_label("Label: difficult");
    harness.get_by_label(
        "Rule (thesis 4.3.3): Cormack\u{2013}Lehane grade III or IV is a difficult laryngoscopy: difficult even without an IDS",
    );
    click(&mut harness, "2b");
    harness.get_by_label("Label: unlabeled");

    type_into(&mut harness, "Number of attempts", "2");
    harness.get_by_label("N1 = 1 \u{2014} Every additional attempt adds 1 pt");
    type_into(&mut harness, "Number of operators", "1");
    click(&mut harness, "none used");
    click(&mut harness, "normal");
    click(&mut harness, "not applied");
    harness.get_by_label("IDS needs Vocal cords");
    click(&mut harness, "abducted");
    // N1 = 1 (2 attempts) + N4 = 2b − 1 = 1 → IDS 2, slight difficulty, intermediate.
    harness.get_by_label("IDS 2");
    harness.get_by_label("Degree of difficulty: Slight difficulty");
    harness.get_by_label("Label: intermediate");
    type_into(&mut harness, "Intubation time", "7h30");
    click(&mut harness, "Save intubation record");
    harness.get_by_label("expected a time as HH:MM (24-hour clock), got \"7h30\"");
    let reader = Store::open(&data).unwrap();
    assert!(
        reader.current_intubation(consultation).unwrap().is_none(),
        "saved despite a bad time"
    );
    harness.get_by_label("Intubation time").focus();
    harness.run();
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.get_by_label("Intubation time").type_text("07:30");
    harness.run();
    type_into(&mut harness, "Intubator", "Dr Resident");
    click(&mut harness, "Save intubation record");
    harness.get_by_label("Saved version 1: IDS 2, intermediate.");
    harness.get_by_label("Ground truth (1)");
    let first = reader.current_intubation(consultation).unwrap().unwrap();
    assert_eq!(first.version, 1);
    assert_eq!(first.record.ids(), Ok(Ids::Points(2)));
    assert_eq!(first.record.intubator.as_deref(), Some("Dr Resident"));
    assert_eq!(
        first
            .record
            .intubation_time
            .map(|t| t.format("%H:%M").to_string())
            .as_deref(),
        Some("07:30")
    );
    assert!(harness.query_by_label(&newer).is_some());

    // The correction: grade III after all. Without a reason nothing is saved.
    click(&mut harness, "3");
    harness.get_by_label("Label: difficult");
    click(&mut harness, "Save correction (version 2)");
    assert!(harness
        .query_by_label_contains("Not saved: Reason for the correction: is required")
        .is_some());
    assert_eq!(reader.intubation_history(consultation).unwrap().len(), 1);
    type_into(
        &mut harness,
        "Reason for the correction (version 2)",
        "grade re-read on the video laryngoscope",
    );
    click(&mut harness, "Save correction (version 2)");
    harness.get_by_label("Saved version 2: IDS 3, difficult.");
    let history = reader.intubation_history(consultation).unwrap();
    assert_eq!(history.len(), 2);
    assert_eq!(
        history[0].record.cormack_lehane_grade,
        Some(CormackLehane::Grade2b)
    );
    assert_eq!(
        history[1].record.cormack_lehane_grade,
        Some(CormackLehane::Grade3)
    );
    assert_eq!(
        history[1].record.ground_truth_label(),
        GroundTruthLabel::Difficult
    );
    assert_eq!(
        history[1].correction_reason.as_deref(),
        Some("grade re-read on the video laryngoscope")
    );
    assert_eq!(history[1].recorded_by, "dr.ui");
    // Both versions are on the screen, the reason beside the second.
    assert_eq!(harness.query_all_by_label_contains("(current)").count(), 1);
    let v2 = harness.get_by_label_contains("v2 (current)");
    assert!(
        format!("{v2:?}").contains("by dr.ui: IDS 3, difficult"),
        "{v2:?}"
    );
    let v1 = harness.get_by_label_contains("v1 \u{2014}");
    assert!(format!("{v1:?}").contains("IDS 2, intermediate"), "{v1:?}");
    harness.get_by_label("Reason: grade re-read on the video laryngoscope");
    harness.get_by_label("Ground truth (1)");
    assert_eq!(
        reader
            .ground_truth_worklist_count(&WorklistFilter::default())
            .unwrap(),
        1
    );
    harness.snapshot_options(
        "ground_truth",
        // The study ids are random (about four labels of 120 × 18 px) and the version times
        // are the test's clock (two labels of at most 500 × 18 px).
        &egui_kittest::SnapshotOptions::new().max_failed_pixels(4 * 120 * 18 + 2 * 500 * 18),
    );
}

#[test]
fn the_screen_is_reached_from_the_patient_and_the_consultation_and_searches() {
    let dir = tempfile::tempdir().unwrap();
    let data = DataDir::at(dir.path());
    let mut store = Store::open(&data).unwrap();
    let (jeanne, _) = enrol(&mut store, "Jeanne Martin", "2016-04-12", true);
    let (paul, _) = enrol(&mut store, "Paul Durand", "2016-05-03", true);
    let mut harness = window(store);
    harness.run();

    // From the patient: the screen lists that patient's consultations.
    click(&mut harness, &paul);
    click(&mut harness, "Ground truth");
    harness.get_by_label("1 consultation(s) found");
    assert!(harness.query_by_label("awaiting").is_some());

    // Search by name, record number or visit date.
    harness.get_by_label("Search:").focus();
    harness.run();
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.get_by_label("Search:").type_text("jeanne");
    harness.run();
    harness.get_by_label("1 consultation(s) found");
    assert_eq!(
        harness.get_all_by_label(&jeanne).count(),
        2,
        "in the results and in the worklist"
    );
    harness.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    harness.get_by_label("Search:").type_text("2016-0");
    harness.run();
    harness.get_by_label("2 consultation(s) found");

    // The worklist filters by date and operator.
    type_into(&mut harness, "From", "2016-05-01");
    assert!(harness
        .query_by_label("1 shown with this filter, oldest visit first")
        .is_some());
    type_into(&mut harness, "To", "2016-13-01");
    assert!(harness
        .query_by_label_contains("To: expected a date as YYYY-MM-DD, got \"2016-13-01\"")
        .is_some());

    // From the consultation: its form opens directly.
    click(&mut harness, "Patients");
    click(&mut harness, &jeanne);
    click(&mut harness, "Open consultations");
    click(&mut harness, "visit 2016-04-12");
    click(&mut harness, "Intubation record");
    harness.get_by_label(&format!(
        "Intubation record \u{2014} {jeanne} Jeanne Martin, visit 2016-04-12"
    ));
    harness.get_by_label("Save intubation record");
}
