//! How much fitting the feature models on the whole cohort flatters the evaluation (issue 12,
//! "Evaluation without leakage"): the thesis protocol (4.4.2, R stratified 80/20 partitions)
//! run twice on the same demo cohort, the same partitions and the same forests, once with the
//! shape and texture PCA (eq. 4.2, 4.3.2) refitted inside every training set — what
//! `evaluate` and training do — and once with the PCA fitted on every patient first, as the
//! evaluation did before the fix. The second figure exists only to show the bias; nothing
//! reports or stores it as a model's performance.

use serde::Serialize;

use super::cohort::Scenario;
use super::protocol::{evaluate_with, FeatureSource, Progress, ProtocolConfig};
use super::roc::Summary;
use super::service::{demo_featurised, ServiceError};

/// Test AUC over the partitions, both ways.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LeakageComparison {
    pub cohort: String,
    pub patients: usize,
    pub features: usize,
    pub partitions: usize,
    pub seed: u64,
    /// PCA refitted on each partition's (and each fold's) training patients.
    pub refitted_auc: Summary,
    /// PCA fitted once on all patients, held-out ones included.
    pub whole_cohort_auc: Summary,
}

/// Runs both evaluations of the demo shapes of `seed` on `config` (real-world scenario).
/// `progress(evaluation, partitions_done, partitions_total)`: evaluation 0 is the refitted one.
pub fn compare_on_demo(
    seed: u64,
    config: &ProtocolConfig,
    progress: &mut dyn FnMut(usize, usize, usize) -> bool,
) -> Result<LeakageComparison, ServiceError> {
    let (cohort, refitted) = demo_featurised(seed)?;
    let sources: [&dyn FeatureSource; 2] = [&refitted, &cohort.features];
    let mut aucs = Vec::new();
    for (which, source) in sources.into_iter().enumerate() {
        let report = evaluate_with(
            &cohort,
            source,
            config,
            &[Scenario::RealWorld],
            &mut |p: Progress| progress(which, p.partitions_done, p.partitions_total),
        )?;
        let scenario = report.scenarios.into_iter().next().ok_or_else(|| {
            ServiceError::NotEnoughData("the evaluation produced no report".into())
        })?;
        aucs.push(scenario.auc);
    }
    Ok(LeakageComparison {
        cohort: cohort.source.clone(),
        patients: cohort.labels.len(),
        features: cohort.features.n_features(),
        partitions: config.partitions,
        seed,
        refitted_auc: aucs[0],
        whole_cohort_auc: aucs[1],
    })
}
