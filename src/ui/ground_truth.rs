//! Ground truth screen: the worklist of consultations that have captures but no intubation
//! record, the search, and the post-operative intubation form with Adnet's IDS (thesis
//! Table 2.1), its degree (Table 2.2) and the 4.3.3 label computed live as it fills in.
//! A correction is a new version with a reason; every version stays visible.
//!
//! The thesis lost most of its cohort to forms left unfilled (section 4.3.3), so the worklist
//! is the screen's first view and its count is on the tab.
//!
//! Like the Patients screen, this one shows names and record numbers: the anaesthetist must be
//! sure of the patient before entering an outcome.

use crate::domain::intubation::{field, parse_time};
use crate::domain::{
    Accessory, AirwayInjury, AlternativeTechnique, Blade, BladeKind, CormackLehane,
    DifficultyDegree, GroundTruth, GroundTruthLabel, IntubationRecord, LaryngealPressure,
    LiftingForce, MaskVentilationGrade, ValidationErrors, VocalCords, ADNET_ITEMS,
};
use crate::store::intubations::IntubationVersion;
use crate::store::worklist::{GroundTruthRow, WorklistFilter};
use crate::store::{RowId, Store, StoreError};
use chrono::NaiveDate;

/// Search results shown at once; the total is shown beside them.
const SEARCH_LIMIT: usize = 200;

const TECHNIQUES: [(AlternativeTechnique, &str); 11] = [
    (
        AlternativeTechnique::PatientRepositioning,
        "patient repositioning",
    ),
    (AlternativeTechnique::BladeChange, "blade change"),
    (AlternativeTechnique::TubeChange, "tube change"),
    (AlternativeTechnique::StyletAdded, "stylet added"),
    (AlternativeTechnique::BougieAdded, "bougie added"),
    (AlternativeTechnique::Videolaryngoscope, "videolaryngoscope"),
    (
        AlternativeTechnique::NasotrachealApproach,
        "nasotracheal approach",
    ),
    (
        AlternativeTechnique::FibreopticIntubation,
        "fibreoptic intubation",
    ),
    (
        AlternativeTechnique::IntubatingLaryngealMask,
        "intubating laryngeal mask",
    ),
    (
        AlternativeTechnique::RetrogradeIntubation,
        "retrograde intubation",
    ),
    (AlternativeTechnique::SurgicalAirway, "surgical airway"),
];

const ACCESSORIES: [(Accessory, &str); 4] = [
    (
        Accessory::ExternalLaryngealManipulation,
        "external laryngeal manipulation",
    ),
    (Accessory::Bougie, "bougie"),
    (Accessory::Stylet, "stylet"),
    (Accessory::Videolaryngoscope, "video-laryngoscope"),
];

const INJURIES: [(AirwayInjury, &str); 7] = [
    (AirwayInjury::Dental, "dental"),
    (AirwayInjury::Lip, "lip"),
    (AirwayInjury::Tongue, "tongue"),
    (AirwayInjury::Pharyngeal, "pharyngeal"),
    (AirwayInjury::Laryngeal, "laryngeal"),
    (AirwayInjury::Tracheal, "tracheal"),
    (AirwayInjury::Other, "other injury"),
];

const BLADES: [(BladeKind, &str); 5] = [
    (BladeKind::Macintosh, "Macintosh"),
    (BladeKind::Miller, "Miller"),
    (BladeKind::McCoy, "McCoy"),
    (BladeKind::Hyperangulated, "hyperangulated"),
    (BladeKind::Other, "other blade"),
];

/// Whether N3 was recorded: "none used" is a value (N3 = 0), "not recorded" is not.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TechniquesEntry {
    #[default]
    NotRecorded,
    NoneUsed,
    Used,
}

/// The form as typed: numbers and dates stay text until they parse, so nothing is lost.
#[derive(Debug, Clone, Default)]
pub struct IntubationForm {
    pub intubation_date: String,
    pub intubation_time: String,
    pub intubator: String,
    pub training_years: String,
    pub blade_kind: Option<BladeKind>,
    pub blade_size: String,
    pub accessories: [bool; 4],
    pub mask_ventilation: Option<MaskVentilationGrade>,
    pub attempts: String,
    pub operators: String,
    pub techniques_entry: TechniquesEntry,
    pub techniques: [bool; 11],
    pub grade: Option<CormackLehane>,
    pub blind_success: bool,
    pub lifting_force: Option<LiftingForce>,
    pub laryngeal_pressure: Option<LaryngealPressure>,
    pub vocal_cords: Option<VocalCords>,
    pub impossible: bool,
    pub injuries: [bool; 7],
    pub notes: String,
}

impl IntubationForm {
    pub fn from_record(r: &IntubationRecord) -> IntubationForm {
        let number = |n: Option<u32>| n.map(|n| n.to_string()).unwrap_or_default();
        IntubationForm {
            intubation_date: r.intubation_date.map(|d| d.to_string()).unwrap_or_default(),
            intubation_time: r
                .intubation_time
                .map(|t| t.format("%H:%M").to_string())
                .unwrap_or_default(),
            intubator: r.intubator.clone().unwrap_or_default(),
            training_years: number(r.intubator_training_years),
            blade_kind: r.blade.map(|b| b.kind),
            blade_size: r.blade.map(|b| b.size.to_string()).unwrap_or_default(),
            accessories: ACCESSORIES.map(|(a, _)| r.accessories.contains(&a)),
            mask_ventilation: r.mask_ventilation,
            attempts: number(r.attempts),
            operators: number(r.operators),
            techniques_entry: match &r.alternative_techniques {
                None => TechniquesEntry::NotRecorded,
                Some(list) if list.is_empty() => TechniquesEntry::NoneUsed,
                Some(_) => TechniquesEntry::Used,
            },
            techniques: TECHNIQUES.map(|(t, _)| {
                r.alternative_techniques
                    .as_ref()
                    .is_some_and(|list| list.contains(&t))
            }),
            grade: r.cormack_lehane_grade,
            blind_success: r.blind_intubation_success,
            lifting_force: r.lifting_force,
            laryngeal_pressure: r.laryngeal_pressure,
            vocal_cords: r.vocal_cords,
            impossible: r.impossible_intubation,
            injuries: INJURIES.map(|(i, _)| r.airway_injuries.contains(&i)),
            notes: r.notes.clone().unwrap_or_default(),
        }
    }

    /// The record the form describes, with every field that does not parse left out (so the
    /// live IDS names it as missing) and listed among the problems with its `intubation.` path.
    pub fn parse(&self) -> (IntubationRecord, ValidationErrors) {
        let mut problems = ValidationErrors::default();
        let path = |name: &str| format!("intubation.{name}");
        let mut number = |text: &str, name: &str| -> Option<u32> {
            let text = text.trim();
            if text.is_empty() {
                return None;
            }
            match text.parse::<u32>() {
                Ok(value) => Some(value),
                Err(_) => {
                    problems.push(path(name), format!("expected a whole number, got {text:?}"));
                    None
                }
            }
        };
        let attempts = number(&self.attempts, field::ATTEMPTS);
        let operators = number(&self.operators, field::OPERATORS);
        let training_years = number(&self.training_years, field::TRAINING_YEARS);
        let blade_size = number(&self.blade_size, "blade.size");
        let intubation_date = match self.intubation_date.trim() {
            "" => None,
            text => match NaiveDate::parse_from_str(text, "%Y-%m-%d") {
                Ok(date) => Some(date),
                Err(_) => {
                    problems.push(
                        path(field::INTUBATION_DATE),
                        format!("expected a date as YYYY-MM-DD, got {text:?}"),
                    );
                    None
                }
            },
        };
        let intubation_time = match self.intubation_time.trim() {
            "" => None,
            text => match parse_time(text) {
                Ok(time) => Some(time),
                Err(error) => {
                    problems.push(error.field, error.problem);
                    None
                }
            },
        };
        let blade = match (self.blade_kind, blade_size) {
            (Some(kind), Some(size)) => match u8::try_from(size) {
                Ok(size) => Some(Blade { kind, size }),
                Err(_) => {
                    problems.push(
                        path("blade.size"),
                        format!("must be between 0 and 5, got {size}"),
                    );
                    None
                }
            },
            (None, None) => None,
            (Some(_), None) => {
                problems.push(path("blade.size"), "is needed with the blade");
                None
            }
            (None, Some(_)) => {
                problems.push(path(field::BLADE), "choose the blade of this size");
                None
            }
        };
        let chosen =
            |flags: &[bool], all: &[(AlternativeTechnique, &str)]| -> Vec<AlternativeTechnique> {
                all.iter()
                    .zip(flags)
                    .filter(|(_, on)| **on)
                    .map(|((t, _), _)| *t)
                    .collect()
            };
        let alternative_techniques = match self.techniques_entry {
            TechniquesEntry::NotRecorded => None,
            TechniquesEntry::NoneUsed => Some(Vec::new()),
            TechniquesEntry::Used => {
                let list = chosen(&self.techniques, &TECHNIQUES);
                if list.is_empty() {
                    problems.push(
                        path(field::ALTERNATIVE_TECHNIQUES),
                        "tick the techniques used, or choose \u{201c}none used\u{201d}",
                    );
                    None
                } else {
                    Some(list)
                }
            }
        };
        let text = |t: &str| Some(t.trim().to_string()).filter(|t| !t.is_empty());
        let record = IntubationRecord {
            intubation_date,
            intubation_time,
            intubator: text(&self.intubator),
            attempts,
            operators,
            alternative_techniques,
            cormack_lehane_grade: self.grade,
            blind_intubation_success: self.blind_success,
            lifting_force: self.lifting_force,
            laryngeal_pressure: self.laryngeal_pressure,
            vocal_cords: self.vocal_cords,
            impossible_intubation: self.impossible,
            mask_ventilation: self.mask_ventilation,
            blade,
            intubator_training_years: training_years,
            accessories: ACCESSORIES
                .iter()
                .zip(self.accessories)
                .filter(|(_, on)| *on)
                .map(|((a, _), _)| *a)
                .collect(),
            airway_injuries: INJURIES
                .iter()
                .zip(self.injuries)
                .filter(|(_, on)| *on)
                .map(|((i, _), _)| *i)
                .collect(),
            notes: text(&self.notes),
        };
        (record, problems)
    }
}

/// The consultation whose record is being entered.
struct Open {
    row: GroundTruthRow,
    history: Vec<IntubationVersion>,
    form: IntubationForm,
    reason: String,
    problems: ValidationErrors,
}

#[derive(Default)]
pub struct GroundTruthScreen {
    /// Consultations awaiting ground truth, whatever the filter (the tab's count).
    count: Option<u64>,
    worklist: Vec<GroundTruthRow>,
    operators: Vec<String>,
    from: String,
    to: String,
    operator: Option<String>,
    applied: Option<WorklistFilter>,
    filter_problem: Option<String>,
    search: String,
    searched: String,
    results: Vec<GroundTruthRow>,
    results_total: u64,
    open: Option<Open>,
    status: Option<String>,
    error: Option<String>,
}

impl GroundTruthScreen {
    /// The number on the tab: consultations with captures and no intubation record.
    pub fn count(&self) -> Option<u64> {
        self.count
    }

    /// Re-reads the count only (cheap: one indexed query), e.g. after a capture.
    pub fn refresh_count(&mut self, store: &Store) {
        match store.ground_truth_worklist_count(&WorklistFilter::default()) {
            Ok(count) => self.count = Some(count),
            Err(e) => self.error = Some(format!("Cannot count the worklist: {e}")),
        }
    }

    /// Re-reads the count, the worklist under the current filter, its operators and the
    /// current search.
    pub fn refresh(&mut self, store: &Store) {
        self.refresh_count(store);
        self.applied = None;
        self.reload_worklist(store);
        match store.ground_truth_operators() {
            Ok(operators) => self.operators = operators,
            Err(e) => self.error = Some(format!("Cannot read the operators: {e}")),
        }
        self.searched.clear();
        self.run_search(store);
    }

    /// Shows the consultations of the patient with `study_id` (from the Patients screen).
    pub fn show_patient(&mut self, store: &Store, study_id: &str) {
        self.search = study_id.to_string();
        self.refresh(store);
    }

    /// Opens the form of one consultation (from the Consultation screen).
    pub fn open_consultation(&mut self, store: &Store, consultation: RowId) {
        match store.ground_truth_row(consultation) {
            Ok(Some(row)) => {
                self.search = row.study_id.to_string();
                self.refresh(store);
                self.select(store, row);
            }
            Ok(None) => self.error = Some("The consultation is no longer in the database.".into()),
            Err(e) => self.error = Some(format!("Cannot read the consultation: {e}")),
        }
    }

    fn filter(&mut self) -> WorklistFilter {
        let mut problems = Vec::new();
        let mut date = |text: &str, name: &str| -> Option<NaiveDate> {
            let text = text.trim();
            if text.is_empty() {
                return None;
            }
            NaiveDate::parse_from_str(text, "%Y-%m-%d")
                .map_err(|_| {
                    problems.push(format!(
                        "{name}: expected a date as YYYY-MM-DD, got {text:?}"
                    ))
                })
                .ok()
        };
        let filter = WorklistFilter {
            from: date(&self.from, "From"),
            to: date(&self.to, "To"),
            operator: self.operator.clone(),
            patient: None,
        };
        self.filter_problem = (!problems.is_empty()).then(|| problems.join("; "));
        filter
    }

    fn reload_worklist(&mut self, store: &Store) {
        let filter = self.filter();
        if self.applied.as_ref() == Some(&filter) {
            return;
        }
        match store.ground_truth_worklist(&filter) {
            Ok(rows) => {
                self.worklist = rows;
                self.applied = Some(filter);
            }
            Err(e) => self.error = Some(format!("Cannot read the worklist: {e}")),
        }
    }

    fn run_search(&mut self, store: &Store) {
        if self.search == self.searched {
            return;
        }
        self.searched = self.search.clone();
        match store.search_consultations(&self.search, SEARCH_LIMIT) {
            Ok((rows, total)) => {
                self.results = rows;
                self.results_total = total;
            }
            Err(e) => self.error = Some(format!("Cannot search: {e}")),
        }
    }

    fn select(&mut self, store: &Store, row: GroundTruthRow) {
        match store.intubation_history(row.consultation_id) {
            Ok(history) => {
                let form = history
                    .last()
                    .map(|v| IntubationForm::from_record(&v.record))
                    .unwrap_or_else(|| IntubationForm {
                        intubation_date: row.visit_date.to_string(),
                        ..IntubationForm::default()
                    });
                self.open = Some(Open {
                    row,
                    history,
                    form,
                    reason: String::new(),
                    problems: ValidationErrors::default(),
                });
                self.status = None;
            }
            Err(e) => self.error = Some(format!("Cannot read the intubation records: {e}")),
        }
    }

    pub fn ui(&mut self, ui: &mut egui::Ui, store: &mut Store, operator: &str) {
        let mut chosen = None;
        egui::Panel::left("ground_truth_list")
            .resizable(true)
            .default_size(340.0)
            .max_size(460.0)
            .show(ui, |ui| chosen = self.list_ui(ui, store));
        if let Some(row) = chosen {
            self.select(store, row);
        }
        if self.open.is_none() {
            egui::CentralPanel::default().show(ui, |ui| {
                self.error_ui(ui);
                ui.heading("Intubation record");
                ui.label("Choose a consultation in the worklist or the search results.");
            });
            return;
        }
        let mut save = false;
        egui::Panel::right("ground_truth_result")
            .resizable(true)
            .default_size(330.0)
            .max_size(460.0)
            .show(ui, |ui| save = self.result_ui(ui));
        egui::CentralPanel::default().show(ui, |ui| {
            self.error_ui(ui);
            self.form_ui(ui);
        });
        if save {
            self.save(store, operator);
        }
    }

    fn error_ui(&self, ui: &mut egui::Ui) {
        if let Some(error) = &self.error {
            let color = ui.visuals().error_fg_color;
            ui.add(egui::Label::new(egui::RichText::new(error).color(color)).wrap());
        }
    }

    /// The worklist and the search; returns the consultation the user opened.
    fn list_ui(&mut self, ui: &mut egui::Ui, store: &Store) -> Option<GroundTruthRow> {
        let mut chosen = None;
        ui.heading("Ground truth");
        ui.horizontal(|ui| {
            let label = ui.label("Search:");
            ui.add(
                egui::TextEdit::singleline(&mut self.search)
                    .hint_text("study id, name, record number or visit date")
                    .desired_width(240.0),
            )
            .labelled_by(label.id);
        });
        self.run_search(store);
        let open_id = self.open.as_ref().map(|o| o.row.consultation_id);
        if !self.search.trim().is_empty() {
            ui.label(format!(
                "{} consultation(s) found{}",
                self.results_total,
                if self.results_total > self.results.len() as u64 {
                    format!(", first {} shown", self.results.len())
                } else {
                    String::new()
                }
            ));
            egui::ScrollArea::vertical()
                .id_salt("search_results")
                .max_height(180.0)
                .show(ui, |ui| {
                    for row in &self.results {
                        if row_ui(ui, row, open_id, true) {
                            chosen = Some(row.clone());
                        }
                    }
                });
            ui.separator();
        }
        let title = match self.count {
            Some(count) => {
                format!(
                    "Worklist: {count} consultation(s) with captures await their intubation record"
                )
            }
            None => "Worklist".to_string(),
        };
        ui.add(egui::Label::new(egui::RichText::new(title).strong()).wrap());
        ui.horizontal(|ui| {
            let label = ui.label("From");
            ui.add(
                egui::TextEdit::singleline(&mut self.from)
                    .hint_text("YYYY-MM-DD")
                    .desired_width(90.0),
            )
            .labelled_by(label.id);
            let label = ui.label("To");
            ui.add(
                egui::TextEdit::singleline(&mut self.to)
                    .hint_text("YYYY-MM-DD")
                    .desired_width(90.0),
            )
            .labelled_by(label.id);
        });
        ui.horizontal(|ui| {
            egui::ComboBox::from_label("Operator")
                .selected_text(self.operator.as_deref().unwrap_or("all operators"))
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut self.operator, None, "all operators");
                    for name in &self.operators {
                        ui.selectable_value(&mut self.operator, Some(name.clone()), name);
                    }
                });
        });
        if let Some(problem) = &self.filter_problem {
            ui.add(
                egui::Label::new(egui::RichText::new(problem).color(ui.visuals().error_fg_color))
                    .wrap(),
            );
        }
        self.reload_worklist(store);
        if self
            .applied
            .as_ref()
            .is_some_and(|f| *f != WorklistFilter::default())
        {
            ui.label(format!(
                "{} shown with this filter, oldest visit first",
                self.worklist.len()
            ));
        } else {
            ui.label("oldest visit first");
        }
        // Two lines per consultation (see `row_ui`).
        let row_height = ui.spacing().interact_size.y
            + ui.text_style_height(&egui::TextStyle::Body)
            + ui.spacing().item_spacing.y;
        egui::ScrollArea::vertical().id_salt("worklist").show_rows(
            ui,
            row_height,
            self.worklist.len(),
            |ui, range| {
                for row in &self.worklist[range] {
                    if row_ui(ui, row, open_id, false) {
                        chosen = Some(row.clone());
                    }
                }
            },
        );
        chosen
    }

    /// The form's fields (Table 2.1's rule beside each IDS item).
    fn form_ui(&mut self, ui: &mut egui::Ui) {
        let Some(open) = self.open.as_mut() else {
            return;
        };
        ui.heading(format!(
            "Intubation record \u{2014} {} {}, visit {}",
            open.row.study_id, open.row.full_name, open.row.visit_date
        ));
        let (before, _) = open.form.parse();
        egui::ScrollArea::vertical()
            .id_salt("intubation_form")
            .show(ui, |ui| {
                fields_ui(ui, &mut open.form, &open.problems, &before)
            });
        // The result panel was drawn before this one: show an edit there on the next frame.
        if open.form.parse().0 != before {
            ui.ctx().request_repaint();
        }
    }

    /// IDS, degree, label, the save button and the versions; returns whether to save.
    fn result_ui(&mut self, ui: &mut egui::Ui) -> bool {
        let Some(open) = self.open.as_mut() else {
            return false;
        };
        let (record, _) = open.form.parse();
        let next_version = open.history.last().map_or(1, |v| v.version + 1);
        let mut save = false;
        egui::ScrollArea::vertical()
            .id_salt("intubation_result")
            .show(ui, |ui| {
                truth_ui(ui, &record.ground_truth());
                ui.separator();
                if let Some(status) = &self.status {
                    ui.add(egui::Label::new(status.as_str()).wrap());
                }
                if next_version > 1 {
                    let label = ui.label(format!(
                        "Reason for the correction (version {next_version})"
                    ));
                    ui.add(
                        egui::TextEdit::multiline(&mut open.reason)
                            .hint_text("required: what was wrong in the previous version")
                            .desired_rows(2)
                            .desired_width(f32::INFINITY),
                    )
                    .labelled_by(label.id);
                }
                let text = if next_version > 1 {
                    format!("Save correction (version {next_version})")
                } else {
                    "Save intubation record".to_string()
                };
                if ui
                    .add(egui::Button::new(text).min_size(egui::vec2(220.0, 32.0)))
                    .clicked()
                {
                    save = true;
                }
                if !open.problems.is_empty() {
                    let summary = clinical_summary(&open.problems);
                    let color = ui.visuals().error_fg_color;
                    ui.add(
                        egui::Label::new(
                            egui::RichText::new(format!("Not saved: {summary}")).color(color),
                        )
                        .wrap(),
                    );
                }
                ui.separator();
                history_ui(ui, &open.history);
            });
        save
    }

    fn save(&mut self, store: &mut Store, operator: &str) {
        let Some(open) = self.open.as_mut() else {
            return;
        };
        let (record, parse_problems) = open.form.parse();
        let mut problems = parse_problems;
        if let Err(errors) = record.validate_after_visit(open.row.visit_date) {
            problems.problems.extend(errors.problems);
        }
        let correcting = !open.history.is_empty();
        if correcting && open.reason.trim().is_empty() {
            problems.push(
                "Reason for the correction",
                "is required: a correction keeps the earlier version and says why it changed",
            );
        }
        if !problems.is_empty() {
            open.problems = problems;
            return;
        }
        let consultation = open.row.consultation_id;
        let result = if correcting {
            store.correct_intubation(operator, consultation, &record, &open.reason)
        } else {
            store.record_intubation(operator, consultation, &record)
        };
        match result {
            Ok((_, version)) => {
                let truth = record.ground_truth();
                open.problems = ValidationErrors::default();
                open.reason.clear();
                self.status = Some(format!(
                    "Saved version {version}: IDS {}, {}.",
                    truth
                        .ids
                        .map_or("not computable".into(), |ids| ids.to_string()),
                    truth.label.title()
                ));
                match store.intubation_history(consultation) {
                    Ok(history) => open.history = history,
                    Err(e) => self.error = Some(format!("Cannot read the intubation records: {e}")),
                }
                self.refresh(store);
            }
            Err(StoreError::Validation(errors)) => open.problems = errors,
            Err(StoreError::Invalid { field, reason }) => {
                let mut errors = ValidationErrors::default();
                errors.push(field, reason);
                open.problems = errors;
            }
            Err(e) => self.status = Some(format!("Not saved: {e}")),
        }
    }
}

/// One consultation line; returns whether it was clicked.
fn row_ui(ui: &mut egui::Ui, row: &GroundTruthRow, open: Option<RowId>, with_status: bool) -> bool {
    let mut clicked = false;
    ui.vertical(|ui| {
        ui.horizontal(|ui| {
            clicked = ui
                .selectable_label(open == Some(row.consultation_id), row.study_id.as_str())
                .clicked();
            ui.label(row.visit_date.to_string());
            ui.label(&row.full_name);
            if with_status {
                match row.intubation_version {
                    Some(version) => ui.label(format!("record v{version}")),
                    None => ui.colored_label(egui::Color32::from_rgb(230, 120, 60), "awaiting"),
                };
            }
        });
        ui.horizontal(|ui| {
            ui.add_space(12.0);
            if let Some(number) = &row.hospital_record_number {
                ui.weak(format!("record {number}"));
            }
            ui.weak(&row.operator);
            ui.weak(format!("{} frame(s)", row.captures));
        });
    });
    clicked
}

/// The problems in the form's words ("Number of operators: …"), never field paths.
fn clinical_summary(problems: &ValidationErrors) -> String {
    problems
        .problems
        .iter()
        .map(|p| format!("{}: {}", field::label(&p.field), p.problem))
        .collect::<Vec<_>>()
        .join("; ")
}

fn problem_for(problems: &ValidationErrors, name: &str) -> Option<String> {
    let text: Vec<&str> = problems
        .problems
        .iter()
        .filter(|p| p.field.strip_prefix("intubation.").unwrap_or(&p.field) == name)
        .map(|p| p.problem.as_str())
        .collect();
    (!text.is_empty()).then(|| text.join("; "))
}

/// The third column of a form row: the field's problem in red, otherwise `rest`.
fn note(ui: &mut egui::Ui, problems: &ValidationErrors, name: &str, rest: &str) {
    match problem_for(problems, name) {
        Some(text) => ui.add(
            egui::Label::new(egui::RichText::new(text).color(ui.visuals().error_fg_color)).wrap(),
        ),
        None => ui.add(egui::Label::new(egui::RichText::new(rest).weak()).wrap()),
    };
    ui.end_row();
}

fn text_field(ui: &mut egui::Ui, label: &str, value: &mut String, hint: &str, width: f32) {
    let label = ui.label(label);
    ui.add(
        egui::TextEdit::singleline(value)
            .hint_text(hint)
            .desired_width(width),
    )
    .labelled_by(label.id);
}

/// Width of the form's input column, so that Table 2.1's rules keep a column beside it.
const INPUT_WIDTH: f32 = 290.0;

/// Widgets laid out left to right, wrapping within the input column.
fn wrapped(ui: &mut egui::Ui, add: impl FnOnce(&mut egui::Ui)) {
    ui.vertical(|ui| {
        ui.set_max_width(INPUT_WIDTH);
        ui.horizontal_wrapped(add);
    });
}

fn radios<T: Copy + PartialEq>(ui: &mut egui::Ui, value: &mut Option<T>, options: &[(T, &str)]) {
    wrapped(ui, |ui| {
        ui.radio_value(value, None, "not recorded");
        for (option, text) in options {
            ui.radio_value(value, Some(*option), *text);
        }
    });
}

/// "N1 = 1 pt — Every additional attempt adds 1 pt", or the rule alone while not recorded.
fn item_note(
    ui: &mut egui::Ui,
    problems: &ValidationErrors,
    index: usize,
    points: &[Option<u32>; 7],
) {
    let item = ADNET_ITEMS[index];
    let text = match points[index] {
        Some(p) => format!("{} = {p} \u{2014} {}", item.symbol, item.rule),
        None => format!("{} \u{2014} {}", item.symbol, item.rule),
    };
    note(ui, problems, item.field, &text);
}

fn fields_ui(
    ui: &mut egui::Ui,
    f: &mut IntubationForm,
    problems: &ValidationErrors,
    record: &IntubationRecord,
) {
    let points = record.adnet_points();
    egui::Grid::new("intubation_grid")
        .num_columns(3)
        .spacing([10.0, 6.0])
        .min_col_width(60.0)
        .show(ui, |ui| {
            text_field(
                ui,
                "Intubation date",
                &mut f.intubation_date,
                "YYYY-MM-DD",
                100.0,
            );
            note(ui, problems, field::INTUBATION_DATE, "");
            text_field(ui, "Intubation time", &mut f.intubation_time, "HH:MM", 60.0);
            note(ui, problems, field::INTUBATION_TIME, "");
            text_field(ui, "Intubator", &mut f.intubator, "name", 160.0);
            note(ui, problems, field::INTUBATOR, "");
            text_field(
                ui,
                "Intubator's years of training",
                &mut f.training_years,
                "years",
                60.0,
            );
            note(ui, problems, field::TRAINING_YEARS, "");
            ui.label("Blade");
            ui.vertical(|ui| {
                ui.set_max_width(INPUT_WIDTH);
                radios(ui, &mut f.blade_kind, &BLADES);
                ui.horizontal(|ui| {
                    let label = ui.label("Blade size");
                    ui.add(
                        egui::TextEdit::singleline(&mut f.blade_size)
                            .hint_text("0\u{2013}5")
                            .desired_width(40.0),
                    )
                    .labelled_by(label.id);
                });
            });
            match problem_for(problems, field::BLADE) {
                Some(_) => note(ui, problems, field::BLADE, ""),
                None => note(ui, problems, field::BLADE_SIZE, ""),
            }
            ui.label("Accessories");
            wrapped(ui, |ui| {
                for (on, (_, text)) in f.accessories.iter_mut().zip(ACCESSORIES) {
                    ui.checkbox(on, text);
                }
            });
            note(ui, problems, field::ACCESSORIES, "");
            ui.label("Mask ventilation");
            radios(
                ui,
                &mut f.mask_ventilation,
                &[
                    (MaskVentilationGrade::Easy, "grade 1: by mask"),
                    (
                        MaskVentilationGrade::WithAdjuvant,
                        "grade 2: with oral airway",
                    ),
                    (MaskVentilationGrade::Difficult, "grade 3: difficult"),
                    (MaskVentilationGrade::Impossible, "grade 4: impossible"),
                ],
            );
            note(ui, problems, field::MASK_VENTILATION, "Han's grade");

            ui.strong("Intubation Difficulty Scale");
            ui.label("");
            ui.weak("Table 2.1 (Adnet 1997)");
            ui.end_row();
            text_field(ui, "Number of attempts", &mut f.attempts, "1 or more", 60.0);
            item_note(ui, problems, 0, &points);
            text_field(
                ui,
                "Number of operators",
                &mut f.operators,
                "1 or more",
                60.0,
            );
            item_note(ui, problems, 1, &points);
            ui.label("Alternative techniques");
            ui.vertical(|ui| {
                ui.set_max_width(INPUT_WIDTH);
                ui.horizontal(|ui| {
                    ui.radio_value(
                        &mut f.techniques_entry,
                        TechniquesEntry::NotRecorded,
                        "not recorded",
                    );
                    ui.radio_value(
                        &mut f.techniques_entry,
                        TechniquesEntry::NoneUsed,
                        "none used",
                    );
                    ui.radio_value(&mut f.techniques_entry, TechniquesEntry::Used, "used:");
                });
                if f.techniques_entry == TechniquesEntry::Used {
                    wrapped(ui, |ui| {
                        for (on, (_, text)) in f.techniques.iter_mut().zip(TECHNIQUES) {
                            ui.checkbox(on, text);
                        }
                    });
                }
            });
            item_note(ui, problems, 2, &points);
            ui.label("Cormack\u{2013}Lehane grade\n(first oral attempt)");
            radios(
                ui,
                &mut f.grade,
                &[
                    (CormackLehane::Grade1, "1"),
                    (CormackLehane::Grade2a, "2a"),
                    (CormackLehane::Grade2b, "2b"),
                    (CormackLehane::Grade3, "3"),
                    (CormackLehane::Grade4, "4"),
                ],
            );
            item_note(ui, problems, 3, &points);
            ui.label("Blind intubation success");
            ui.checkbox(&mut f.blind_success, "intubated blind (e.g. blind nasal)");
            note(ui, problems, field::BLIND_SUCCESS, "sets N4 = 0");
            ui.label("Lifting force");
            radios(
                ui,
                &mut f.lifting_force,
                &[
                    (LiftingForce::Normal, "normal"),
                    (LiftingForce::Increased, "increased"),
                ],
            );
            item_note(ui, problems, 4, &points);
            ui.label("Laryngeal pressure");
            radios(
                ui,
                &mut f.laryngeal_pressure,
                &[
                    (LaryngealPressure::NotApplied, "not applied"),
                    (LaryngealPressure::SellickOnly, "Sellick only"),
                    (LaryngealPressure::Applied, "applied"),
                ],
            );
            item_note(ui, problems, 5, &points);
            ui.label("Vocal cords");
            radios(
                ui,
                &mut f.vocal_cords,
                &[
                    (VocalCords::Abducted, "abducted"),
                    (VocalCords::Adducted, "adducted"),
                    (VocalCords::NotVisible, "not visible"),
                ],
            );
            item_note(ui, problems, 6, &points);
            ui.label("Impossible intubation");
            ui.checkbox(&mut f.impossible, "intubation failed");
            note(
                ui,
                problems,
                field::IMPOSSIBLE,
                "IDS = \u{221e} (Table 2.2)",
            );

            ui.strong("After the intubation");
            ui.end_row();
            ui.label("Injuries");
            wrapped(ui, |ui| {
                for (on, (_, text)) in f.injuries.iter_mut().zip(INJURIES) {
                    ui.checkbox(on, text);
                }
            });
            note(ui, problems, field::AIRWAY_INJURIES, "");
            let label = ui.label("Notes");
            ui.add(
                egui::TextEdit::multiline(&mut f.notes)
                    .desired_rows(2)
                    .desired_width(260.0),
            )
            .labelled_by(label.id);
            note(ui, problems, field::NOTES, "");
        });
}

/// IDS, Table 2.2 degree and 4.3.3 label of what the form holds now.
fn truth_ui(ui: &mut egui::Ui, truth: &GroundTruth) {
    ui.heading("Ground truth");
    match (truth.ids, truth.degree) {
        (Some(ids), Some(degree)) => {
            ui.strong(format!("IDS {ids}"));
            ui.label(format!("Degree of difficulty: {}", degree.title()));
        }
        _ => {
            ui.strong("IDS not computable");
            ui.add(egui::Label::new(format!("IDS {}", field::needs(&truth.ids_missing))).wrap());
        }
    }
    egui::Grid::new("table_2_2")
        .num_columns(2)
        .spacing([12.0, 2.0])
        .show(ui, |ui| {
            for (score, degree) in [
                ("0", DifficultyDegree::Easy),
                ("0 < IDS \u{2264} 5", DifficultyDegree::SlightDifficulty),
                ("5 < IDS", DifficultyDegree::ModerateToMajorDifficulty),
                ("IDS = \u{221e}", DifficultyDegree::Impossible),
            ] {
                let text = format!("{score}: {}", degree.title());
                if truth.degree == Some(degree) {
                    ui.strong("\u{2022}");
                    ui.strong(text);
                } else {
                    ui.label("");
                    ui.weak(text);
                }
                ui.end_row();
            }
        });
    ui.add_space(6.0);
    let color = match truth.label {
        GroundTruthLabel::Difficult => egui::Color32::from_rgb(230, 120, 60),
        GroundTruthLabel::Unlabeled => ui.visuals().weak_text_color(),
        _ => ui.visuals().strong_text_color(),
    };
    ui.label(
        egui::RichText::new(format!("Label: {}", truth.label.title()))
            .color(color)
            .strong(),
    );
    ui.add(egui::Label::new(format!("Rule (thesis 4.3.3): {}", truth.rule)).wrap());
    if !truth.label_missing.is_empty() {
        ui.add(
            egui::Label::new(format!(
                "To label it: {}",
                field::needs(&truth.label_missing)
            ))
            .wrap(),
        );
    }
}

/// An enumeration value as words ("not_applied" → "not applied").
fn words<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(|s| s.replace('_', " ")))
        .unwrap_or_default()
}

fn history_ui(ui: &mut egui::Ui, history: &[IntubationVersion]) {
    ui.strong("Versions");
    if history.is_empty() {
        ui.label("No record entered yet.");
        return;
    }
    for version in history.iter().rev() {
        let truth = version.record.ground_truth();
        let current = Some(version.version) == history.last().map(|v| v.version);
        let title = format!(
            "v{}{} \u{2014} {} by {}: IDS {}, {}",
            version.version,
            if current { " (current)" } else { "" },
            version
                .recorded_at
                .get(..16)
                .unwrap_or(&version.recorded_at)
                .replace('T', " "),
            version.recorded_by,
            truth.ids.map_or("\u{2013}".into(), |ids| ids.to_string()),
            truth.label.title()
        );
        ui.add(egui::Label::new(title).wrap());
        let r = &version.record;
        let or_dash = |v: Option<String>| v.unwrap_or_else(|| "\u{2013}".into());
        ui.add(
            egui::Label::new(
                egui::RichText::new(format!(
                    "attempts {}, operators {}, techniques {}, grade {}{}, force {}, pressure {}, cords {}{}",
                    or_dash(r.attempts.map(|v| v.to_string())),
                    or_dash(r.operators.map(|v| v.to_string())),
                    or_dash(r.alternative_techniques.as_ref().map(|l| l.len().to_string())),
                    or_dash(r.cormack_lehane_grade.map(|g| g.to_string())),
                    if r.blind_intubation_success { " (blind success)" } else { "" },
                    or_dash(r.lifting_force.map(|v| words(&v))),
                    or_dash(r.laryngeal_pressure.map(|v| words(&v))),
                    or_dash(r.vocal_cords.map(|v| words(&v))),
                    if r.impossible_intubation { ", impossible" } else { "" },
                ))
                .weak(),
            )
            .wrap(),
        );
        if let Some(reason) = &version.correction_reason {
            ui.add(egui::Label::new(format!("Reason: {reason}")).wrap());
        }
        ui.add_space(4.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Ids;

    #[test]
    fn the_form_round_trips_a_record_and_names_what_does_not_parse() {
        let record = IntubationRecord {
            intubation_date: NaiveDate::from_ymd_opt(2016, 4, 13),
            intubation_time: parse_time("08:05").ok(),
            attempts: Some(2),
            operators: Some(1),
            alternative_techniques: Some(vec![AlternativeTechnique::BougieAdded]),
            cormack_lehane_grade: Some(CormackLehane::Grade2b),
            lifting_force: Some(LiftingForce::Increased),
            laryngeal_pressure: Some(LaryngealPressure::SellickOnly),
            vocal_cords: Some(VocalCords::Abducted),
            blade: Some(Blade {
                kind: BladeKind::Macintosh,
                size: 3,
            }),
            accessories: vec![Accessory::Bougie],
            airway_injuries: vec![AirwayInjury::Lip],
            notes: Some("bougie after first look".into()),
            ..IntubationRecord::default()
        };
        let (parsed, problems) = IntubationForm::from_record(&record).parse();
        assert!(problems.is_empty(), "{problems}");
        assert_eq!(parsed, record);
        // N1 1 + N3 1 + N4 1 + N5 1 = 4.
        assert_eq!(parsed.ids(), Ok(Ids::Points(4)));

        let mut form = IntubationForm::from_record(&record);
        form.attempts = "two".into();
        form.techniques_entry = TechniquesEntry::Used;
        form.techniques = [false; 11];
        let (partial, problems) = form.parse();
        assert_eq!(
            problems.fields(),
            ["intubation.attempts", "intubation.alternative_techniques"]
        );
        assert_eq!(
            partial.ground_truth().ids_missing,
            [field::ATTEMPTS, field::ALTERNATIVE_TECHNIQUES]
        );
        assert_eq!(
            clinical_summary(&problems),
            "Number of attempts: expected a whole number, got \"two\"; Alternative techniques: tick the techniques used, or choose \u{201c}none used\u{201d}"
        );
    }
}
