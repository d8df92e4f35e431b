//! Consultation screen: demographics, history and bedside measurements of one preoperative
//! visit, with validation messages inline and the five bedside scores (thesis 2.2.4–2.2.6)
//! recomputed live as the fields fill in.

use crate::domain::consultation::field;
use crate::domain::{
    BedsideAssessment, BedsideMeasurements, BedsideScores, Centimetres, Consultation, Degrees,
    History, Kilograms, MallampatiClass, MandibularSubluxation, PreviousDifficultIntubation,
    Severity, UpperLipBiteClass, ValidationError, ValidationErrors,
};
use crate::predict::service::{self, MeasuredBedside, MeasuredLength};
use crate::store::bedside_entries::{
    BedsideEntryRecord, BedsideValueSource, MeasurementBasis, NewBedsideEntry,
};
use crate::store::{RowId, Store, StoreError};
use chrono::NaiveDate;
use crossbeam_channel::Receiver;

/// Who is behind a measurable bedside field's value in the form (issue 14: "the form keeps
/// who entered what").
#[derive(Debug, Clone, Default, PartialEq)]
pub enum EntryState {
    /// As loaded from the store (or blank): saving records no new entry for the field.
    #[default]
    Unchanged,
    /// The clinician confirmed the measurement from the captures.
    Confirmed(MeasurementBasis),
    /// The person typed the value (overriding the suggestion if one was shown).
    Typed,
}

/// The form as typed: numbers stay text until they parse, so nothing the operator typed is lost.
#[derive(Debug, Clone, Default)]
pub struct ConsultationForm {
    pub visit_date: String,
    pub operator: String,
    pub stated_age: String,
    pub height_cm: String,
    pub weight_kg: String,
    pub dentures: Option<bool>,
    pub beard: Option<bool>,
    pub previous_difficult_intubation: Option<PreviousDifficultIntubation>,
    pub diseases: Option<bool>,
    pub airway_symptoms: Option<bool>,
    pub mallampati: Option<MallampatiClass>,
    pub thyromental_cm: String,
    pub thyromental_entry: EntryState,
    pub interincisor_cm: String,
    pub interincisor_entry: EntryState,
    pub subluxation: Option<MandibularSubluxation>,
    pub head_neck_deg: String,
    pub upper_lip_bite: Option<UpperLipBiteClass>,
    pub neck_circumference_cm: String,
    pub thyrosternal_cm: String,
    pub receding_mandible: Option<Severity>,
    pub buck_teeth: Option<Severity>,
}

impl ConsultationForm {
    /// A blank visit dated `today`, examined by `operator`.
    pub fn new(today: NaiveDate, operator: &str) -> ConsultationForm {
        ConsultationForm {
            visit_date: today.format("%Y-%m-%d").to_string(),
            operator: operator.to_string(),
            ..Default::default()
        }
    }

    /// The form filled from a stored consultation, for editing.
    pub fn from_consultation(c: &Consultation) -> ConsultationForm {
        let text = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        let a = &c.assessment;
        let m = &a.measurements;
        ConsultationForm {
            visit_date: c.visit_date.format("%Y-%m-%d").to_string(),
            operator: c.operator.clone(),
            stated_age: c
                .stated_age_years
                .map(|y| y.to_string())
                .unwrap_or_default(),
            height_cm: text(a.height_cm.map(|v| v.0)),
            weight_kg: text(a.weight_kg.map(|v| v.0)),
            dentures: c.dentures,
            beard: c.beard,
            previous_difficult_intubation: a.history.previous_difficult_intubation,
            diseases: a.history.diseases_associated_with_difficult_intubation,
            airway_symptoms: a.history.airway_pathology_symptoms,
            mallampati: m.mallampati_class,
            thyromental_cm: text(m.thyromental_distance_cm.map(|v| v.0)),
            thyromental_entry: EntryState::Unchanged,
            interincisor_cm: text(m.interincisor_gap_cm.map(|v| v.0)),
            interincisor_entry: EntryState::Unchanged,
            subluxation: m.mandibular_subluxation,
            head_neck_deg: text(m.head_neck_movement_deg.map(|v| v.0)),
            upper_lip_bite: m.upper_lip_bite_class,
            neck_circumference_cm: text(m.neck_circumference_cm.map(|v| v.0)),
            thyrosternal_cm: text(m.thyrosternal_distance_cm.map(|v| v.0)),
            receding_mandible: m.receding_mandible,
            buck_teeth: m.buck_teeth,
        }
    }

    /// The consultation the form describes, or every field that does not parse.
    pub fn parse(&self) -> Result<Consultation, ValidationErrors> {
        let mut problems = ValidationErrors::default();
        let mut number = |text: &str, name: &str| -> Option<f64> {
            let text = text.trim().replace(',', ".");
            if text.is_empty() {
                return None;
            }
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Some(v),
                _ => {
                    problems.push(name, format!("expected a number, got {text:?}"));
                    None
                }
            }
        };
        let height = number(&self.height_cm, field::HEIGHT).map(Centimetres);
        let weight = number(&self.weight_kg, field::WEIGHT).map(Kilograms);
        let tmd = number(&self.thyromental_cm, field::THYROMENTAL).map(Centimetres);
        let ig = number(&self.interincisor_cm, field::INTERINCISOR).map(Centimetres);
        let head_neck = number(&self.head_neck_deg, field::HEAD_NECK).map(Degrees);
        let neck = number(&self.neck_circumference_cm, field::NECK_CIRCUMFERENCE).map(Centimetres);
        let tsd = number(&self.thyrosternal_cm, field::THYROSTERNAL).map(Centimetres);
        let visit_date = match NaiveDate::parse_from_str(self.visit_date.trim(), "%Y-%m-%d") {
            Ok(d) => Some(d),
            Err(_) => {
                problems.push(
                    "consultation.visit_date",
                    format!(
                        "expected a date as YYYY-MM-DD, got {:?}",
                        self.visit_date.trim()
                    ),
                );
                None
            }
        };
        let stated_age = match self.stated_age.trim() {
            "" => None,
            t => match t.parse::<u32>() {
                Ok(age) => Some(age),
                Err(_) => {
                    problems.push(
                        "consultation.stated_age_years",
                        format!("expected whole years, got {t:?}"),
                    );
                    None
                }
            },
        };
        problems.clone().into_result()?;
        let Some(visit_date) = visit_date else {
            return Err(problems);
        };
        Ok(Consultation {
            visit_date,
            operator: self.operator.trim().to_string(),
            stated_age_years: stated_age,
            dentures: self.dentures,
            beard: self.beard,
            assessment: BedsideAssessment {
                height_cm: height,
                weight_kg: weight,
                history: History {
                    previous_difficult_intubation: self.previous_difficult_intubation,
                    diseases_associated_with_difficult_intubation: self.diseases,
                    airway_pathology_symptoms: self.airway_symptoms,
                },
                measurements: BedsideMeasurements {
                    mallampati_class: self.mallampati,
                    thyromental_distance_cm: tmd,
                    interincisor_gap_cm: ig,
                    mandibular_subluxation: self.subluxation,
                    head_neck_movement_deg: head_neck,
                    upper_lip_bite_class: self.upper_lip_bite,
                    neck_circumference_cm: neck,
                    thyrosternal_distance_cm: tsd,
                    receding_mandible: self.receding_mandible,
                    buck_teeth: self.buck_teeth,
                },
            },
        })
    }
}

impl ConsultationForm {
    /// The entries a save of `consultation` (as parsed from this form, stored as `id`)
    /// records: a confirmed measurement, or a typed value with the suggestion it overrode.
    pub fn bedside_entries(
        &self,
        id: RowId,
        consultation: &Consultation,
        measured: Option<&MeasuredBedside>,
    ) -> Vec<NewBedsideEntry> {
        let m = &consultation.assessment.measurements;
        let suggestion = |length: Option<MeasuredLength>| length.map(|l| basis_of(&l));
        [
            (
                field::THYROMENTAL,
                &self.thyromental_entry,
                m.thyromental_distance_cm.map(|v| v.0),
                suggestion(measured.and_then(MeasuredBedside::thyromental_distance)),
            ),
            (
                field::INTERINCISOR,
                &self.interincisor_entry,
                m.interincisor_gap_cm.map(|v| v.0),
                suggestion(measured.and_then(MeasuredBedside::interincisor_gap)),
            ),
        ]
        .into_iter()
        .filter_map(|(name, state, value_cm, suggestion)| {
            let source = match state {
                EntryState::Unchanged => return None,
                EntryState::Confirmed(basis) => BedsideValueSource::Measured(basis.clone()),
                EntryState::Typed => BedsideValueSource::Entered { suggestion },
            };
            Some(NewBedsideEntry {
                consultation_id: id,
                field: name.to_owned(),
                value_cm,
                source,
            })
        })
        .collect()
    }
}

fn basis_of(length: &MeasuredLength) -> MeasurementBasis {
    MeasurementBasis {
        measured_mm: length.value_mm,
        colour_capture: length.provenance.colour_capture,
        depth_capture: length.provenance.depth_capture,
        intrinsics: length.provenance.origin,
    }
}

/// The measurement of a consultation's captures, computed on a worker: decoding and
/// registering the depth frames is too slow for the UI thread (issue 12).
struct Measuring {
    consultation: RowId,
    reply: Receiver<Result<MeasuredBedside, String>>,
    result: Option<Result<MeasuredBedside, String>>,
}

impl Measuring {
    fn start(store: &Store, consultation: RowId) -> Measuring {
        let (send, reply) = crossbeam_channel::bounded(1);
        let data_dir = store.data_dir().clone();
        let spawned = std::thread::Builder::new()
            .name("bedside-measurement".into())
            .spawn(move || {
                let result = Store::open(&data_dir)
                    .map_err(|e| e.to_string())
                    .and_then(|store| {
                        service::measured_bedside(&store, consultation).map_err(|e| e.to_string())
                    });
                let _ = send.send(result);
            });
        Measuring {
            consultation,
            reply,
            result: spawned
                .err()
                .map(|e| Err(format!("cannot start the measurement worker: {e}"))),
        }
    }

    fn poll(&mut self) -> Option<&MeasuredBedside> {
        if self.result.is_none() {
            if let Ok(result) = self.reply.try_recv() {
                self.result = Some(result);
            }
        }
        self.result.as_ref().and_then(|r| r.as_ref().ok())
    }
}

/// The entry in force of a field: the latest.
fn latest_entry<'a>(
    entries: &'a [BedsideEntryRecord],
    name: &str,
) -> Option<&'a BedsideEntryRecord> {
    entries.iter().rev().find(|e| e.entry.field == name)
}

/// What the form shows beside a measurable field.
struct MeasuredField<'a> {
    suggestion: Option<MeasuredLength>,
    /// The entry in force (the latest), if any.
    entry: Option<&'a BedsideEntryRecord>,
}

/// The consultations of one patient and the form of the one being edited.
pub struct ConsultationScreen {
    patient_id: RowId,
    study_id: String,
    date_of_birth: Option<NaiveDate>,
    records: Vec<crate::store::consultations::ConsultationRecord>,
    editing: Option<RowId>,
    form: ConsultationForm,
    problems: Vec<ValidationError>,
    status: Option<String>,
    /// The consultation whose intubation record the user asked to enter.
    ground_truth_request: Option<RowId>,
    /// The measured bedside values of the consultation being edited (worker).
    measuring: Option<Measuring>,
    /// Who entered the measurable bedside values of the consultation being edited.
    entries: Vec<BedsideEntryRecord>,
}

impl ConsultationScreen {
    /// Opens the patient's consultations; a new visit dated `today` is ready to fill in.
    pub fn open(
        store: &Store,
        patient_id: RowId,
        today: NaiveDate,
        operator: &str,
    ) -> Result<Self, StoreError> {
        let record = store.patient(patient_id)?.ok_or(StoreError::NotFound {
            entity: "patient",
            id: patient_id.to_string(),
        })?;
        let records = store.consultations_of(patient_id)?;
        Ok(ConsultationScreen {
            patient_id,
            study_id: record.patient.study_id.to_string(),
            date_of_birth: record.patient.identity.date_of_birth,
            records,
            editing: None,
            form: ConsultationForm::new(today, operator),
            problems: Vec::new(),
            status: None,
            ground_truth_request: None,
            measuring: None,
            entries: Vec::new(),
        })
    }

    /// Starts measuring `consultation`'s captures and reads who entered its values.
    fn load_measured(&mut self, store: &Store, consultation: RowId) {
        if self.measuring.as_ref().map(|m| m.consultation) != Some(consultation) {
            self.measuring = Some(Measuring::start(store, consultation));
        }
        match store.bedside_entries(consultation) {
            Ok(entries) => self.entries = entries,
            Err(e) => {
                self.entries.clear();
                self.status = Some(format!("Cannot read who entered the bedside values: {e}"));
            }
        }
    }

    /// The consultation whose intubation record the user asked to enter, once.
    pub fn take_ground_truth_request(&mut self) -> Option<RowId> {
        self.ground_truth_request.take()
    }

    /// Draws the screen; returns the stored consultation whose booth capture the user started.
    pub fn ui(&mut self, ui: &mut egui::Ui, store: &mut Store, operator: &str) -> Option<RowId> {
        let mut start_capture = None;
        let mut select = None;
        ui.horizontal(|ui| {
            ui.heading(format!("Consultation — patient {}", self.study_id));
            ui.add_space(16.0);
            for record in &self.records {
                let label = format!("visit {}", record.consultation.visit_date);
                if ui
                    .selectable_label(self.editing == Some(record.id), label)
                    .clicked()
                {
                    self.editing = Some(record.id);
                    self.form = ConsultationForm::from_consultation(&record.consultation);
                    self.problems.clear();
                    select = Some(record.id);
                }
            }
        });
        if let Some(id) = select {
            self.load_measured(store, id);
        }
        let measured = match &mut self.measuring {
            Some(m) if Some(m.consultation) == self.editing => {
                if m.result.is_none() {
                    ui.ctx()
                        .request_repaint_after(std::time::Duration::from_millis(100));
                }
                m.poll().cloned()
            }
            _ => None,
        };
        let thyromental = MeasuredField {
            suggestion: measured
                .as_ref()
                .and_then(MeasuredBedside::thyromental_distance),
            entry: latest_entry(&self.entries, field::THYROMENTAL),
        };
        let interincisor = MeasuredField {
            suggestion: measured
                .as_ref()
                .and_then(MeasuredBedside::interincisor_gap),
            entry: latest_entry(&self.entries, field::INTERINCISOR),
        };
        if let Some(status) = &self.status {
            ui.label(status);
        }
        ui.separator();
        let problems = self.problems.clone();
        ui.columns(2, |columns| {
            form_ui(
                &mut columns[0],
                &mut self.form,
                &problems,
                [&thyromental, &interincisor],
            );
            scores_ui(&mut columns[1], &self.form);
        });
        ui.separator();
        ui.horizontal(|ui| {
            if ui
                .add(egui::Button::new("Save consultation").min_size(egui::vec2(180.0, 36.0)))
                .clicked()
            {
                self.save(store, operator, measured.as_ref());
            }
            let capture =
                egui::Button::new("Start booth capture").min_size(egui::vec2(180.0, 36.0));
            if let Some(id) = self.editing {
                if ui.add(capture).clicked() {
                    start_capture = Some(id);
                }
            } else {
                ui.add_enabled(false, capture)
                    .on_disabled_hover_text("Save the consultation first");
            }
            let record = egui::Button::new("Intubation record").min_size(egui::vec2(180.0, 36.0));
            match self.editing {
                Some(id) => {
                    if ui.add(record).clicked() {
                        self.ground_truth_request = Some(id);
                    }
                }
                None => {
                    ui.add_enabled(false, record)
                        .on_disabled_hover_text("Save the consultation first");
                }
            }
        });
        start_capture
    }

    fn save(&mut self, store: &mut Store, operator: &str, measured: Option<&MeasuredBedside>) {
        let consultation = match self.form.parse() {
            Ok(c) => c,
            Err(errors) => {
                self.problems = errors.problems;
                self.status = Some("Not saved: correct the fields marked in red.".into());
                return;
            }
        };
        if let Err(errors) = consultation.validate(self.date_of_birth) {
            self.problems = errors.problems;
            self.status = Some("Not saved: correct the fields marked in red.".into());
            return;
        }
        // The consultation and who entered its measurable values, in one transaction.
        let (editing, patient_id, form) = (self.editing, self.patient_id, &self.form);
        let result = store.write(operator, |w| {
            let id = match editing {
                Some(id) => w.update_consultation(id, &consultation).map(|()| id)?,
                None => w.add_consultation(patient_id, &consultation)?,
            };
            for entry in form.bedside_entries(id, &consultation, measured) {
                w.record_bedside_entry(&entry)?;
            }
            Ok(id)
        });
        match result.and_then(|id| Ok((id, store.consultations_of(self.patient_id)?))) {
            Ok((id, records)) => {
                self.editing = Some(id);
                self.records = records;
                self.problems.clear();
                self.form.thyromental_entry = EntryState::Unchanged;
                self.form.interincisor_entry = EntryState::Unchanged;
                self.load_measured(store, id);
                self.status = Some(format!("Saved visit of {}.", consultation.visit_date));
            }
            Err(StoreError::Validation(errors)) => self.problems = errors.problems,
            Err(e) => self.status = Some(format!("Not saved: {e}")),
        }
    }
}

fn problem_text(problems: &[ValidationError], name: &str) -> Option<String> {
    let text: Vec<&str> = problems
        .iter()
        .filter(|p| {
            p.field == name || p.field.ends_with(&format!(".{name}")) || name.ends_with(&p.field)
        })
        .map(|p| p.problem.as_str())
        .collect();
    (!text.is_empty()).then(|| text.join("; "))
}

fn row_problem(ui: &mut egui::Ui, problems: &[ValidationError], name: &str) {
    match problem_text(problems, name) {
        Some(text) => ui.colored_label(ui.visuals().error_fg_color, text),
        None => ui.label(""),
    };
    ui.end_row();
}

fn text_row(
    ui: &mut egui::Ui,
    label: &str,
    unit: &str,
    value: &mut String,
    problems: &[ValidationError],
    name: &str,
) {
    let label = ui.label(label);
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(value).desired_width(90.0))
            .labelled_by(label.id);
        ui.label(unit);
    });
    row_problem(ui, problems, name);
}

/// A bedside length the captures can measure: the typed value (cm), and below it the
/// measurement as a suggestion with a Confirm button, and who entered the value in force.
/// Typing marks the value as entered by the person; Confirm copies the measurement rounded to
/// 0.1 cm and marks it as confirmed (`store::bedside_entries`).
#[allow(clippy::too_many_arguments)]
fn measured_row(
    ui: &mut egui::Ui,
    label: &str,
    value: &mut String,
    state: &mut EntryState,
    measured: &MeasuredField<'_>,
    problems: &[ValidationError],
    name: &str,
) {
    let label_response = ui.label(label);
    ui.horizontal(|ui| {
        let edit = ui
            .add(egui::TextEdit::singleline(value).desired_width(90.0))
            .labelled_by(label_response.id);
        if edit.changed() {
            *state = EntryState::Typed;
        }
        ui.label("cm");
    });
    row_problem(ui, problems, name);
    if let Some(suggestion) = &measured.suggestion {
        ui.label("");
        ui.horizontal(|ui| {
            let cm = suggestion.value_mm / 10.0;
            ui.label(format!(
                "Measured {cm:.1} cm ({})",
                suggestion.provenance.origin.label()
            ))
            .on_hover_text(format!(
                "colour capture {}, depth capture {} ({:.0} ms apart)",
                suggestion.provenance.colour_capture,
                suggestion.provenance.depth_capture,
                suggestion.provenance.gap_us as f64 / 1000.0
            ));
            let confirm = format!("Confirm measured {}", label.to_lowercase());
            if ui.button(confirm).clicked() {
                *value = format!("{cm:.1}");
                *state = EntryState::Confirmed(basis_of(suggestion));
            }
        });
        ui.label("");
        ui.end_row();
    }
    let note = match state {
        EntryState::Confirmed(_) => Some("confirmed from the measurement (not saved yet)".into()),
        EntryState::Typed if measured.suggestion.is_some() => {
            Some("entered by you, overriding the measurement (not saved yet)".into())
        }
        EntryState::Typed => None,
        EntryState::Unchanged => measured.entry.map(entry_text),
    };
    if let Some(note) = note {
        ui.label("");
        ui.weak(note);
        ui.label("");
        ui.end_row();
    }
}

/// Who entered the value in force, in words.
fn entry_text(record: &BedsideEntryRecord) -> String {
    let when = record.entered_at.get(..10).unwrap_or(&record.entered_at);
    match &record.entry.source {
        BedsideValueSource::Measured(basis) => format!(
            "confirmed from the measurement by {} on {when} ({})",
            record.entered_by,
            basis.intrinsics.label()
        ),
        BedsideValueSource::Entered {
            suggestion: Some(basis),
        } => format!(
            "entered by {} on {when}, overriding the measured {:.1} cm",
            record.entered_by,
            basis.measured_mm / 10.0
        ),
        BedsideValueSource::Entered { suggestion: None } => {
            format!("entered by {} on {when}", record.entered_by)
        }
    }
}

fn choice_row<T: Copy + PartialEq>(
    ui: &mut egui::Ui,
    label: &str,
    value: &mut Option<T>,
    options: &[(T, &str)],
    problems: &[ValidationError],
    name: &str,
) {
    ui.label(label);
    ui.horizontal(|ui| {
        ui.radio_value(value, None, "not assessed");
        for (option, text) in options {
            ui.radio_value(value, Some(*option), *text);
        }
    });
    row_problem(ui, problems, name);
}

fn form_ui(
    ui: &mut egui::Ui,
    f: &mut ConsultationForm,
    problems: &[ValidationError],
    [thyromental, interincisor]: [&MeasuredField<'_>; 2],
) {
    let yes_no = [(true, "yes"), (false, "no")];
    let severity = [
        (Severity::Normal, "normal"),
        (Severity::Moderate, "moderate"),
        (Severity::Severe, "severe"),
    ];
    egui::ScrollArea::vertical()
        .id_salt("consultation_form")
        .show(ui, |ui| {
            egui::Grid::new("consultation_grid")
                .num_columns(3)
                .spacing([10.0, 6.0])
                .show(ui, |ui| {
                    text_row(
                        ui,
                        "Visit date",
                        "YYYY-MM-DD",
                        &mut f.visit_date,
                        problems,
                        "visit_date",
                    );
                    text_row(ui, "Operator", "", &mut f.operator, problems, "operator");
                    text_row(
                        ui,
                        "Age (if no birth date)",
                        "years",
                        &mut f.stated_age,
                        problems,
                        "stated_age_years",
                    );
                    text_row(
                        ui,
                        "Height",
                        "cm",
                        &mut f.height_cm,
                        problems,
                        field::HEIGHT,
                    );
                    text_row(
                        ui,
                        "Weight",
                        "kg",
                        &mut f.weight_kg,
                        problems,
                        field::WEIGHT,
                    );
                    choice_row(
                        ui,
                        "Dentures",
                        &mut f.dentures,
                        &yes_no,
                        problems,
                        "dentures",
                    );
                    choice_row(ui, "Beard", &mut f.beard, &yes_no, problems, "beard");
                    ui.strong("History");
                    ui.end_row();
                    choice_row(
                        ui,
                        "Previous difficult intubation",
                        &mut f.previous_difficult_intubation,
                        &[
                            (PreviousDifficultIntubation::None, "none"),
                            (PreviousDifficultIntubation::Questionable, "questionable"),
                            (PreviousDifficultIntubation::Definite, "definite"),
                        ],
                        problems,
                        field::PREVIOUS_DIFFICULT_INTUBATION,
                    );
                    choice_row(
                        ui,
                        "Diseases associated with DI",
                        &mut f.diseases,
                        &yes_no,
                        problems,
                        field::DISEASES,
                    );
                    choice_row(
                        ui,
                        "Symptoms of airway pathology",
                        &mut f.airway_symptoms,
                        &yes_no,
                        problems,
                        field::AIRWAY_SYMPTOMS,
                    );
                    ui.strong("Bedside measurements");
                    ui.end_row();
                    choice_row(
                        ui,
                        "Modified Mallampati",
                        &mut f.mallampati,
                        &[
                            (MallampatiClass::Class1, "1"),
                            (MallampatiClass::Class2, "2"),
                            (MallampatiClass::Class3, "3"),
                            (MallampatiClass::Class4, "4"),
                        ],
                        problems,
                        field::MALLAMPATI,
                    );
                    measured_row(
                        ui,
                        "Thyromental distance",
                        &mut f.thyromental_cm,
                        &mut f.thyromental_entry,
                        thyromental,
                        problems,
                        field::THYROMENTAL,
                    );
                    measured_row(
                        ui,
                        "Interincisor gap",
                        &mut f.interincisor_cm,
                        &mut f.interincisor_entry,
                        interincisor,
                        problems,
                        field::INTERINCISOR,
                    );
                    choice_row(
                        ui,
                        "Mandibular subluxation",
                        &mut f.subluxation,
                        &[
                            (MandibularSubluxation::BeyondUpperIncisors, "> 0"),
                            (MandibularSubluxation::EdgeToEdge, "= 0"),
                            (MandibularSubluxation::BehindUpperIncisors, "< 0"),
                        ],
                        problems,
                        field::SUBLUXATION,
                    );
                    text_row(
                        ui,
                        "Head and neck movement",
                        "degrees",
                        &mut f.head_neck_deg,
                        problems,
                        field::HEAD_NECK,
                    );
                    choice_row(
                        ui,
                        "Upper lip bite test",
                        &mut f.upper_lip_bite,
                        &[
                            (UpperLipBiteClass::ClassI, "I"),
                            (UpperLipBiteClass::ClassII, "II"),
                            (UpperLipBiteClass::ClassIII, "III"),
                        ],
                        problems,
                        field::UPPER_LIP_BITE,
                    );
                    text_row(
                        ui,
                        "Neck circumference",
                        "cm",
                        &mut f.neck_circumference_cm,
                        problems,
                        field::NECK_CIRCUMFERENCE,
                    );
                    text_row(
                        ui,
                        "Thyrosternal distance",
                        "cm",
                        &mut f.thyrosternal_cm,
                        problems,
                        field::THYROSTERNAL,
                    );
                    choice_row(
                        ui,
                        "Receding mandible",
                        &mut f.receding_mandible,
                        &severity,
                        problems,
                        field::RECEDING_MANDIBLE,
                    );
                    choice_row(
                        ui,
                        "Buck teeth",
                        &mut f.buck_teeth,
                        &severity,
                        problems,
                        field::BUCK_TEETH,
                    );
                });
        });
}

/// The five scores of what the form holds now; fields that do not parse yet count as missing.
fn scores_ui(ui: &mut egui::Ui, form: &ConsultationForm) {
    ui.heading("Bedside scores");
    let assessment = form.parse().map(|c| c.assessment).unwrap_or_default();
    if let Some(bmi) = assessment.body_mass_index() {
        ui.label(format!("BMI {bmi:.1} kg/m²"));
    }
    let scores = BedsideScores::compute(&assessment);
    egui::Grid::new("scores_grid")
        .num_columns(2)
        .spacing([16.0, 8.0])
        .show(ui, |ui| {
            for score in scores.all() {
                ui.strong(score.name.title());
                let full = score.to_string();
                let text = full
                    .strip_prefix(&format!("{}: ", score.name.title()))
                    .unwrap_or(&full)
                    .to_string();
                match score.predicts_difficult() {
                    Some(true) => ui.colored_label(
                        egui::Color32::from_rgb(230, 120, 60),
                        format!("{text} — predicts difficult"),
                    ),
                    Some(false) => ui.label(format!("{text} — does not predict difficult")),
                    // "incomplete: needs …" can list a dozen fields: wrap it.
                    None => ui.add(egui::Label::new(egui::RichText::new(text).weak()).wrap()),
                };
                ui.end_row();
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn form_round_trips_a_consultation_and_names_unparsable_fields() {
        let mut form =
            ConsultationForm::new(NaiveDate::from_ymd_opt(2026, 12, 1).unwrap(), "Dr. A");
        form.height_cm = "172".into();
        form.weight_kg = "81,5".into();
        form.mallampati = Some(MallampatiClass::Class2);
        let c = form.parse().unwrap();
        assert_eq!(c.assessment.weight_kg, Some(Kilograms(81.5)));
        let again = ConsultationForm::from_consultation(&c).parse().unwrap();
        assert_eq!(again, c);

        form.thyromental_cm = "six".into();
        form.visit_date = "yesterday".into();
        let errors = form.parse().unwrap_err();
        let fields: Vec<&str> = errors.problems.iter().map(|p| p.field.as_str()).collect();
        assert!(fields.contains(&field::THYROMENTAL), "{fields:?}");
        assert!(fields.contains(&"consultation.visit_date"), "{fields:?}");
    }
}
