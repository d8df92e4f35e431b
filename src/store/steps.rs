//! Outcomes of the booth protocol's steps (migration 0002): how each step of a consultation
//! ended, so an interrupted consultation resumes where it stopped (`protocol::Session::resume`)
//! and every skip or manual capture keeps the operator's reason (thesis section 4.2.1: the
//! operator guides the patient through the poses and captures at the appropriate moment).

use rusqlite::{params, Connection};
use serde::Serialize;

use crate::protocol::StepOutcome;

use super::captures::{check_identifier, NewCapture};
use super::ids::RowId;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// A stored step outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcomeRecord {
    pub id: RowId,
    pub consultation_id: RowId,
    pub protocol_step: String,
    pub outcome: StepOutcome,
    /// The outcome this one replaces (a retake).
    pub supersedes: Option<RowId>,
    pub recorded_at: String,
    pub recorded_by: String,
}

#[derive(Serialize)]
struct StepOutcomeAudit<'a> {
    consultation_id: RowId,
    protocol_step: &'a str,
    outcome: &'a str,
    reason: Option<&'a str>,
    supersedes: Option<RowId>,
}

fn outcome_parts(outcome: &StepOutcome) -> (&'static str, Option<&str>) {
    match outcome {
        StepOutcome::Captured => ("captured", None),
        StepOutcome::CapturedManually { reason } => ("captured_manually", Some(reason.as_str())),
        StepOutcome::Skipped { reason } => ("skipped", Some(reason.as_str())),
    }
}

impl Writer<'_> {
    /// Records how a step ended; an earlier outcome of the same step (a retake) is superseded
    /// but kept. Store the step's captures in the same transaction, naming the returned id.
    pub fn record_step_outcome(
        &mut self,
        consultation_id: RowId,
        protocol_step: &str,
        outcome: &StepOutcome,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::Capture)?;
        check_identifier("step_outcome.protocol_step", protocol_step)?;
        let (kind, reason) = outcome_parts(outcome);
        if reason.is_some_and(|reason| reason.trim().is_empty()) {
            return Err(StoreError::Invalid {
                field: "step_outcome.reason".into(),
                reason: format!("a {kind} step needs the operator's reason"),
            });
        }
        self.require_consultation(consultation_id)?;
        let supersedes = current_outcome(&self.tx, consultation_id, protocol_step)
            .map_err(self.sqlite_error("read step outcome"))?
            .map(|current| current.id);
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO protocol_step_outcomes (id, consultation_id, protocol_step, outcome, reason, supersedes,
                    recorded_at, recorded_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![id, consultation_id, protocol_step, kind, reason.map(str::trim), supersedes, self.now, self.actor],
            )
            .map_err(self.sqlite_error("insert step outcome"))?;
        self.audit_insert(
            "protocol_step_outcomes",
            &id.to_string(),
            &StepOutcomeAudit {
                consultation_id,
                protocol_step,
                outcome: kind,
                reason,
                supersedes,
            },
        )?;
        Ok(id)
    }

    /// A capture may name only a capturing outcome of its own consultation and step.
    pub(crate) fn require_capturing_outcome(
        &self,
        outcome_id: RowId,
        capture: &NewCapture,
    ) -> Result<(), StoreError> {
        let outcome = get_outcome(&self.tx, outcome_id)
            .map_err(self.sqlite_error("read step outcome"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "step outcome",
                id: outcome_id.to_string(),
            })?;
        let problem = if outcome.consultation_id != capture.consultation_id
            || outcome.protocol_step != capture.protocol_step
        {
            Some("belongs to another consultation or step")
        } else if matches!(outcome.outcome, StepOutcome::Skipped { .. }) {
            Some("is a skipped step, which has no captures")
        } else {
            None
        };
        match problem {
            Some(problem) => Err(StoreError::Invalid {
                field: "capture.step_outcome_id".into(),
                reason: format!("outcome {outcome_id} {problem}"),
            }),
            None => Ok(()),
        }
    }
}

impl Store {
    /// The outcomes in force of a consultation's steps, in the order they were recorded, as
    /// `protocol::Session::resume` takes them.
    pub fn step_outcomes(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<(String, StepOutcome)>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        Ok(self
            .current_step_outcomes(consultation_id)?
            .into_iter()
            .map(|record| (record.protocol_step, record.outcome))
            .collect())
    }

    /// The outcome records in force (not superseded by a retake), oldest first.
    pub fn current_step_outcomes(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<StepOutcomeRecord>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(&self.path, "read step outcomes", source);
        let mut statement = self
            .conn
            .prepare(&format!(
                "{SELECT_OUTCOME} WHERE consultation_id = ?1
                   AND NOT EXISTS (SELECT 1 FROM protocol_step_outcomes n WHERE n.supersedes = o.id)
                 ORDER BY o.rowid"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], read_outcome)
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    /// The captures in force of a consultation: those of its current step outcomes.
    pub fn current_captures(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<super::captures::CaptureRecord>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let current: std::collections::HashSet<RowId> = self
            .current_step_outcomes(consultation_id)?
            .into_iter()
            .map(|record| record.id)
            .collect();
        Ok(self
            .captures_of(consultation_id)?
            .into_iter()
            .filter(|capture| {
                capture
                    .capture
                    .step_outcome_id
                    .is_some_and(|id| current.contains(&id))
            })
            .collect())
    }
}

const SELECT_OUTCOME: &str =
    "SELECT o.id, o.consultation_id, o.protocol_step, o.outcome, o.reason, o.supersedes,
        o.recorded_at, o.recorded_by FROM protocol_step_outcomes o";

fn current_outcome(
    conn: &Connection,
    consultation_id: RowId,
    protocol_step: &str,
) -> rusqlite::Result<Option<StepOutcomeRecord>> {
    sql::optional(conn.query_row(
        &format!(
            "{SELECT_OUTCOME} WHERE consultation_id = ?1 AND protocol_step = ?2
               AND NOT EXISTS (SELECT 1 FROM protocol_step_outcomes n WHERE n.supersedes = o.id)"
        ),
        params![consultation_id, protocol_step],
        read_outcome,
    ))
}

fn get_outcome(conn: &Connection, id: RowId) -> rusqlite::Result<Option<StepOutcomeRecord>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_OUTCOME} WHERE o.id = ?1"),
        params![id],
        read_outcome,
    ))
}

fn read_outcome(row: &rusqlite::Row<'_>) -> rusqlite::Result<StepOutcomeRecord> {
    let kind: String = row.get(3)?;
    let reason: Option<String> = row.get(4)?;
    let outcome = match (kind.as_str(), reason) {
        ("captured", None) => StepOutcome::Captured,
        ("captured_manually", Some(reason)) => StepOutcome::CapturedManually { reason },
        ("skipped", Some(reason)) => StepOutcome::Skipped { reason },
        (other, _) => {
            return Err(rusqlite::Error::FromSqlConversionFailure(
                3,
                rusqlite::types::Type::Text,
                format!("protocol_step_outcomes.outcome {other:?} with an inconsistent reason")
                    .into(),
            ))
        }
    };
    Ok(StepOutcomeRecord {
        id: row.get(0)?,
        consultation_id: row.get(1)?,
        protocol_step: row.get(2)?,
        outcome,
        supersedes: row.get(5)?,
        recorded_at: row.get(6)?,
        recorded_by: row.get(7)?,
    })
}

/// A reviewer's verdict on a captured step (migration 0003).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepVerdict {
    /// The step's captures are good for features and training.
    Accepted,
    /// The landmarks need an annotator before the captures are used.
    FlaggedForAnnotation,
}

#[derive(Serialize)]
struct StepReviewAudit<'a> {
    step_outcome_id: RowId,
    verdict: StepVerdict,
    note: Option<&'a str>,
}

impl Store {
    /// Records a reviewer's verdict on the outcome in force of `protocol_step`.
    pub fn review_step(
        &mut self,
        actor: &str,
        consultation_id: RowId,
        protocol_step: &str,
        verdict: StepVerdict,
        note: Option<&str>,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::Capture)?;
        self.write(actor, |w| {
            let outcome = current_outcome(&w.tx, consultation_id, protocol_step)
                .map_err(w.sqlite_error("read step outcome"))?
                .ok_or_else(|| StoreError::NotFound { entity: "step outcome", id: protocol_step.to_string() })?;
            if matches!(outcome.outcome, StepOutcome::Skipped { .. }) {
                return Err(StoreError::Invalid {
                    field: "step_review.step_outcome_id".into(),
                    reason: format!("{protocol_step} was skipped: there is nothing to review"),
                });
            }
            let note = note.map(str::trim).filter(|n| !n.is_empty());
            let id = RowId::new();
            w.tx.execute(
                "INSERT INTO protocol_step_reviews (id, step_outcome_id, verdict, note, recorded_at, recorded_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![id, outcome.id, sql::enum_text(&verdict), note, w.now, w.actor],
            )
            .map_err(w.sqlite_error("insert step review"))?;
            w.audit_insert("protocol_step_reviews", &id.to_string(), &StepReviewAudit { step_outcome_id: outcome.id, verdict, note })?;
            if verdict == StepVerdict::FlaggedForAnnotation {
                // The flag feeds the annotation queue (issue 13) in the same transaction.
                super::annotation::enqueue_flagged_step(w, outcome.id)?;
            }
            Ok(id)
        })
    }

    /// The latest verdict on each current step outcome of the consultation, by step.
    pub fn step_verdicts(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<(String, StepVerdict)>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(&self.path, "read step reviews", source);
        let mut verdicts = Vec::new();
        for outcome in self.current_step_outcomes(consultation_id)? {
            let latest: Option<String> = sql::optional(self.conn.query_row(
                "SELECT verdict FROM protocol_step_reviews WHERE step_outcome_id = ?1 ORDER BY rowid DESC LIMIT 1",
                params![outcome.id],
                |row| row.get(0),
            ))
            .map_err(read)?;
            let verdict = match latest.as_deref() {
                Some("accepted") => StepVerdict::Accepted,
                Some("flagged_for_annotation") => StepVerdict::FlaggedForAnnotation,
                Some(other) => {
                    return Err(StoreError::Invalid {
                        field: format!("protocol_step_reviews.verdict of outcome {}", outcome.id),
                        reason: format!(
                            "unknown verdict {other:?} (written by a newer airway-booth?)"
                        ),
                    })
                }
                None => continue,
            };
            verdicts.push((outcome.protocol_step, verdict));
        }
        Ok(verdicts)
    }
}
