//! The intubation CSV read by `airway-booth intubation import`, for sites that collect the
//! post-operative outcome outside the application: one row per intubation, the columns named
//! like the fields of [`IntubationRecord`]'s JSON (`docs/intubation-import.md` lists them).
//!
//! Parsing is all-or-nothing at this level too: every row is read and every problem is
//! reported with its line (the file's line, header = line 1, as an editor shows it), its
//! column and, for a closed set of values, the values allowed. The store then imports the
//! rows in one transaction (`store::intubation_import`).

use chrono::NaiveDate;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::fmt;

use super::intubation::{
    self, Accessory, AirwayInjury, AlternativeTechnique, Blade, BladeKind, CormackLehane,
    IntubationRecord, LaryngealPressure, LiftingForce, MaskVentilationGrade, VocalCords,
};

/// At most this many problems are listed: a file with a wrong delimiter would otherwise
/// print one per cell.
const MAX_PROBLEMS: usize = 50;

/// One column of the file: its header name and what it accepts (for messages and the docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Column {
    pub name: &'static str,
    pub accepts: &'static str,
}

const BOOLEAN: &str = "yes or no (empty = no)";

/// Every column the importer knows, in the documented order. Only `consultation` is
/// required; a missing column or an empty cell means "not recorded".
pub const COLUMNS: &[Column] = &[
    Column { name: "consultation", accepts: "a consultation id, or a patient's study id (AB-…) for their latest consultation" },
    Column { name: "visit_date", accepts: "YYYY-MM-DD: with a study id, the consultation of that visit" },
    Column { name: "intubation_date", accepts: "YYYY-MM-DD, not before the visit" },
    Column { name: "intubation_time", accepts: "HH:MM (24-hour clock)" },
    Column { name: "intubator", accepts: "the name of who intubated" },
    Column { name: "intubator_training_years", accepts: "0 to 60" },
    Column { name: "attempts", accepts: "1 to 20" },
    Column { name: "operators", accepts: "1 to 10, at most the attempts" },
    Column { name: "alternative_techniques", accepts: "none, or a ;-separated list of patient_repositioning, blade_change, tube_change, stylet_added, bougie_added, videolaryngoscope, nasotracheal_approach, fibreoptic_intubation, intubating_laryngeal_mask, retrograde_intubation, surgical_airway" },
    Column { name: "cormack_lehane_grade", accepts: "1, 2a, 2b, 3, 4" },
    Column { name: "blind_intubation_success", accepts: BOOLEAN },
    Column { name: "lifting_force", accepts: "normal, increased" },
    Column { name: "laryngeal_pressure", accepts: "not_applied, sellick_only, applied" },
    Column { name: "vocal_cords", accepts: "abducted, adducted, not_visible" },
    Column { name: "impossible_intubation", accepts: BOOLEAN },
    Column { name: "mask_ventilation", accepts: "easy, with_adjuvant, difficult, impossible" },
    Column { name: "blade_kind", accepts: "macintosh, miller, mc_coy, hyperangulated, other" },
    Column { name: "blade_size", accepts: "0 to 5 (with blade_kind)" },
    Column { name: "accessories", accepts: "none, or a ;-separated list of external_laryngeal_manipulation, bougie, stylet, videolaryngoscope" },
    Column { name: "airway_injuries", accepts: "none, or a ;-separated list of dental, lip, tongue, pharyngeal, laryngeal, tracheal, other" },
    Column { name: "notes", accepts: "free text" },
    Column { name: "correction_reason", accepts: "why the row corrects a record already entered (required then)" },
];

/// One parsed row.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvRow {
    /// Line of the file where the row starts (header = 1).
    pub line: u64,
    /// As written: a consultation id or a study id.
    pub consultation: String,
    pub visit_date: Option<NaiveDate>,
    pub record: IntubationRecord,
    pub correction_reason: Option<String>,
}

/// One rejected cell (or row, or header).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CsvProblem {
    pub line: u64,
    /// Header name of the column; empty when the problem is the row itself.
    pub column: String,
    pub problem: String,
}

impl fmt::Display for CsvProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.column.is_empty() {
            write!(f, "line {}: {}", self.line, self.problem)
        } else {
            write!(
                f,
                "line {}, column {}: {}",
                self.line, self.column, self.problem
            )
        }
    }
}

/// Every problem of a file that was not imported (never empty).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
pub struct CsvErrors {
    pub problems: Vec<CsvProblem>,
    /// True when more problems were found than listed.
    pub truncated: bool,
}

impl fmt::Display for CsvErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "nothing was imported: {} problem(s)",
            self.problems.len()
        )?;
        if self.truncated {
            write!(f, " (only the first {MAX_PROBLEMS} are listed)")?;
        }
        for problem in &self.problems {
            write!(f, "\n  {problem}")?;
        }
        Ok(())
    }
}

impl CsvErrors {
    pub fn one(problem: CsvProblem) -> Self {
        CsvErrors {
            problems: vec![problem],
            truncated: false,
        }
    }
}

/// Reads the whole file; `Err` lists every problem found (up to [`MAX_PROBLEMS`]).
pub fn parse(bytes: &[u8]) -> Result<Vec<CsvRow>, CsvErrors> {
    let mut problems = Problems::default();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let headers = match reader.headers() {
        Ok(headers) => headers.clone(),
        Err(error) => {
            return Err(CsvErrors::one(CsvProblem {
                line: 1,
                column: String::new(),
                problem: format!("cannot read the header: {error}"),
            }))
        }
    };
    let mut index = Vec::with_capacity(headers.len());
    for name in headers.iter() {
        let Some(column) = COLUMNS.iter().find(|c| c.name == name) else {
            let known: Vec<&str> = COLUMNS.iter().map(|c| c.name).collect();
            problems.push(
                1,
                name,
                format!("unknown column; the columns are {}", known.join(", ")),
            );
            index.push(None);
            continue;
        };
        if index.contains(&Some(column.name)) {
            problems.push(1, name, "appears twice in the header".to_string());
        }
        index.push(Some(column.name));
    }
    if !index.contains(&Some("consultation")) {
        problems.push(
            1,
            "consultation",
            "is required: the consultation id or study id of each row".to_string(),
        );
    }
    if !problems.list.is_empty() {
        return Err(problems.into_errors());
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = match record {
            Ok(record) => record,
            Err(error) => {
                let line = error.position().map_or(0, |p| p.line());
                problems.push(line, "", format!("cannot read the row: {error}"));
                if problems.full() {
                    break;
                }
                continue;
            }
        };
        let line = record.position().map_or(0, |p| p.line());
        let cells: Vec<(&'static str, &str)> = index
            .iter()
            .zip(record.iter())
            .filter_map(|(column, text)| Some((*column.as_ref()?, text)))
            .filter(|(_, text)| !text.is_empty())
            .collect();
        if let Some(row) = parse_row(line, &cells, &mut problems) {
            rows.push(row);
        }
        if problems.full() {
            break;
        }
    }
    if problems.list.is_empty() {
        Ok(rows)
    } else {
        Err(problems.into_errors())
    }
}

#[derive(Default)]
struct Problems {
    list: Vec<CsvProblem>,
    truncated: bool,
}

impl Problems {
    fn push(&mut self, line: u64, column: &str, problem: String) {
        if self.list.len() >= MAX_PROBLEMS {
            self.truncated = true;
            return;
        }
        self.list.push(CsvProblem {
            line,
            column: column.to_string(),
            problem,
        });
    }

    fn full(&self) -> bool {
        self.truncated
    }

    fn into_errors(self) -> CsvErrors {
        CsvErrors {
            problems: self.list,
            truncated: self.truncated,
        }
    }
}

fn accepts(column: &str) -> &'static str {
    COLUMNS
        .iter()
        .find(|c| c.name == column)
        .map_or("", |c| c.accepts)
}

/// One row from its non-empty cells, as (column, text) pairs.
fn parse_row(line: u64, cells: &[(&'static str, &str)], problems: &mut Problems) -> Option<CsvRow> {
    let cell = |name: &str| {
        cells
            .iter()
            .find(|(column, _)| *column == name)
            .map(|(_, text)| *text)
    };
    let before = problems.list.len();
    let consultation = cell("consultation");
    if consultation.is_none() {
        problems.push(
            line,
            "consultation",
            format!("is empty; expected {}", accepts("consultation")),
        );
    }
    let mut date = |name: &str| {
        cell(name).and_then(|text| match NaiveDate::parse_from_str(text, "%Y-%m-%d") {
            Ok(date) => Some(date),
            Err(_) => {
                problems.push(
                    line,
                    name,
                    format!("{text:?} is not a date; expected YYYY-MM-DD"),
                );
                None
            }
        })
    };
    let visit_date = date("visit_date");
    let intubation_date = date("intubation_date");
    let intubation_time =
        cell("intubation_time").and_then(|text| match intubation::parse_time(text) {
            Ok(time) => Some(time),
            Err(_) => {
                problems.push(
                    line,
                    "intubation_time",
                    format!(
                        "{text:?} is not a time; expected {}",
                        accepts("intubation_time")
                    ),
                );
                None
            }
        });
    let mut number = |name: &str| -> Option<u32> {
        cell(name).and_then(|text| match text.parse::<u32>() {
            Ok(value) => Some(value),
            Err(_) => {
                problems.push(
                    line,
                    name,
                    format!("{text:?} is not a whole number; expected {}", accepts(name)),
                );
                None
            }
        })
    };
    let attempts = number("attempts");
    let operators = number("operators");
    let training_years = number("intubator_training_years");
    let blade_size = number("blade_size");
    let text = cell;
    let grade = text("cormack_lehane_grade").and_then(|value| match CormackLehane::parse(value) {
        Ok(grade) => Some(grade),
        Err(_) => {
            problems.push(
                line,
                "cormack_lehane_grade",
                format!(
                    "{value:?} is not a Cormack\u{2013}Lehane grade; allowed values: {}",
                    accepts("cormack_lehane_grade")
                ),
            );
            None
        }
    });
    let lifting_force =
        one_of::<LiftingForce>(line, "lifting_force", text("lifting_force"), problems);
    let laryngeal_pressure = one_of::<LaryngealPressure>(
        line,
        "laryngeal_pressure",
        text("laryngeal_pressure"),
        problems,
    );
    let vocal_cords = one_of::<VocalCords>(line, "vocal_cords", text("vocal_cords"), problems);
    let mask_ventilation = one_of::<MaskVentilationGrade>(
        line,
        "mask_ventilation",
        text("mask_ventilation"),
        problems,
    );
    let blade_kind = one_of::<BladeKind>(line, "blade_kind", text("blade_kind"), problems);
    let blind = yes_no(
        line,
        "blind_intubation_success",
        text("blind_intubation_success"),
        problems,
    );
    let impossible = yes_no(
        line,
        "impossible_intubation",
        text("impossible_intubation"),
        problems,
    );
    let alternative_techniques = text("alternative_techniques").and_then(|value| {
        list_of::<AlternativeTechnique>(line, "alternative_techniques", value, problems)
    });
    let accessories = text("accessories")
        .and_then(|value| list_of::<Accessory>(line, "accessories", value, problems))
        .unwrap_or_default();
    let airway_injuries = text("airway_injuries")
        .and_then(|value| list_of::<AirwayInjury>(line, "airway_injuries", value, problems))
        .unwrap_or_default();
    let blade = match (blade_kind, blade_size) {
        (Some(kind), Some(size)) => u8::try_from(size)
            .map(|size| Blade { kind, size })
            .map_err(|_| {
                problems.push(
                    line,
                    "blade_size",
                    format!("must be between 0 and 5, got {size}"),
                )
            })
            .ok(),
        (None, None) => None,
        (Some(_), None) => {
            problems.push(line, "blade_size", "is needed with blade_kind".to_string());
            None
        }
        (None, Some(_)) => {
            problems.push(
                line,
                "blade_kind",
                format!(
                    "is needed with blade_size; allowed values: {}",
                    accepts("blade_kind")
                ),
            );
            None
        }
    };
    let record = IntubationRecord {
        intubation_date,
        intubation_time,
        intubator: text("intubator").map(str::to_string),
        attempts,
        operators,
        alternative_techniques,
        cormack_lehane_grade: grade,
        blind_intubation_success: blind.unwrap_or(false),
        lifting_force,
        laryngeal_pressure,
        vocal_cords,
        impossible_intubation: impossible.unwrap_or(false),
        mask_ventilation,
        blade,
        intubator_training_years: training_years,
        accessories,
        airway_injuries,
        notes: text("notes").map(str::to_string),
    };
    if problems.list.len() > before {
        return None;
    }
    if let Err(errors) = record.validate() {
        for error in errors.problems {
            problems.push(line, &column_of(&error.field), error.problem);
        }
        return None;
    }
    Some(CsvRow {
        line,
        consultation: consultation?.to_string(),
        visit_date,
        record,
        correction_reason: text("correction_reason").map(str::to_string),
    })
}

/// The CSV column of a validation path (`intubation.blade.size` → `blade_size`).
pub fn column_of(field: &str) -> String {
    field
        .strip_prefix("intubation.")
        .unwrap_or(field)
        .replace('.', "_")
}

fn one_of<T: DeserializeOwned>(
    line: u64,
    column: &str,
    value: Option<&str>,
    problems: &mut Problems,
) -> Option<T> {
    let value = value?;
    match serde_json::from_value(serde_json::Value::String(value.to_ascii_lowercase())) {
        Ok(parsed) => Some(parsed),
        Err(_) => {
            problems.push(
                line,
                column,
                format!(
                    "{value:?} is not allowed; allowed values: {}",
                    accepts(column)
                ),
            );
            None
        }
    }
}

fn yes_no(line: u64, column: &str, value: Option<&str>, problems: &mut Problems) -> Option<bool> {
    match value?.to_ascii_lowercase().as_str() {
        "yes" => Some(true),
        "no" => Some(false),
        other => {
            problems.push(
                line,
                column,
                format!("{other:?} is not allowed; allowed values: {BOOLEAN}"),
            );
            None
        }
    }
}

/// `none` → an empty list, otherwise `;`-separated values.
fn list_of<T: DeserializeOwned>(
    line: u64,
    column: &str,
    value: &str,
    problems: &mut Problems,
) -> Option<Vec<T>> {
    if value.eq_ignore_ascii_case("none") {
        return Some(Vec::new());
    }
    let mut items = Vec::new();
    for item in value
        .split(';')
        .map(str::trim)
        .filter(|item| !item.is_empty())
    {
        match serde_json::from_value(serde_json::Value::String(item.to_ascii_lowercase())) {
            Ok(parsed) => items.push(parsed),
            Err(_) => {
                problems.push(
                    line,
                    column,
                    format!(
                        "{item:?} is not allowed; allowed values: {}",
                        accepts(column)
                    ),
                );
                return None;
            }
        }
    }
    Some(items)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Ids;

    const HEADER: &str = "consultation,attempts,operators,alternative_techniques,cormack_lehane_grade,lifting_force,laryngeal_pressure,vocal_cords";

    #[test]
    fn a_complete_row_parses_to_its_record() {
        let text = format!("{HEADER},intubation_time,blade_kind,blade_size\nAB-0000000001,2,1,bougie_added,2b,increased,sellick_only,abducted,07:45,macintosh,3\n");
        let rows = parse(text.as_bytes()).unwrap();
        assert_eq!(rows.len(), 1);
        let record = &rows[0].record;
        assert_eq!(rows[0].line, 2);
        // N1 1 + N3 1 + N4 (2 − 1) 1 + N5 1 = 4 (Sellick adds nothing).
        assert_eq!(record.ids(), Ok(Ids::Points(4)));
        assert_eq!(
            record.blade,
            Some(Blade {
                kind: BladeKind::Macintosh,
                size: 3
            })
        );
        assert_eq!(
            record.intubation_time.map(|t| t.to_string()),
            Some("07:45:00".into())
        );
    }

    #[test]
    fn every_bad_cell_is_named_with_its_line_column_and_allowed_values() {
        let text = format!(
            "{HEADER}\nAB-0000000001,1,1,none,1,normal,not_applied,abducted\nAB-0000000002,two,1,none,5,strong,applied,abducted\n"
        );
        let errors = parse(text.as_bytes()).unwrap_err();
        let named: Vec<(u64, &str)> = errors
            .problems
            .iter()
            .map(|p| (p.line, p.column.as_str()))
            .collect();
        assert_eq!(
            named,
            [
                (3, "attempts"),
                (3, "cormack_lehane_grade"),
                (3, "lifting_force")
            ]
        );
        let message = errors.to_string();
        assert!(
            message.contains("line 3, column cormack_lehane_grade: \"5\""),
            "{message}"
        );
        assert!(
            message.contains("allowed values: 1, 2a, 2b, 3, 4"),
            "{message}"
        );
        assert!(
            message.contains("allowed values: normal, increased"),
            "{message}"
        );
    }

    #[test]
    fn unknown_columns_and_a_missing_consultation_column_are_refused() {
        let errors = parse(b"attempts,atempts\n1,1\n").unwrap_err();
        assert_eq!(
            errors
                .problems
                .iter()
                .map(|p| p.column.as_str())
                .collect::<Vec<_>>(),
            ["atempts", "consultation"]
        );
    }

    #[test]
    fn domain_validation_names_the_column() {
        let text = format!("{HEADER}\nAB-0000000001,2,3,none,1,normal,not_applied,abducted\n");
        let errors = parse(text.as_bytes()).unwrap_err();
        assert_eq!(errors.problems[0].line, 2);
        assert_eq!(errors.problems[0].column, "operators");
    }

    #[test]
    fn every_documented_column_is_read() {
        let header: Vec<&str> = COLUMNS.iter().map(|c| c.name).collect();
        let values = [
            "AB-0000000001",
            "2016-04-12",
            "2016-04-13",
            "08:05",
            "Dr Who",
            "4",
            "1",
            "1",
            "none",
            "1",
            "no",
            "normal",
            "not_applied",
            "abducted",
            "no",
            "easy",
            "miller",
            "2",
            "stylet",
            "lip;dental",
            "uneventful",
            "",
        ];
        let text = format!("{}\n{}\n", header.join(","), values.join(","));
        let row = parse(text.as_bytes()).unwrap().remove(0);
        assert_eq!(row.visit_date, NaiveDate::from_ymd_opt(2016, 4, 12));
        assert_eq!(row.record.intubator.as_deref(), Some("Dr Who"));
        assert_eq!(row.record.intubator_training_years, Some(4));
        assert_eq!(
            row.record.mask_ventilation,
            Some(MaskVentilationGrade::Easy)
        );
        assert_eq!(row.record.accessories, [Accessory::Stylet]);
        assert_eq!(
            row.record.airway_injuries,
            [AirwayInjury::Lip, AirwayInjury::Dental]
        );
        assert_eq!(row.record.notes.as_deref(), Some("uneventful"));
        assert_eq!(row.record.ids(), Ok(Ids::Points(0)));
    }
}
