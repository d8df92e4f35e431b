//! The difficulty classifier and the thesis evaluation protocol on cohorts whose signal is known,
//! so the AUC they must reach follows from how the data were made.

use std::path::PathBuf;

use airway_booth::cli::predict::{run, DemoCohortArgs, EvaluateArgs, PredictCommand};
use airway_booth::predict::cohort::{Cohort, CohortError, Scenario};
use airway_booth::predict::demo::{normal_cdf, DemoCohortSpec};
use airway_booth::predict::forest::{FeatureMatrix, ForestParams, RandomForest};
use airway_booth::predict::protocol::{
    evaluate, KGrid, PartitionExport, ProtocolConfig, ThresholdMethod,
};
use airway_booth::predict::roc::RocCurve;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/predict")
        .join(name)
}

/// Hanley & McNeil (1982) standard error of an empirical AUC `a` with `n1` positives and `n0`
/// negatives.
fn auc_standard_error(a: f64, n1: usize, n0: usize) -> f64 {
    let q1 = a / (2.0 - a);
    let q2 = 2.0 * a * a / (1.0 + a);
    let (n1, n0) = (n1 as f64, n0 as f64);
    ((a * (1.0 - a) + (n1 - 1.0) * (q1 - a * a) + (n0 - 1.0) * (q2 - a * a)) / (n1 * n0)).sqrt()
}

fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Balanced two-class data: `informative` unit Gaussians shifted by `d` for class 1, and `noise`
/// unit Gaussians.
fn gaussian_classes(
    n_per_class: usize,
    informative: usize,
    noise: usize,
    d: f64,
    seed: u64,
) -> (FeatureMatrix, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let y: Vec<usize> = (0..2 * n_per_class)
        .map(|i| usize::from(i >= n_per_class))
        .collect();
    let columns: Vec<Vec<f64>> = (0..informative + noise)
        .map(|f| {
            y.iter()
                .map(|&c| gaussian(&mut rng) + if f < informative { d * c as f64 } else { 0.0 })
                .collect()
        })
        .collect();
    let names = (0..columns.len()).map(|f| format!("f{f}")).collect();
    (FeatureMatrix::from_columns(names, columns).unwrap(), y)
}

#[test]
fn forest_auc_lies_between_one_feature_and_the_bayes_optimum() {
    // Four informative features of d' = 1 and four noise features. No classifier can beat the
    // Bayes AUC Φ(d'√4/√2) = 0.921 beyond sampling error; a forest that combines the
    // informative features must beat the best single one, Φ(d'/√2) = 0.760. Both bounds get
    // 3 Hanley–McNeil standard errors of the 2 × 2000 test set (≈ 0.005 each).
    let d = 1.0;
    let bayes = normal_cdf(d * 2.0 / std::f64::consts::SQRT_2);
    let single = normal_cdf(d / std::f64::consts::SQRT_2);
    let (x_train, y_train) = gaussian_classes(600, 4, 4, d, 1);
    let (x_test, y_test) = gaussian_classes(2000, 4, 4, d, 2);
    let forest = RandomForest::fit(
        &x_train,
        &y_train,
        2,
        &ForestParams {
            n_trees: 100,
            max_features: 3,
            seed: 3,
            n_threads: 2,
        },
    )
    .unwrap();
    let scores = forest.predict_positive(&x_test).unwrap();
    let positive: Vec<bool> = y_test.iter().map(|&c| c == 1).collect();
    let auc = RocCurve::new(&scores, &positive).unwrap().auc();
    let margin_low = 3.0 * auc_standard_error(single, 2000, 2000);
    let margin_high = 3.0 * auc_standard_error(bayes, 2000, 2000);
    assert!(
        auc > single + margin_low && auc < bayes + margin_high,
        "AUC {auc:.4} outside ({single:.4}, {bayes:.4})"
    );
}

/// Breiman's out-of-bag error is an unbiased estimate of a tree's generalisation error: the
/// out-of-bag patients took no part in growing it. On two unit-Gaussian classes two features
/// apart by d′ = 1 (Mahalanobis δ = √2), for 40 single trees, the mean out-of-bag error must
/// agree with the mean error on 2 × 2000 fresh patients within sampling error, and both must lie
/// above the Bayes error Φ(−δ/2) = 0.240 that no classifier can beat; the 100-tree forest's
/// test error lies between that bound and its trees' mean error (averaging votes helps).
#[test]
fn out_of_bag_error_agrees_with_test_error_above_the_bayes_error() {
    use airway_booth::predict::forest::ImportanceMeasure;
    let d = 1.0;
    let delta = d * std::f64::consts::SQRT_2;
    let bayes_error = normal_cdf(-delta / 2.0);
    let (x_train, y_train) = gaussian_classes(500, 2, 3, d, 21);
    let (x_test, y_test) = gaussian_classes(2000, 2, 3, d, 22);
    let test_error = |forest: &RandomForest| {
        let scores = forest.predict_positive(&x_test).unwrap();
        let wrong = scores
            .iter()
            .zip(&y_test)
            .filter(|(s, &y)| (**s > 0.5) != (y == 1))
            .count();
        wrong as f64 / y_test.len() as f64
    };
    let trees = 40;
    let (mut oob_sum, mut test_sum) = (0.0, 0.0);
    for seed in 0..trees {
        let params = ForestParams {
            n_trees: 1,
            max_features: 2,
            seed: 100 + seed,
            n_threads: 1,
        };
        let tree = RandomForest::fit(&x_train, &y_train, 2, &params).unwrap();
        let oob = tree
            .permutation_importance(
                &x_train,
                &y_train,
                ImportanceMeasure::Misclassification,
                7,
                1,
            )
            .unwrap()
            .oob_error;
        oob_sum += oob;
        test_sum += test_error(&tree);
    }
    let (oob_mean, test_mean) = (oob_sum / trees as f64, test_sum / trees as f64);
    // One tree's out-of-bag estimate rests on ≈ 0.368 × 1000 patients: a binomial standard
    // error of ≈ 0.024 at an error of 0.32; over 40 trees (sharing their training set, so
    // not fully independent) the mean's error is at most that, and 0.025 is ≈ 3 standard
    // errors of 40 independent trees plus the test set's own ≈ 0.007.
    assert!(
        (oob_mean - test_mean).abs() < 0.025,
        "mean out-of-bag error {oob_mean:.4}, mean test error {test_mean:.4}"
    );
    // The test set's binomial standard error at the Bayes error is ≈ 0.007.
    let margin = 3.0 * (bayes_error * (1.0 - bayes_error) / y_test.len() as f64).sqrt();
    assert!(
        test_mean > bayes_error - margin,
        "{test_mean:.4} < {bayes_error:.4}"
    );
    let forest = RandomForest::fit(
        &x_train,
        &y_train,
        2,
        &ForestParams {
            n_trees: 100,
            max_features: 2,
            seed: 5,
            n_threads: 2,
        },
    )
    .unwrap();
    let ensemble = test_error(&forest);
    assert!(
        ensemble > bayes_error - margin && ensemble < test_mean,
        "forest test error {ensemble:.4}: Bayes {bayes_error:.4}, single trees {test_mean:.4}"
    );
}

#[test]
fn forest_on_noise_alone_is_at_chance() {
    // With no informative feature the population AUC is 0.5 for every classifier.
    let (x_train, y_train) = gaussian_classes(300, 0, 5, 0.0, 4);
    let (x_test, y_test) = gaussian_classes(1500, 0, 5, 0.0, 5);
    let forest = RandomForest::fit(
        &x_train,
        &y_train,
        2,
        &ForestParams {
            n_trees: 50,
            max_features: 2,
            seed: 6,
            n_threads: 2,
        },
    )
    .unwrap();
    let positive: Vec<bool> = y_test.iter().map(|&c| c == 1).collect();
    let auc = RocCurve::new(&forest.predict_positive(&x_test).unwrap(), &positive)
        .unwrap()
        .auc();
    assert!(
        (auc - 0.5).abs() < 3.0 * auc_standard_error(0.5, 1500, 1500),
        "AUC {auc:.4}"
    );
}

fn protocol_cohort() -> (DemoCohortSpec, Cohort) {
    // 1500 patients in Table 4.1c proportions (93 difficult), 3 informative features of
    // d' = 1.2 among 25, so k ∈ {20, 25} is searched.
    let spec = DemoCohortSpec {
        patients: 1500,
        informative: 3,
        noise: 22,
        effect_size: 1.2,
        seed: 7,
        ..Default::default()
    };
    let cohort = Cohort::parse(
        &spec.generate().unwrap().to_csv(),
        "protocol demo",
        "id",
        "label",
    )
    .unwrap();
    (spec, cohort)
}

fn small_config(partitions: usize) -> ProtocolConfig {
    ProtocolConfig {
        partitions,
        n_trees: 30,
        seed: 11,
        n_threads: 2,
        ..Default::default()
    }
}

#[test]
fn protocol_recovers_the_designed_signal_in_both_scenarios() {
    let (spec, cohort) = protocol_cohort();
    let config = small_config(3);
    let report = evaluate(&cohort, &config, &Scenario::BOTH, &mut |_| true).unwrap();
    assert_eq!(
        report.banner.as_deref(),
        Some(airway_booth::predict::cohort::DEMO_BANNER)
    );
    assert_eq!(report.scenarios.len(), 2);
    for scenario in &report.scenarios {
        let bayes = spec.bayes_auc(scenario.scenario);
        let single = spec.single_feature_auc(scenario.scenario);
        // The mean over partitions of overlapping test sets is no more precise than one test
        // set, so the tolerance is 3 standard errors of a single test set.
        let [n0, n1] = scenario.test_counts;
        let low = single - 3.0 * auc_standard_error(single, n1, n0);
        let high = bayes + 3.0 * auc_standard_error(bayes, n1, n0);
        assert!(
            scenario.auc.mean > low && scenario.auc.mean < high,
            "{:?}: mean AUC {:.3} outside ({low:.3}, {high:.3})",
            scenario.scenario,
            scenario.auc.mean
        );
        // The three informative features must be kept by every partition (k ≥ 20 of 25 with
        // importances far above the noise).
        for informative in ["informative_01", "informative_02", "informative_03"] {
            let count = scenario
                .selection
                .iter()
                .find(|c| c.feature == informative)
                .unwrap()
                .partitions;
            assert_eq!(count, 3, "{informative} in {:?}", scenario.scenario);
        }
        // Eq. 4.5 is the training prior of the difficult class, identical in every partition.
        let [train0, train1] = scenario.train_counts;
        let class_imbalance = &scenario.methods[0];
        assert_eq!(class_imbalance.method, ThresholdMethod::ClassImbalance);
        assert!(
            (class_imbalance.threshold.mean - train1 as f64 / (train0 + train1) as f64).abs()
                < 1e-12
        );
        for method in &scenario.methods {
            for summary in [&method.sensitivity, &method.specificity] {
                assert!(
                    (0.0..=1.0).contains(&summary.mean)
                        && summary.ci95[0] <= summary.mean
                        && summary.mean <= summary.ci95[1]
                );
            }
        }
        // The mean ROC is monotone from (0, ·) to (1, 1).
        assert!(scenario
            .mean_roc
            .windows(2)
            .all(|w| w[1].1 >= w[0].1 - 1e-12));
        assert_eq!(*scenario.mean_roc.last().unwrap(), (1.0, 1.0));
    }
    // Scenario sizes: intermediate patients are dropped in 4.4.2 and count as controls in 4.4.3.
    let [easy, intermediate, difficult] = report.label_counts;
    assert_eq!(
        (report.scenarios[0].negatives, report.scenarios[0].positives),
        (easy, difficult)
    );
    assert_eq!(
        (report.scenarios[1].negatives, report.scenarios[1].positives),
        (easy + intermediate, difficult)
    );
}

#[test]
fn protocol_is_deterministic_and_independent_of_threads() {
    let spec = DemoCohortSpec {
        patients: 400,
        informative: 2,
        noise: 4,
        effect_size: 1.0,
        seed: 2,
        ..Default::default()
    };
    let cohort = Cohort::parse(
        &spec.generate().unwrap().to_csv(),
        "small demo",
        "id",
        "label",
    )
    .unwrap();
    let config = ProtocolConfig {
        partitions: 2,
        n_trees: 10,
        seed: 5,
        n_threads: 1,
        k_grid: KGrid {
            start: 3,
            stop: 6,
            step: 3,
        },
        ..Default::default()
    };
    let one = evaluate(&cohort, &config, &[Scenario::RealWorld], &mut |_| true).unwrap();
    let two = evaluate(
        &cohort,
        &ProtocolConfig {
            n_threads: 2,
            ..config.clone()
        },
        &[Scenario::RealWorld],
        &mut |_| true,
    )
    .unwrap();
    let outcome = |r: &airway_booth::predict::protocol::EvaluationReport| {
        r.scenarios[0]
            .partitions
            .iter()
            .map(|p| {
                (
                    p.test_rows.clone(),
                    p.selected_features.clone(),
                    p.max_features,
                    p.test_auc,
                    p.thresholds,
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(outcome(&one), outcome(&two));
    let other = evaluate(
        &cohort,
        &ProtocolConfig { seed: 6, ..config },
        &[Scenario::RealWorld],
        &mut |_| true,
    )
    .unwrap();
    assert_ne!(outcome(&one), outcome(&other));
}

#[test]
fn evaluation_can_be_cancelled() {
    let spec = DemoCohortSpec {
        patients: 400,
        informative: 2,
        noise: 4,
        seed: 2,
        ..Default::default()
    };
    let cohort = Cohort::parse(
        &spec.generate().unwrap().to_csv(),
        "small demo",
        "id",
        "label",
    )
    .unwrap();
    let config = ProtocolConfig {
        partitions: 5,
        n_trees: 5,
        k_grid: KGrid {
            start: 6,
            stop: 6,
            step: 1,
        },
        ..Default::default()
    };
    let mut calls = 0;
    let result = evaluate(&cohort, &config, &[Scenario::RealWorld], &mut |_| {
        calls += 1;
        calls < 2
    });
    assert_eq!(
        result.unwrap_err(),
        airway_booth::predict::protocol::ProtocolError::Cancelled
    );
    assert_eq!(calls, 2);
}

#[test]
fn committed_bad_cohort_reports_file_line_and_column() {
    let err = Cohort::read(&data("bad_cell.csv"), "id", "label").unwrap_err();
    let message = err.to_string();
    assert!(
        matches!(&err, CohortError::BadNumber { line: 4, column, .. } if column == "neck_width_iod"),
        "{message}"
    );
    assert!(
        message.contains("bad_cell.csv") && message.contains("line 4"),
        "{message}"
    );
    let missing = Cohort::read(&data("no_such_file.csv"), "id", "label").unwrap_err();
    assert!(
        matches!(missing, CohortError::Io { .. })
            && missing.to_string().contains("no_such_file.csv")
    );
}

#[test]
fn too_few_difficult_patients_is_a_clear_error() {
    let err = evaluate(
        &Cohort::read(&data("tiny_cohort.csv"), "id", "label").unwrap(),
        &small_config(2),
        &[Scenario::EasyVsDifficult],
        &mut |_| true,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("difficult") && err.to_string().contains("easy_vs_difficult"),
        "{err}"
    );
}

#[test]
fn cli_writes_a_demo_cohort_and_exports_partitions_for_the_sklearn_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let cohort_path = dir.path().join("demo.csv");
    let partitions_path = dir.path().join("partitions.json");
    run(PredictCommand::DemoCohort(DemoCohortArgs {
        out: cohort_path.clone(),
        seed: 4,
        patients: 300,
        informative: 2,
        noise: 3,
        effect_size: 1.0,
    }))
    .unwrap();
    let text = std::fs::read_to_string(&cohort_path).unwrap();
    assert!(text.starts_with("# DEMO — synthetic data, not for clinical use"));
    run(PredictCommand::Evaluate(EvaluateArgs {
        cohort: cohort_path.clone(),
        label: "label".into(),
        id: "id".into(),
        splits: 2,
        seed: 1,
        scenario: None,
        trees: 5,
        threads: 1,
        importance: airway_booth::predict::forest::ImportanceMeasure::BalancedError,
        json: true,
        export_partitions: Some(partitions_path.clone()),
    }))
    .unwrap();
    let export: PartitionExport =
        serde_json::from_str(&std::fs::read_to_string(&partitions_path).unwrap()).unwrap();
    assert_eq!(export.format, "airway-booth-partitions/1");
    assert!(export.banner.is_some());
    let cohort = Cohort::read(&cohort_path, "id", "label").unwrap();
    let [easy, intermediate, difficult] = cohort.label_counts();
    for (scenario, controls) in export.scenarios.iter().zip([easy, easy + intermediate]) {
        assert_eq!(scenario.partitions.len(), 2);
        for p in &scenario.partitions {
            assert_eq!(p.train_ids.len() + p.test_ids.len(), controls + difficult);
            assert!(p.test_ids.iter().all(|id| !p.train_ids.contains(id)));
            assert_eq!(
                p.selected_features.len(),
                5,
                "5 features < 20: all are kept"
            );
        }
    }
}
