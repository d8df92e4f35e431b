//! Who entered each measurable bedside value (`bedside_value_entries`, migration 0015,
//! issue 14): the thyromental distance and the interincisor gap can be measured from the
//! captures (`predict::service::measured_bedside`), and the consultation form offers the
//! measurement as a suggestion. Every value saved for these fields is recorded as either a
//! measurement confirmed by the person saving it — naming the colour and depth captures and
//! the calibration version or nominal intrinsics it rests on — or a value the person entered,
//! with the suggestion they overrode, if one was shown. Append-only; the latest entry of a
//! field is in force, and it must agree with the value the consultation holds.

use rusqlite::params;
use serde::{Deserialize, Serialize};

use super::consultations::get_consultation;
use super::ids::RowId;
use super::roles::Action;
use super::{Store, StoreError, Writer};
use crate::capture::calibration::IntrinsicsOrigin;
use crate::domain::consultation::field;
use crate::domain::Consultation;

/// The bedside fields that can be measured from the captures.
pub const MEASURABLE_FIELDS: [&str; 2] = [field::THYROMENTAL, field::INTERINCISOR];

/// A confirmed value may differ from the measurement by the form's rounding to 0.1 cm.
pub const CONFIRMED_ROUNDING_MM: f64 = 0.5;

/// The measurement behind a value: what it measured and on what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasurementBasis {
    pub measured_mm: f64,
    pub colour_capture: RowId,
    pub depth_capture: RowId,
    pub intrinsics: IntrinsicsOrigin,
}

/// Where a saved value came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BedsideValueSource {
    /// The measurement from the captures, confirmed by the person who saved it.
    Measured(MeasurementBasis),
    /// Typed by the person who saved it; `suggestion` is the measurement shown at the time,
    /// which the person overrode.
    Entered {
        suggestion: Option<MeasurementBasis>,
    },
}

/// An entry to record with a consultation's save.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewBedsideEntry {
    pub consultation_id: RowId,
    /// One of [`MEASURABLE_FIELDS`].
    pub field: String,
    /// The value saved (cm), `None` when the field was cleared.
    pub value_cm: Option<f64>,
    pub source: BedsideValueSource,
}

/// A recorded entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BedsideEntryRecord {
    pub id: RowId,
    pub entry: NewBedsideEntry,
    pub entered_at: String,
    pub entered_by: String,
}

fn field_value(consultation: &Consultation, name: &str) -> Option<f64> {
    let m = &consultation.assessment.measurements;
    match name {
        field::THYROMENTAL => m.thyromental_distance_cm.map(|v| v.0),
        field::INTERINCISOR => m.interincisor_gap_cm.map(|v| v.0),
        _ => None,
    }
}

fn invalid(field: &str, reason: String) -> StoreError {
    StoreError::Invalid {
        field: field.into(),
        reason,
    }
}

impl Writer<'_> {
    /// Records who entered a measurable bedside value, after the consultation's save in the
    /// same transaction: the entry must name one of [`MEASURABLE_FIELDS`] and hold the value
    /// the consultation now has, and a confirmed measurement must round to that value.
    pub fn record_bedside_entry(&mut self, entry: &NewBedsideEntry) -> Result<RowId, StoreError> {
        self.authorize(Action::EditConsultations)?;
        if !MEASURABLE_FIELDS.contains(&entry.field.as_str()) {
            return Err(invalid(
                "bedside_value_entries.field",
                format!("{} is not a measurable bedside field", entry.field),
            ));
        }
        let current = get_consultation(&self.tx, entry.consultation_id)
            .map_err(self.sqlite_error("read consultation"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "consultation",
                id: entry.consultation_id.to_string(),
            })?;
        let held = field_value(&current.consultation, &entry.field);
        if held != entry.value_cm {
            return Err(invalid(
                &entry.field,
                format!(
                    "the entry says {:?} cm, the consultation holds {held:?} cm",
                    entry.value_cm
                ),
            ));
        }
        let basis = match &entry.source {
            BedsideValueSource::Measured(basis) => {
                let value_cm = entry.value_cm.ok_or_else(|| {
                    invalid(&entry.field, "a confirmed measurement needs a value".into())
                })?;
                if !basis.measured_mm.is_finite()
                    || (value_cm * 10.0 - basis.measured_mm).abs() > CONFIRMED_ROUNDING_MM
                {
                    return Err(invalid(
                        &entry.field,
                        format!(
                            "{value_cm} cm is not the measurement {:.1} mm: a changed value is entered, not confirmed",
                            basis.measured_mm
                        ),
                    ));
                }
                Some(basis)
            }
            BedsideValueSource::Entered { suggestion } => suggestion.as_ref(),
        };
        let kind = match entry.source {
            BedsideValueSource::Measured(_) => "measured",
            BedsideValueSource::Entered { .. } => "entered",
        };
        let intrinsics = basis
            .map(|b| serde_json::to_string(&b.intrinsics))
            .transpose()
            .map_err(|e| invalid("intrinsics", e.to_string()))?;
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO bedside_value_entries (id, consultation_id, field, value_cm, kind, measured_mm,
                    colour_capture, depth_capture, intrinsics, entered_at, entered_by)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                params![
                    id,
                    entry.consultation_id,
                    entry.field,
                    entry.value_cm,
                    kind,
                    basis.map(|b| b.measured_mm),
                    basis.map(|b| b.colour_capture),
                    basis.map(|b| b.depth_capture),
                    intrinsics,
                    self.now,
                    self.actor
                ],
            )
            .map_err(self.sqlite_error("insert bedside value entry"))?;
        self.audit_insert("bedside_value_entries", &id.to_string(), entry)?;
        Ok(id)
    }
}

impl Store {
    /// Every entry of a consultation's measurable bedside fields, oldest first (the last of
    /// each field is in force).
    pub fn bedside_entries(
        &self,
        consultation: RowId,
    ) -> Result<Vec<BedsideEntryRecord>, StoreError> {
        self.authorize(Action::ReadConsultations)?;
        let read =
            |source| StoreError::sqlite(self.database_path(), "list bedside value entries", source);
        let mut statement = self
            .connection()
            .prepare(
                "SELECT id, field, value_cm, kind, measured_mm, colour_capture, depth_capture,
                        intrinsics, entered_at, entered_by
                 FROM bedside_value_entries WHERE consultation_id = ?1
                 ORDER BY entered_at, rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![consultation], |row| {
                let intrinsics: Option<String> = row.get(7)?;
                let measured_mm: Option<f64> = row.get(4)?;
                let colour: Option<RowId> = row.get(5)?;
                let depth: Option<RowId> = row.get(6)?;
                let origin = intrinsics
                    .map(|text| serde_json::from_str::<IntrinsicsOrigin>(&text))
                    .transpose()
                    .map_err(|e| {
                        rusqlite::Error::FromSqlConversionFailure(
                            7,
                            rusqlite::types::Type::Text,
                            Box::new(e),
                        )
                    })?;
                let basis = match (measured_mm, colour, depth, origin) {
                    (
                        Some(measured_mm),
                        Some(colour_capture),
                        Some(depth_capture),
                        Some(intrinsics),
                    ) => Some(MeasurementBasis {
                        measured_mm,
                        colour_capture,
                        depth_capture,
                        intrinsics,
                    }),
                    _ => None,
                };
                let kind: String = row.get(3)?;
                let source = match (kind.as_str(), basis) {
                    ("measured", Some(basis)) => BedsideValueSource::Measured(basis),
                    (_, suggestion) => BedsideValueSource::Entered { suggestion },
                };
                Ok(BedsideEntryRecord {
                    id: row.get(0)?,
                    entry: NewBedsideEntry {
                        consultation_id: consultation,
                        field: row.get(1)?,
                        value_cm: row.get(2)?,
                        source,
                    },
                    entered_at: row.get(8)?,
                    entered_by: row.get(9)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}
