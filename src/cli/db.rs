//! `airway-booth db init|check|backup FILE|migrate`: maintenance of the data directory.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};

use crate::store::check::{check, remove_orphans};
use crate::store::{schema, DataDir, Store};

#[derive(Debug, clap::Subcommand)]
pub enum DbCommand {
    /// Create the data directory and its database (an existing one is brought up to date).
    Init,
    /// Verify the database (integrity_check, foreign_key_check) and every media file; exits
    /// non-zero when anything is wrong.
    Check {
        /// Delete orphaned and temporary media files (left by interrupted writes) first.
        #[arg(long)]
        remove_orphans: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Copy the live database to FILE with SQLite's online backup API (safe while the
    /// application is running; copy `media/` separately, its files never change).
    Backup {
        /// Destination file; must not exist yet.
        file: PathBuf,
    },
    /// Apply pending schema migrations and report the schema version.
    Migrate,
}

/// Runs a `db` subcommand on the data directory, printing to `out`.
pub fn run(command: &DbCommand, data_dir: &DataDir, out: &mut dyn Write) -> anyhow::Result<()> {
    match command {
        DbCommand::Init => {
            let store = Store::open(data_dir).with_context(|| format!("cannot initialise {}", data_dir.root().display()))?;
            writeln!(
                out,
                "database {} ready at schema version {}",
                store.database_path().display(),
                store.schema_version()?
            )?;
        }
        DbCommand::Migrate => {
            let store = Store::open_existing(data_dir)?;
            let report = store.migration_report();
            if report.applied.is_empty() {
                writeln!(out, "schema version {} is current; nothing to migrate", report.to_version)?;
            } else {
                writeln!(
                    out,
                    "migrated {} from schema version {} to {} ({})",
                    store.database_path().display(),
                    report.from_version,
                    report.to_version,
                    report.applied.join(", ")
                )?;
            }
            debug_assert_eq!(report.to_version, schema::latest_version());
        }
        DbCommand::Check { remove_orphans: remove, json } => {
            let mut store = Store::open_existing(data_dir)?;
            if *remove {
                for path in remove_orphans(&mut store)? {
                    writeln!(out, "removed {}", path.display())?;
                }
            }
            let report = check(&store)?;
            if *json {
                writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
            } else {
                writeln!(out, "{report}")?;
            }
            if !report.is_ok() {
                bail!("db check found problems in {}", data_dir.root().display());
            }
        }
        DbCommand::Backup { file } => {
            let store = Store::open_existing(data_dir)?;
            let report = store.backup_to(file)?;
            writeln!(
                out,
                "backed up {} to {} (schema version {}, {} pages, {} bytes, integrity ok)",
                store.database_path().display(),
                report.path.display(),
                report.schema_version,
                report.pages,
                report.bytes
            )?;
        }
    }
    Ok(())
}
