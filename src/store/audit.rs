//! The audit log: who changed which row, when, from what to what.
//!
//! Entries are written by the [`Writer`] inside the transaction of the change itself, so the
//! log can never disagree with the data (a crash loses both or neither). Values are the JSON
//! of the stored record; identifying fields of a patient are logged under the separate table
//! name `patient_identities`, so an exchange that drops that table can drop its audit rows
//! too. The table is append-only (database triggers refuse UPDATE and DELETE).

use rusqlite::params;
use serde::{Deserialize, Serialize};

use super::ids::RowId;
use super::sql;
use super::{StoreError, Writer};

/// Kind of change recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AuditAction {
    Insert,
    Update,
}

/// One audit log entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEntry {
    pub seq: i64,
    pub id: RowId,
    pub at: String,
    pub actor: String,
    pub table_name: String,
    pub row_id: String,
    pub action: AuditAction,
    pub old_value: Option<serde_json::Value>,
    pub new_value: Option<serde_json::Value>,
}

impl Writer<'_> {
    /// Records that `row_id` of `table` was inserted with value `new`.
    pub(crate) fn audit_insert<T: Serialize>(
        &self,
        table: &'static str,
        row_id: &str,
        new: &T,
    ) -> Result<(), StoreError> {
        let new = sql::to_json(table, new)?;
        self.write_audit(table, row_id, AuditAction::Insert, None, Some(new))
    }

    /// Records that `row_id` of `table` changed from `old` to `new`; nothing is logged when
    /// the two are equal, so saving an unchanged form leaves no noise.
    pub(crate) fn audit_update<T: Serialize>(
        &self,
        table: &'static str,
        row_id: &str,
        old: &T,
        new: &T,
    ) -> Result<(), StoreError> {
        let old = sql::to_json(table, old)?;
        let new = sql::to_json(table, new)?;
        if old == new {
            return Ok(());
        }
        self.write_audit(table, row_id, AuditAction::Update, Some(old), Some(new))
    }

    fn write_audit(
        &self,
        table: &'static str,
        row_id: &str,
        action: AuditAction,
        old: Option<String>,
        new: Option<String>,
    ) -> Result<(), StoreError> {
        self.tx
            .execute(
                "INSERT INTO audit_log (id, at, actor, table_name, row_id, action, old_value, new_value)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![RowId::new(), self.now, self.actor, table, row_id, sql::enum_text(&action), old, new],
            )
            .map_err(self.sqlite_error(format!("write audit entry for {table} {row_id}")))?;
        Ok(())
    }
}

/// Audit entries about one row, oldest first.
pub fn entries_for_row(
    conn: &rusqlite::Connection,
    table: &str,
    row_id: &str,
) -> Result<Vec<AuditEntry>, rusqlite::Error> {
    let mut statement = conn.prepare(
        "SELECT seq, id, at, actor, table_name, row_id, action, old_value, new_value
         FROM audit_log WHERE table_name = ?1 AND row_id = ?2 ORDER BY seq",
    )?;
    let rows = statement.query_map(params![table, row_id], read_entry)?;
    rows.collect()
}

/// The whole log, oldest first (for review screens and tests; exports leave it out).
pub fn all_entries(conn: &rusqlite::Connection) -> Result<Vec<AuditEntry>, rusqlite::Error> {
    let mut statement = conn.prepare(
        "SELECT seq, id, at, actor, table_name, row_id, action, old_value, new_value FROM audit_log ORDER BY seq",
    )?;
    let rows = statement.query_map([], read_entry)?;
    rows.collect()
}

fn read_entry(row: &rusqlite::Row<'_>) -> rusqlite::Result<AuditEntry> {
    Ok(AuditEntry {
        seq: row.get(0)?,
        id: row.get(1)?,
        at: row.get(2)?,
        actor: row.get(3)?,
        table_name: row.get(4)?,
        row_id: row.get(5)?,
        action: sql::enum_column(row, 6, "audit_log.action")?,
        old_value: sql::opt_json_column(row, 7, "audit_log.old_value")?,
        new_value: sql::opt_json_column(row, 8, "audit_log.new_value")?,
    })
}
