//! Timing figures of the forest and the pipeline for `airway-booth bench predict`, on a demo
//! cohort of the thesis' size (so the numbers say how long a site's evaluation will take).

use std::time::Instant;

use serde::Serialize;

use super::cohort::{Cohort, Scenario};
use super::demo::{DemoCohortSpec, DemoError};
use super::forest::{ForestParams, ImportanceMeasure, RandomForest};
use super::protocol::{train_pipeline, ProtocolConfig, ProtocolError};
use super::split::stratified_split;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Demo(#[from] DemoError),
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error("cannot read back the generated demo cohort: {0}")]
    Cohort(#[from] super::cohort::CohortError),
    #[error("{0} repetitions requested, at least 1 is needed")]
    NoRepetitions(usize),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchSettings {
    pub patients: usize,
    pub features: usize,
    pub n_trees: usize,
    pub n_threads: usize,
    pub repetitions: usize,
    /// Also time one whole training pipeline (ranking, the k × features-per-split grid, final
    /// forest) with the thesis grid.
    pub pipeline: bool,
    pub seed: u64,
}

/// Median wall times in milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchFigures {
    pub settings: BenchSettings,
    pub training_patients: usize,
    pub max_features: usize,
    pub fit_ms_one_thread: f64,
    pub fit_ms_threads: f64,
    pub predict_ms: f64,
    pub permutation_importance_ms: f64,
    pub pipeline_ms: Option<f64>,
    pub mean_nodes_per_tree: f64,
}

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2] * 1000.0
}

fn time<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let started = Instant::now();
    let value = f();
    (value, started.elapsed().as_secs_f64())
}

pub fn run(settings: &BenchSettings) -> Result<BenchFigures, BenchError> {
    if settings.repetitions == 0 {
        return Err(BenchError::NoRepetitions(0));
    }
    let informative = (settings.features / 6).max(1);
    let spec = DemoCohortSpec {
        patients: settings.patients,
        informative,
        noise: settings.features.saturating_sub(informative),
        seed: settings.seed,
        ..Default::default()
    };
    let cohort = Cohort::parse(
        &spec.generate()?.to_csv(),
        "bench demo cohort",
        "id",
        "label",
    )?;
    let problem = cohort.problem(Scenario::RealWorld);
    let all_features: Vec<usize> = (0..cohort.features.n_features()).collect();
    let x = cohort
        .features
        .select(&problem.rows, &all_features)
        .map_err(ProtocolError::from)?;
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(settings.seed);
    let split = stratified_split(&problem.labels, 2, 0.2, &mut rng);
    let x_train = x
        .select(&split.train, &all_features)
        .map_err(ProtocolError::from)?;
    let x_test = x
        .select(&split.test, &all_features)
        .map_err(ProtocolError::from)?;
    let y_train: Vec<usize> = split.train.iter().map(|&i| problem.labels[i]).collect();
    let params = ForestParams::for_features(x.n_features(), settings.n_trees, settings.seed, 1);
    let fit = |n_threads: usize| -> Result<(Vec<f64>, RandomForest), ProtocolError> {
        let with_seed = |repetition: usize| ForestParams {
            n_threads,
            seed: settings.seed + repetition as u64,
            ..params.clone()
        };
        let (first, seconds) = time(|| RandomForest::fit(&x_train, &y_train, 2, &with_seed(0)));
        let forest = first?;
        let mut times = vec![seconds];
        for repetition in 1..settings.repetitions {
            let (fitted, seconds) =
                time(|| RandomForest::fit(&x_train, &y_train, 2, &with_seed(repetition)));
            fitted?;
            times.push(seconds);
        }
        Ok((times, forest))
    };
    let (one_thread, forest) = fit(1)?;
    let (threads, _) = fit(settings.n_threads)?;
    let mut predict_times = Vec::new();
    let mut importance_times = Vec::new();
    for _ in 0..settings.repetitions {
        let (scores, seconds) = time(|| forest.predict_positive(&x_test));
        scores.map_err(ProtocolError::from)?;
        predict_times.push(seconds);
        let (importance, seconds) = time(|| {
            forest.permutation_importance(
                &x_train,
                &y_train,
                ImportanceMeasure::BalancedError,
                settings.seed,
                settings.n_threads,
            )
        });
        importance.map_err(ProtocolError::from)?;
        importance_times.push(seconds);
    }
    let pipeline_ms = if settings.pipeline {
        let config = ProtocolConfig {
            n_trees: settings.n_trees,
            n_threads: settings.n_threads,
            seed: settings.seed,
            ..Default::default()
        };
        let (pipeline, seconds) =
            time(|| train_pipeline(&x_train, &y_train, &config, settings.seed));
        pipeline?;
        Some(seconds * 1000.0)
    } else {
        None
    };
    let nodes: usize = forest.trees().iter().map(|t| t.node_count()).sum();
    Ok(BenchFigures {
        settings: settings.clone(),
        training_patients: split.train.len(),
        max_features: params.max_features,
        fit_ms_one_thread: median_ms(one_thread),
        fit_ms_threads: median_ms(threads),
        predict_ms: median_ms(predict_times),
        permutation_importance_ms: median_ms(importance_times),
        pipeline_ms,
        mean_nodes_per_tree: nodes as f64 / forest.trees().len() as f64,
    })
}
