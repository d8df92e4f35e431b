//! The ground-truth worklist and the consultation search of the Ground truth screen.
//!
//! Completeness of the post-operative form is what makes a cohort usable: the thesis kept
//! 970 of its 2,725 patients because the others' form was never filled (section 4.3.3). The
//! worklist is therefore every consultation that has captures but no intubation record yet,
//! oldest visit first, so the records most at risk of never being entered come first.

use chrono::NaiveDate;
use rusqlite::{params, Connection};
use serde::Serialize;

use crate::domain::StudyId;

use super::ids::RowId;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError};

/// One consultation as the Ground truth screen lists it.
///
/// The name and hospital record number are there so the anaesthetist can be sure of the
/// patient before entering the outcome; they are never serialised (the CLI's JSON and any
/// file written from it stay pseudonymous).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroundTruthRow {
    pub consultation_id: RowId,
    pub patient_id: RowId,
    pub study_id: StudyId,
    #[serde(skip_serializing)]
    pub full_name: String,
    #[serde(skip_serializing)]
    pub hospital_record_number: Option<String>,
    pub visit_date: NaiveDate,
    /// The anaesthetist who ran the consultation.
    pub operator: String,
    /// Stored capture frames of the consultation.
    pub captures: u32,
    /// Latest intubation record version, `None` while the ground truth awaits entry.
    pub intubation_version: Option<u32>,
}

/// Narrows the worklist; every `None` keeps everything.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WorklistFilter {
    /// Visits on or after this date.
    pub from: Option<NaiveDate>,
    /// Visits on or before this date.
    pub to: Option<NaiveDate>,
    /// Consultations run by this operator (exact name).
    pub operator: Option<String>,
    /// Consultations of this patient only.
    pub patient: Option<RowId>,
}

const SELECT_ROW: &str =
    "SELECT c.id, c.patient_id, p.study_id, coalesce(i.full_name, ''), i.hospital_record_number,
        c.visit_date, c.operator,
        (SELECT count(*) FROM captures k WHERE k.consultation_id = c.id),
        (SELECT max(r.version) FROM intubation_records r WHERE r.consultation_id = c.id)
    FROM consultations c
    JOIN patients p ON p.id = c.patient_id
    LEFT JOIN patient_identities i ON i.patient_id = c.patient_id";

/// Captures but no intubation record, within the filter (parameters ?1–?4).
const AWAITING: &str = "EXISTS (SELECT 1 FROM captures k WHERE k.consultation_id = c.id)
    AND NOT EXISTS (SELECT 1 FROM intubation_records r WHERE r.consultation_id = c.id)
    AND (?1 IS NULL OR c.visit_date >= ?1) AND (?2 IS NULL OR c.visit_date <= ?2)
    AND (?3 IS NULL OR c.operator = ?3) AND (?4 IS NULL OR c.patient_id = ?4)";

impl Store {
    /// Consultations with captures and no intubation record, oldest visit first (then in the
    /// order they were created).
    pub fn ground_truth_worklist(
        &self,
        filter: &WorklistFilter,
    ) -> Result<Vec<GroundTruthRow>, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        let read =
            |source| StoreError::sqlite(&self.path, "read the ground-truth worklist", source);
        let mut statement = self
            .conn
            .prepare_cached(&format!(
                "{SELECT_ROW} WHERE {AWAITING} ORDER BY c.visit_date, c.rowid"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(filter_params(filter), read_row)
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    /// How many consultations [`Store::ground_truth_worklist`] would list (for the tab's
    /// count, without reading the rows).
    pub fn ground_truth_worklist_count(&self, filter: &WorklistFilter) -> Result<u64, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        count_awaiting(&self.conn, filter).map_err(|source| {
            StoreError::sqlite(&self.path, "count the ground-truth worklist", source)
        })
    }

    /// The operators of the consultations awaiting ground truth, alphabetically (the
    /// worklist's operator filter offers them).
    pub fn ground_truth_operators(&self) -> Result<Vec<String>, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        let read = |source| StoreError::sqlite(&self.path, "read the worklist operators", source);
        let mut statement = self
            .conn
            .prepare_cached(&format!(
                "SELECT DISTINCT c.operator FROM consultations c WHERE {AWAITING} ORDER BY c.operator"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(filter_params(&WorklistFilter::default()), |row| row.get(0))
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<String>>>()
            .map_err(read)
    }

    /// Consultations whose patient's study id, name or hospital record number, or whose
    /// visit date (YYYY-MM-DD, or a prefix such as 2016-04), contains `text`
    /// (case-insensitive for ASCII letters), with or without a record; oldest visit first, at
    /// most `limit` of them. Returns the rows and how many matched in all.
    pub fn search_consultations(
        &self,
        text: &str,
        limit: usize,
    ) -> Result<(Vec<GroundTruthRow>, u64), StoreError> {
        self.authorize(Action::ReadIdentity)?;
        let read = |source| StoreError::sqlite(&self.path, "search consultations", source);
        let needle = text.trim();
        if needle.is_empty() {
            return Ok((Vec::new(), 0));
        }
        let pattern = format!("%{}%", like_escape(needle));
        let matches = "(p.study_id LIKE ?1 ESCAPE '\\' OR i.full_name LIKE ?1 ESCAPE '\\'
            OR i.hospital_record_number LIKE ?1 ESCAPE '\\' OR c.visit_date LIKE ?1 ESCAPE '\\')";
        let total: i64 = self
            .conn
            .prepare_cached(&format!(
                "SELECT count(*) FROM consultations c JOIN patients p ON p.id = c.patient_id
                 LEFT JOIN patient_identities i ON i.patient_id = c.patient_id WHERE {matches}"
            ))
            .and_then(|mut statement| statement.query_row(params![pattern], |row| row.get(0)))
            .map_err(read)?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let mut statement = self
            .conn
            .prepare_cached(&format!(
                "{SELECT_ROW} WHERE {matches} ORDER BY c.visit_date, c.rowid LIMIT ?2"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(params![pattern, limit], read_row)
            .map_err(read)?
            .collect::<rusqlite::Result<Vec<_>>>()
            .map_err(read)?;
        Ok((rows, u64::try_from(total).unwrap_or(0)))
    }

    /// One consultation as a worklist row (for opening the form from another screen).
    pub fn ground_truth_row(
        &self,
        consultation_id: RowId,
    ) -> Result<Option<GroundTruthRow>, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        sql::optional(self.conn.query_row(
            &format!("{SELECT_ROW} WHERE c.id = ?1"),
            params![consultation_id],
            read_row,
        ))
        .map_err(|source| StoreError::sqlite(&self.path, "read consultation", source))
    }
}

fn filter_params(filter: &WorklistFilter) -> impl rusqlite::Params + '_ {
    (
        filter.from.map(|d| d.to_string()),
        filter.to.map(|d| d.to_string()),
        filter.operator.as_deref(),
        filter.patient,
    )
}

fn count_awaiting(conn: &Connection, filter: &WorklistFilter) -> rusqlite::Result<u64> {
    let count: i64 = conn
        .prepare_cached(&format!(
            "SELECT count(*) FROM consultations c WHERE {AWAITING}"
        ))?
        .query_row(filter_params(filter), |row| row.get(0))?;
    Ok(u64::try_from(count).unwrap_or(0))
}

/// Escapes LIKE's wildcards so a typed `_` or `%` matches itself.
fn like_escape(text: &str) -> String {
    let mut escaped = String::with_capacity(text.len());
    for c in text.chars() {
        if matches!(c, '%' | '_' | '\\') {
            escaped.push('\\');
        }
        escaped.push(c);
    }
    escaped
}

fn read_row(row: &rusqlite::Row<'_>) -> rusqlite::Result<GroundTruthRow> {
    let study_id: String = row.get(2)?;
    let study_id = StudyId::parse(&study_id).map_err(|error| {
        rusqlite::Error::FromSqlConversionFailure(2, rusqlite::types::Type::Text, Box::new(error))
    })?;
    Ok(GroundTruthRow {
        consultation_id: row.get(0)?,
        patient_id: row.get(1)?,
        study_id,
        full_name: row.get(3)?,
        hospital_record_number: row.get(4)?,
        visit_date: sql::date_column(row, 5, "consultations.visit_date")?,
        operator: row.get(6)?,
        captures: sql::opt_u32_column(row, 7, "captures")?.unwrap_or(0),
        intubation_version: sql::opt_u32_column(row, 8, "intubation_records.version")?,
    })
}

#[cfg(test)]
mod tests {
    use super::like_escape;

    #[test]
    fn like_wildcards_are_escaped() {
        assert_eq!(like_escape("AB-1_%\\"), "AB-1\\_\\%\\\\");
    }
}
