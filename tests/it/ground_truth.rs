//! The intubation ground truth end to end on real SQLite files: the CLI path through the
//! binary (patients add → consultations add → worklist → intubation record/correct → show),
//! the all-or-nothing CSV import, and the IDS (Table 2.1), degree (Table 2.2) and label
//! (section 4.3.3) of records read back from the store, with expected values worked out by
//! hand from the thesis' rules.

use std::path::Path;
use std::process::{Command, Output, Stdio};

use airway_booth::domain::{
    AlternativeTechnique, CormackLehane, DifficultyDegree, GroundTruthLabel, Ids, IntubationRecord,
    LaryngealPressure, LiftingForce, VocalCords,
};
use airway_booth::store::captures::NewCapture;
use airway_booth::store::worklist::WorklistFilter;
use airway_booth::store::{DataDir, RowId, Store};

/// The site passphrase and the clinician who runs the commands (issue 11: the CLI signs in).
const PASSPHRASE: &str = "ground truth site passphrase";
const CLINICIAN: (&str, &str) = ("dr.cli", "clinician password 1");
const ADMIN: (&str, &str) = ("admin", "administrator password 1");

fn airway_booth_as(data: &Path, account: (&str, &str), args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .arg("--data-dir")
        .arg(data)
        .args(["--user", account.0])
        .args(args)
        .env("AIRWAY_BOOTH_PASSPHRASE", PASSPHRASE)
        .env("AIRWAY_BOOTH_PASSWORD", account.1)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn airway_booth(data: &Path, args: &[&str]) -> Output {
    airway_booth_as(data, CLINICIAN, args)
}

/// A new encrypted site at `data` with its administrator and the clinician [`CLINICIAN`].
fn site(data: &Path) {
    stdout(&airway_booth_as(
        data,
        ADMIN,
        &["db", "init", "--admin", ADMIN.0],
    ));
    stdout(&airway_booth_as(
        data,
        ADMIN,
        &[
            "users",
            "add",
            CLINICIAN.0,
            "--role",
            "clinician",
            "--password",
            CLINICIAN.1,
        ],
    ));
}

/// The store of `data`, signed in as the clinician.
fn open(data: &Path) -> Store {
    let unlocked = DataDir::at(data).unlock(PASSPHRASE).unwrap();
    Store::sign_in(&unlocked, CLINICIAN.0, CLINICIAN.1).unwrap()
}

fn stdout(output: &Output) -> String {
    assert!(
        output.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout.clone()).unwrap()
}

fn stderr(output: &Output) -> String {
    assert!(!output.status.success(), "unexpectedly succeeded");
    String::from_utf8(output.stderr.clone()).unwrap()
}

/// One stored frame for `consultation` (what the booth does at each step).
pub fn add_frame(store: &mut Store, consultation: RowId) {
    // A signed-in store writes only as its account; an unclaimed one as anybody.
    let actor = store.session().account_name().unwrap_or("booth").to_owned();
    let image = image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([x as u8 * 8, y as u8 * 10, 7]));
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    store
        .write(&actor, |w| {
            let media = w.put_media(&png, "image/png", None)?;
            w.add_capture(&NewCapture {
                consultation_id: consultation,
                protocol_step: "frontal_neutral".into(),
                stream_role: "frontal".into(),
                media,
                frame_time_us: 0,
                quality: serde_json::Map::new(),
                step_outcome_id: None,
                source: airway_booth::domain::CaptureSource::Synthetic {
                    description: "test frame".into(),
                },
            })
        })
        .unwrap();
}

/// Table 2.1's ideal intubation (IDS 0) as JSON, the form a site's export would produce.
const IDEAL_JSON: &str = r#"{
    "intubation_date": "2016-04-13", "intubation_time": "08:10", "intubator": "Dr Resident",
    "intubator_training_years": 3, "attempts": 1, "operators": 1, "alternative_techniques": [],
    "cormack_lehane_grade": "1", "lifting_force": "normal", "laryngeal_pressure": "not_applied",
    "vocal_cords": "abducted", "mask_ventilation": "easy",
    "blade": {"kind": "macintosh", "size": 3}
}"#;

#[test]
fn the_cli_path_enrols_records_corrects_and_shows_on_a_real_database() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    site(&data);
    let added = stdout(&airway_booth(
        &data,
        &[
            "patients",
            "add",
            "--name",
            "Jeanne Martin",
            "--birth-date",
            "1961-03-09",
            "--sex",
            "female",
            "--hospital-record",
            "H-770012",
            "--consent-date",
            "2016-04-01",
            "--consent-by",
            "Dr Martin",
            "--json",
        ],
    ));
    let added: serde_json::Value = serde_json::from_str(&added).unwrap();
    let study_id = added["study_id"].as_str().unwrap().to_string();
    assert!(study_id.starts_with("AB-"), "{study_id}");

    let visit_json = dir.path().join("visit.json");
    std::fs::write(
        &visit_json,
        r#"{"operator": "Dr Martin", "stated_age_years": null, "dentures": false, "beard": false,
            "assessment": {"height_cm": 165, "weight_kg": 70}}"#,
    )
    .unwrap();
    let consultation = stdout(&airway_booth(
        &data,
        &[
            "consultations",
            "add",
            &study_id,
            "--date",
            "2016-04-12",
            "--from",
            visit_json.to_str().unwrap(),
        ],
    ))
    .trim()
    .to_string();
    let consultation_id: RowId = consultation.parse().unwrap();

    // No capture yet: nothing awaits ground truth.
    let empty: serde_json::Value = serde_json::from_str(&stdout(&airway_booth(
        &data,
        &["worklist", "ground-truth", "--json"],
    )))
    .unwrap();
    assert_eq!(empty.as_array().unwrap().len(), 0);
    add_frame(&mut open(&data), consultation_id);
    let listed: serde_json::Value = serde_json::from_str(&stdout(&airway_booth(
        &data,
        &["worklist", "ground-truth", "--json"],
    )))
    .unwrap();
    assert_eq!(listed.as_array().unwrap().len(), 1);
    assert_eq!(listed[0]["consultation_id"], consultation.as_str());
    assert_eq!(listed[0]["study_id"], study_id.as_str());
    assert_eq!(listed[0]["visit_date"], "2016-04-12");
    assert_eq!(listed[0]["captures"], 1);
    assert!(
        listed[0].get("full_name").is_none(),
        "the CLI output is pseudonymous"
    );
    let table = stdout(&airway_booth(
        &data,
        &["worklist", "ground-truth", "--operator", "Dr Martin"],
    ));
    assert!(
        table.contains("1 consultation(s) awaiting ground truth") && !table.contains("Jeanne"),
        "{table}"
    );
    let other = stdout(&airway_booth(
        &data,
        &["worklist", "ground-truth", "--from", "2016-04-13"],
    ));
    assert!(other.contains("0 consultation(s)"), "{other}");

    let record_json = dir.path().join("record.json");
    std::fs::write(&record_json, IDEAL_JSON).unwrap();
    let recorded = stdout(&airway_booth(
        &data,
        &[
            "intubation",
            "record",
            &study_id,
            "--from",
            record_json.to_str().unwrap(),
        ],
    ));
    assert!(recorded.contains("recorded version 1"), "{recorded}");
    assert!(recorded.contains("IDS 0: Easy intubation"), "{recorded}");
    assert!(recorded.contains("label easy"), "{recorded}");

    // A second record is a correction: refused without a reason, nothing written.
    let mut corrected: serde_json::Value = serde_json::from_str(IDEAL_JSON).unwrap();
    corrected["attempts"] = 2.into();
    corrected["cormack_lehane_grade"] = "3".into();
    std::fs::write(&record_json, corrected.to_string()).unwrap();
    let refused = stderr(&airway_booth(
        &data,
        &[
            "intubation",
            "record",
            &consultation,
            "--from",
            record_json.to_str().unwrap(),
        ],
    ));
    assert!(refused.contains("--reason"), "{refused}");
    let fixed = stdout(&airway_booth(
        &data,
        &[
            "intubation",
            "record",
            &consultation,
            "--from",
            record_json.to_str().unwrap(),
            "--reason",
            "grade read again on the video",
            "--json",
        ],
    ));
    let fixed: serde_json::Value = serde_json::from_str(&fixed).unwrap();
    // N1 = 2 − 1 = 1, N4 = 3 − 1 = 2: IDS 3, but grade III makes it difficult (4.3.3).
    assert_eq!(fixed["version"], 2);
    assert_eq!(fixed["ground_truth"]["ids"], 3);
    assert_eq!(fixed["ground_truth"]["degree"], "slight_difficulty");
    assert_eq!(fixed["ground_truth"]["label"], "difficult");

    let shown: serde_json::Value = serde_json::from_str(&stdout(&airway_booth(
        &data,
        &["intubation", "show", &study_id, "--json"],
    )))
    .unwrap();
    assert_eq!(shown["current"]["version"], 2);
    assert_eq!(
        shown["current"]["correction_reason"],
        "grade read again on the video"
    );
    assert_eq!(shown["current"]["recorded_by"], "dr.cli");
    let history = shown["history"].as_array().unwrap();
    assert_eq!(history.len(), 2);
    assert_eq!(history[0]["record"]["cormack_lehane_grade"], "1");
    assert_eq!(history[0]["record"]["intubation_time"], "08:10");
    assert_eq!(history[0]["ground_truth"]["label"], "easy");
    let text = stdout(&airway_booth(&data, &["intubation", "show", &study_id]));
    assert!(text.contains("version 2 of 2"), "{text}");
    assert!(
        text.contains("reason: grade read again on the video"),
        "{text}"
    );

    let after: serde_json::Value = serde_json::from_str(&stdout(&airway_booth(
        &data,
        &["worklist", "ground-truth", "--json"],
    )))
    .unwrap();
    assert_eq!(after.as_array().unwrap().len(), 0);
}

#[test]
fn missing_ids_items_are_named_in_the_forms_words() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    site(&data);
    let mut store = open(&data);
    let consultation = enrol_with_frame(&mut store, "2016-05-02");
    drop(store);
    let record_json = dir.path().join("partial.json");
    std::fs::write(
        &record_json,
        r#"{"attempts": 1, "cormack_lehane_grade": "2a", "vocal_cords": "abducted"}"#,
    )
    .unwrap();
    let out = stdout(&airway_booth(
        &data,
        &[
            "intubation",
            "record",
            &consultation.to_string(),
            "--from",
            record_json.to_str().unwrap(),
        ],
    ));
    assert!(
        out.contains("IDS not computable: needs Number of operators, Alternative techniques, Lifting force, Laryngeal pressure"),
        "{out}"
    );
    assert!(out.contains("label unlabeled"), "{out}");
    assert!(!out.contains("_"), "internal field names leaked: {out}");
}

#[test]
fn a_closed_pipe_ends_the_worklist_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    site(&data);
    let mut store = open(&data);
    for day in 1..=28 {
        enrol_with_frame(&mut store, &format!("2016-02-{day:02}"));
    }
    drop(store);
    let mut child = Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .arg("--data-dir")
        .arg(&data)
        .args(["--user", CLINICIAN.0, "worklist", "ground-truth"])
        .env("AIRWAY_BOOTH_PASSPHRASE", PASSPHRASE)
        .env("AIRWAY_BOOTH_PASSWORD", CLINICIAN.1)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the first line is written.
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&output.stderr), "");
}

fn enrol_with_frame(store: &mut Store, visit: &str) -> RowId {
    let consultation = store
        .write(CLINICIAN.0, |w| {
            let patient = airway_booth::domain::Patient {
                study_id: w.new_study_id()?,
                identity: airway_booth::domain::Identity {
                    full_name: format!("Patient of {visit}"),
                    date_of_birth: None,
                    hospital_record_number: None,
                },
                sex: None,
                consent: airway_booth::domain::Consent::not_given(),
            };
            let patient = w.create_patient(&patient)?;
            w.add_consultation(
                patient,
                &airway_booth::domain::Consultation {
                    visit_date: visit.parse().unwrap(),
                    operator: "Dr Test".into(),
                    stated_age_years: Some(50),
                    dentures: None,
                    beard: None,
                    assessment: Default::default(),
                },
            )
        })
        .unwrap();
    add_frame(store, consultation);
    consultation
}

const CSV_HEADER: &str = "consultation,intubation_date,attempts,operators,alternative_techniques,cormack_lehane_grade,lifting_force,laryngeal_pressure,vocal_cords,correction_reason";

/// Six consultations with a frame each, and their study ids.
fn six_awaiting(data: &Path) -> Vec<String> {
    let mut store = open(data);
    let ids: Vec<RowId> = (1..=6)
        .map(|day| enrol_with_frame(&mut store, &format!("2016-03-0{day}")))
        .collect();
    ids.iter()
        .map(|id| {
            let row = store.ground_truth_row(*id).unwrap().unwrap();
            row.study_id.to_string()
        })
        .collect()
}

fn count_records(data: &Path) -> i64 {
    open(data)
        .connection()
        .query_row("SELECT count(*) FROM intubation_records", [], |row| {
            row.get(0)
        })
        .unwrap()
}

#[test]
fn the_import_is_all_or_nothing_and_names_the_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    site(&data);
    let study_ids = six_awaiting(&data);
    let row = |study_id: &str, grade: &str| {
        format!("{study_id},2016-03-20,1,1,none,{grade},normal,not_applied,abducted,")
    };
    // Lines 2–6 are fine; line 7 (the 7th row of the file) has grade 5.
    let mut lines = vec![CSV_HEADER.to_string()];
    for study_id in &study_ids[..5] {
        lines.push(row(study_id, "1"));
    }
    lines.push(row(&study_ids[5], "5"));
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let error = stderr(&airway_booth(
        &data,
        &["intubation", "import", bad.to_str().unwrap()],
    ));
    assert!(error.contains("nothing was imported"), "{error}");
    assert!(
        error.contains("line 7, column cormack_lehane_grade"),
        "{error}"
    );
    assert!(error.contains("1, 2a, 2b, 3, 4"), "{error}");
    assert_eq!(count_records(&data), 0);

    // A row the database refuses (an unknown patient on line 4) also imports nothing.
    lines[6] = row(&study_ids[5], "2a");
    lines[3] = row("AB-ZZZZZZZZZZ", "1");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let error = stderr(&airway_booth(
        &data,
        &["intubation", "import", bad.to_str().unwrap()],
    ));
    assert!(
        error.contains("line 4, column consultation: no patient has study id AB-ZZZZZZZZZZ"),
        "{error}"
    );
    assert_eq!(count_records(&data), 0);

    // Repaired, every row is imported; the worklist empties.
    lines[3] = row(&study_ids[2], "3");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let done = stdout(&airway_booth(
        &data,
        &["intubation", "import", bad.to_str().unwrap()],
    ));
    assert!(done.contains("imported 6 intubation record(s)"), "{done}");
    assert_eq!(count_records(&data), 6);
    let store = open(&data);
    assert_eq!(
        store
            .ground_truth_worklist_count(&WorklistFilter::default())
            .unwrap(),
        0
    );
    let difficult = store.find_consultation(&study_ids[2], None).unwrap();
    assert_eq!(
        store
            .current_intubation(difficult)
            .unwrap()
            .unwrap()
            .record
            .ground_truth_label(),
        GroundTruthLabel::Difficult
    );
    drop(store);

    // Re-importing a row is a correction: without a reason nothing changes.
    let again = dir.path().join("again.csv");
    std::fs::write(
        &again,
        format!("{CSV_HEADER}\n{}\n", row(&study_ids[0], "2b")),
    )
    .unwrap();
    let error = stderr(&airway_booth(
        &data,
        &["intubation", "import", again.to_str().unwrap()],
    ));
    assert!(
        error.contains("line 2, column correction_reason: is required"),
        "{error}"
    );
    std::fs::write(
        &again,
        format!(
            "{CSV_HEADER}\n{}view re-graded by the senior\n",
            row(&study_ids[0], "2b")
        ),
    )
    .unwrap();
    let done = stdout(&airway_booth(
        &data,
        &["intubation", "import", again.to_str().unwrap()],
    ));
    assert!(done.contains("(1 correction(s))"), "{done}");
    assert_eq!(count_records(&data), 7);
}

/// Table 2.1's ideal intubation: first attempt, one operator, no alternative technique,
/// full view (grade I), normal force, no pressure, cords abducted.
fn ideal() -> IntubationRecord {
    IntubationRecord {
        attempts: Some(1),
        operators: Some(1),
        alternative_techniques: Some(vec![]),
        cormack_lehane_grade: Some(CormackLehane::Grade1),
        lifting_force: Some(LiftingForce::Normal),
        laryngeal_pressure: Some(LaryngealPressure::NotApplied),
        vocal_cords: Some(VocalCords::Abducted),
        ..IntubationRecord::default()
    }
}

/// Every row of Tables 2.1 and 2.2 and every branch of the 4.3.3 definition, stored and read
/// back. Expected values are the thesis' rules applied by hand (in each comment).
#[test]
fn ids_degree_and_label_of_every_table_row_survive_the_store() {
    use CormackLehane::*;
    use DifficultyDegree::{Impossible, ModerateToMajorDifficulty, SlightDifficulty};
    use GroundTruthLabel::{Difficult, Intermediate, Unlabeled};
    let cases: Vec<(
        &str,
        IntubationRecord,
        Option<Ids>,
        Option<DifficultyDegree>,
        GroundTruthLabel,
    )> = vec![
        (
            "ideal intubation: every N_i = 0",
            ideal(),
            Some(Ids::Points(0)),
            Some(DifficultyDegree::Easy),
            GroundTruthLabel::Easy,
        ),
        // N1: every additional attempt adds 1 pt — 3 attempts → 2.
        (
            "3 attempts",
            IntubationRecord {
                attempts: Some(3),
                ..ideal()
            },
            Some(Ids::Points(2)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // N2: every additional operator adds 1 pt — 2 operators (2 attempts) → N1 1 + N2 1.
        (
            "2 operators",
            IntubationRecord {
                attempts: Some(2),
                operators: Some(2),
                ..ideal()
            },
            Some(Ids::Points(2)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // N3: each alternative technique adds 1 pt — 2 techniques → 2.
        (
            "2 alternative techniques",
            IntubationRecord {
                alternative_techniques: Some(vec![
                    AlternativeTechnique::BladeChange,
                    AlternativeTechnique::BougieAdded,
                ]),
                ..ideal()
            },
            Some(Ids::Points(2)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // N4 = Cormack grade − 1: 2a → 1, 2b → 1, 3 → 2 (difficult by grade), 4 → 3.
        (
            "grade 2a",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade2a),
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        (
            "grade 2b",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade2b),
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        (
            "grade 3",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade3),
                ..ideal()
            },
            Some(Ids::Points(2)),
            Some(SlightDifficulty),
            Difficult,
        ),
        (
            "grade 4",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade4),
                ..ideal()
            },
            Some(Ids::Points(3)),
            Some(SlightDifficulty),
            Difficult,
        ),
        // For successful blind intubation N4 = 0: grade 4 orally, then blind nasal on the
        // second attempt with one technique → N1 1 + N3 1 = 2; the grade still labels it.
        (
            "blind success after a grade 4 view",
            IntubationRecord {
                attempts: Some(2),
                alternative_techniques: Some(vec![AlternativeTechnique::NasotrachealApproach]),
                cormack_lehane_grade: Some(Grade4),
                blind_intubation_success: true,
                ..ideal()
            },
            Some(Ids::Points(2)),
            Some(SlightDifficulty),
            Difficult,
        ),
        // N5: increased lifting force → 1.
        (
            "increased force",
            IntubationRecord {
                lifting_force: Some(LiftingForce::Increased),
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // N6: laryngeal pressure applied → 1; Sellick's manoeuvre adds no points.
        (
            "laryngeal pressure",
            IntubationRecord {
                laryngeal_pressure: Some(LaryngealPressure::Applied),
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        (
            "Sellick only",
            IntubationRecord {
                laryngeal_pressure: Some(LaryngealPressure::SellickOnly),
                ..ideal()
            },
            Some(Ids::Points(0)),
            Some(DifficultyDegree::Easy),
            GroundTruthLabel::Easy,
        ),
        // N7: adduction → 1.
        (
            "cords adducted",
            IntubationRecord {
                vocal_cords: Some(VocalCords::Adducted),
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // Table 2.2 boundary: IDS 5 is still slight (0 < IDS ≤ 5): 4 attempts (3) + force (1)
        // + pressure (1) = 5, grade I → intermediate.
        (
            "IDS 5",
            IntubationRecord {
                attempts: Some(4),
                lifting_force: Some(LiftingForce::Increased),
                laryngeal_pressure: Some(LaryngealPressure::Applied),
                ..ideal()
            },
            Some(Ids::Points(5)),
            Some(SlightDifficulty),
            Intermediate,
        ),
        // 5 < IDS: 4 attempts (3) + force + pressure + adduction = 6 with grade I → difficult.
        (
            "IDS 6",
            IntubationRecord {
                attempts: Some(4),
                lifting_force: Some(LiftingForce::Increased),
                laryngeal_pressure: Some(LaryngealPressure::Applied),
                vocal_cords: Some(VocalCords::Adducted),
                ..ideal()
            },
            Some(Ids::Points(6)),
            Some(ModerateToMajorDifficulty),
            Difficult,
        ),
        // IDS = ∞: impossible intubation, whatever is missing.
        (
            "impossible",
            IntubationRecord {
                impossible_intubation: true,
                ..IntubationRecord::default()
            },
            Some(Ids::Impossible),
            Some(Impossible),
            Difficult,
        ),
        // 4.3.3 with missing IDS items: grade III or IV alone is difficult (the thesis' 29
        // patients with grade > II and no IDS); grade I or II alone is no label.
        (
            "grade 3, no IDS",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade3),
                ..IntubationRecord::default()
            },
            None,
            None,
            Difficult,
        ),
        (
            "grade 4, no IDS",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade4),
                ..IntubationRecord::default()
            },
            None,
            None,
            Difficult,
        ),
        (
            "grade 2a, no IDS",
            IntubationRecord {
                cormack_lehane_grade: Some(Grade2a),
                attempts: Some(1),
                ..IntubationRecord::default()
            },
            None,
            None,
            Unlabeled,
        ),
        (
            "nothing recorded",
            IntubationRecord::default(),
            None,
            None,
            Unlabeled,
        ),
        // 0 < IDS ≤ 5 needs the grade to be intermediate: after a blind success with no
        // grade recorded, N1 1 → IDS 1 but no label.
        (
            "blind success, no grade",
            IntubationRecord {
                attempts: Some(2),
                cormack_lehane_grade: None,
                blind_intubation_success: true,
                ..ideal()
            },
            Some(Ids::Points(1)),
            Some(SlightDifficulty),
            Unlabeled,
        ),
    ];
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    site(&data);
    let mut store = open(&data);
    for (case, record, ids, degree, label) in cases {
        let consultation = enrol_with_frame(&mut store, "2016-06-01");
        store
            .record_intubation(CLINICIAN.0, consultation, &record)
            .unwrap();
        let stored = store
            .current_intubation(consultation)
            .unwrap()
            .unwrap()
            .record;
        assert_eq!(stored, record, "{case}: round trip");
        let truth = stored.ground_truth();
        assert_eq!(
            (truth.ids, truth.degree, truth.label),
            (ids, degree, label),
            "{case}"
        );
        if label == Unlabeled {
            assert!(
                !truth.label_missing.is_empty(),
                "{case}: an unlabeled record says what would label it"
            );
        }
    }
    assert_eq!(
        store
            .ground_truth_worklist_count(&WorklistFilter::default())
            .unwrap(),
        0
    );
}

/// `bench ground-truth` seeds its own store through the store's writer and refuses to report
/// figures unless the worklist and the tab count exactly the visits it left without a record:
/// 50 visits with records on k mod 100 < 30 leave k = 30..49, i.e. 20, awaiting.
#[test]
fn ground_truth_benchmark_counts_the_seeded_worklist() {
    let output = Command::new(env!("CARGO_BIN_EXE_airway-booth"))
        .args(["bench", "ground-truth", "--consultations", "50"])
        .args(["--repeats", "1", "--json"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = stdout(&output);
    let report: serde_json::Value =
        serde_json::from_str(&text[text.find('{').expect("a JSON report")..]).unwrap();
    assert_eq!(report["consultations"], 50);
    assert_eq!(report["awaiting_ground_truth"], 20);
    for key in ["startup_count_ms", "open_ms", "frame_ms", "search_ms"] {
        assert!(report[key]["median"].as_f64().is_some(), "{key}: {report}");
    }
}
