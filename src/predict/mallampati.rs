//! Automatic modified-Mallampati classification (thesis chapter 3, 3.2.2 and 3.4) on feature
//! vectors of the oral cavity (the AAM/texture coefficients are computed in `morphometry`):
//!
//! - features are standardised with the training set's mean and standard deviation (the SVMs'
//!   kernels and weights compare features on one scale);
//! - for each of the six pairs of classes a linear SVM ranks the features by recursive feature
//!   elimination, removing at each iteration the feature of smallest weight² [Guyon et al.,
//!   2002] (eq. 3.3), and the first N are kept;
//! - for each pair an RBF SVM on its N features, with C and γ chosen by 5-fold cross-validation
//!   on the training set (grouped by subject), is trained one-against-one;
//! - the class is the majority vote of the six SVMs; the thesis discarded the 3 of 100 images
//!   whose vote was tied and suggested "a probabilistic weighting of each classifier", so ties
//!   go to the tied class with the largest sum of pairwise Platt probabilities;
//! - evaluation is leave-one-subject-out (3.4).

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

use super::svm::{BinarySvm, Kernel, SvmError};

/// The modified Mallampati classes 1–4.
pub const CLASSES: [u8; 4] = [1, 2, 3, 4];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MallampatiError {
    #[error(
        "sample {index} (subject '{subject}') has Mallampati class {class}; classes are 1 to 4"
    )]
    BadClass {
        index: usize,
        subject: String,
        class: u8,
    },
    #[error("sample {index} (subject '{subject}') has {found} features, expected {expected}")]
    Dimension {
        index: usize,
        subject: String,
        expected: usize,
        found: usize,
    },
    #[error("sample {index} (subject '{subject}'), feature {feature} is not a finite number")]
    NonFinite {
        index: usize,
        subject: String,
        feature: usize,
    },
    #[error("Mallampati class {class} has {count} training samples; every class needs at least {needed}")]
    TooFewSamples {
        class: u8,
        count: usize,
        needed: usize,
    },
    #[error("invalid Mallampati setting {field}: {reason}")]
    Config { field: &'static str, reason: String },
    #[error(transparent)]
    Svm(#[from] SvmError),
    #[error("Mallampati features file {path}: {message}")]
    File { path: String, message: String },
    #[error("Mallampati features file {path}, line {line}, column '{column}': '{value}' is not {expected}")]
    Cell {
        path: String,
        line: u64,
        column: String,
        value: String,
        expected: &'static str,
    },
}

/// Largest features file read.
pub const MAX_FEATURES_FILE_BYTES: u64 = 256 * 1024 * 1024;

/// Reads samples from a CSV file: a header row, a subject column, a class column (1–4) and
/// numeric feature columns; `#` lines are comments. Errors name the line and column.
pub fn read_samples(
    path: &std::path::Path,
    subject_column: &str,
    class_column: &str,
) -> Result<Vec<MallampatiSample>, MallampatiError> {
    let display = path.display().to_string();
    let file_error = |message: String| MallampatiError::File {
        path: display.clone(),
        message,
    };
    let bytes = std::fs::metadata(path)
        .map_err(|e| file_error(e.to_string()))?
        .len();
    if bytes > MAX_FEATURES_FILE_BYTES {
        return Err(file_error(format!(
            "{bytes} bytes exceed the limit of {MAX_FEATURES_FILE_BYTES}"
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| file_error(e.to_string()))?;
    let mut reader = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| file_error(e.to_string()))?
        .iter()
        .map(|h| h.trim().to_string())
        .collect();
    let find = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| file_error(format!("no column named '{name}'")))
    };
    let (subject_index, class_index) = (find(subject_column)?, find(class_column)?);
    let feature_indices: Vec<usize> = (0..header.len())
        .filter(|&i| i != subject_index && i != class_index)
        .collect();
    let mut samples = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| file_error(e.to_string()))?;
        let line = record.position().map_or(0, |p| p.line());
        let cell = |index: usize, expected| MallampatiError::Cell {
            path: display.clone(),
            line,
            column: header[index].clone(),
            value: record[index].to_string(),
            expected,
        };
        let class = match record[class_index].trim().parse::<u8>() {
            Ok(c) if CLASSES.contains(&c) => c,
            _ => return Err(cell(class_index, "a Mallampati class 1 to 4")),
        };
        let features = feature_indices
            .iter()
            .map(|&i| {
                record[i]
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| cell(i, "a finite number"))
            })
            .collect::<Result<Vec<f64>, _>>()?;
        samples.push(MallampatiSample {
            subject: record[subject_index].trim().to_string(),
            class,
            features,
        });
    }
    Ok(samples)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MallampatiSample {
    pub subject: String,
    pub class: u8,
    pub features: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MallampatiConfig {
    /// N, features kept per pair (thesis: 33 texture coefficients gave the best accuracy).
    pub selected_features: usize,
    /// Penalty of the ranking linear SVMs.
    pub rfe_c: f64,
    pub c_grid: Vec<f64>,
    pub gamma_grid: Vec<f64>,
    /// Folds of the hyper-parameter cross-validation (thesis: 5).
    pub cv_folds: usize,
    pub seed: u64,
}

impl Default for MallampatiConfig {
    /// LibSVM's recommended coarse grid (C = 2⁻¹…2⁷, γ = 2⁻⁹…2⁻¹ in steps of 2²), centred on
    /// γ ≈ 1/N for standardised features.
    fn default() -> Self {
        Self {
            selected_features: 33,
            rfe_c: 1.0,
            c_grid: [-1, 1, 3, 5, 7].iter().map(|&e| 2f64.powi(e)).collect(),
            gamma_grid: [-9, -7, -5, -3, -1].iter().map(|&e| 2f64.powi(e)).collect(),
            cv_folds: 5,
            seed: 0,
        }
    }
}

/// One one-against-one classifier: `first` is the SVM's positive class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairClassifier {
    pub first: u8,
    pub second: u8,
    /// Feature indices kept by this pair's RFE, most important first.
    pub features: Vec<usize>,
    pub c: f64,
    pub gamma: f64,
    svm: BinarySvm,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MallampatiClassifier {
    means: Vec<f64>,
    scales: Vec<f64>,
    pub pairs: Vec<PairClassifier>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MallampatiPrediction {
    pub class: u8,
    /// Votes for classes 1–4.
    pub votes: [usize; 4],
    /// True if the majority vote was tied and the probabilities decided.
    pub tie_broken: bool,
}

fn validate(samples: &[MallampatiSample]) -> Result<usize, MallampatiError> {
    let dimension = samples.first().map_or(0, |s| s.features.len());
    for (index, s) in samples.iter().enumerate() {
        if !CLASSES.contains(&s.class) {
            return Err(MallampatiError::BadClass {
                index,
                subject: s.subject.clone(),
                class: s.class,
            });
        }
        if s.features.len() != dimension {
            return Err(MallampatiError::Dimension {
                index,
                subject: s.subject.clone(),
                expected: dimension,
                found: s.features.len(),
            });
        }
        if let Some(feature) = s.features.iter().position(|v| !v.is_finite()) {
            return Err(MallampatiError::NonFinite {
                index,
                subject: s.subject.clone(),
                feature,
            });
        }
    }
    Ok(dimension)
}

/// Linear-SVM recursive feature elimination: returns the features most important first (the
/// reverse of the elimination order).
pub fn rfe_ranking(x: &[Vec<f64>], positive: &[bool], c: f64) -> Result<Vec<usize>, SvmError> {
    let dimension = x.first().map_or(0, Vec::len);
    let mut remaining: Vec<usize> = (0..dimension).collect();
    let mut eliminated = Vec::with_capacity(dimension);
    while remaining.len() > 1 {
        let reduced: Vec<Vec<f64>> = x
            .iter()
            .map(|row| remaining.iter().map(|&f| row[f]).collect())
            .collect();
        let svm = BinarySvm::fit(&reduced, positive, Kernel::Linear, c)?;
        let w = svm.linear_weights().unwrap_or_default();
        let weight = |f: usize| w.get(f).map_or(0.0, |v| v * v);
        let weakest = (0..remaining.len())
            .min_by(|&a, &b| weight(a).total_cmp(&weight(b)).then(b.cmp(&a)))
            .unwrap_or(0);
        eliminated.push(remaining.remove(weakest));
    }
    eliminated.extend(remaining);
    eliminated.reverse();
    Ok(eliminated)
}

/// Folds over subjects (all images of a subject in one fold), subjects dealt in sorted order.
fn subject_folds(subjects: &[&str], folds: usize) -> Vec<Vec<usize>> {
    let distinct: Vec<&str> = subjects
        .iter()
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let folds = folds.clamp(2, distinct.len().max(2));
    let mut out = vec![Vec::new(); folds];
    for (i, s) in subjects.iter().enumerate() {
        let position = distinct.iter().position(|d| d == s).unwrap_or(0);
        out[position % folds].push(i);
    }
    out.retain(|f| !f.is_empty());
    out
}

impl MallampatiClassifier {
    pub fn train(
        samples: &[MallampatiSample],
        config: &MallampatiConfig,
    ) -> Result<Self, MallampatiError> {
        let dimension = validate(samples)?;
        if config.selected_features == 0 || config.c_grid.is_empty() || config.gamma_grid.is_empty()
        {
            return Err(MallampatiError::Config {
                field: "selected_features/c_grid/gamma_grid",
                reason: "must not be empty".into(),
            });
        }
        for class in CLASSES {
            let count = samples.iter().filter(|s| s.class == class).count();
            if count < 2 {
                return Err(MallampatiError::TooFewSamples {
                    class,
                    count,
                    needed: 2,
                });
            }
        }
        let n = samples.len() as f64;
        let means: Vec<f64> = (0..dimension)
            .map(|f| samples.iter().map(|s| s.features[f]).sum::<f64>() / n)
            .collect();
        let scales: Vec<f64> = (0..dimension)
            .map(|f| {
                let var = samples
                    .iter()
                    .map(|s| (s.features[f] - means[f]).powi(2))
                    .sum::<f64>()
                    / n;
                if var > 0.0 {
                    var.sqrt()
                } else {
                    1.0
                }
            })
            .collect();
        let standardised: Vec<Vec<f64>> = samples
            .iter()
            .map(|s| {
                s.features
                    .iter()
                    .enumerate()
                    .map(|(f, v)| (v - means[f]) / scales[f])
                    .collect()
            })
            .collect();
        let mut pairs = Vec::new();
        for (a_index, &first) in CLASSES.iter().enumerate() {
            for &second in &CLASSES[a_index + 1..] {
                let members: Vec<usize> = (0..samples.len())
                    .filter(|&i| samples[i].class == first || samples[i].class == second)
                    .collect();
                let positive: Vec<bool> =
                    members.iter().map(|&i| samples[i].class == first).collect();
                let x: Vec<Vec<f64>> = members.iter().map(|&i| standardised[i].clone()).collect();
                let ranking = rfe_ranking(&x, &positive, config.rfe_c)?;
                let features: Vec<usize> = ranking
                    .into_iter()
                    .take(config.selected_features.min(dimension))
                    .collect();
                let x_selected: Vec<Vec<f64>> = x
                    .iter()
                    .map(|row| features.iter().map(|&f| row[f]).collect())
                    .collect();
                let subjects: Vec<&str> = members
                    .iter()
                    .map(|&i| samples[i].subject.as_str())
                    .collect();
                let (c, gamma) = select_hyperparameters(&x_selected, &positive, &subjects, config)?;
                let svm = BinarySvm::fit_with_probability(
                    &x_selected,
                    &positive,
                    Kernel::Rbf { gamma },
                    c,
                    config.cv_folds,
                    config.seed,
                )?;
                pairs.push(PairClassifier {
                    first,
                    second,
                    features,
                    c,
                    gamma,
                    svm,
                });
            }
        }
        Ok(Self {
            means,
            scales,
            pairs,
        })
    }

    pub fn predict(&self, features: &[f64]) -> Result<MallampatiPrediction, MallampatiError> {
        if features.len() != self.means.len() {
            return Err(MallampatiError::Dimension {
                index: 0,
                subject: String::new(),
                expected: self.means.len(),
                found: features.len(),
            });
        }
        if let Some(feature) = features.iter().position(|v| !v.is_finite()) {
            return Err(MallampatiError::NonFinite {
                index: 0,
                subject: String::new(),
                feature,
            });
        }
        let z: Vec<f64> = features
            .iter()
            .enumerate()
            .map(|(f, v)| (v - self.means[f]) / self.scales[f])
            .collect();
        let mut votes = [0usize; 4];
        let mut probability = [0.0f64; 4];
        for pair in &self.pairs {
            let x: Vec<f64> = pair.features.iter().map(|&f| z[f]).collect();
            let (first, second) = (pair.first as usize - 1, pair.second as usize - 1);
            votes[if pair.svm.decision(&x) > 0.0 {
                first
            } else {
                second
            }] += 1;
            let p = pair.svm.probability(&x).unwrap_or(0.5);
            probability[first] += p;
            probability[second] += 1.0 - p;
        }
        let most = votes.iter().copied().max().unwrap_or(0);
        let tied: Vec<usize> = (0..4).filter(|&c| votes[c] == most).collect();
        let winner = tied
            .iter()
            .copied()
            .max_by(|&a, &b| probability[a].total_cmp(&probability[b]).then(b.cmp(&a)))
            .unwrap_or(0);
        Ok(MallampatiPrediction {
            class: CLASSES[winner],
            votes,
            tie_broken: tied.len() > 1,
        })
    }
}

/// (C, γ) of highest cross-validated accuracy; ties keep the earlier (smaller C, smaller γ).
fn select_hyperparameters(
    x: &[Vec<f64>],
    positive: &[bool],
    subjects: &[&str],
    config: &MallampatiConfig,
) -> Result<(f64, f64), SvmError> {
    let folds = subject_folds(subjects, config.cv_folds);
    let mut best = (config.c_grid[0], config.gamma_grid[0]);
    let mut best_correct = 0usize;
    for &c in &config.c_grid {
        for &gamma in &config.gamma_grid {
            let mut correct = 0;
            for held in &folds {
                let kept: Vec<usize> = (0..x.len()).filter(|i| !held.contains(i)).collect();
                let y_kept: Vec<bool> = kept.iter().map(|&i| positive[i]).collect();
                let positives = y_kept.iter().filter(|&&p| p).count();
                if positives == 0 || positives == kept.len() {
                    // A fold whose training part has one class predicts that class.
                    correct += held
                        .iter()
                        .filter(|&&i| positive[i] == (positives > 0))
                        .count();
                    continue;
                }
                let x_kept: Vec<Vec<f64>> = kept.iter().map(|&i| x[i].clone()).collect();
                let svm = BinarySvm::fit(&x_kept, &y_kept, Kernel::Rbf { gamma }, c)?;
                correct += held
                    .iter()
                    .filter(|&&i| (svm.decision(&x[i]) > 0.0) == positive[i])
                    .count();
            }
            if correct > best_correct {
                best_correct = correct;
                best = (c, gamma);
            }
        }
    }
    Ok(best)
}

/// Leave-one-subject-out evaluation (thesis 3.4, Table 3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LosoReport {
    /// confusion[true class − 1][predicted class − 1].
    pub confusion: [[usize; 4]; 4],
    /// Share of correctly classified samples, ties broken by probability.
    pub accuracy: f64,
    /// Samples whose vote was tied (the thesis discarded them).
    pub ties: usize,
    /// Accuracy over the samples without a tied vote (the thesis' OA).
    pub accuracy_without_ties: f64,
}

pub fn leave_one_subject_out(
    samples: &[MallampatiSample],
    config: &MallampatiConfig,
) -> Result<LosoReport, MallampatiError> {
    validate(samples)?;
    let subjects: BTreeSet<&str> = samples.iter().map(|s| s.subject.as_str()).collect();
    let mut confusion = [[0usize; 4]; 4];
    let (mut correct, mut ties, mut correct_untied) = (0usize, 0usize, 0usize);
    for subject in subjects {
        let training: Vec<MallampatiSample> = samples
            .iter()
            .filter(|s| s.subject != subject)
            .cloned()
            .collect();
        let classifier = MallampatiClassifier::train(&training, config)?;
        for sample in samples.iter().filter(|s| s.subject == subject) {
            let prediction = classifier.predict(&sample.features)?;
            confusion[sample.class as usize - 1][prediction.class as usize - 1] += 1;
            let right = prediction.class == sample.class;
            correct += usize::from(right);
            if prediction.tie_broken {
                ties += 1;
            } else {
                correct_untied += usize::from(right);
            }
        }
    }
    let n = samples.len();
    Ok(LosoReport {
        confusion,
        accuracy: correct as f64 / n.max(1) as f64,
        ties,
        accuracy_without_ties: correct_untied as f64 / (n - ties).max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Four classes whose means differ along the first two of `dimension` features (class k at
    /// (k·spacing, (k mod 2)·spacing)), the other features pure noise, unit variance.
    fn samples(
        per_class: usize,
        dimension: usize,
        spacing: f64,
        seed: u64,
    ) -> Vec<MallampatiSample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        for class in CLASSES {
            for i in 0..per_class {
                let mut features: Vec<f64> = (0..dimension)
                    .map(|_| rng.random::<f64>() * 2.0 - 1.0)
                    .collect();
                features[0] += class as f64 * spacing;
                features[1] += f64::from(class % 2) * spacing;
                out.push(MallampatiSample {
                    subject: format!("s{class}-{i}"),
                    class,
                    features,
                });
            }
        }
        out
    }

    #[test]
    fn rfe_keeps_the_discriminating_feature() {
        let data = samples(10, 6, 3.0, 1);
        let pair: Vec<&MallampatiSample> = data
            .iter()
            .filter(|s| s.class == 1 || s.class == 2)
            .collect();
        let x: Vec<Vec<f64>> = pair.iter().map(|s| s.features.clone()).collect();
        let positive: Vec<bool> = pair.iter().map(|s| s.class == 1).collect();
        let ranking = rfe_ranking(&x, &positive, 1.0).unwrap();
        assert_eq!(ranking.len(), 6);
        // Classes 1 and 2 differ by 3 (in uniform noise of width 2) on both features 0 and 1.
        assert!(
            ranking[..2].contains(&0) && ranking[..2].contains(&1),
            "{ranking:?}"
        );
    }

    #[test]
    fn separable_classes_are_recognised_leave_one_subject_out() {
        // Class means 3 apart with noise in [−1, 1]: every class is separable, so LOSO must be
        // perfect (a mistake means the voting, the RFE or the SVMs are wrong).
        let data = samples(6, 5, 3.0, 2);
        let config = MallampatiConfig {
            selected_features: 2,
            c_grid: vec![1.0, 10.0],
            gamma_grid: vec![0.1, 1.0],
            cv_folds: 3,
            ..Default::default()
        };
        let report = leave_one_subject_out(&data, &config).unwrap();
        assert_eq!(report.accuracy, 1.0, "{report:?}");
        for (class, row) in report.confusion.iter().enumerate() {
            assert_eq!(row[class], 6);
        }
    }

    #[test]
    fn features_files_are_read_and_bad_cells_named() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.csv");
        std::fs::write(
            &good,
            "# texture coefficients\nsubject,mallampati,b1,b2\nA,1,0.5,-1\nB,4,1.5,2\n",
        )
        .unwrap();
        let samples = read_samples(&good, "subject", "mallampati").unwrap();
        assert_eq!(
            samples[1],
            MallampatiSample {
                subject: "B".into(),
                class: 4,
                features: vec![1.5, 2.0]
            }
        );
        let bad = dir.path().join("bad.csv");
        std::fs::write(&bad, "subject,mallampati,b1\nA,1,0.5\nB,5,1.5\n").unwrap();
        let err = read_samples(&bad, "subject", "mallampati").unwrap_err();
        assert!(
            matches!(&err, MallampatiError::Cell { line: 3, column, .. } if column == "mallampati"),
            "{err}"
        );
        assert!(err.to_string().contains("bad.csv"));
    }

    #[test]
    fn bad_samples_are_rejected() {
        let mut data = samples(3, 3, 3.0, 3);
        data[2].class = 5;
        assert!(matches!(
            MallampatiClassifier::train(&data, &MallampatiConfig::default()),
            Err(MallampatiError::BadClass { index: 2, .. })
        ));
        let mut data = samples(3, 3, 3.0, 3);
        data[1].features[0] = f64::NAN;
        assert!(matches!(
            MallampatiClassifier::train(&data, &MallampatiConfig::default()),
            Err(MallampatiError::NonFinite { index: 1, .. })
        ));
        let data: Vec<MallampatiSample> = samples(3, 3, 3.0, 3)
            .into_iter()
            .filter(|s| s.class != 4)
            .collect();
        assert!(matches!(
            MallampatiClassifier::train(&data, &MallampatiConfig::default()),
            Err(MallampatiError::TooFewSamples { class: 4, .. })
        ));
    }
}
