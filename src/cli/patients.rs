//! `airway-booth patients list [--json]`: the enrolled patients, pseudonymously.

use std::io::Write;

use crate::store::{DataDir, Store};

#[derive(Debug, clap::Subcommand)]
pub enum PatientsCommand {
    /// List patients by study id (no name, birth date or record number).
    List {
        /// Print a JSON array instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(
    command: &PatientsCommand,
    data_dir: &DataDir,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    match command {
        PatientsCommand::List { json } => {
            let store = Store::open_existing(data_dir)?;
            let patients = store.list_patients()?;
            if *json {
                writeln!(out, "{}", serde_json::to_string_pretty(&patients)?)?;
                return Ok(());
            }
            writeln!(
                out,
                "{:<13}  {:<6}  {:<7}  {:>13}  created",
                "study id", "sex", "consent", "consultations"
            )?;
            for patient in &patients {
                let sex = match patient.sex {
                    Some(sex) => serde_json::to_value(sex)?
                        .as_str()
                        .unwrap_or("?")
                        .to_owned(),
                    None => "-".to_owned(),
                };
                let consent = if patient.consent_given { "given" } else { "no" };
                writeln!(
                    out,
                    "{:<13}  {:<6}  {:<7}  {:>13}  {}",
                    patient.study_id, sex, consent, patient.consultations, patient.created_at
                )?;
            }
            writeln!(out, "{} patient(s)", patients.len())?;
        }
    }
    Ok(())
}
