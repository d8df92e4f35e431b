//! `airway-booth train difficulty|mallampati` and `airway-booth predict CONSULTATION`: the
//! thesis pipeline run on this site's stored cohort (`predict::service`), and one
//! consultation's prediction with the features it rests on.

use std::io::Write;

use anyhow::Context;

use crate::domain::StudyId;
use crate::predict::cohort::Scenario;
use crate::predict::protocol::ThresholdMethod;
use crate::predict::service::{
    self, PredictionAvailability, TrainRequest, TrainStage, TrainingData,
};
use crate::store::{DataDir, RowId, Store};

#[derive(Debug, clap::Subcommand)]
pub enum TrainCommand {
    /// Evaluate (R stratified 80/20 partitions) and train the difficult-intubation forest on
    /// the stored consultations with ground truth, and register the model.
    Difficulty(TrainDifficultyArgs),
    /// Train the Mallampati classifier (thesis chapter 3) on the stored tongue-out captures
    /// with a Mallampati class, evaluated leave-one-subject-out, and register it.
    Mallampati(TrainMallampatiArgs),
}

#[derive(Debug, clap::Args)]
pub struct TrainDifficultyArgs {
    /// Train on synthetic demo landmark shapes instead of the stored cohort (the model and its
    /// predictions say "DEMO — synthetic data, not for clinical use").
    #[arg(long)]
    pub demo: bool,
    #[arg(long, value_enum, default_value = "real-world")]
    pub scenario: Scenario,
    /// Number of random partitions R of the evaluation.
    #[arg(long, default_value_t = 100)]
    pub partitions: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How the decision threshold is chosen (thesis 4.3.3).
    #[arg(long, value_enum, default_value = "class-imbalance")]
    pub threshold: ThresholdMethod,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct TrainMallampatiArgs {
    /// Features kept per pair of classes after recursive feature elimination.
    #[arg(long, default_value_t = 33)]
    pub selected: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct PredictArgs {
    /// A consultation id, or a patient's study id (AB-…) for their latest consultation.
    pub consultation: String,
    /// Store the prediction in the database (with its features and explanation).
    #[arg(long)]
    pub record: bool,
    #[arg(long)]
    pub json: bool,
}

/// A consultation id as given, or the latest consultation of the patient with that study id.
fn resolve_consultation(store: &Store, given: &str) -> anyhow::Result<RowId> {
    if let Ok(id) = given.parse::<RowId>() {
        return Ok(id);
    }
    let study_id = StudyId::parse(given).map_err(|_| {
        anyhow::anyhow!("`{given}` is neither a consultation id nor a study id (AB-…)")
    })?;
    let patient = store
        .patient_by_study_id(&study_id)?
        .with_context(|| format!("no patient has study id {given}"))?;
    store
        .consultations_of(patient.id)?
        .last()
        .map(|c| c.id)
        .with_context(|| format!("patient {given} has no consultation yet"))
}

pub fn run(command: &TrainCommand, data_dir: &DataDir, out: &mut dyn Write) -> anyhow::Result<()> {
    let mut store = Store::open(data_dir)?;
    match command {
        TrainCommand::Difficulty(args) => train_difficulty(&mut store, args, out),
        TrainCommand::Mallampati(args) => {
            let actor = super::actor(&store);
            let trained = service::train_mallampati(&mut store, &actor, args.selected, args.seed)?;
            if args.json {
                serde_json::to_writer_pretty(&mut *out, &trained.summary)?;
                writeln!(out)?;
            } else {
                let s = &trained.summary;
                writeln!(
                    out,
                    "Mallampati classifier v{} ({}) registered: {} samples of {} subjects, classes 1–4: {:?}",
                    trained.version, trained.model_id, s.samples, s.subjects, s.class_counts
                )?;
                writeln!(
                    out,
                    "leave-one-subject-out accuracy {:.1}% ({} tied votes; {:.1}% without them)",
                    100.0 * s.loso.accuracy,
                    s.loso.ties,
                    100.0 * s.loso.accuracy_without_ties
                )?;
            }
            Ok(())
        }
    }
}

fn train_difficulty(
    store: &mut Store,
    args: &TrainDifficultyArgs,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let request = TrainRequest {
        data: if args.demo {
            TrainingData::Demo { seed: args.seed }
        } else {
            TrainingData::StoredCohort
        },
        scenario: args.scenario,
        partitions: args.partitions,
        seed: args.seed,
        threshold: args.threshold,
    };
    let mut last_reported = usize::MAX;
    let actor = super::actor(store);
    let trained = service::train_difficulty(store, &actor, &request, &mut |p| {
        if let TrainStage::Evaluating { done, total } = p.stage {
            if done * 10 / total.max(1) != last_reported {
                last_reported = done * 10 / total.max(1);
                eprintln!("evaluating: partition {done} of {total}");
            }
        }
        true
    })?;
    if args.json {
        serde_json::to_writer_pretty(
            &mut *out,
            &serde_json::json!({
                "model_id": trained.model_id,
                "version": trained.version,
                "banner": trained.model.banner,
                "feature_set": trained.model.scheme,
                "features": trained.model.features,
                "training": trained.model.training,
                "threshold": trained.model.threshold,
                "evaluation": trained.report,
                "excluded": trained.excluded.iter().map(|(reason, count)| serde_json::json!({"reason": reason, "count": count})).collect::<Vec<_>>(),
            }),
        )?;
        writeln!(out)?;
        return Ok(());
    }
    let model = &trained.model;
    if let Some(banner) = &model.banner {
        writeln!(out, "{banner}")?;
    }
    let r = &trained.report;
    writeln!(
        out,
        "difficulty model v{} ({}) registered: feature set {}, {} patients ({} difficult, {} controls), {} features selected",
        trained.version,
        trained.model_id,
        model.scheme,
        model.training.patients,
        model.training.difficult,
        model.training.controls,
        model.features.len()
    )?;
    for (reason, count) in &trained.excluded {
        writeln!(out, "left out {count} consultation(s): {reason}")?;
    }
    writeln!(
        out,
        "{} partitions: AUC {:.3} (95% CI {:.3}–{:.3})",
        r.partitions.len(),
        r.auc.mean,
        r.auc.ci95[0],
        r.auc.ci95[1]
    )?;
    for m in &r.methods {
        writeln!(
            out,
            "  {:<18} threshold {:.3}  sensitivity {:.1}%  specificity {:.1}%",
            m.method.as_str(),
            m.threshold.mean,
            100.0 * m.sensitivity.mean,
            100.0 * m.specificity.mean
        )?;
    }
    writeln!(
        out,
        "decision threshold ({}): {:.3}",
        model.threshold.method.as_str(),
        model.threshold.value
    )?;
    Ok(())
}

pub fn run_predict(
    args: &PredictArgs,
    data_dir: &DataDir,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let mut store = Store::open_existing(data_dir)?;
    if args.record {
        // Refused before the prediction is computed, not only when there is one to store.
        store.authorize(crate::store::Action::Predict)?;
    }
    let consultation = resolve_consultation(&store, &args.consultation)?;
    let availability = service::predict_consultation(&store, consultation)
        .with_context(|| format!("cannot predict consultation {consultation}"))?;
    let recorded = match (&availability, args.record) {
        (PredictionAvailability::Ready(prediction), true) => {
            let actor = super::actor(&store);
            Some(service::record_prediction(&mut store, &actor, prediction)?)
        }
        _ => None,
    };
    if args.json {
        serde_json::to_writer_pretty(
            &mut *out,
            &serde_json::json!({ "prediction": availability, "recorded_as": recorded }),
        )?;
        writeln!(out)?;
        return Ok(());
    }
    match availability {
        PredictionAvailability::NoModel => writeln!(
            out,
            "no difficulty model is registered: train one with `airway-booth train difficulty`; there is no prediction"
        )?,
        PredictionAvailability::MissingInputs {
            model_version,
            missing,
        } => {
            writeln!(
                out,
                "difficulty model v{model_version} needs features this consultation does not have yet:"
            )?;
            for m in missing {
                writeln!(out, "  {}: {}", m.name, m.reason)?;
            }
        }
        PredictionAvailability::Ready(p) => {
            if let Some(banner) = &p.banner {
                writeln!(out, "{banner}")?;
            }
            if let Some(warning) = p.capture_source.warning() {
                writeln!(out, "{warning}")?;
            }
            writeln!(
                out,
                "P(difficult intubation) = {:.3}: {} at the {} threshold {:.3} (model v{}, feature set {})",
                p.prediction.probability_difficult,
                if p.prediction.difficult { "DIFFICULT" } else { "not difficult" },
                p.prediction.threshold.method.as_str(),
                p.prediction.threshold.value,
                p.model_version,
                p.feature_set.as_str()
            )?;
            writeln!(out, "features that moved the decision most:")?;
            for c in p.contributions.iter().take(5) {
                writeln!(out, "  {:<40} {:>9.4}  {:+.3}", c.feature, c.value, c.effect)?;
            }
            for score in p.bedside.all() {
                writeln!(out, "  {}", score)?;
            }
            if let Some(id) = recorded {
                writeln!(out, "recorded as prediction {id}")?;
            }
        }
    }
    Ok(())
}
