//! How each step of the booth protocol ended for a consultation (`step_outcomes`, append-only):
//! what the capture screen resumes from after a crash and what the review screen changes.

use rusqlite::params;
use serde::{Deserialize, Serialize};

use super::captures::check_identifier;
use super::ids::RowId;
use super::sql;
use super::{Store, StoreError, Writer};

/// What happened to a step, as stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepOutcomeKind {
    /// Captured when every gate held.
    Captured,
    /// Captured by the operator although the gates did not hold (reason required).
    CapturedManually,
    /// Not captured (reason required).
    Skipped,
    /// The step must be captured again (from review, or the retake key).
    RetakeRequested,
    /// A reviewer accepted the step's captures.
    Accepted,
    /// A reviewer sent the step's captures to the annotators.
    FlaggedForAnnotation,
}

impl StepOutcomeKind {
    /// Whether the step needs no further capture in this consultation.
    pub fn closes_step(self) -> bool {
        !matches!(self, StepOutcomeKind::RetakeRequested)
    }
}

/// One row of `step_outcomes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutcomeRecord {
    pub id: RowId,
    pub consultation_id: RowId,
    pub protocol_id: String,
    pub protocol_step: String,
    pub outcome: StepOutcomeKind,
    pub reason: Option<String>,
    pub recorded_at: String,
    pub recorded_by: String,
}

#[derive(Serialize)]
struct OutcomeAudit<'a> {
    consultation_id: RowId,
    protocol_id: &'a str,
    protocol_step: &'a str,
    outcome: StepOutcomeKind,
    reason: Option<&'a str>,
}

impl Writer<'_> {
    /// Appends how `step` ended; manual captures and skips must give a reason.
    pub fn record_step_outcome(
        &mut self,
        consultation_id: RowId,
        protocol_id: &str,
        step: &str,
        outcome: StepOutcomeKind,
        reason: Option<&str>,
    ) -> Result<RowId, StoreError> {
        check_identifier("step_outcome.protocol_step", step)?;
        let reason = reason.map(str::trim).filter(|r| !r.is_empty());
        if reason.is_none() && matches!(outcome, StepOutcomeKind::CapturedManually | StepOutcomeKind::Skipped) {
            return Err(StoreError::Invalid {
                field: "step_outcome.reason".into(),
                reason: format!("a reason is required when the step is {}", sql::enum_text(&outcome)),
            });
        }
        if protocol_id.trim().is_empty() {
            return Err(StoreError::Invalid { field: "step_outcome.protocol_id".into(), reason: "must not be empty".into() });
        }
        self.require_consultation(consultation_id)?;
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO step_outcomes (id, consultation_id, protocol_id, protocol_step, outcome, reason,
                    recorded_at, recorded_by) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![id, consultation_id, protocol_id, step, sql::enum_text(&outcome), reason, self.now, self.actor],
            )
            .map_err(self.sqlite_error("insert step outcome"))?;
        let audit = OutcomeAudit { consultation_id, protocol_id, protocol_step: step, outcome, reason };
        self.audit_insert("step_outcomes", &id.to_string(), &audit)?;
        Ok(id)
    }
}

impl Store {
    /// Appends a step outcome in its own transaction.
    pub fn record_step_outcome(
        &mut self,
        actor: &str,
        consultation_id: RowId,
        protocol_id: &str,
        step: &str,
        outcome: StepOutcomeKind,
        reason: Option<&str>,
    ) -> Result<RowId, StoreError> {
        self.write(actor, |w| w.record_step_outcome(consultation_id, protocol_id, step, outcome, reason))
    }

    /// Every outcome of the consultation, oldest first.
    pub fn step_outcomes(&self, consultation_id: RowId) -> Result<Vec<StepOutcomeRecord>, StoreError> {
        let read = |source| StoreError::sqlite(self.database_path(), "read step outcomes", source);
        let mut statement = self
            .connection()
            .prepare(
                "SELECT id, consultation_id, protocol_id, protocol_step, outcome, reason, recorded_at, recorded_by
                 FROM step_outcomes WHERE consultation_id = ?1 ORDER BY recorded_at, rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], |row| {
                Ok(StepOutcomeRecord {
                    id: row.get(0)?,
                    consultation_id: row.get(1)?,
                    protocol_id: row.get(2)?,
                    protocol_step: row.get(3)?,
                    outcome: sql::enum_column(row, 4, "step_outcomes.outcome")?,
                    reason: row.get(5)?,
                    recorded_at: row.get(6)?,
                    recorded_by: row.get(7)?,
                })
            })
            .map_err(read)?;
        rows.collect::<Result<Vec<_>, _>>().map_err(read)
    }

    /// The latest outcome of each step of the consultation, in protocol-agnostic order.
    pub fn current_step_outcomes(&self, consultation_id: RowId) -> Result<Vec<StepOutcomeRecord>, StoreError> {
        let mut latest: Vec<StepOutcomeRecord> = Vec::new();
        for record in self.step_outcomes(consultation_id)? {
            match latest.iter_mut().find(|r| r.protocol_step == record.protocol_step) {
                Some(slot) => *slot = record,
                None => latest.push(record),
            }
        }
        Ok(latest)
    }
}
