//! The thesis' training pipeline and evaluation protocol (4.3.3, 4.4.2, 4.4.3).
//!
//! Training pipeline, on a training set only ([`train_pipeline`]):
//! 1. a first random forest ranks the features by out-of-bag permutation importance and the k
//!    best are kept;
//! 2. k (20–180 by 10, capped at the number of features) and the features examined per split
//!    (0.5√N–2√N) are chosen by stratified 4-fold cross-validation on the training set, maximising
//!    the mean validation AUC (the thesis trains "such that the ROC curve … maximizes the AUC").
//!    The ranking is redone inside every fold, so the validation patients never influence
//!    which features are kept; N is read as the number of features the classifier receives
//!    (k), since 2√N of all features can exceed k;
//! 3. a second forest with the chosen k and features per split is trained on the whole training
//!    set, on the k best features of a ranking over the whole training set;
//! 4. thresholds: the class-imbalance ratio of eq. 4.5 from the training class counts; the
//!    point closest to (0, 1) and the Youden index from the ROC of the out-of-fold
//!    probabilities of the chosen configuration — the "four fold cross-validation on the
//!    training set to learn the optimal threshold" of 4.3.3.
//!
//! Evaluation ([`evaluate`]): R stratified 80/20 partitions (default 100, seeded), the pipeline
//! trained on each training part and applied to its test part; mean AUC, mean ROC (vertical
//! average), sensitivity and specificity for each threshold method with 95% intervals
//! ([`Summary`]), for both scenarios of 4.4.2 and 4.4.3.
//!
//! Features that come from a model fitted on data (the shape and texture PCA of 4.3.2) are
//! refitted inside every training set the protocol forms — each partition's training part and
//! each fold's — and applied to the held-out patients ([`FeatureSource`], [`evaluate_with`]).

use std::time::Instant;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::cohort::{Cohort, Scenario};
use super::forest::{FeatureMatrix, ForestError, ForestParams, ImportanceMeasure, RandomForest};
use super::roc::{
    class_imbalance_threshold, mean_roc, operating_point, OperatingPoint, RocCurve, RocError,
    Summary,
};
use super::split::{stratified_folds, stratified_split, stratified_test_counts};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProtocolError {
    #[error(
        "scenario {scenario}: {count} {class} patients, at least {needed} are needed ({reason})"
    )]
    InsufficientClass {
        scenario: &'static str,
        class: &'static str,
        count: usize,
        needed: usize,
        reason: String,
    },
    #[error("invalid protocol setting {field}: {reason}")]
    InvalidConfig { field: &'static str, reason: String },
    #[error(transparent)]
    Forest(#[from] ForestError),
    #[error(transparent)]
    Roc(#[from] RocError),
    #[error("evaluation cancelled")]
    Cancelled,
    #[error("cannot compute the features of a training set: {0}")]
    Features(String),
}

/// Where the protocol gets the features of each training set and of its held-out patients.
///
/// Features that come out of a model fitted on data — the shape PCA of eq. 4.2 and the
/// oral-cavity texture PCA of thesis 4.3.2 — must be fitted on the training patients alone and
/// then applied to the held-out ones, in every training set the protocol forms: each 80 %
/// partition (4.4.2) and each cross-validation fold inside it (4.3.3), whose validation AUCs
/// choose k, the features per split and two of the thresholds. Fitted on the whole cohort, the
/// held-out patients would shape the coordinates they are scored in and the AUC would be
/// optimistic. A [`FeatureMatrix`] is the source whose features involve no fit (a features CSV).
pub trait FeatureSource {
    /// Fits the source's feature models on the cohort rows `fit` and returns the features of
    /// the `fit` rows and of the `apply` rows, in that order and with the same columns.
    fn fit_apply(
        &self,
        fit: &[usize],
        apply: &[usize],
    ) -> Result<(FeatureMatrix, FeatureMatrix), ProtocolError>;
}

impl FeatureSource for FeatureMatrix {
    fn fit_apply(
        &self,
        fit: &[usize],
        apply: &[usize],
    ) -> Result<(FeatureMatrix, FeatureMatrix), ProtocolError> {
        let all: Vec<usize> = (0..self.n_features()).collect();
        Ok((self.select(fit, &all)?, self.select(apply, &all)?))
    }
}

/// The three ways of choosing the decision threshold compared in thesis 4.3.3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdMethod {
    /// Eq. 4.5: the proportion of difficult patients in the training set.
    ClassImbalance,
    /// The ROC vertex nearest the corner (0, 1).
    ClosestToCorner,
    /// The ROC vertex maximising TPR − FPR.
    Youden,
}

impl ThresholdMethod {
    pub const ALL: [ThresholdMethod; 3] =
        [Self::ClassImbalance, Self::ClosestToCorner, Self::Youden];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::ClassImbalance => "class imbalance",
            Self::ClosestToCorner => "distance to (0,1)",
            Self::Youden => "Youden index",
        }
    }
}

/// Grid of k (number of best features kept), thesis 4.3.3: 20–180 by 10.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KGrid {
    pub start: usize,
    pub stop: usize,
    pub step: usize,
}

impl KGrid {
    /// The grid values capped at `n_features` (a cohort with fewer features than `start` is
    /// searched with all of its features only).
    pub fn values(&self, n_features: usize) -> Vec<usize> {
        let mut values: Vec<usize> = (self.start..=self.stop)
            .step_by(self.step.max(1))
            .map(|k| k.min(n_features))
            .collect();
        values.dedup();
        values
    }
}

/// Settings of the protocol; [`ProtocolConfig::default`] is the thesis' protocol except for the
/// importance measure (see [`ProtocolConfig::importance`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolConfig {
    /// R, the number of random partitions (thesis: 100).
    pub partitions: usize,
    /// Share of each class put in the test set (thesis: 20%).
    pub test_fraction: f64,
    /// Folds of the cross-validation on the training set (thesis: 4).
    pub cv_folds: usize,
    pub k_grid: KGrid,
    /// Features examined per split, as multiples of √k (thesis: 0.5√N–2√N).
    pub max_features_factors: Vec<f64>,
    /// Trees per forest (not stated in the thesis; scikit-learn's default).
    pub n_trees: usize,
    pub seed: u64,
    /// Threads for growing trees; results do not depend on it.
    pub n_threads: usize,
    /// Points of the common FPR grid of the mean ROC.
    pub roc_grid_points: usize,
    /// Error measure of the permutation importance; see [`ImportanceMeasure`] for why the
    /// default departs from the thesis' plain misclassification rate.
    pub importance: ImportanceMeasure,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            partitions: 100,
            test_fraction: 0.2,
            cv_folds: 4,
            k_grid: KGrid {
                start: 20,
                stop: 180,
                step: 10,
            },
            max_features_factors: vec![0.5, 1.0, 1.5, 2.0],
            n_trees: 100,
            seed: 0,
            n_threads: 2,
            roc_grid_points: 101,
            importance: ImportanceMeasure::BalancedError,
        }
    }
}

impl ProtocolConfig {
    /// Features-per-split values for a classifier that receives `k` features: each factor times
    /// √k, rounded, kept within 1..=k, duplicates removed.
    pub fn max_features_values(&self, k: usize) -> Vec<usize> {
        let root = (k as f64).sqrt();
        let mut values: Vec<usize> = self
            .max_features_factors
            .iter()
            .map(|f| ((f * root).round() as usize).clamp(1, k.max(1)))
            .collect();
        values.sort_unstable();
        values.dedup();
        values
    }

    /// The smallest class size the protocol accepts (thesis 4.3.3): every test set needs one
    /// patient of the class and every training set one per cross-validation fold.
    pub fn minimum_class_size(&self) -> usize {
        (1..)
            .find(|&n| {
                let test = (self.test_fraction * n as f64).ceil() as usize;
                test >= 1 && n >= test + self.cv_folds
            })
            .unwrap_or(usize::MAX)
    }

    fn validate(&self) -> Result<(), ProtocolError> {
        let invalid = |field, reason: &str| {
            Err(ProtocolError::InvalidConfig {
                field,
                reason: reason.to_string(),
            })
        };
        if self.partitions == 0 {
            return invalid("partitions", "must be at least 1");
        }
        if !(self.test_fraction > 0.0 && self.test_fraction < 1.0) {
            return invalid("test_fraction", "must be strictly between 0 and 1");
        }
        if self.cv_folds < 2 {
            return invalid("cv_folds", "must be at least 2");
        }
        if self.k_grid.start == 0 || self.k_grid.step == 0 || self.k_grid.stop < self.k_grid.start {
            return invalid("k_grid", "needs 1 <= start <= stop and step >= 1");
        }
        if self.max_features_factors.is_empty()
            || self
                .max_features_factors
                .iter()
                .any(|f| !(f.is_finite() && *f > 0.0))
        {
            return invalid("max_features_factors", "needs at least one positive factor");
        }
        if self.n_trees == 0 {
            return invalid("n_trees", "must be at least 1");
        }
        Ok(())
    }
}

/// Thresholds learnt on a training set, one per [`ThresholdMethod`] (in `ALL` order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    pub class_imbalance: f64,
    pub closest_to_corner: f64,
    pub youden: f64,
}

impl Thresholds {
    pub fn get(&self, method: ThresholdMethod) -> f64 {
        match method {
            ThresholdMethod::ClassImbalance => self.class_imbalance,
            ThresholdMethod::ClosestToCorner => self.closest_to_corner,
            ThresholdMethod::Youden => self.youden,
        }
    }
}

/// The outcome of [`train_pipeline`]: the selected features, the chosen hyper-parameters, the
/// final forest and the thresholds.
#[derive(Debug, Clone)]
pub struct TrainedPipeline {
    /// Indices (into the training matrix' columns) of the k best features, most important first.
    pub selected: Vec<usize>,
    pub max_features: usize,
    /// Mean validation AUC of the chosen configuration over the folds.
    pub cv_auc: f64,
    pub forest: RandomForest,
    pub thresholds: Thresholds,
    /// Wall time of fitting the final forest (step 3), for the comparison with scikit-learn.
    pub final_fit_seconds: f64,
}

impl TrainedPipeline {
    /// Probability of *difficult* for samples given with the training matrix' columns.
    pub fn predict(&self, x: &FeatureMatrix) -> Result<Vec<f64>, ProtocolError> {
        let rows: Vec<usize> = (0..x.n_samples()).collect();
        Ok(self
            .forest
            .predict_positive(&x.select(&rows, &self.selected)?)?)
    }
}

/// Features ranked by out-of-bag permutation importance of a forest with scikit-learn's default
/// features per split (⌊√N⌋).
fn rank_features(
    x: &FeatureMatrix,
    y: &[usize],
    config: &ProtocolConfig,
    seed: u64,
) -> Result<Vec<usize>, ProtocolError> {
    let params = ForestParams::for_features(x.n_features(), config.n_trees, seed, config.n_threads);
    let forest = RandomForest::fit(x, y, 2, &params)?;
    Ok(forest
        .permutation_importance(
            x,
            y,
            config.importance,
            seed ^ 0x9e37_79b9_7f4a_7c15,
            config.n_threads,
        )?
        .ranking())
}

/// Runs steps 1–4 of the module documentation on one training set (`y`: 1 = difficult).
pub fn train_pipeline(
    x: &FeatureMatrix,
    y: &[usize],
    config: &ProtocolConfig,
    seed: u64,
) -> Result<TrainedPipeline, ProtocolError> {
    train_pipeline_until(x, y, config, seed, &mut || true)
}

/// [`train_pipeline`] that asks `keep_going` before every forest it grows and stops with
/// [`ProtocolError::Cancelled`] when it answers `false`: one pipeline grows (folds × grid + 1)
/// forests, minutes of work with the thesis grid, so a user's Cancel must not wait for it.
pub fn train_pipeline_until(
    x: &FeatureMatrix,
    y: &[usize],
    config: &ProtocolConfig,
    seed: u64,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<TrainedPipeline, ProtocolError> {
    let rows: Vec<usize> = (0..x.n_samples()).collect();
    train_pipeline_refitting(x, x, &rows, y, config, seed, keep_going)
}

/// [`train_pipeline_until`] on the cohort rows `rows` of `source`, whose feature models are
/// refitted on the training part of every cross-validation fold ([`FeatureSource`]). `x` holds
/// the features of `rows` from models fitted on all of `rows`; the final forest is trained on
/// it, and its columns are the ones [`TrainedPipeline::selected`] indexes. The grid of k is
/// that of `x`; a fold whose own fit yields fewer features keeps all of them.
pub fn train_pipeline_refitting(
    x: &FeatureMatrix,
    source: &dyn FeatureSource,
    rows: &[usize],
    y: &[usize],
    config: &ProtocolConfig,
    seed: u64,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<TrainedPipeline, ProtocolError> {
    config.validate()?;
    if rows.len() != y.len() || x.n_samples() != y.len() {
        return Err(ProtocolError::InvalidConfig {
            field: "rows",
            reason: format!(
                "{} rows and {} feature rows for {} labels",
                rows.len(),
                x.n_samples(),
                y.len()
            ),
        });
    }
    let positives = y.iter().filter(|&&l| l == 1).count();
    let negatives = y.len() - positives;
    for (class, count) in [("difficult", positives), ("control", negatives)] {
        if count < config.cv_folds {
            return Err(ProtocolError::InsufficientClass {
                scenario: "training set",
                class,
                count,
                needed: config.cv_folds,
                reason: "every cross-validation fold needs one".into(),
            });
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let folds = stratified_folds(y, 2, config.cv_folds, &mut rng);
    let all_rows: Vec<usize> = (0..x.n_samples()).collect();
    let k_values = config.k_grid.values(x.n_features());
    let grid: Vec<(usize, usize)> = k_values
        .iter()
        .flat_map(|&k| {
            config
                .max_features_values(k)
                .into_iter()
                .map(move |m| (k, m))
        })
        .collect();
    let mut out_of_fold = vec![vec![0.0; y.len()]; grid.len()];
    let mut fold_aucs = vec![0.0; grid.len()];
    let mut in_validation = vec![false; y.len()];
    for validation in &folds {
        in_validation.iter_mut().for_each(|v| *v = false);
        validation.iter().for_each(|&i| in_validation[i] = true);
        let training: Vec<usize> = all_rows
            .iter()
            .copied()
            .filter(|&i| !in_validation[i])
            .collect();
        let y_training: Vec<usize> = training.iter().map(|&i| y[i]).collect();
        let positive_validation: Vec<bool> = validation.iter().map(|&i| y[i] == 1).collect();
        // The fold's own feature models, fitted on its training part only.
        let (x_fold, x_validation) = source.fit_apply(
            &training.iter().map(|&i| rows[i]).collect::<Vec<_>>(),
            &validation.iter().map(|&i| rows[i]).collect::<Vec<_>>(),
        )?;
        let fold_rows: Vec<usize> = (0..x_fold.n_samples()).collect();
        let validation_rows: Vec<usize> = (0..x_validation.n_samples()).collect();
        let ranking = rank_features(&x_fold, &y_training, config, rng.next_u64())?;
        for (config_index, &(k, max_features)) in grid.iter().enumerate() {
            if !keep_going() {
                return Err(ProtocolError::Cancelled);
            }
            let selected = &ranking[..k.min(ranking.len())];
            let x_training = x_fold.select(&fold_rows, selected)?;
            let params = ForestParams {
                n_trees: config.n_trees,
                max_features: max_features.min(selected.len()),
                seed: rng.next_u64(),
                n_threads: config.n_threads,
            };
            let forest = RandomForest::fit(&x_training, &y_training, 2, &params)?;
            let scores =
                forest.predict_positive(&x_validation.select(&validation_rows, selected)?)?;
            fold_aucs[config_index] +=
                RocCurve::new(&scores, &positive_validation)?.auc() / folds.len() as f64;
            for (&i, &s) in validation.iter().zip(&scores) {
                out_of_fold[config_index][i] = s;
            }
        }
    }
    // Highest mean validation AUC; on ties the earlier (smaller k, fewer features per split).
    let mut best = 0;
    for (i, &auc) in fold_aucs.iter().enumerate() {
        if auc > fold_aucs[best] {
            best = i;
        }
    }
    let (k, max_features) = grid[best];
    let positive: Vec<bool> = y.iter().map(|&l| l == 1).collect();
    let cv_curve = RocCurve::new(&out_of_fold[best], &positive)?;
    let thresholds = Thresholds {
        class_imbalance: class_imbalance_threshold(negatives, positives),
        closest_to_corner: cv_curve.closest_to_corner_threshold(),
        youden: cv_curve.youden_threshold(),
    };
    if !keep_going() {
        return Err(ProtocolError::Cancelled);
    }
    let ranking = rank_features(x, y, config, rng.next_u64())?;
    let selected = ranking[..k].to_vec();
    let params = ForestParams {
        n_trees: config.n_trees,
        max_features,
        seed: rng.next_u64(),
        n_threads: config.n_threads,
    };
    let final_started = Instant::now();
    let forest = RandomForest::fit(&x.select(&all_rows, &selected)?, y, 2, &params)?;
    let final_fit_seconds = final_started.elapsed().as_secs_f64();
    Ok(TrainedPipeline {
        selected,
        max_features,
        cv_auc: fold_aucs[best],
        forest,
        thresholds,
        final_fit_seconds,
    })
}

/// Results of one partition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartitionResult {
    pub index: usize,
    /// Cohort rows of the training and test patients.
    #[serde(skip)]
    pub train_rows: Vec<usize>,
    #[serde(skip)]
    pub test_rows: Vec<usize>,
    pub selected_features: Vec<String>,
    pub max_features: usize,
    pub cv_auc: f64,
    pub test_auc: f64,
    pub thresholds: Thresholds,
    /// One per [`ThresholdMethod`], in `ALL` order.
    pub operating_points: Vec<OperatingPoint>,
    /// Wall time of fitting the final forest on the selected features and scoring the test set
    /// (the stage the scikit-learn comparison repeats).
    pub final_stage_seconds: f64,
    /// Wall time of the whole pipeline on this partition.
    pub seconds: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: ThresholdMethod,
    pub threshold: Summary,
    pub sensitivity: Summary,
    pub specificity: Summary,
}

/// How often a feature was among the selected ones (thesis 4.4.1: "selected for all
/// partitions") and its mean position in the importance ranking when selected (1 = first).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionCount {
    pub feature: String,
    pub partitions: usize,
    pub mean_rank: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioReport {
    pub scenario: Scenario,
    pub positives: usize,
    pub negatives: usize,
    /// Per partition: [control, difficult] patients in the training and test sets.
    pub train_counts: [usize; 2],
    pub test_counts: [usize; 2],
    pub auc: Summary,
    pub methods: Vec<MethodSummary>,
    /// Vertical average of the test ROC curves: (FPR, mean TPR).
    pub mean_roc: Vec<(f64, f64)>,
    /// Features by number of partitions that selected them, most often first.
    pub selection: Vec<SelectionCount>,
    pub seconds: f64,
    pub partitions: Vec<PartitionResult>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationReport {
    /// [`super::cohort::DEMO_BANNER`] when the cohort is synthetic.
    pub banner: Option<String>,
    pub cohort: String,
    pub patients: usize,
    pub features: usize,
    /// Patients per label: easy, intermediate, difficult.
    pub label_counts: [usize; 3],
    pub config: ProtocolConfig,
    pub scenarios: Vec<ScenarioReport>,
}

/// Progress of an evaluation, reported after every partition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub scenario: Scenario,
    pub partitions_done: usize,
    pub partitions_total: usize,
}

fn scenario_seed(seed: u64, scenario: Scenario) -> u64 {
    match scenario {
        Scenario::EasyVsDifficult => seed,
        Scenario::RealWorld => seed ^ 0x5851_f42d_4c95_7f2d,
    }
}

/// Checks that every partition's training set can be cross-validated and every test set holds
/// both classes.
fn check_class_sizes(
    scenario: Scenario,
    negatives: usize,
    positives: usize,
    config: &ProtocolConfig,
) -> Result<[[usize; 2]; 2], ProtocolError> {
    let test = stratified_test_counts(&[negatives, positives], config.test_fraction);
    let train = [negatives - test[0], positives - test[1]];
    for (class, index) in [("control", 0), ("difficult", 1)] {
        let count = [negatives, positives][index];
        if test[index] == 0 || train[index] < config.cv_folds {
            return Err(ProtocolError::InsufficientClass {
                scenario: scenario.as_str(),
                class,
                count,
                needed: config.minimum_class_size(),
                reason: format!(
                    "each test set needs one and each of the {} training folds needs one",
                    config.cv_folds
                ),
            });
        }
    }
    Ok([train, [test[0], test[1]]])
}

/// Runs the protocol on `cohort` for the given scenarios. `progress` is called after every
/// partition and, with the count unchanged, before every forest grown within one; returning
/// `false` cancels the evaluation.
pub fn evaluate(
    cohort: &Cohort,
    config: &ProtocolConfig,
    scenarios: &[Scenario],
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<EvaluationReport, ProtocolError> {
    evaluate_with(cohort, &cohort.features, config, scenarios, progress)
}

/// [`evaluate`] with the features of every training set and of its test patients taken from
/// `source` (indexed by cohort row), whose feature models are fitted on each partition's
/// training patients and, inside it, on each cross-validation fold's training part.
pub fn evaluate_with(
    cohort: &Cohort,
    source: &dyn FeatureSource,
    config: &ProtocolConfig,
    scenarios: &[Scenario],
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<EvaluationReport, ProtocolError> {
    config.validate()?;
    let mut reports = Vec::new();
    for &scenario in scenarios {
        let started = Instant::now();
        let problem = cohort.problem(scenario);
        let [train_counts, test_counts] =
            check_class_sizes(scenario, problem.negatives(), problem.positives(), config)?;
        let mut seeds = ChaCha8Rng::seed_from_u64(scenario_seed(config.seed, scenario));
        let mut partitions = Vec::with_capacity(config.partitions);
        let mut curves = Vec::with_capacity(config.partitions);
        for index in 0..config.partitions {
            let partition_started = Instant::now();
            let mut split_rng = ChaCha8Rng::seed_from_u64(seeds.next_u64());
            let pipeline_seed = seeds.next_u64();
            let split = stratified_split(&problem.labels, 2, config.test_fraction, &mut split_rng);
            let y_train: Vec<usize> = split.train.iter().map(|&i| problem.labels[i]).collect();
            let positive_test: Vec<bool> =
                split.test.iter().map(|&i| problem.labels[i] == 1).collect();
            let train_rows: Vec<usize> = split.train.iter().map(|&i| problem.rows[i]).collect();
            let test_rows: Vec<usize> = split.test.iter().map(|&i| problem.rows[i]).collect();
            // The feature models of this partition see its training patients only.
            let (x_train, x_test) = source.fit_apply(&train_rows, &test_rows)?;
            // Between forests, re-report the partitions done so far: the caller can cancel.
            let pipeline = train_pipeline_refitting(
                &x_train,
                source,
                &train_rows,
                &y_train,
                config,
                pipeline_seed,
                &mut || {
                    progress(Progress {
                        scenario,
                        partitions_done: index,
                        partitions_total: config.partitions,
                    })
                },
            )?;
            let scoring_started = Instant::now();
            let scores = pipeline.predict(&x_test)?;
            let final_stage_seconds =
                pipeline.final_fit_seconds + scoring_started.elapsed().as_secs_f64();
            let curve = RocCurve::new(&scores, &positive_test)?;
            let operating_points = ThresholdMethod::ALL
                .iter()
                .map(|&m| operating_point(&scores, &positive_test, pipeline.thresholds.get(m)))
                .collect::<Result<Vec<_>, _>>()?;
            partitions.push(PartitionResult {
                index,
                train_rows,
                test_rows,
                selected_features: pipeline
                    .selected
                    .iter()
                    .map(|&f| x_train.names()[f].clone())
                    .collect(),
                max_features: pipeline.max_features,
                cv_auc: pipeline.cv_auc,
                test_auc: curve.auc(),
                thresholds: pipeline.thresholds,
                operating_points,
                final_stage_seconds,
                seconds: partition_started.elapsed().as_secs_f64(),
            });
            curves.push(curve);
            if !progress(Progress {
                scenario,
                partitions_done: index + 1,
                partitions_total: config.partitions,
            }) {
                return Err(ProtocolError::Cancelled);
            }
        }
        reports.push(summarise(
            scenario,
            &problem,
            train_counts,
            test_counts,
            partitions,
            &curves,
            config,
            cohort,
            started,
        ));
    }
    Ok(EvaluationReport {
        banner: cohort.demo.then(|| super::cohort::DEMO_BANNER.to_string()),
        cohort: cohort.source.clone(),
        patients: cohort.ids.len(),
        features: cohort.features.n_features(),
        label_counts: cohort.label_counts(),
        config: config.clone(),
        scenarios: reports,
    })
}

#[allow(clippy::too_many_arguments)]
fn summarise(
    scenario: Scenario,
    problem: &super::cohort::BinaryProblem,
    train_counts: [usize; 2],
    test_counts: [usize; 2],
    partitions: Vec<PartitionResult>,
    curves: &[RocCurve],
    config: &ProtocolConfig,
    cohort: &Cohort,
    started: Instant,
) -> ScenarioReport {
    // Every summarised quantity (AUC, threshold, sensitivity, specificity) lies in [0, 1]; the
    // protocol's partitions count is validated ≥ 1, so the slices are never empty.
    let summary = |values: Vec<f64>| {
        Summary::of(&values)
            .unwrap_or(Summary {
                mean: f64::NAN,
                sd: f64::NAN,
                ci95: [f64::NAN; 2],
                spread95: [f64::NAN; 2],
                n: 0,
            })
            .clipped_to(0.0, 1.0)
    };
    let methods = ThresholdMethod::ALL
        .iter()
        .enumerate()
        .map(|(i, &method)| MethodSummary {
            method,
            threshold: summary(
                partitions
                    .iter()
                    .map(|p| p.thresholds.get(method))
                    .collect(),
            ),
            sensitivity: summary(
                partitions
                    .iter()
                    .map(|p| p.operating_points[i].sensitivity)
                    .collect(),
            ),
            specificity: summary(
                partitions
                    .iter()
                    .map(|p| p.operating_points[i].specificity)
                    .collect(),
            ),
        })
        .collect();
    // A partition's own fit may yield a coefficient the whole-cohort fit does not have (one
    // more shape mode, say): it is counted too.
    let mut names: Vec<&String> = cohort.features.names().iter().collect();
    for p in &partitions {
        for name in &p.selected_features {
            if !names.contains(&name) {
                names.push(name);
            }
        }
    }
    let mut selection: Vec<SelectionCount> = names
        .into_iter()
        .map(|name| {
            let ranks: Vec<usize> = partitions
                .iter()
                .filter_map(|p| p.selected_features.iter().position(|f| f == name))
                .map(|r| r + 1)
                .collect();
            SelectionCount {
                feature: name.clone(),
                partitions: ranks.len(),
                mean_rank: (!ranks.is_empty())
                    .then(|| ranks.iter().sum::<usize>() as f64 / ranks.len() as f64),
            }
        })
        .collect();
    // Most often selected first; among equally often selected, the better mean rank first.
    selection.sort_by(|a, b| {
        b.partitions.cmp(&a.partitions).then(
            a.mean_rank
                .unwrap_or(f64::INFINITY)
                .total_cmp(&b.mean_rank.unwrap_or(f64::INFINITY)),
        )
    });
    ScenarioReport {
        scenario,
        positives: problem.positives(),
        negatives: problem.negatives(),
        train_counts,
        test_counts,
        auc: summary(partitions.iter().map(|p| p.test_auc).collect()),
        methods,
        mean_roc: mean_roc(curves, config.roc_grid_points),
        selection,
        seconds: started.elapsed().as_secs_f64(),
        partitions,
    }
}

/// The partitions of an evaluation with patient identifiers, for repeating the final stage in
/// another implementation (`tests/data/predict/compare_sklearn.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartitionExport {
    pub format: String,
    pub banner: Option<String>,
    pub cohort: String,
    pub n_trees: usize,
    pub n_threads: usize,
    pub scenarios: Vec<ScenarioPartitions>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioPartitions {
    pub scenario: Scenario,
    pub partitions: Vec<ExportedPartition>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportedPartition {
    pub index: usize,
    pub train_ids: Vec<String>,
    pub test_ids: Vec<String>,
    pub selected_features: Vec<String>,
    pub max_features: usize,
    pub test_auc: f64,
    pub final_stage_seconds: f64,
}

/// Version tag of [`PartitionExport`] files.
pub const PARTITION_EXPORT_FORMAT: &str = "airway-booth-partitions/1";

impl PartitionExport {
    pub fn new(report: &EvaluationReport, cohort: &Cohort) -> Self {
        let ids = |rows: &[usize]| rows.iter().map(|&r| cohort.ids[r].clone()).collect();
        Self {
            format: PARTITION_EXPORT_FORMAT.into(),
            banner: report.banner.clone(),
            cohort: report.cohort.clone(),
            n_trees: report.config.n_trees,
            n_threads: report.config.n_threads,
            scenarios: report
                .scenarios
                .iter()
                .map(|s| ScenarioPartitions {
                    scenario: s.scenario,
                    partitions: s
                        .partitions
                        .iter()
                        .map(|p| ExportedPartition {
                            index: p.index,
                            train_ids: ids(&p.train_rows),
                            test_ids: ids(&p.test_rows),
                            selected_features: p.selected_features.clone(),
                            max_features: p.max_features,
                            test_auc: p.test_auc,
                            final_stage_seconds: p.final_stage_seconds,
                        })
                        .collect(),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::demo::DemoCohortSpec;

    #[test]
    fn grids_follow_the_thesis_and_are_capped() {
        let thesis = ProtocolConfig::default();
        assert_eq!(
            thesis.k_grid.values(500),
            (20..=180).step_by(10).collect::<Vec<_>>()
        );
        assert_eq!(thesis.k_grid.values(45), vec![20, 30, 40, 45]);
        assert_eq!(thesis.k_grid.values(12), vec![12]);
        // k = 100: 0.5·10, 1·10, 1.5·10, 2·10.
        assert_eq!(thesis.max_features_values(100), vec![5, 10, 15, 20]);
        // k = 2: 0.71→1, 1.41→1, 2.12→2, 2.83→3 capped at 2.
        assert_eq!(thesis.max_features_values(2), vec![1, 2]);
    }

    #[test]
    fn small_classes_are_refused_with_the_needed_count() {
        let config = ProtocolConfig::default();
        let err = check_class_sizes(Scenario::RealWorld, 100, 4, &config).unwrap_err();
        // 4 difficult: 1 test, 3 train < 4 folds; 5 would give 1 test + 4 train.
        assert!(
            matches!(
                err,
                ProtocolError::InsufficientClass {
                    class: "difficult",
                    count: 4,
                    needed: 5,
                    ..
                }
            ),
            "{err}"
        );
        assert!(check_class_sizes(Scenario::RealWorld, 100, 5, &config).is_ok());
    }

    #[test]
    fn pipeline_keeps_informative_features_and_learns_thresholds() {
        // 2 informative features (d' = 2, alone an AUC of Φ(√2) = 0.92) among 10, 50 difficult
        // patients: with k = 2 both must be kept.
        let spec = DemoCohortSpec {
            patients: 800,
            informative: 2,
            noise: 8,
            effect_size: 2.0,
            seed: 3,
            ..Default::default()
        };
        let demo = spec.generate().unwrap();
        let cohort =
            crate::predict::cohort::Cohort::parse(&demo.to_csv(), "demo", "id", "label").unwrap();
        let problem = cohort.problem(Scenario::RealWorld);
        let x = cohort
            .features
            .select(&problem.rows, &(0..10).collect::<Vec<_>>())
            .unwrap();
        let config = ProtocolConfig {
            k_grid: KGrid {
                start: 2,
                stop: 2,
                step: 1,
            },
            n_trees: 30,
            n_threads: 2,
            ..Default::default()
        };
        let pipeline = train_pipeline(&x, &problem.labels, &config, 5).unwrap();
        let mut selected = pipeline.selected.clone();
        selected.sort_unstable();
        assert_eq!(selected, vec![0, 1]);
        let positives = problem.positives() as f64;
        assert!(
            (pipeline.thresholds.class_imbalance - positives / problem.labels.len() as f64).abs()
                < 1e-12
        );
        for t in [
            pipeline.thresholds.closest_to_corner,
            pipeline.thresholds.youden,
        ] {
            assert!((0.0..=1.0).contains(&t));
        }
        // The pipeline asks before each forest: folds × grid points, then the final fit. A stop
        // at the 5th question (inside the third fold of this 2-point grid) cancels it there.
        let mut asked = 0;
        let stopped = train_pipeline_until(&x, &problem.labels, &config, 5, &mut || {
            asked += 1;
            asked < 5
        });
        assert!(matches!(stopped, Err(ProtocolError::Cancelled)));
        assert_eq!(asked, 5);
        let mut asked = 0;
        train_pipeline_until(&x, &problem.labels, &config, 5, &mut || {
            asked += 1;
            true
        })
        .unwrap();
        let grid = config.max_features_values(2).len();
        assert_eq!(asked, config.cv_folds * grid + 1);
    }
}
