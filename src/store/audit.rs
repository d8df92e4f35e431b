//! The audit log: who changed which row, when, from what to what.
//!
//! Entries are written by the [`Writer`] inside the transaction of the change itself, so the
//! log can never disagree with the data (a crash loses both or neither). Values are the JSON
//! of the stored record, except for identifying fields: changes to `patient_identities` are
//! logged as the list of fields set or changed (`{"changed_fields": [...]}`), never their
//! values, so that erasing the identity row erases every copy (issue 11). Sign-ins and
//! failed sign-ins are logged too (the rate limit of [`super::accounts`] reads them back).
//! `actor` is the signed-in account. The table is append-only (database triggers refuse
//! UPDATE and DELETE).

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
    Delete,
    Erase,
    SignIn,
    SignInFailed,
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

    /// Records which fields of `row_id` were set (`Insert`) or changed (`Update`), without
    /// their values: the form used for identifying data. Nothing is logged for no field.
    pub(crate) fn audit_fields(
        &self,
        table: &'static str,
        row_id: &str,
        action: AuditAction,
        fields: &[&str],
    ) -> Result<(), StoreError> {
        if fields.is_empty() && action == AuditAction::Update {
            return Ok(());
        }
        let new = serde_json::json!({ "changed_fields": fields }).to_string();
        self.write_audit(table, row_id, action, None, Some(new))
    }

    /// Records an event with a JSON description (`Erase`, `Delete`, account changes).
    pub(crate) fn audit_event(
        &self,
        table: &'static str,
        row_id: &str,
        action: AuditAction,
        value: &serde_json::Value,
    ) -> Result<(), StoreError> {
        self.write_audit(table, row_id, action, None, Some(value.to_string()))
    }

    fn write_audit(
        &self,
        table: &'static str,
        row_id: &str,
        action: AuditAction,
        old: Option<String>,
        new: Option<String>,
    ) -> Result<(), StoreError> {
        insert_entry(
            &self.tx,
            &self.now,
            &self.actor,
            table,
            row_id,
            action,
            old,
            new,
        )
        .map_err(self.sqlite_error(format!("write audit entry for {table} {row_id}")))
    }
}

/// Appends one entry (for the [`Writer`] and for sign-ins, which happen before a session).
#[allow(clippy::too_many_arguments)]
pub(crate) fn insert_entry(
    conn: &rusqlite::Connection,
    at: &str,
    actor: &str,
    table: &str,
    row_id: &str,
    action: AuditAction,
    old: Option<String>,
    new: Option<String>,
) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO audit_log (id, at, actor, table_name, row_id, action, old_value, new_value)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![
            RowId::new(),
            at,
            actor,
            table,
            row_id,
            sql::enum_text(&action),
            old,
            new
        ],
    )?;
    Ok(())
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

/// What the audit viewer asks for; every field narrows the result (`None`: any).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AuditFilter {
    /// Entries about the patient: its own rows and every row whose logged value names it
    /// (consents, consultations).
    pub patient: Option<RowId>,
    pub account: Option<String>,
    pub table: Option<String>,
    pub action: Option<AuditAction>,
    /// First and last calendar day (UTC), inclusive.
    pub from: Option<chrono::NaiveDate>,
    pub to: Option<chrono::NaiveDate>,
}

impl super::Store {
    /// Audit entries matching `filter`, oldest first (administrator).
    pub fn audit_entries(&self, filter: &AuditFilter) -> Result<Vec<AuditEntry>, StoreError> {
        self.authorize(super::roles::Action::ReadAudit)?;
        let mut clauses = Vec::new();
        let mut values: Vec<Box<dyn rusqlite::ToSql>> = Vec::new();
        if let Some(patient) = filter.patient {
            values.push(Box::new(patient.to_string()));
            let n = values.len();
            clauses.push(format!(
                "(row_id = ?{n} OR instr(coalesce(new_value, ''), ?{n}) > 0 OR instr(coalesce(old_value, ''), ?{n}) > 0)"
            ));
        }
        if let Some(account) = &filter.account {
            values.push(Box::new(account.clone()));
            clauses.push(format!("actor = ?{}", values.len()));
        }
        if let Some(table) = &filter.table {
            values.push(Box::new(table.clone()));
            clauses.push(format!("table_name = ?{}", values.len()));
        }
        if let Some(action) = filter.action {
            values.push(Box::new(sql::enum_text(&action)));
            clauses.push(format!("action = ?{}", values.len()));
        }
        if let Some(from) = filter.from {
            values.push(Box::new(from.to_string()));
            clauses.push(format!("at >= ?{}", values.len()));
        }
        if let Some(to) = filter.to.and_then(|to| to.succ_opt()) {
            values.push(Box::new(to.to_string()));
            clauses.push(format!("at < ?{}", values.len()));
        }
        let condition = if clauses.is_empty() {
            String::new()
        } else {
            format!("WHERE {}", clauses.join(" AND "))
        };
        let read = |source| StoreError::sqlite(&self.path, "read audit log", source);
        let mut statement = self
            .conn
            .prepare(&format!(
                "SELECT seq, id, at, actor, table_name, row_id, action, old_value, new_value FROM audit_log {condition} ORDER BY seq"
            ))
            .map_err(read)?;
        let rows = statement
            .query_map(
                rusqlite::params_from_iter(values.iter().map(|value| value.as_ref())),
                read_entry,
            )
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }
}

impl super::Store {
    /// Records an event of the site that has no row of its own (a backup, the site
    /// passphrase, the settings file) in one autocommitted statement, naming the signed-in
    /// account. Callers check the role of the event's action first.
    pub(crate) fn audit_site_event(
        &self,
        table: &'static str,
        row_id: &str,
        action: AuditAction,
        old: Option<&serde_json::Value>,
        new: &serde_json::Value,
    ) -> Result<(), StoreError> {
        let actor = self
            .session()
            .account_name()
            .unwrap_or(UNCLAIMED_ACTOR)
            .to_owned();
        // An immediate transaction waits for another writer (the busy timeout) where a bare
        // INSERT on a connection that has read may fail at once with "database is locked".
        let insert = || -> rusqlite::Result<()> {
            self.conn.execute_batch("BEGIN IMMEDIATE")?;
            let inserted = insert_entry(
                &self.conn,
                &super::now_text(),
                &actor,
                table,
                row_id,
                action,
                old.map(|value| value.to_string()),
                Some(new.to_string()),
            )
            .and_then(|()| self.conn.execute_batch("COMMIT"));
            if inserted.is_err() {
                let _ = self.conn.execute_batch("ROLLBACK");
            }
            inserted
        };
        insert().map_err(|source| {
            StoreError::sqlite(
                &self.path,
                format!("write audit entry for {table} {row_id}"),
                source,
            )
        })
    }

    /// Records that the site's settings file changed from `old` to `new` (administrator;
    /// the settings hold device names and file paths, no patient data). Nothing is logged
    /// when the two are equal.
    pub fn record_settings_change(
        &self,
        old: &serde_json::Value,
        new: &serde_json::Value,
    ) -> Result<(), StoreError> {
        self.authorize(super::roles::Action::ChangeSettings)?;
        if old == new {
            return Ok(());
        }
        self.audit_site_event(
            "settings",
            "settings.json",
            AuditAction::Update,
            Some(old),
            new,
        )
    }
}

/// The actor recorded for site events of a store without any account yet (scratch stores).
pub const UNCLAIMED_ACTOR: &str = "(no account yet)";

/// The entries as CSV (one row each: seq, at, actor, table, row, action, old and new value
/// as JSON text), for the audit viewer's export.
pub fn write_audit_csv(
    entries: &[AuditEntry],
    output: impl std::io::Write,
) -> Result<(), csv::Error> {
    let mut writer = csv::Writer::from_writer(output);
    writer.write_record([
        "seq",
        "at",
        "actor",
        "table",
        "row_id",
        "action",
        "old_value",
        "new_value",
    ])?;
    for entry in entries {
        let json = |value: &Option<serde_json::Value>| {
            value.as_ref().map(|v| v.to_string()).unwrap_or_default()
        };
        writer.write_record([
            entry.seq.to_string(),
            entry.at.clone(),
            entry.actor.clone(),
            entry.table_name.clone(),
            entry.row_id.clone(),
            sql::enum_text(&entry.action),
            json(&entry.old_value),
            json(&entry.new_value),
        ])?;
    }
    writer.flush()?;
    Ok(())
}

/// The action as stored (`sign_in_failed`, …).
pub fn action_text(action: AuditAction) -> String {
    sql::enum_text(&action)
}
