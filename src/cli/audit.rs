//! `airway-booth audit [--patient STUDY_ID] [--account NAME] [--table T] [--action A]
//! [--from DATE] [--to DATE] [--csv FILE]`: the audit viewer of the command line
//! (administrator).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;

use crate::domain::StudyId;
use crate::store::audit::{write_audit_csv, AuditAction, AuditFilter};
use crate::store::{DataDir, Store};

#[derive(Debug, clap::Args)]
pub struct AuditArgs {
    /// Entries about this patient (study id).
    #[arg(long, value_name = "STUDY_ID")]
    pub patient: Option<String>,
    /// Entries written by this account.
    #[arg(long)]
    pub account: Option<String>,
    /// Entries about this table, e.g. consultations.
    #[arg(long)]
    pub table: Option<String>,
    /// insert, update, delete, erase, sign_in or sign_in_failed.
    #[arg(long)]
    pub action: Option<String>,
    /// First day, YYYY-MM-DD (UTC).
    #[arg(long)]
    pub from: Option<chrono::NaiveDate>,
    /// Last day, YYYY-MM-DD (UTC).
    #[arg(long)]
    pub to: Option<chrono::NaiveDate>,
    /// Write the entries as CSV to FILE instead of printing them.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
}

pub fn run(args: &AuditArgs, data_dir: &DataDir, out: &mut dyn Write) -> anyhow::Result<()> {
    let store = Store::open_existing(data_dir)?;
    let patient = match &args.patient {
        Some(text) => {
            let study_id = StudyId::parse(text)
                .map_err(|error| anyhow::anyhow!("--patient {text:?}: {error}"))?;
            // The administrator may read identities; the lookup only needs the row id.
            let record = store
                .patient_by_study_id(&study_id)?
                .with_context(|| format!("no patient {study_id}"))?;
            Some(record.id)
        }
        None => None,
    };
    let action = match &args.action {
        Some(text) => Some(
            serde_json::from_value::<AuditAction>(serde_json::Value::String(text.clone()))
                .map_err(|_| anyhow::anyhow!("--action {text:?}: expected insert, update, delete, erase, sign_in or sign_in_failed"))?,
        ),
        None => None,
    };
    let entries = store.audit_entries(&AuditFilter {
        patient,
        account: args.account.clone(),
        table: args.table.clone(),
        action,
        from: args.from,
        to: args.to,
    })?;
    match &args.csv {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            write_audit_csv(&entries, file)
                .with_context(|| format!("cannot write {}", path.display()))?;
            writeln!(
                out,
                "{} entries written to {}",
                entries.len(),
                path.display()
            )?;
        }
        None => {
            for entry in &entries {
                writeln!(
                    out,
                    "{:>6}  {}  {:<16}  {:<14} {:<20}  {}",
                    entry.seq,
                    entry.at,
                    entry.actor,
                    crate::store::audit::action_text(entry.action),
                    entry.table_name,
                    entry.row_id
                )?;
            }
            writeln!(out, "{} entries", entries.len())?;
        }
    }
    Ok(())
}
