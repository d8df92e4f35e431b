//! The booth's calibration (`booth_calibrations`, migration 0013, issue 14): each save is a
//! new version with its date and author, the latest in force; older versions stay on record
//! for what was captured under them. Saving needs `Action::Calibrate` (clinicians and the
//! administrator, `store::roles`); everyone who reads captures reads the calibration, since
//! it is how their millimetres were measured.

use rusqlite::params;

use super::roles::Action;
use super::sql;
use super::{Store, StoreError};
use crate::capture::calibration::{BoothCalibration, CalibrationInForce};

/// One stored version, for listing.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSummary {
    pub version: u32,
    pub created_at: String,
    pub created_by: String,
    /// The largest RMS among the streams (pixels).
    pub rms_px: f64,
    pub streams: Vec<String>,
    pub note: String,
}

impl Store {
    /// Saves `calibration` as the next version (now in force) and returns it as stored.
    pub fn save_calibration(
        &mut self,
        actor: &str,
        calibration: &BoothCalibration,
        note: &str,
    ) -> Result<CalibrationInForce, StoreError> {
        self.authorize(Action::Calibrate)?;
        calibration
            .validate()
            .map_err(|reason| StoreError::Invalid {
                field: "calibration".into(),
                reason,
            })?;
        let rms_px = calibration
            .streams
            .iter()
            .map(|s| s.rms_px)
            .fold(0.0, f64::max);
        self.write(actor, |w| {
            let version: u32 = w
                .connection()
                .query_row(
                    "SELECT coalesce(max(version), 0) + 1 FROM booth_calibrations",
                    [],
                    |row| row.get(0),
                )
                .map_err(w.sqlite_error("next calibration version"))?;
            let stored = CalibrationInForce {
                version,
                created_at: w.now().to_owned(),
                created_by: w.actor().to_owned(),
                calibration: calibration.clone(),
            };
            w.connection()
                .execute(
                    "INSERT INTO booth_calibrations (version, calibration, rms_px, note, created_at, created_by)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                    params![
                        version,
                        sql::to_json("calibration", calibration)?,
                        rms_px,
                        note,
                        w.now(),
                        w.actor()
                    ],
                )
                .map_err(w.sqlite_error("insert calibration"))?;
            w.audit_insert("booth_calibrations", &version.to_string(), &stored)?;
            Ok(stored)
        })
    }

    /// The calibration in force (the latest version), `None` for an uncalibrated booth.
    pub fn calibration_in_force(&self) -> Result<Option<CalibrationInForce>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        self.read_calibration(None)
    }

    /// One stored version.
    pub fn calibration_version(
        &self,
        version: u32,
    ) -> Result<Option<CalibrationInForce>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        self.read_calibration(Some(version))
    }

    /// Every stored version, newest first.
    pub fn calibration_history(&self) -> Result<Vec<CalibrationSummary>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(self.database_path(), "list calibrations", source);
        let mut statement = self
            .connection()
            .prepare(
                "SELECT version, created_at, created_by, rms_px, note, calibration
                 FROM booth_calibrations ORDER BY version DESC",
            )
            .map_err(read)?;
        let rows = statement
            .query_map([], |row| {
                let calibration: BoothCalibration =
                    sql::json_column(row, 5, "booth_calibrations.calibration")?;
                Ok(CalibrationSummary {
                    version: row.get(0)?,
                    created_at: row.get(1)?,
                    created_by: row.get(2)?,
                    rms_px: row.get(3)?,
                    note: row.get(4)?,
                    streams: calibration
                        .streams
                        .iter()
                        .map(|s| s.role.name().to_owned())
                        .collect(),
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    fn read_calibration(
        &self,
        version: Option<u32>,
    ) -> Result<Option<CalibrationInForce>, StoreError> {
        let read = |source| StoreError::sqlite(self.database_path(), "read calibration", source);
        let row = self.connection().query_row(
            "SELECT version, created_at, created_by, calibration FROM booth_calibrations
             WHERE ?1 IS NULL OR version = ?1 ORDER BY version DESC LIMIT 1",
            params![version],
            |row| {
                Ok(CalibrationInForce {
                    version: row.get(0)?,
                    created_at: row.get(1)?,
                    created_by: row.get(2)?,
                    calibration: sql::json_column(row, 3, "booth_calibrations.calibration")?,
                })
            },
        );
        sql::optional(row).map_err(read)
    }
}
