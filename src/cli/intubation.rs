//! The ground truth from the command line, for sites that collect outcomes elsewhere:
//! `intubation record|import|show` and `worklist ground-truth`. Output is pseudonymous
//! (study ids, never names); the Ground truth screen is where names are shown.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use chrono::NaiveDate;
use serde::Serialize;

use crate::domain::intubation::field;
use crate::domain::intubation_csv;
use crate::domain::{GroundTruth, IntubationRecord};
use crate::store::intubations::IntubationVersion;
use crate::store::worklist::{GroundTruthRow, WorklistFilter};
use crate::store::{DataDir, RowId, Store};

use super::output::read_limited;

/// A record's JSON is a few hundred bytes; a CSV of a site's whole history a few megabytes.
const MAX_JSON_BYTES: u64 = 1 << 20;
const MAX_CSV_BYTES: u64 = 256 << 20;

#[derive(Debug, clap::Subcommand)]
pub enum IntubationCommand {
    /// Enter a consultation's intubation record from a JSON file (the record's JSON as
    /// `domain::intubation` defines it); a second record is a correction and needs --reason.
    Record {
        /// A consultation id, or a patient's study id (AB-…) for their latest consultation.
        consultation: String,
        #[arg(long = "from", value_name = "FILE.json")]
        from: PathBuf,
        /// Why this record corrects the one already entered.
        #[arg(long, value_name = "TEXT")]
        reason: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Enter one intubation per CSV row (columns: docs/intubation-import.md), all or nothing.
    Import {
        #[arg(value_name = "FILE.csv")]
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// The current record, its IDS, degree and label, and every version.
    Show {
        /// A consultation id, or a patient's study id (AB-…) for their latest consultation.
        consultation: String,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, clap::Subcommand)]
pub enum WorklistCommand {
    /// Consultations with captures and no intubation record yet, oldest visit first.
    GroundTruth {
        /// Visits on or after this date (YYYY-MM-DD).
        #[arg(long, value_name = "DATE")]
        from: Option<NaiveDate>,
        /// Visits on or before this date (YYYY-MM-DD).
        #[arg(long, value_name = "DATE")]
        to: Option<NaiveDate>,
        /// Consultations run by this operator.
        #[arg(long)]
        operator: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(
    command: &IntubationCommand,
    data_dir: &DataDir,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let mut store = Store::open_existing(data_dir)?;
    match command {
        IntubationCommand::Record {
            consultation,
            from,
            reason,
            json,
        } => {
            let consultation_id = store.find_consultation(consultation, None)?;
            let bytes = read_limited(from, MAX_JSON_BYTES)?;
            let record: IntubationRecord = serde_json::from_slice(&bytes)
                .with_context(|| format!("{} is not an intubation record", from.display()))?;
            let actor = super::actor(&store);
            let (id, version) = match reason {
                Some(reason) => store.correct_intubation(&actor, consultation_id, &record, reason),
                None => store.record_intubation(&actor, consultation_id, &record),
            }
            .map_err(|error| match error {
                crate::store::StoreError::Invalid { field, reason }
                    if field.starts_with("Reason") =>
                {
                    anyhow::anyhow!("{reason} (give it with --reason TEXT)")
                }
                other => other.into(),
            })?;
            let truth = record.ground_truth();
            if *json {
                #[derive(Serialize)]
                struct Recorded<'a> {
                    consultation_id: RowId,
                    record_id: RowId,
                    version: u32,
                    ground_truth: &'a GroundTruth,
                }
                serde_json::to_writer_pretty(
                    &mut *out,
                    &Recorded {
                        consultation_id,
                        record_id: id,
                        version,
                        ground_truth: &truth,
                    },
                )?;
                writeln!(out)?;
            } else {
                writeln!(
                    out,
                    "recorded version {version} of the intubation record of consultation {consultation_id}"
                )?;
                write_ground_truth(out, &truth)?;
            }
        }
        IntubationCommand::Import { file, json } => {
            let bytes = read_limited(file, MAX_CSV_BYTES)?;
            let rows = intubation_csv::parse(&bytes)
                .with_context(|| format!("cannot import {}", file.display()))?;
            let imported = store
                .import_intubations(&super::actor(&store), &rows)
                .with_context(|| format!("cannot import {}", file.display()))?;
            if *json {
                serde_json::to_writer_pretty(&mut *out, &imported)?;
                writeln!(out)?;
            } else {
                let corrections = imported.iter().filter(|row| row.version > 1).count();
                writeln!(
                    out,
                    "imported {} intubation record(s) from {} ({corrections} correction(s))",
                    imported.len(),
                    file.display()
                )?;
            }
        }
        IntubationCommand::Show { consultation, json } => {
            let consultation_id = store.find_consultation(consultation, None)?;
            let history = store.intubation_history(consultation_id)?;
            show(out, consultation_id, &history, *json)?;
        }
    }
    Ok(())
}

/// One version with what it computes to.
#[derive(Serialize)]
struct VersionView<'a> {
    #[serde(flatten)]
    version: &'a IntubationVersion,
    ground_truth: GroundTruth,
}

fn show(
    out: &mut dyn Write,
    consultation_id: RowId,
    history: &[IntubationVersion],
    json: bool,
) -> anyhow::Result<()> {
    if json {
        #[derive(Serialize)]
        struct Shown<'a> {
            consultation_id: RowId,
            current: Option<VersionView<'a>>,
            history: Vec<VersionView<'a>>,
        }
        fn view(version: &IntubationVersion) -> VersionView<'_> {
            VersionView {
                version,
                ground_truth: version.record.ground_truth(),
            }
        }
        serde_json::to_writer_pretty(
            &mut *out,
            &Shown {
                consultation_id,
                current: history.last().map(view),
                history: history.iter().map(view).collect(),
            },
        )?;
        writeln!(out)?;
        return Ok(());
    }
    let Some(current) = history.last() else {
        writeln!(
            out,
            "consultation {consultation_id} has no intubation record yet"
        )?;
        return Ok(());
    };
    writeln!(
        out,
        "consultation {consultation_id}: intubation record version {} of {}, entered {} by {}",
        current.version,
        history.len(),
        current.recorded_at,
        current.recorded_by
    )?;
    write_ground_truth(out, &current.record.ground_truth())?;
    writeln!(out, "versions:")?;
    for version in history {
        let truth = version.record.ground_truth();
        writeln!(
            out,
            "  v{}  {}  {}  IDS {}  {}{}",
            version.version,
            version.recorded_at,
            version.recorded_by,
            truth.ids.map_or("-".to_string(), |ids| ids.to_string()),
            truth.label.title(),
            version
                .correction_reason
                .as_deref()
                .map(|reason| format!("  reason: {reason}"))
                .unwrap_or_default()
        )?;
    }
    Ok(())
}

/// IDS, degree (Table 2.2), label (4.3.3) and what is missing, in the form's words.
fn write_ground_truth(out: &mut dyn Write, truth: &GroundTruth) -> anyhow::Result<()> {
    match (truth.ids, truth.degree) {
        (Some(ids), Some(degree)) => writeln!(out, "IDS {ids}: {}", degree.title())?,
        _ => writeln!(
            out,
            "IDS not computable: {}",
            field::needs(&truth.ids_missing)
        )?,
    }
    write!(out, "label {} ({})", truth.label.title(), truth.rule)?;
    if truth.label_missing.is_empty() {
        writeln!(out)?;
    } else {
        writeln!(out, "; {}", field::needs(&truth.label_missing))?;
    }
    Ok(())
}

pub fn run_worklist(
    command: &WorklistCommand,
    data_dir: &DataDir,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let store = Store::open_existing(data_dir)?;
    match command {
        WorklistCommand::GroundTruth {
            from,
            to,
            operator,
            json,
        } => {
            let filter = WorklistFilter {
                from: *from,
                to: *to,
                operator: operator.clone(),
                patient: None,
            };
            let rows = store.ground_truth_worklist(&filter)?;
            if *json {
                serde_json::to_writer_pretty(&mut *out, &rows)?;
                writeln!(out)?;
                return Ok(());
            }
            write_worklist(out, &rows)?;
        }
    }
    Ok(())
}

fn write_worklist(out: &mut dyn Write, rows: &[GroundTruthRow]) -> anyhow::Result<()> {
    writeln!(
        out,
        "{:<10}  {:<13}  {:<36}  {:>8}  operator",
        "visit", "study id", "consultation", "captures"
    )?;
    for row in rows {
        writeln!(
            out,
            "{:<10}  {:<13}  {:<36}  {:>8}  {}",
            row.visit_date, row.study_id, row.consultation_id, row.captures, row.operator
        )?;
    }
    writeln!(out, "{} consultation(s) awaiting ground truth", rows.len())?;
    Ok(())
}
