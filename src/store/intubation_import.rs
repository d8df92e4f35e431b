//! `intubation import`: the rows of an intubation CSV (`domain::intubation_csv`) entered in
//! one transaction. One bad row — a cell the format refuses, a consultation that does not
//! exist, an intubation before its visit, a correction without a reason — imports nothing,
//! and the error names its line and column.
//!
//! Also the lookup the CLI shares with the import: a consultation given as its id, or as a
//! patient's study id (the latest consultation, or the one of a given visit date).

use chrono::NaiveDate;
use rusqlite::{params, Connection};

use crate::domain::intubation_csv::{column_of, CsvErrors, CsvProblem, CsvRow};
use crate::domain::StudyId;

use super::ids::RowId;
use super::intubations::latest_version;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError};

/// Why an import stored nothing.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// Rows the file or the database refuses, each with its line and column.
    #[error("{0}")]
    Rows(#[from] CsvErrors),
    #[error("nothing was imported: {0}")]
    Store(#[from] StoreError),
}

/// One imported row: the consultation and the version its record became.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ImportedRow {
    pub line: u64,
    pub consultation_id: RowId,
    pub version: u32,
}

impl Store {
    /// Enters every row in one transaction, in file order (a consultation listed twice gets
    /// two versions, the second of which must give a `correction_reason`).
    pub fn import_intubations(
        &mut self,
        actor: &str,
        rows: &[CsvRow],
    ) -> Result<Vec<ImportedRow>, ImportError> {
        let mut refused: Option<CsvProblem> = None;
        let result = self.write(actor, |writer| {
            let mut imported = Vec::with_capacity(rows.len());
            for row in rows {
                let mut refuse = |column: &str, problem: String| {
                    let problem = CsvProblem {
                        line: row.line,
                        column: column.to_string(),
                        problem,
                    };
                    let error = StoreError::Invalid {
                        field: format!("line {}", row.line),
                        reason: problem.to_string(),
                    };
                    refused = Some(problem);
                    error
                };
                let consultation_id =
                    match resolve_consultation(writer.connection(), &row.consultation, row.visit_date)
                        .map_err(writer.sqlite_error("find consultation"))?
                    {
                        Ok(id) => id,
                        Err(problem) => {
                            let column = if problem.contains("visit") { "visit_date" } else { "consultation" };
                            return Err(refuse(column, problem));
                        }
                    };
                let previous = latest_version(writer.connection(), consultation_id)
                    .map_err(writer.sqlite_error("read intubation record"))?;
                let written = match (&previous, row.correction_reason.as_deref()) {
                    (None, Some(_)) => {
                        return Err(refuse(
                            "correction_reason",
                            "is given but the consultation has no intubation record to correct".into(),
                        ))
                    }
                    (None, None) => writer.record_intubation(consultation_id, &row.record),
                    (Some(previous), None) => {
                        return Err(refuse(
                            "correction_reason",
                            format!(
                                "is required: consultation {} already has intubation record version {}, so this row is a correction",
                                row.consultation, previous.version
                            ),
                        ))
                    }
                    (Some(_), Some(reason)) => {
                        writer.correct_intubation(consultation_id, &row.record, reason)
                    }
                };
                match written {
                    Ok((_, version)) => imported.push(ImportedRow {
                        line: row.line,
                        consultation_id,
                        version,
                    }),
                    Err(StoreError::Validation(errors)) => {
                        let first = errors.problems.first().cloned();
                        let (column, problem) = first
                            .map(|p| (column_of(&p.field), p.problem))
                            .unwrap_or_default();
                        return Err(refuse(&column, problem));
                    }
                    Err(StoreError::Invalid { field, reason }) => {
                        return Err(refuse(&column_of(&field), reason))
                    }
                    Err(other) => return Err(other),
                }
            }
            Ok(imported)
        });
        match (result, refused) {
            (Ok(imported), _) => Ok(imported),
            (Err(_), Some(problem)) => Err(ImportError::Rows(CsvErrors::one(problem))),
            (Err(error), None) => Err(ImportError::Store(error)),
        }
    }

    /// The consultation `reference` names: a consultation id, or a study id (AB-…) whose
    /// latest consultation — or the one of `visit_date` — is meant.
    pub fn find_consultation(
        &self,
        reference: &str,
        visit_date: Option<NaiveDate>,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::ReadConsultations)?;
        resolve_consultation(&self.conn, reference, visit_date)
            .map_err(|source| StoreError::sqlite(&self.path, "find consultation", source))?
            .map_err(|reason| StoreError::Invalid {
                field: "consultation".into(),
                reason,
            })
    }
}

/// `Ok(Err(why))` when nothing matches.
fn resolve_consultation(
    conn: &Connection,
    reference: &str,
    visit_date: Option<NaiveDate>,
) -> rusqlite::Result<Result<RowId, String>> {
    let reference = reference.trim();
    if let Ok(id) = reference.parse::<RowId>() {
        let found: Option<String> = sql::optional(conn.query_row(
            "SELECT visit_date FROM consultations WHERE id = ?1",
            params![id],
            |row| row.get(0),
        ))?;
        return Ok(match (found, visit_date) {
            (None, _) => Err(format!("no consultation has id {reference}")),
            (Some(found), Some(date)) if found != date.to_string() => Err(format!(
                "consultation {reference} is the visit of {found}, not of {date}"
            )),
            (Some(_), _) => Ok(id),
        });
    }
    let Ok(study_id) = StudyId::parse(reference) else {
        return Ok(Err(format!(
            "{reference:?} is neither a consultation id nor a study id (AB- and 10 symbols)"
        )));
    };
    let patient: Option<RowId> = sql::optional(conn.query_row(
        "SELECT id FROM patients WHERE study_id = ?1",
        params![study_id.as_str()],
        |row| row.get(0),
    ))?;
    let Some(patient) = patient else {
        return Ok(Err(format!("no patient has study id {study_id}")));
    };
    let consultation: Option<RowId> = sql::optional(conn.query_row(
        "SELECT id FROM consultations WHERE patient_id = ?1 AND (?2 IS NULL OR visit_date = ?2)
         ORDER BY visit_date DESC, rowid DESC LIMIT 1",
        params![patient, visit_date.map(|d| d.to_string())],
        |row| row.get(0),
    ))?;
    Ok(match (consultation, visit_date) {
        (Some(id), _) => Ok(id),
        (None, Some(date)) => Err(format!(
            "patient {study_id} has no consultation on visit date {date}"
        )),
        (None, None) => Err(format!("patient {study_id} has no consultation yet")),
    })
}
