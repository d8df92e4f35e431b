//! What the scan review reads: every stored scan with the pseudonymous study id of its patient
//! and the date of its consultation (never the identifying fields), and the consultations a
//! mesh file can be imported into.

use rusqlite::params;

use super::captures::{MediaInfo, NewScan, ScanRecord};
use super::ids::RowId;
use super::media::MediaHash;
use super::roles::Action;
use super::sql;
use super::{Store, StoreError};

/// A scan as the reviewer's list shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanSummary {
    pub record: ScanRecord,
    pub study_id: String,
    pub visit_date: String,
    pub media: MediaInfo,
}

/// A consultation a scan can be imported into.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConsultationChoice {
    pub id: RowId,
    pub study_id: String,
    pub visit_date: String,
}

impl Store {
    /// All scans, newest consultation first, then in the order they were stored.
    pub fn list_scans(&self) -> Result<Vec<ScanSummary>, StoreError> {
        self.authorize(Action::ReadCaptures)?;
        let read = |source| StoreError::sqlite(self.database_path(), "list scans", source);
        let mut statement = self
            .connection()
            .prepare(
                "SELECT s.id, s.consultation_id, s.media_sha256, s.method, s.parameters, s.source_captures,
                        s.created_at, s.created_by, p.study_id, c.visit_date,
                        m.mime, m.size_bytes, m.width, m.height, m.created_at
                 FROM scans s
                 JOIN consultations c ON c.id = s.consultation_id
                 JOIN patients p ON p.id = c.patient_id
                 JOIN media m ON m.sha256 = s.media_sha256
                 ORDER BY c.visit_date DESC, s.rowid",
            )
            .map_err(read)?;
        let rows = statement
            .query_map([], |row| {
                let media: MediaHash = row.get(2)?;
                let width: Option<u32> = row.get(12)?;
                let height: Option<u32> = row.get(13)?;
                Ok(ScanSummary {
                    record: ScanRecord {
                        id: row.get(0)?,
                        scan: NewScan {
                            consultation_id: row.get(1)?,
                            media,
                            method: row.get(3)?,
                            parameters: sql::json_column(row, 4, "scans.parameters")?,
                            source_captures: sql::json_column(row, 5, "scans.source_captures")?,
                        },
                        created_at: row.get(6)?,
                        created_by: row.get(7)?,
                    },
                    study_id: row.get(8)?,
                    visit_date: row.get(9)?,
                    media: MediaInfo {
                        sha256: media,
                        mime: row.get(10)?,
                        size_bytes: row.get(11)?,
                        dimensions: width.zip(height),
                        created_at: row.get(14)?,
                    },
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    /// Every consultation, newest first, with its patient's study id.
    pub fn consultation_choices(&self) -> Result<Vec<ConsultationChoice>, StoreError> {
        self.authorize(Action::ReadConsultations)?;
        let read = |source| StoreError::sqlite(self.database_path(), "list consultations", source);
        let mut statement = self
            .connection()
            .prepare(
                "SELECT c.id, p.study_id, c.visit_date FROM consultations c
                 JOIN patients p ON p.id = c.patient_id
                 ORDER BY c.visit_date DESC, c.rowid DESC",
            )
            .map_err(read)?;
        let rows = statement
            .query_map(params![], |row| {
                Ok(ConsultationChoice {
                    id: row.get(0)?,
                    study_id: row.get(1)?,
                    visit_date: row.get(2)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}
