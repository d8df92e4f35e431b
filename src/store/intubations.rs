//! Intubation records (thesis section 4.2.2, IDS of Table 2.1), versioned and never
//! overwritten: entering a correction adds version n+1, which supersedes version n. The
//! ground truth of a consultation is always its latest version; older ones stay for audit
//! and for measuring how often forms are corrected. A correction must say why it was made
//! (`correction_reason`, migration 0004), so the history reads as a clinical record.

use rusqlite::{params, Connection};
use serde::{Deserialize, Serialize};

use crate::domain::{Blade, IntubationRecord};

use super::consultations::get_consultation;
use super::ids::RowId;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError, Writer};

/// One stored version of a consultation's intubation record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntubationVersion {
    pub id: RowId,
    pub consultation_id: RowId,
    pub version: u32,
    pub supersedes: Option<RowId>,
    pub recorded_at: String,
    pub recorded_by: String,
    /// Why this version replaced the previous one; `None` for version 1 (and for versions
    /// written before corrections had to give a reason).
    pub correction_reason: Option<String>,
    pub record: IntubationRecord,
}

#[derive(Serialize)]
struct IntubationAudit<'a> {
    consultation_id: RowId,
    version: u32,
    supersedes: Option<RowId>,
    correction_reason: Option<&'a str>,
    record: &'a IntubationRecord,
}

impl Writer<'_> {
    /// Enters the first intubation record of a consultation and returns its id and version
    /// (1). A consultation that already has one is refused: change it with
    /// [`Writer::correct_intubation`], which keeps the earlier version.
    pub fn record_intubation(
        &mut self,
        consultation_id: RowId,
        record: &IntubationRecord,
    ) -> Result<(RowId, u32), StoreError> {
        self.authorize(Action::EditGroundTruth)?;
        self.append_intubation(consultation_id, record, None)
    }

    /// Adds version n+1 of the consultation's intubation record, superseding (not replacing)
    /// version n; `reason` says why and must not be blank.
    pub fn correct_intubation(
        &mut self,
        consultation_id: RowId,
        record: &IntubationRecord,
        reason: &str,
    ) -> Result<(RowId, u32), StoreError> {
        self.authorize(Action::EditGroundTruth)?;
        if reason.trim().is_empty() {
            return Err(StoreError::Invalid {
                field: "Reason for the correction".into(),
                reason: "must say why the record is corrected".into(),
            });
        }
        self.append_intubation(consultation_id, record, Some(reason.trim()))
    }

    /// The next version of the record, validated against the consultation's visit date (an
    /// intubation cannot precede it); a first version takes no reason, a later one needs it.
    fn append_intubation(
        &mut self,
        consultation_id: RowId,
        record: &IntubationRecord,
        reason: Option<&str>,
    ) -> Result<(RowId, u32), StoreError> {
        let consultation = get_consultation(&self.tx, consultation_id)
            .map_err(self.sqlite_error("read consultation"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "consultation",
                id: consultation_id.to_string(),
            })?;
        record.validate_after_visit(consultation.consultation.visit_date)?;
        let previous = latest_version(&self.tx, consultation_id)
            .map_err(self.sqlite_error("read intubation record"))?;
        let (version, supersedes) = match (&previous, reason) {
            (Some(previous), Some(_)) => (previous.version + 1, Some(previous.id)),
            (None, None) => (1, None),
            (Some(previous), None) => {
                return Err(StoreError::Invalid {
                    field: "Reason for the correction".into(),
                    reason: format!(
                        "consultation {consultation_id} already has intubation record version {}: a new version is a correction and needs a reason",
                        previous.version
                    ),
                })
            }
            (None, Some(_)) => {
                return Err(StoreError::Invalid {
                    field: "Reason for the correction".into(),
                    reason: format!(
                        "consultation {consultation_id} has no intubation record to correct yet"
                    ),
                })
            }
        };
        let id = RowId::new();
        let alternative_techniques = record
            .alternative_techniques
            .as_ref()
            .map(|list| sql::to_json("intubation.alternative_techniques", list))
            .transpose()?;
        self.tx
            .execute(
                "INSERT INTO intubation_records (id, consultation_id, version, supersedes, recorded_at, recorded_by,
                    intubation_date, attempts, operators, alternative_techniques, cormack_lehane_grade,
                    blind_intubation_success, lifting_force, laryngeal_pressure, vocal_cords, impossible_intubation,
                    mask_ventilation, blade_kind, blade_size, intubator_training_years, accessories, airway_injuries, notes,
                    intubation_time, intubator, correction_reason)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21, ?22, ?23,
                    ?24, ?25, ?26)",
                params![
                    id,
                    consultation_id,
                    version,
                    supersedes,
                    self.now,
                    self.actor,
                    record.intubation_date.map(|d| d.to_string()),
                    record.attempts,
                    record.operators,
                    alternative_techniques,
                    record.cormack_lehane_grade.map(|grade| grade.as_str()),
                    record.blind_intubation_success,
                    sql::opt_enum_text(&record.lifting_force),
                    sql::opt_enum_text(&record.laryngeal_pressure),
                    sql::opt_enum_text(&record.vocal_cords),
                    record.impossible_intubation,
                    sql::opt_enum_text(&record.mask_ventilation),
                    record.blade.map(|blade| sql::enum_text(&blade.kind)),
                    record.blade.map(|blade| blade.size),
                    record.intubator_training_years,
                    sql::to_json("intubation.accessories", &record.accessories)?,
                    sql::to_json("intubation.airway_injuries", &record.airway_injuries)?,
                    record.notes,
                    record.intubation_time.map(|t| t.format("%H:%M").to_string()),
                    record.intubator,
                    reason
                ],
            )
            .map_err(self.sqlite_error("insert intubation record"))?;
        self.audit_insert(
            "intubation_records",
            &id.to_string(),
            &IntubationAudit {
                consultation_id,
                version,
                supersedes,
                correction_reason: reason,
                record,
            },
        )?;
        Ok((id, version))
    }
}

impl Store {
    pub fn record_intubation(
        &mut self,
        actor: &str,
        consultation_id: RowId,
        record: &IntubationRecord,
    ) -> Result<(RowId, u32), StoreError> {
        self.write(actor, |writer| {
            writer.record_intubation(consultation_id, record)
        })
    }

    pub fn correct_intubation(
        &mut self,
        actor: &str,
        consultation_id: RowId,
        record: &IntubationRecord,
        reason: &str,
    ) -> Result<(RowId, u32), StoreError> {
        self.write(actor, |writer| {
            writer.correct_intubation(consultation_id, record, reason)
        })
    }

    /// The version in force (the latest), if any record was entered.
    pub fn current_intubation(
        &self,
        consultation_id: RowId,
    ) -> Result<Option<IntubationVersion>, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        latest_version(&self.conn, consultation_id)
            .map_err(|source| StoreError::sqlite(&self.path, "read intubation record", source))
    }

    /// Every version, oldest first.
    pub fn intubation_history(
        &self,
        consultation_id: RowId,
    ) -> Result<Vec<IntubationVersion>, StoreError> {
        self.authorize(Action::ReadGroundTruth)?;
        let read = |source| StoreError::sqlite(&self.path, "read intubation records", source);
        let mut statement = self
            .conn
            .prepare(&format!(
                "{SELECT_INTUBATION} WHERE consultation_id = ?1 ORDER BY version"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation_id], read_version)
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}

const SELECT_INTUBATION: &str = "SELECT id, consultation_id, version, supersedes, recorded_at, recorded_by,
        intubation_date, attempts, operators, alternative_techniques, cormack_lehane_grade,
        blind_intubation_success, lifting_force, laryngeal_pressure, vocal_cords, impossible_intubation,
        mask_ventilation, blade_kind, blade_size, intubator_training_years, accessories, airway_injuries, notes,
        intubation_time, intubator, correction_reason
    FROM intubation_records";

pub(crate) fn latest_version(
    conn: &Connection,
    consultation_id: RowId,
) -> rusqlite::Result<Option<IntubationVersion>> {
    sql::optional(conn.query_row(
        &format!("{SELECT_INTUBATION} WHERE consultation_id = ?1 ORDER BY version DESC LIMIT 1"),
        params![consultation_id],
        read_version,
    ))
}

fn read_version(row: &rusqlite::Row<'_>) -> rusqlite::Result<IntubationVersion> {
    let blade_kind = sql::opt_enum_column(row, 17, "intubation_records.blade_kind")?;
    let blade_size: Option<u8> = row.get(18)?;
    let grade: Option<String> = row.get(10)?;
    let cormack_lehane_grade = grade
        .map(|text| {
            crate::domain::CormackLehane::parse(&text).map_err(|error| {
                rusqlite::Error::FromSqlConversionFailure(
                    10,
                    rusqlite::types::Type::Text,
                    Box::new(error),
                )
            })
        })
        .transpose()?;
    Ok(IntubationVersion {
        id: row.get(0)?,
        consultation_id: row.get(1)?,
        version: row.get(2)?,
        supersedes: row.get(3)?,
        recorded_at: row.get(4)?,
        recorded_by: row.get(5)?,
        correction_reason: row.get(25)?,
        record: IntubationRecord {
            intubation_date: sql::opt_date_column(row, 6, "intubation_records.intubation_date")?,
            intubation_time: row
                .get::<_, Option<String>>(23)?
                .map(|text| {
                    crate::domain::intubation::parse_time(&text).map_err(|error| {
                        rusqlite::Error::FromSqlConversionFailure(
                            23,
                            rusqlite::types::Type::Text,
                            Box::new(error),
                        )
                    })
                })
                .transpose()?,
            intubator: row.get(24)?,
            attempts: sql::opt_u32_column(row, 7, "intubation_records.attempts")?,
            operators: sql::opt_u32_column(row, 8, "intubation_records.operators")?,
            alternative_techniques: sql::opt_json_column(
                row,
                9,
                "intubation_records.alternative_techniques",
            )?,
            cormack_lehane_grade,
            blind_intubation_success: row.get(11)?,
            lifting_force: sql::opt_enum_column(row, 12, "intubation_records.lifting_force")?,
            laryngeal_pressure: sql::opt_enum_column(
                row,
                13,
                "intubation_records.laryngeal_pressure",
            )?,
            vocal_cords: sql::opt_enum_column(row, 14, "intubation_records.vocal_cords")?,
            impossible_intubation: row.get(15)?,
            mask_ventilation: sql::opt_enum_column(row, 16, "intubation_records.mask_ventilation")?,
            blade: match (blade_kind, blade_size) {
                (Some(kind), Some(size)) => Some(Blade { kind, size }),
                _ => None,
            },
            intubator_training_years: sql::opt_u32_column(
                row,
                19,
                "intubation_records.intubator_training_years",
            )?,
            accessories: sql::json_column(row, 20, "intubation_records.accessories")?,
            airway_injuries: sql::json_column(row, 21, "intubation_records.airway_injuries")?,
            notes: row.get(22)?,
        },
    })
}
