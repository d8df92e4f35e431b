//! `airway-booth export cohort [--out FILE.csv]`: the research cohort as CSV, one row per
//! consultation, without identifying fields (see `store::export`).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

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
                    write_atomically(path, &csv)?;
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

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over `path`, so
/// a reader (or a crash) never sees a half-written export.
fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let name = path
        .file_name()
        .with_context(|| format!("{} has no file name", path.display()))?;
    let temp = path.with_file_name(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let written = (|| -> std::io::Result<()> {
        let mut file = std::fs::File::create(&temp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&temp, path)
    })();
    if let Err(error) = written {
        let _ = std::fs::remove_file(&temp);
        return Err(error).with_context(|| format!("cannot write {}", path.display()));
    }
    Ok(())
}
