//! `airway-booth export cohort [--out FILE.csv]`: the research cohort as CSV, one row per
//! consultation, without identifying fields (see `store::export`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;

use crate::store::atomic::{write_atomically, Existing};
use crate::store::export::write_cohort_csv;
use crate::store::{DataDir, Store};

#[derive(Debug, clap::Subcommand)]
pub enum ExportCommand {
    /// Demographics, bedside measurements and scores, IDS, Cormack-Lehane grade and label.
    Cohort {
        /// Write to this file (replaced atomically) instead of standard output.
        #[arg(long, value_name = "FILE.csv")]
        out: Option<PathBuf>,
    },
}

pub fn run(
    command: &ExportCommand,
    data_dir: &DataDir,
    stdout: &mut dyn Write,
) -> anyhow::Result<()> {
    match command {
        ExportCommand::Cohort { out } => {
            let store = Store::open_existing(data_dir)?;
            let export = store.cohort_export()?;
            let not_patient = export
                .sources
                .iter()
                .filter(|source| !source.is_patient_data())
                .count();
            if not_patient > 0 {
                eprintln!(
                    "{not_patient} consultation(s) have demo, synthetic or unrecorded-source captures: see the source column"
                );
            }
            let rows = export.rows;
            if export.patients_without_consent > 0 {
                eprintln!(
                    "left out {} patient(s) whose consent is not given",
                    export.patients_without_consent
                );
            }
            match out {
                None => write_cohort_csv(&rows, stdout)
                    .context("cannot write the cohort to standard output")?,
                Some(path) => {
                    let mut csv = Vec::new();
                    write_cohort_csv(&rows, &mut csv).context("cannot format the cohort as CSV")?;
                    write_atomically(path, &csv, Existing::Replace)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    writeln!(
                        stdout,
                        "exported {} consultation(s) to {}",
                        rows.len(),
                        path.display()
                    )?;
                }
            }
        }
    }
    Ok(())
}
