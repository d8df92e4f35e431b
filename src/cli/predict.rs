//! `airway-booth evaluate`, `airway-booth demo-cohort` and `airway-booth bench predict`: the
//! thesis evaluation protocol (4.3.3–4.4) on a features CSV, the synthetic demo cohort, and the
//! forest's timing figures.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;

use crate::predict::bench::{self, BenchSettings};
use crate::predict::cohort::{Cohort, Scenario};
use crate::predict::demo::DemoCohortSpec;
use crate::predict::forest::ImportanceMeasure;
use crate::predict::mallampati;
use crate::predict::protocol::{
    evaluate, EvaluationReport, PartitionExport, ProtocolConfig, ScenarioReport,
};
use crate::predict::roc::Summary;

#[derive(Debug, clap::Subcommand)]
pub enum PredictCommand {
    /// Run the thesis' evaluation protocol (R stratified 80/20 partitions, feature selection and
    /// hyper-parameters by 4-fold CV, three threshold methods) on a features CSV.
    Evaluate(EvaluateArgs),
    /// Write a synthetic, seeded cohort with the thesis' class proportions and a known signal
    /// (DEMO — synthetic data, not for clinical use).
    DemoCohort(DemoCohortArgs),
    /// Leave-one-subject-out evaluation of the Mallampati classifier (thesis chapter 3) on a
    /// CSV of oral-cavity feature vectors.
    EvaluateMallampati(EvaluateMallampatiArgs),
}

#[derive(Debug, clap::Args)]
pub struct EvaluateMallampatiArgs {
    /// CSV: a subject column, a class column (1–4) and numeric feature columns.
    #[arg(long)]
    pub features: PathBuf,
    #[arg(long, default_value = "subject")]
    pub subject: String,
    #[arg(long, default_value = "mallampati")]
    pub class: String,
    /// Features kept per pair of classes after recursive feature elimination.
    #[arg(long, default_value_t = 33)]
    pub selected: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// Features CSV: one row per patient, an identifier column, a label column
    /// (easy/intermediate/difficult) and numeric feature columns.
    #[arg(long)]
    pub cohort: PathBuf,
    /// Name of the label column.
    #[arg(long)]
    pub label: String,
    /// Name of the patient identifier column.
    #[arg(long, default_value = "id")]
    pub id: String,
    /// Number of random partitions R.
    #[arg(long, default_value_t = 100)]
    pub splits: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Only this scenario (default: both).
    #[arg(long, value_enum)]
    pub scenario: Option<Scenario>,
    /// Trees per forest.
    #[arg(long, default_value_t = 100)]
    pub trees: usize,
    /// Threads growing each forest (results do not depend on it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Error measure of the permutation-importance ranking (misclassification is the thesis'
    /// wording; balanced-error weighs both classes equally, see the library documentation).
    #[arg(long, value_enum, default_value = "balanced-error")]
    pub importance: ImportanceMeasure,
    /// Print the full results (per partition, mean ROC) as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the partitions (patient ids, selected features, features per split) as JSON for
    /// tests/data/predict/compare_sklearn.py.
    #[arg(long)]
    pub export_partitions: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct DemoCohortArgs {
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 966)]
    pub patients: usize,
    /// Features whose mean differs between classes.
    #[arg(long, default_value_t = 6)]
    pub informative: usize,
    /// Features independent of the class.
    #[arg(long, default_value_t = 34)]
    pub noise: usize,
    /// Mean shift of each informative feature from easy to difficult, in standard deviations.
    #[arg(long, default_value_t = 0.5)]
    pub effect_size: f64,
}

#[derive(Debug, clap::Args)]
pub struct BenchPredictArgs {
    #[arg(long, default_value_t = 966)]
    pub patients: usize,
    #[arg(long, default_value_t = 40)]
    pub features: usize,
    #[arg(long, default_value_t = 100)]
    pub trees: usize,
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    #[arg(long, default_value_t = 5)]
    pub repetitions: usize,
    /// Also time one whole training pipeline with the thesis' grid.
    #[arg(long)]
    pub pipeline: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

pub fn run(command: PredictCommand) -> anyhow::Result<()> {
    match command {
        PredictCommand::Evaluate(args) => run_evaluate(args),
        PredictCommand::DemoCohort(args) => run_demo_cohort(args),
        PredictCommand::EvaluateMallampati(args) => run_evaluate_mallampati(args),
    }
}

fn run_evaluate(args: EvaluateArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let cohort = Cohort::read(&args.cohort, &args.id, &args.label)?;
    let config = ProtocolConfig {
        partitions: args.splits,
        seed: args.seed,
        n_trees: args.trees,
        n_threads: args.threads,
        importance: args.importance,
        ..Default::default()
    };
    let scenarios: Vec<Scenario> = match args.scenario {
        Some(s) => vec![s],
        None => Scenario::BOTH.to_vec(),
    };
    let mut stderr = std::io::stderr();
    // The protocol also calls back between forests (so it can be cancelled); print each
    // partition count once.
    let mut shown = None;
    let report = evaluate(&cohort, &config, &scenarios, &mut |p| {
        if shown == Some((p.scenario, p.partitions_done)) {
            return true;
        }
        shown = Some((p.scenario, p.partitions_done));
        let _ = write!(
            stderr,
            "\r{}: partition {}/{}",
            p.scenario.as_str(),
            p.partitions_done,
            p.partitions_total
        );
        if p.partitions_done == p.partitions_total {
            let _ = writeln!(stderr);
        }
        true
    })
    .with_context(|| format!("evaluating {}", args.cohort.display()))?;
    if let Some(path) = &args.export_partitions {
        let export = serde_json::to_string(&PartitionExport::new(&report, &cohort))?;
        std::fs::write(path, export)
            .with_context(|| format!("writing partitions to {}", path.display()))?;
    }
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        write!(stdout, "{}", format_report(&report))?;
    }
    Ok(())
}

fn percent(summary: &Summary) -> String {
    format!(
        "{:5.1} [{:5.1}, {:5.1}]",
        100.0 * summary.mean,
        100.0 * summary.ci95[0],
        100.0 * summary.ci95[1]
    )
}

/// The readable table: per scenario the layout of thesis Tables 4.2–4.3.
pub fn format_report(report: &EvaluationReport) -> String {
    let mut out = String::new();
    if let Some(banner) = &report.banner {
        let _ = writeln!(out, "*** {banner} ***");
    }
    let [easy, intermediate, difficult] = report.label_counts;
    let c = &report.config;
    let _ = writeln!(
        out,
        "cohort {}: {} patients ({easy} easy, {intermediate} intermediate, {difficult} difficult), {} features",
        report.cohort, report.patients, report.features
    );
    let _ = writeln!(
        out,
        "protocol: {} stratified {:.0}/{:.0} partitions, seed {}, {}-fold CV, k {}–{} by {}, features per split {:?} × √k, {} trees, importance by {:?}",
        c.partitions,
        100.0 * (1.0 - c.test_fraction),
        100.0 * c.test_fraction,
        c.seed,
        c.cv_folds,
        c.k_grid.start,
        c.k_grid.stop,
        c.k_grid.step,
        c.max_features_factors,
        c.n_trees,
        c.importance
    );
    for scenario in &report.scenarios {
        format_scenario(&mut out, scenario);
    }
    if let Some(banner) = &report.banner {
        let _ = writeln!(out, "\n*** {banner} ***");
    }
    out
}

fn format_scenario(out: &mut String, s: &ScenarioReport) {
    let title = match s.scenario {
        Scenario::EasyVsDifficult => "Easy vs difficult (thesis 4.4.2)",
        Scenario::RealWorld => "Real-world: easy+intermediate vs difficult (thesis 4.4.3)",
    };
    let _ = writeln!(out, "\n{title}");
    let _ = writeln!(
        out,
        "{} patients ({} control, {} difficult); per partition train {}+{}, test {}+{}",
        s.positives + s.negatives,
        s.negatives,
        s.positives,
        s.train_counts[0],
        s.train_counts[1],
        s.test_counts[0],
        s.test_counts[1]
    );
    let _ = writeln!(
        out,
        "AUC {:.3} [95% CI {:.3}, {:.3}] (single-partition spread {:.3}–{:.3})",
        s.auc.mean, s.auc.ci95[0], s.auc.ci95[1], s.auc.spread95[0], s.auc.spread95[1]
    );
    let _ = writeln!(
        out,
        "{:<20} {:>9}  {:<22} {:<22}",
        "threshold method", "threshold", "Sens. [95% CI]", "Spec. [95% CI]"
    );
    for m in &s.methods {
        let _ = writeln!(
            out,
            "{:<20} {:>9.3}  {:<22} {:<22}",
            m.method.as_str(),
            m.threshold.mean,
            percent(&m.sensitivity),
            percent(&m.specificity)
        );
    }
    let at = |fpr: f64| {
        s.mean_roc
            .iter()
            .min_by(|a, b| (a.0 - fpr).abs().total_cmp(&(b.0 - fpr).abs()))
            .map_or(f64::NAN, |p| p.1)
    };
    let _ = writeln!(
        out,
        "mean ROC: TPR {:.2} at FPR 0.1, {:.2} at 0.2, {:.2} at 0.3, {:.2} at 0.5",
        at(0.1),
        at(0.2),
        at(0.3),
        at(0.5)
    );
    let n = s.partitions.len();
    let top: Vec<String> = s
        .selection
        .iter()
        .take(8)
        .map(|c| {
            format!(
                "{} ({}/{n}, mean rank {:.1})",
                c.feature,
                c.partitions,
                c.mean_rank.unwrap_or(f64::NAN)
            )
        })
        .collect();
    let _ = writeln!(out, "most selected features: {}", top.join(", "));
    let final_stage: f64 = s.partitions.iter().map(|p| p.final_stage_seconds).sum();
    let _ = writeln!(
        out,
        "time {:.1} s ({:.2} s per partition; final forest fit + test scoring {:.3} s in total)",
        s.seconds,
        s.seconds / n.max(1) as f64,
        final_stage
    );
}

fn run_demo_cohort(args: DemoCohortArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let spec = DemoCohortSpec {
        patients: args.patients,
        informative: args.informative,
        noise: args.noise,
        effect_size: args.effect_size,
        seed: args.seed,
        ..Default::default()
    };
    let demo = spec.generate()?;
    std::fs::write(&args.out, demo.to_csv())
        .with_context(|| format!("writing {}", args.out.display()))?;
    writeln!(
        stdout,
        "wrote {} — {}",
        args.out.display(),
        crate::predict::cohort::DEMO_BANNER
    )?;
    for scenario in Scenario::BOTH {
        writeln!(
            stdout,
            "best achievable AUC {}: {:.4} (one informative feature alone: {:.4})",
            scenario.as_str(),
            spec.bayes_auc(scenario),
            spec.single_feature_auc(scenario)
        )?;
    }
    Ok(())
}

fn run_evaluate_mallampati(args: EvaluateMallampatiArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let samples = mallampati::read_samples(&args.features, &args.subject, &args.class)?;
    let config = mallampati::MallampatiConfig {
        selected_features: args.selected,
        seed: args.seed,
        ..Default::default()
    };
    let report = mallampati::leave_one_subject_out(&samples, &config)
        .with_context(|| format!("evaluating {}", args.features.display()))?;
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    writeln!(
        stdout,
        "leave-one-subject-out, {} samples, {} features kept per pair",
        samples.len(),
        args.selected
    )?;
    writeln!(stdout, "true \\ predicted      1     2     3     4")?;
    for (class, row) in report.confusion.iter().enumerate() {
        writeln!(
            stdout,
            "{:>16} {:5} {:5} {:5} {:5}",
            class + 1,
            row[0],
            row[1],
            row[2],
            row[3]
        )?;
    }
    writeln!(
        stdout,
        "accuracy {:.3} ({} tied votes broken by probability); without the tied samples {:.3}",
        report.accuracy, report.ties, report.accuracy_without_ties
    )?;
    Ok(())
}

/// `airway-booth bench predict`.
pub fn run_bench(args: BenchPredictArgs) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    let figures = bench::run(&BenchSettings {
        patients: args.patients,
        features: args.features,
        n_trees: args.trees,
        n_threads: args.threads,
        repetitions: args.repetitions,
        pipeline: args.pipeline,
        seed: args.seed,
    })?;
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&figures)?)?;
        return Ok(());
    }
    let s = &figures.settings;
    writeln!(
            stdout,
        "random forest, {} trees, entropy, {} of {} features per split, {} training patients (demo cohort)",
        s.n_trees, figures.max_features, s.features, figures.training_patients
    )?;
    writeln!(
        stdout,
        "fit, 1 thread:            {:8.2} ms (median of {})",
        figures.fit_ms_one_thread, s.repetitions
    )?;
    writeln!(
        stdout,
        "fit, {} threads:           {:8.2} ms",
        s.n_threads, figures.fit_ms_threads
    )?;
    writeln!(
        stdout,
        "predict test set:         {:8.2} ms",
        figures.predict_ms
    )?;
    writeln!(
        stdout,
        "permutation importance:   {:8.2} ms",
        figures.permutation_importance_ms
    )?;
    writeln!(
        stdout,
        "mean nodes per tree:      {:8.1}",
        figures.mean_nodes_per_tree
    )?;
    if let Some(ms) = figures.pipeline_ms {
        writeln!(stdout, "whole training pipeline:  {:8.0} ms (ranking + k × features-per-split grid, 4-fold CV, final forest)", ms)?;
    }
    Ok(())
}

/// `bench leakage`: the demo's test AUC with the feature PCA refitted per training set and with
/// it fitted on the whole cohort (the evaluation before issue 12's fix), same partitions.
#[derive(Debug, clap::Args)]
pub struct BenchLeakageArgs {
    /// Number of random partitions R.
    #[arg(long, default_value_t = 10)]
    pub partitions: usize,
    /// Seed of the demo shapes and of the partitions (as `train difficulty --demo --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

pub fn run_bench_leakage(args: &BenchLeakageArgs) -> anyhow::Result<()> {
    let config = ProtocolConfig {
        partitions: args.partitions,
        seed: args.seed,
        n_threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        ..ProtocolConfig::default()
    };
    let comparison =
        crate::predict::leakage::compare_on_demo(args.seed, &config, &mut |which, done, total| {
            let what = if which == 0 {
                "PCA refitted per training set"
            } else {
                "PCA fitted on the whole cohort"
            };
            eprintln!("{what}: partition {done}/{total}");
            true
        })?;
    let mut stdout = std::io::stdout().lock();
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&comparison)?)?;
        return Ok(());
    }
    let line = |s: &crate::predict::roc::Summary| {
        format!(
            "AUC {:.3} (95% CI {:.3}–{:.3}, sd {:.3})",
            s.mean, s.ci95[0], s.ci95[1], s.sd
        )
    };
    writeln!(
        stdout,
        "{} — {} patients, {} features, {} partitions, seed {}",
        comparison.cohort,
        comparison.patients,
        comparison.features,
        comparison.partitions,
        comparison.seed
    )?;
    writeln!(
        stdout,
        "PCA refitted per training set (evaluate, train): {}",
        line(&comparison.refitted_auc)
    )?;
    writeln!(
        stdout,
        "PCA fitted on the whole cohort (before the fix):  {}",
        line(&comparison.whole_cohort_auc)
    )?;
    Ok(())
}
