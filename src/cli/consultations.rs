//! `airway-booth consultations add STUDY_ID [--date D] [--from FILE.json]`: records a
//! preoperative visit headless and prints its consultation id.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use chrono::NaiveDate;

use crate::domain::{Consultation, StudyId};
use crate::store::{DataDir, Store};

use super::output::read_limited;

#[derive(Debug, clap::Subcommand)]
pub enum ConsultationsCommand {
    /// Record a consultation of the patient with this study id; prints the consultation id.
    Add {
        study_id: String,
        /// Visit date (YYYY-MM-DD) [default: the JSON's visit_date, or today].
        #[arg(long, value_name = "DATE")]
        date: Option<NaiveDate>,
        /// The consultation as JSON (`domain::Consultation`: operator, demographics,
        /// `assessment` with history and bedside measurements); missing `visit_date` and
        /// `operator` come from --date and the acting user.
        #[arg(long = "from", value_name = "FILE.json")]
        from: Option<PathBuf>,
        /// Print {"consultation_id"} as JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(
    command: &ConsultationsCommand,
    data_dir: &DataDir,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    match command {
        ConsultationsCommand::Add {
            study_id,
            date,
            from,
            json,
        } => {
            let mut store = Store::open_existing(data_dir)?;
            let study_id = StudyId::parse(study_id)?;
            let patient = store
                .patient_by_study_id(&study_id)?
                .with_context(|| format!("no patient has study id {study_id}"))?;
            let mut value = match from {
                Some(path) => {
                    serde_json::from_slice::<serde_json::Value>(&read_limited(path, 1 << 20)?)
                        .with_context(|| format!("{} is not JSON", path.display()))?
                }
                None => serde_json::json!({}),
            };
            let actor = super::actor(&store);
            let object = value
                .as_object_mut()
                .context("the consultation JSON must be an object")?;
            if let Some(date) = date {
                object.insert("visit_date".into(), date.to_string().into());
            }
            let today = chrono::Local::now().date_naive();
            object
                .entry("visit_date")
                .or_insert_with(|| today.to_string().into());
            object
                .entry("operator")
                .or_insert_with(|| actor.clone().into());
            object
                .entry("assessment")
                .or_insert_with(|| serde_json::json!({}));
            let consultation: Consultation = serde_json::from_value(value).with_context(|| {
                format!(
                    "{} is not a consultation",
                    from.as_ref()
                        .map_or("the consultation".into(), |p| p.display().to_string())
                )
            })?;
            let id = store.add_consultation(&actor, patient.id, &consultation)?;
            if *json {
                let value = serde_json::json!({ "consultation_id": id });
                writeln!(out, "{}", serde_json::to_string_pretty(&value)?)?;
            } else {
                writeln!(out, "{id}")?;
            }
        }
    }
    Ok(())
}
