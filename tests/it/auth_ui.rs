//! Issue 11 through the window: first start, sign-in and a wrong password, lock and unlock
//! with an unsaved consultation form intact, the annotator's patient list without names,
//! the administrator's audit viewer.

use airway_booth::booth::BoothSettings;
use airway_booth::domain::{Consent, Identity, Patient, Sex};
use airway_booth::store::{DataDir, Role, Store};
use airway_booth::ui::{Application, BoothApp};
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;

fn type_into(harness: &mut Harness<'_, impl Sized>, label: &str, text: &str) {
    harness.get_by_label(label).focus();
    harness.run();
    harness.get_by_label(label).type_text(text);
    harness.run();
}

/// Steps in real time (the checks run on worker threads) until `done`, at most 60 s.
fn step_until<S>(harness: &mut Harness<'_, S>, what: &str, done: impl Fn(&Harness<'_, S>) -> bool) {
    let start = std::time::Instant::now();
    while !done(harness) {
        assert!(
            start.elapsed().as_secs() < 60,
            "{what} did not happen within 60 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(30));
        harness.step();
    }
    harness.run();
}

/// A plain site with an administrator, a clinician and an annotator, and one patient.
fn site(root: &std::path::Path) -> DataDir {
    let data = DataDir::at(root);
    let mut store = Store::open(&data).unwrap();
    store
        .create_first_administrator("admin", "admin password")
        .unwrap();
    drop(store);
    let mut admin = Store::sign_in(&data, "admin", "admin password").unwrap();
    admin
        .create_account("admin", "dr.clin", Role::Clinician, "dr.clin password")
        .unwrap();
    admin
        .create_account("admin", "ann", Role::Annotator, "ann password")
        .unwrap();
    drop(admin);
    let mut clinician = Store::sign_in(&data, "dr.clin", "dr.clin password").unwrap();
    clinician
        .write("dr.clin", |w| {
            let patient = Patient {
                study_id: w.new_study_id()?,
                identity: Identity {
                    full_name: "Octavia Visible-Name".into(),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: Some(Sex::Female),
                consent: Consent::not_given(),
            };
            w.create_patient(&patient)
        })
        .unwrap();
    data
}

/// The temporary data folder and the random study id (about 130 × 18 px each) differ
/// between runs; nothing else may.
fn varying_path_and_ids() -> egui_kittest::SnapshotOptions {
    egui_kittest::SnapshotOptions::new().max_failed_pixels(2 * 130 * 18)
}

fn application(data: DataDir) -> Harness<'static, Application> {
    Harness::builder()
        .with_size(egui::vec2(1200.0, 800.0))
        .build_ui_state(
            |ui, app: &mut Application| app.ui(ui),
            Application::new(data, Ok(BoothSettings::demo().unwrap())),
        )
}

#[test]
fn sign_in_refuses_a_wrong_password_then_signs_the_clinician_in() {
    let dir = tempfile::tempdir().unwrap();
    let data = site(dir.path());
    let mut harness = application(DataDir::at(dir.path()));
    harness.run();
    harness.get_by_label("Sign in with your account");
    type_into(&mut harness, "Account", "dr.clin");
    type_into(&mut harness, "Password", "not my password");
    harness.snapshot_options("sign_in", &varying_path_and_ids());
    harness.get_by_label("Sign in").click();
    step_until(&mut harness, "the refusal", |h| {
        h.query_by_label_contains("unknown account or wrong password")
            .is_some()
    });
    assert!(harness.state_mut().booth_app().is_none());
    type_into(&mut harness, "Password", "dr.clin password");
    harness.get_by_label("Sign in").click();
    step_until(&mut harness, "the sign-in", |h| {
        h.query_by_label("signed in: dr.clin (clinician)").is_some()
    });
    harness.get_by_label("Octavia Visible-Name");
    assert!(
        harness.query_by_label("Audit").is_none(),
        "clinicians have no audit viewer"
    );
    // Both attempts are in the audit log, named.
    let admin = Store::sign_in(&data, "admin", "admin password").unwrap();
    let entries = admin.audit_entries(&Default::default()).unwrap();
    let failed = entries
        .iter()
        .filter(|e| e.actor == "dr.clin" && e.table_name == "accounts")
        .count();
    assert!(failed >= 2, "{entries:?}");
}

#[test]
fn the_first_start_creates_an_encrypted_site_and_its_administrator() {
    let dir = tempfile::tempdir().unwrap();
    let mut harness = application(DataDir::at(dir.path()));
    harness.run();
    harness.get_by_label("First start: create this site");
    type_into(&mut harness, "Site passphrase", "our ward passphrase");
    type_into(&mut harness, "Passphrase again", "our ward passphrase");
    type_into(&mut harness, "Administrator name", "boss");
    type_into(&mut harness, "Password", "boss password");
    type_into(&mut harness, "Password again", "boss password");
    harness.get_by_label("Create and sign in").click();
    step_until(&mut harness, "the first start", |h| {
        h.query_by_label("signed in: boss (administrator)")
            .is_some()
    });
    harness.get_by_label("Audit").click();
    harness.run();
    harness.get_by_label("Audit log");
    harness.get_by_label_contains("entries");
    let data = DataDir::at(dir.path());
    assert!(data.is_encrypted());
    let header = std::fs::read(data.database_path()).unwrap();
    assert!(!header.starts_with(b"SQLite format 3\0"));
    let unlocked = data.unlock("our ward passphrase").unwrap();
    let admin = Store::sign_in(&unlocked, "boss", "boss password").unwrap();
    assert_eq!(admin.accounts().unwrap()[0].role, Role::Administrator);
}

#[test]
fn locking_keeps_an_unsaved_consultation_form_and_unlocking_needs_the_password() {
    let dir = tempfile::tempdir().unwrap();
    let data = site(dir.path());
    let store = Store::sign_in(&data, "dr.clin", "dr.clin password").unwrap();
    let study_id = store.list_patients().unwrap()[0].study_id.to_string();
    let patient_id = store.list_patients().unwrap()[0].id;
    let mut app = BoothApp::new(store, "dr.clin".into(), BoothSettings::demo().unwrap());
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1400.0, 1000.0))
        .build_ui(move |ui| app.ui(ui));
    harness.run();
    harness.get_by_label(&study_id).click();
    harness.run();
    harness.get_by_label("Open consultations").click();
    harness.run();
    type_into(&mut harness, "Weight", "77");
    harness.get_by_label("Lock").click();
    harness.run();
    harness.get_by_label("Locked");
    assert!(
        harness.query_by_label("Weight").is_none(),
        "the form is hidden while locked"
    );
    assert!(harness.query_by_label("Octavia Visible-Name").is_none());
    harness.snapshot("locked");
    type_into(&mut harness, "Password", "wrong password");
    harness.get_by_label("Unlock").click();
    step_until(&mut harness, "the refusal", |h| {
        h.query_by_label_contains("unknown account or wrong password")
            .is_some()
    });
    harness.get_by_label("Locked");
    type_into(&mut harness, "Password", "dr.clin password");
    harness.get_by_label("Unlock").click();
    step_until(&mut harness, "the unlock", |h| {
        h.query_by_label("Locked").is_none()
    });
    // The form is as typed; saving it now stores the weight.
    harness.get_by_label("Save consultation").click();
    harness.run();
    let reader = Store::sign_in(&data, "dr.clin", "dr.clin password").unwrap();
    let visits = reader.consultations_of(patient_id).unwrap();
    assert_eq!(visits.len(), 1, "the unsaved form survived the lock");
    assert_eq!(
        visits[0].consultation.assessment.weight_kg.map(|w| w.0),
        Some(77.0)
    );
}

#[test]
fn the_annotator_sees_study_ids_without_names() {
    let dir = tempfile::tempdir().unwrap();
    let data = site(dir.path());
    let store = Store::sign_in(&data, "ann", "ann password").unwrap();
    let study_id = store.list_patients().unwrap()[0].study_id.to_string();
    assert!(store.patient(store.list_patients().unwrap()[0].id).is_err());
    let mut app = BoothApp::new(store, "ann".into(), BoothSettings::demo().unwrap());
    let mut harness = Harness::builder()
        .with_size(egui::vec2(1200.0, 600.0))
        .build_ui(move |ui| app.ui(ui));
    harness.run();
    harness.get_by_label(&study_id);
    harness.get_by_label("signed in: ann (annotator)");
    assert!(harness.query_by_label("Octavia Visible-Name").is_none());
    assert!(harness.query_by_label("Name").is_none(), "no name column");
    assert!(harness.query_by_label("New patient").is_none());
    assert!(harness.query_by_label_contains("Cannot read").is_none());
    harness.snapshot_options("annotator_patients", &varying_path_and_ids());
}
