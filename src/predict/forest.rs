//! Random forest of CART trees with the entropy criterion (thesis 4.3.3, "Feature selection and
//! classification"), written here rather than taken from a crate.
//!
//! Why our own: the thesis' classifier is scikit-learn's `RandomForestClassifier` with
//! `criterion="entropy"`, bootstrap bagging and a random feature subset per split, and its
//! feature selection needs Breiman's out-of-bag permutation importance. The Rust crates that
//! exist either lack the entropy criterion, class probabilities averaged over leaf frequencies,
//! out-of-bag bookkeeping, or seeded determinism that survives multi-threading (each needs all
//! four), and the protocol trains thousands of forests per evaluation so speed matters. The
//! algorithm below mirrors scikit-learn's defaults so that the two can be compared on the same
//! partitions (`tests/data/predict/compare_sklearn.py`):
//!
//! - each tree is grown on a bootstrap sample of the training set (n draws with replacement);
//! - at every node a random subset of `max_features` features is examined (drawn without
//!   replacement; if all drawn features are constant on the node, drawing continues until one
//!   is not, as scikit-learn does), each by sorting the node's samples on that feature and
//!   sweeping every cut between two distinct values; the cut minimising the weighted child
//!   entropy (maximising information gain) wins and its threshold is the midpoint of the two
//!   values;
//! - nodes are split until pure (no depth limit, one sample per leaf at minimum), as in
//!   scikit-learn's defaults;
//! - a tree's class probabilities are the class frequencies of the training samples in the leaf,
//!   and the forest's probabilities are the mean over trees.
//!
//! Determinism: every tree draws from its own ChaCha stream whose seed is taken, in tree order,
//! from a stream seeded with [`ForestParams::seed`], so a forest is bit-identical whatever the
//! number of threads.
//!
//! Missing values are not imputed: [`FeatureMatrix::from_columns`] rejects NaN and infinities
//! with an error naming the feature column and the sample, because silently imputing a
//! morphological measurement would hide a failed landmark fit from the clinician.

use rand::seq::SliceRandom;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Errors of training and applying a forest.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ForestError {
    #[error("feature column '{feature}' has a non-finite value ({value}) at sample {sample}")]
    NonFinite {
        feature: String,
        sample: usize,
        value: f64,
    },
    #[error("feature column '{feature}' has {found} values, expected {expected}")]
    ColumnLength {
        feature: String,
        expected: usize,
        found: usize,
    },
    #[error("{names} feature names given for {columns} feature columns")]
    NameCount { names: usize, columns: usize },
    #[error("cannot train a forest on an empty training set")]
    EmptyTrainingSet,
    #[error("cannot train a forest without features")]
    NoFeatures,
    #[error("{labels} labels given for {samples} samples")]
    LabelCount { labels: usize, samples: usize },
    #[error("label {label} of sample {sample} is not below the number of classes {n_classes}")]
    LabelOutOfRange {
        sample: usize,
        label: usize,
        n_classes: usize,
    },
    #[error("invalid forest parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    #[error("the forest was trained on {expected} features but the samples have {found}")]
    FeatureCountMismatch { expected: usize, found: usize },
    #[error("feature index {index} is out of range for {n_features} features")]
    FeatureIndex { index: usize, n_features: usize },
    #[error("sample index {index} is out of range for {n_samples} samples")]
    SampleIndex { index: usize, n_samples: usize },
    #[error("stored forest is malformed: tree {tree}, node {node}: {reason}")]
    Malformed {
        tree: usize,
        node: usize,
        reason: String,
    },
}

/// Samples × features, stored column by column (a feature's values are contiguous, which is what
/// the split search reads), every value finite.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMatrix {
    names: Vec<String>,
    n_samples: usize,
    values: Vec<f64>,
}

impl FeatureMatrix {
    /// Builds a matrix from one vector per feature; every column must have the same length and
    /// finite values (the error names the column and the sample).
    pub fn from_columns(names: Vec<String>, columns: Vec<Vec<f64>>) -> Result<Self, ForestError> {
        if names.len() != columns.len() {
            return Err(ForestError::NameCount {
                names: names.len(),
                columns: columns.len(),
            });
        }
        let n_samples = columns.first().map_or(0, Vec::len);
        let mut values = Vec::with_capacity(n_samples * columns.len());
        for (name, column) in names.iter().zip(&columns) {
            if column.len() != n_samples {
                return Err(ForestError::ColumnLength {
                    feature: name.clone(),
                    expected: n_samples,
                    found: column.len(),
                });
            }
            if let Some((sample, &value)) = column.iter().enumerate().find(|(_, v)| !v.is_finite())
            {
                return Err(ForestError::NonFinite {
                    feature: name.clone(),
                    sample,
                    value,
                });
            }
            values.extend_from_slice(column);
        }
        Ok(Self {
            names,
            n_samples,
            values,
        })
    }

    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    pub fn n_features(&self) -> usize {
        self.names.len()
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The values of one feature over all samples.
    pub fn column(&self, feature: usize) -> &[f64] {
        &self.values[feature * self.n_samples..(feature + 1) * self.n_samples]
    }

    pub fn value(&self, sample: usize, feature: usize) -> f64 {
        self.values[feature * self.n_samples + sample]
    }

    /// The sub-matrix of the given samples (in the given order) and features (in the given order).
    pub fn select(&self, samples: &[usize], features: &[usize]) -> Result<Self, ForestError> {
        if let Some(&index) = samples.iter().find(|&&s| s >= self.n_samples) {
            return Err(ForestError::SampleIndex {
                index,
                n_samples: self.n_samples,
            });
        }
        if let Some(&index) = features.iter().find(|&&f| f >= self.n_features()) {
            return Err(ForestError::FeatureIndex {
                index,
                n_features: self.n_features(),
            });
        }
        let mut values = Vec::with_capacity(samples.len() * features.len());
        for &f in features {
            let column = self.column(f);
            values.extend(samples.iter().map(|&s| column[s]));
        }
        Ok(Self {
            names: features.iter().map(|&f| self.names[f].clone()).collect(),
            n_samples: samples.len(),
            values,
        })
    }
}

/// Hyper-parameters of a forest. Everything not listed is fixed at scikit-learn's defaults
/// (bootstrap, no depth limit, one sample per leaf at minimum).
#[derive(Debug, Clone, PartialEq)]
pub struct ForestParams {
    /// Number of trees (the thesis does not state it; 100 is scikit-learn's default).
    pub n_trees: usize,
    /// Features examined per split (thesis 4.3.3 searches 0.5√N–2√N).
    pub max_features: usize,
    pub seed: u64,
    /// Threads used to grow trees (1 = on the calling thread); does not change the result.
    pub n_threads: usize,
}

impl ForestParams {
    /// scikit-learn's `max_features="sqrt"`: ⌊√N⌋, at least 1.
    pub fn for_features(n_features: usize, n_trees: usize, seed: u64, n_threads: usize) -> Self {
        let max_features = ((n_features as f64).sqrt().floor() as usize).max(1);
        Self {
            n_trees,
            max_features,
            seed,
            n_threads,
        }
    }
}

const LEAF: u32 = u32::MAX;

/// One node of a tree: an internal node sends samples with `value(feature) <= threshold` to
/// `left`, the others to `right`; a leaf (`feature == LEAF`) keeps in `left` the offset of its
/// class probabilities in [`Tree::leaf_probabilities`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Node {
    feature: u32,
    threshold: f64,
    left: u32,
    right: u32,
}

/// A fully grown CART tree. Serialised with its nodes and leaf probabilities only; the training
/// bookkeeping (out-of-bag samples, features used) is not kept in a stored model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tree {
    nodes: Vec<Node>,
    leaf_probabilities: Vec<f64>,
    n_classes: usize,
    /// Training samples not drawn into this tree's bootstrap sample (Breiman's out-of-bag set).
    #[serde(skip)]
    out_of_bag: Vec<u32>,
    /// Which features appear in at least one split (permuting any other changes nothing).
    #[serde(skip)]
    uses_feature: Vec<bool>,
}

impl Tree {
    /// Class probabilities of the leaf reached by a sample whose feature values `value` returns.
    fn leaf(&self, value: impl Fn(usize) -> f64) -> &[f64] {
        let mut node = self.nodes[0];
        while node.feature != LEAF {
            let next = if value(node.feature as usize) <= node.threshold {
                node.left
            } else {
                node.right
            };
            node = self.nodes[next as usize];
        }
        let start = node.left as usize;
        &self.leaf_probabilities[start..start + self.n_classes]
    }

    /// Number of nodes (internal and leaves).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// The class a tree votes for: the most frequent class in the leaf (lowest index on ties).
    fn vote(&self, value: impl Fn(usize) -> f64) -> usize {
        argmax(self.leaf(value))
    }
}

fn argmax(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

/// A trained random forest. A deserialised forest must pass [`RandomForest::validate`] before
/// use (the model loader does this).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RandomForest {
    trees: Vec<Tree>,
    n_features: usize,
    n_classes: usize,
    n_training_samples: usize,
}

/// The error whose increase under permutation measures a feature's importance.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum ImportanceMeasure {
    /// The out-of-bag misclassification rate, as the thesis states (4.3.3, after Breiman 2001).
    Misclassification,
    /// The mean of the per-class out-of-bag error rates. With 6% difficult patients the trees'
    /// votes are right for almost every control, so permuting a feature that only separates the
    /// difficult patients hardly moves the plain misclassification rate and the ranking is
    /// decided by noise; weighting each class equally restores the signal, in the spirit of the
    /// thesis' own choices of entropy and AUC for their insensitivity to class imbalance.
    BalancedError,
}

/// Out-of-bag permutation importance of every feature (Breiman 2001, as used in thesis 4.3.3).
#[derive(Debug, Clone, PartialEq)]
pub struct PermutationImportance {
    pub measure: ImportanceMeasure,
    /// Out-of-bag error of the trees with all features intact.
    pub oob_error: f64,
    /// Per feature: the increase of that error when the feature is permuted among each tree's
    /// out-of-bag samples. The thesis reports it as a percent increase over `oob_error`, which
    /// is the same ranking (one common divisor).
    pub error_increase: Vec<f64>,
}

impl PermutationImportance {
    /// Feature indices from most to least important; equal importances keep column order so the
    /// ranking is deterministic.
    pub fn ranking(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.error_increase.len()).collect();
        order.sort_by(|&a, &b| {
            self.error_increase[b]
                .total_cmp(&self.error_increase[a])
                .then(a.cmp(&b))
        });
        order
    }
}

impl RandomForest {
    /// Trains a forest on `x` with class labels `y` in `0..n_classes`.
    pub fn fit(
        x: &FeatureMatrix,
        y: &[usize],
        n_classes: usize,
        params: &ForestParams,
    ) -> Result<Self, ForestError> {
        if x.n_samples() == 0 {
            return Err(ForestError::EmptyTrainingSet);
        }
        if x.n_features() == 0 {
            return Err(ForestError::NoFeatures);
        }
        if y.len() != x.n_samples() {
            return Err(ForestError::LabelCount {
                labels: y.len(),
                samples: x.n_samples(),
            });
        }
        if n_classes < 2 {
            return Err(ForestError::InvalidParameter {
                name: "n_classes",
                reason: format!("{n_classes} < 2"),
            });
        }
        if let Some((sample, &label)) = y.iter().enumerate().find(|(_, &l)| l >= n_classes) {
            return Err(ForestError::LabelOutOfRange {
                sample,
                label,
                n_classes,
            });
        }
        if params.n_trees == 0 {
            return Err(ForestError::InvalidParameter {
                name: "n_trees",
                reason: "must be at least 1".into(),
            });
        }
        if params.max_features == 0 || params.max_features > x.n_features() {
            return Err(ForestError::InvalidParameter {
                name: "max_features",
                reason: format!("{} is not in 1..={}", params.max_features, x.n_features()),
            });
        }
        if x.n_samples() >= u32::MAX as usize {
            return Err(ForestError::InvalidParameter {
                name: "samples",
                reason: "too many samples".into(),
            });
        }
        let mut seeder = ChaCha8Rng::seed_from_u64(params.seed);
        let tree_seeds: Vec<u64> = (0..params.n_trees).map(|_| seeder.next_u64()).collect();
        let xlogx = XLogX::new(x.n_samples());
        let trees = parallel_map(params.n_trees, params.n_threads, |t| {
            grow_tree(x, y, n_classes, params.max_features, tree_seeds[t], &xlogx)
        });
        Ok(Self {
            trees,
            n_features: x.n_features(),
            n_classes,
            n_training_samples: x.n_samples(),
        })
    }

    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// Checks a forest read from a file: every split names an existing feature with a finite
    /// threshold and points to children stored after it (so traversal always ends at a leaf),
    /// every leaf holds a probability vector of the forest's class count. Without this a
    /// corrupted model file could index out of bounds or loop forever.
    pub fn validate(&self) -> Result<(), ForestError> {
        let malformed =
            |tree, node, reason: String| Err(ForestError::Malformed { tree, node, reason });
        if self.trees.is_empty() {
            return malformed(0, 0, "the forest has no trees".into());
        }
        if self.n_classes < 2 || self.n_features == 0 {
            return malformed(
                0,
                0,
                format!(
                    "{} classes and {} features",
                    self.n_classes, self.n_features
                ),
            );
        }
        for (t, tree) in self.trees.iter().enumerate() {
            if tree.nodes.is_empty() {
                return malformed(t, 0, "no nodes".into());
            }
            if tree.n_classes != self.n_classes {
                return malformed(
                    t,
                    0,
                    format!(
                        "{} classes, the forest has {}",
                        tree.n_classes, self.n_classes
                    ),
                );
            }
            if tree.nodes.len() >= LEAF as usize
                || tree
                    .leaf_probabilities
                    .iter()
                    .any(|p| !(0.0..=1.0).contains(p))
            {
                return malformed(t, 0, "node count or leaf probabilities out of range".into());
            }
            for (i, node) in tree.nodes.iter().enumerate() {
                if node.feature == LEAF {
                    let start = node.left as usize;
                    if start + self.n_classes > tree.leaf_probabilities.len() {
                        return malformed(
                            t,
                            i,
                            format!("leaf offset {start} beyond the stored probabilities"),
                        );
                    }
                } else if node.feature as usize >= self.n_features || !node.threshold.is_finite() {
                    return malformed(
                        t,
                        i,
                        format!("split on feature {} at {}", node.feature, node.threshold),
                    );
                } else if node.left as usize <= i
                    || node.right as usize <= i
                    || node.left.max(node.right) as usize >= tree.nodes.len()
                {
                    return malformed(t, i, format!("children {} and {}", node.left, node.right));
                }
            }
        }
        Ok(())
    }

    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    pub fn trees(&self) -> &[Tree] {
        &self.trees
    }

    fn check_features(&self, x: &FeatureMatrix) -> Result<(), ForestError> {
        if x.n_features() != self.n_features {
            return Err(ForestError::FeatureCountMismatch {
                expected: self.n_features,
                found: x.n_features(),
            });
        }
        Ok(())
    }

    /// Class probabilities, sample-major (`n_samples × n_classes`): the mean over trees of the
    /// class frequencies in the leaf each tree sends the sample to.
    pub fn predict_proba(&self, x: &FeatureMatrix) -> Result<Vec<f64>, ForestError> {
        self.check_features(x)?;
        let mut sums = vec![0.0; x.n_samples() * self.n_classes];
        for tree in &self.trees {
            for s in 0..x.n_samples() {
                let leaf = tree.leaf(|f| x.value(s, f));
                for (acc, p) in sums[s * self.n_classes..(s + 1) * self.n_classes]
                    .iter_mut()
                    .zip(leaf)
                {
                    *acc += p;
                }
            }
        }
        let scale = 1.0 / self.trees.len() as f64;
        sums.iter_mut().for_each(|v| *v *= scale);
        Ok(sums)
    }

    /// Probability of class 1 for each sample (the *difficult* class in the binary problems).
    pub fn predict_positive(&self, x: &FeatureMatrix) -> Result<Vec<f64>, ForestError> {
        let proba = self.predict_proba(x)?;
        Ok(proba.chunks(self.n_classes).map(|p| p[1]).collect())
    }

    /// Breiman's out-of-bag permutation importance (thesis 4.3.3): for every tree, the feature's
    /// values are shuffled among that tree's out-of-bag samples and the tree's wrong votes on
    /// them are counted again, per class. Errors are pooled over trees: with
    /// [`ImportanceMeasure::Misclassification`] each wrong vote weighs 1 / (all out-of-bag
    /// votes), with [`ImportanceMeasure::BalancedError`] 1 / (classes × out-of-bag votes on its
    /// class). `x` and `y` must be the training data the forest was fitted on.
    pub fn permutation_importance(
        &self,
        x: &FeatureMatrix,
        y: &[usize],
        measure: ImportanceMeasure,
        seed: u64,
        n_threads: usize,
    ) -> Result<PermutationImportance, ForestError> {
        self.check_features(x)?;
        if x.n_samples() != self.n_training_samples || y.len() != x.n_samples() {
            return Err(ForestError::LabelCount {
                labels: y.len(),
                samples: self.n_training_samples,
            });
        }
        if self
            .trees
            .iter()
            .any(|t| t.uses_feature.len() != self.n_features)
        {
            return Err(ForestError::InvalidParameter {
                name: "forest",
                reason: "a forest read from a file keeps no out-of-bag samples; importance needs the trained forest".into(),
            });
        }
        let mut seeder = ChaCha8Rng::seed_from_u64(seed);
        let tree_seeds: Vec<u64> = (0..self.trees.len()).map(|_| seeder.next_u64()).collect();
        let (n_features, n_classes) = (self.n_features, self.n_classes);
        // Per tree: out-of-bag votes per class, wrong votes per class intact, and per feature the
        // change of wrong votes per class when it is permuted.
        let per_tree = parallel_map(self.trees.len(), n_threads, |t| {
            let tree = &self.trees[t];
            let mut rng = ChaCha8Rng::seed_from_u64(tree_seeds[t]);
            let oob = &tree.out_of_bag;
            let mut votes = vec![0i64; n_classes];
            let mut base_errors = vec![0i64; n_classes];
            for &s in oob {
                let s = s as usize;
                votes[y[s]] += 1;
                if tree.vote(|f| x.value(s, f)) != y[s] {
                    base_errors[y[s]] += 1;
                }
            }
            let mut increases = vec![0i64; n_features * n_classes];
            let mut permuted: Vec<f64> = Vec::with_capacity(oob.len());
            for feature in 0..n_features {
                if !tree.uses_feature[feature] {
                    continue;
                }
                permuted.clear();
                permuted.extend(oob.iter().map(|&s| x.value(s as usize, feature)));
                permuted.shuffle(&mut rng);
                let increase = &mut increases[feature * n_classes..(feature + 1) * n_classes];
                for (&s, &shuffled) in oob.iter().zip(&permuted) {
                    let s = s as usize;
                    if tree.vote(|f| {
                        if f == feature {
                            shuffled
                        } else {
                            x.value(s, f)
                        }
                    }) != y[s]
                    {
                        increase[y[s]] += 1;
                    }
                }
                for (inc, base) in increase.iter_mut().zip(&base_errors) {
                    *inc -= base;
                }
            }
            (votes, base_errors, increases)
        });
        let mut votes = vec![0i64; n_classes];
        let mut base_errors = vec![0i64; n_classes];
        let mut increases = vec![0i64; n_features * n_classes];
        for (tree_votes, tree_errors, tree_increases) in &per_tree {
            votes.iter_mut().zip(tree_votes).for_each(|(a, b)| *a += b);
            base_errors
                .iter_mut()
                .zip(tree_errors)
                .for_each(|(a, b)| *a += b);
            increases
                .iter_mut()
                .zip(tree_increases)
                .for_each(|(a, b)| *a += b);
        }
        let total_votes: i64 = votes.iter().sum();
        let weights: Vec<f64> = votes
            .iter()
            .map(|&v| match measure {
                ImportanceMeasure::Misclassification => 1.0 / total_votes.max(1) as f64,
                ImportanceMeasure::BalancedError if v > 0 => {
                    let present = votes.iter().filter(|&&c| c > 0).count();
                    1.0 / (present as f64 * v as f64)
                }
                ImportanceMeasure::BalancedError => 0.0,
            })
            .collect();
        let weighted = |counts: &[i64]| {
            counts
                .iter()
                .zip(&weights)
                .map(|(&c, w)| c as f64 * w)
                .sum::<f64>()
        };
        Ok(PermutationImportance {
            measure,
            oob_error: weighted(&base_errors),
            error_increase: increases.chunks(n_classes).map(weighted).collect(),
        })
    }
}

/// `k ln k` for every integer count up to the training-set size: the weighted child entropy
/// n·H = n ln n − Σ_c n_c ln n_c becomes table look-ups in the split sweep.
struct XLogX(Vec<f64>);

impl XLogX {
    fn new(max: usize) -> Self {
        Self(
            (0..=max)
                .map(|k| {
                    if k == 0 {
                        0.0
                    } else {
                        k as f64 * (k as f64).ln()
                    }
                })
                .collect(),
        )
    }

    /// n·H(counts) in nats, with n = Σ counts.
    fn weighted_entropy(&self, counts: &[usize], n: usize) -> f64 {
        self.0[n] - counts.iter().map(|&c| self.0[c]).sum::<f64>()
    }
}

/// Runs `f(0..n)` on up to `n_threads` scoped threads (contiguous chunks) and returns the results
/// in index order.
pub(crate) fn parallel_map<T: Send>(
    n: usize,
    n_threads: usize,
    f: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let n_threads = n_threads.clamp(1, n.max(1));
    if n_threads == 1 {
        return (0..n).map(f).collect();
    }
    let chunk = n.div_ceil(n_threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n_threads)
            .map(|t| {
                let f = &f;
                scope.spawn(move || {
                    (t * chunk..((t + 1) * chunk).min(n))
                        .map(f)
                        .collect::<Vec<T>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| match h.join() {
                Ok(results) => results,
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    })
}

/// The best cut found on one node.
struct Split {
    feature: usize,
    threshold: f64,
    /// Weighted child entropy n_L·H_L + n_R·H_R (lower is better).
    cost: f64,
}

struct TreeBuilder<'a> {
    x: &'a FeatureMatrix,
    y: &'a [usize],
    n_classes: usize,
    max_features: usize,
    xlogx: &'a XLogX,
    rng: ChaCha8Rng,
    features: Vec<usize>,
    sort_buffer: Vec<(f64, u32)>,
    left_counts: Vec<usize>,
    right_counts: Vec<usize>,
}

fn grow_tree(
    x: &FeatureMatrix,
    y: &[usize],
    n_classes: usize,
    max_features: usize,
    seed: u64,
    xlogx: &XLogX,
) -> Tree {
    let n = x.n_samples();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut in_bag = vec![false; n];
    let mut samples: Vec<u32> = (0..n)
        .map(|_| {
            let s = rng.random_range(0..n);
            in_bag[s] = true;
            s as u32
        })
        .collect();
    let out_of_bag = (0..n as u32).filter(|&s| !in_bag[s as usize]).collect();
    let mut builder = TreeBuilder {
        x,
        y,
        n_classes,
        max_features,
        xlogx,
        rng,
        features: (0..x.n_features()).collect(),
        sort_buffer: Vec::with_capacity(n),
        left_counts: vec![0; n_classes],
        right_counts: vec![0; n_classes],
    };
    let mut tree = Tree {
        nodes: Vec::new(),
        leaf_probabilities: Vec::new(),
        n_classes,
        out_of_bag,
        uses_feature: vec![false; x.n_features()],
    };
    // Depth-first with an explicit stack: (node index, sample range). Children are reserved
    // when their parent splits so node indices are stable.
    tree.nodes.push(Node {
        feature: LEAF,
        threshold: 0.0,
        left: 0,
        right: 0,
    });
    let mut stack = vec![(0usize, 0usize, n)];
    let mut counts = vec![0usize; n_classes];
    while let Some((node, start, end)) = stack.pop() {
        let node_samples = &mut samples[start..end];
        counts.iter_mut().for_each(|c| *c = 0);
        for &s in node_samples.iter() {
            counts[y[s as usize]] += 1;
        }
        let impure = counts.iter().filter(|&&c| c > 0).count() > 1;
        let split = if impure {
            builder.best_split(node_samples)
        } else {
            None
        };
        match split {
            Some(split) => {
                let mid = partition(node_samples, |s| {
                    x.value(s as usize, split.feature) <= split.threshold
                });
                let left = tree.nodes.len();
                tree.nodes.push(Node {
                    feature: LEAF,
                    threshold: 0.0,
                    left: 0,
                    right: 0,
                });
                tree.nodes.push(Node {
                    feature: LEAF,
                    threshold: 0.0,
                    left: 0,
                    right: 0,
                });
                tree.nodes[node] = Node {
                    feature: split.feature as u32,
                    threshold: split.threshold,
                    left: left as u32,
                    right: left as u32 + 1,
                };
                tree.uses_feature[split.feature] = true;
                stack.push((left + 1, start + mid, end));
                stack.push((left, start, start + mid));
            }
            None => {
                let offset = tree.leaf_probabilities.len();
                let size = (end - start) as f64;
                tree.leaf_probabilities
                    .extend(counts.iter().map(|&c| c as f64 / size));
                tree.nodes[node] = Node {
                    feature: LEAF,
                    threshold: 0.0,
                    left: offset as u32,
                    right: 0,
                };
            }
        }
    }
    tree
}

/// Moves the samples satisfying `goes_left` to the front; returns how many there are.
fn partition(samples: &mut [u32], goes_left: impl Fn(u32) -> bool) -> usize {
    let mut mid = 0;
    for i in 0..samples.len() {
        if goes_left(samples[i]) {
            samples.swap(i, mid);
            mid += 1;
        }
    }
    mid
}

impl TreeBuilder<'_> {
    /// Best entropy cut over a random subset of features, or `None` if every feature is constant
    /// on these samples.
    fn best_split(&mut self, samples: &[u32]) -> Option<Split> {
        let n_features = self.features.len();
        let mut best: Option<Split> = None;
        let mut visited = 0;
        // Partial Fisher–Yates: position i receives a feature drawn from the not-yet-drawn tail.
        for i in 0..n_features {
            if visited >= self.max_features && best.is_some() {
                break;
            }
            let j = self.rng.random_range(i..n_features);
            self.features.swap(i, j);
            let feature = self.features[i];
            visited += 1;
            if let Some(candidate) = self.best_cut_on(feature, samples) {
                if best.as_ref().is_none_or(|b| candidate.cost < b.cost) {
                    best = Some(candidate);
                }
            }
        }
        best
    }

    /// Sorts the node's samples on one feature and sweeps every cut between distinct values.
    fn best_cut_on(&mut self, feature: usize, samples: &[u32]) -> Option<Split> {
        let column = self.x.column(feature);
        self.sort_buffer.clear();
        self.sort_buffer.extend(
            samples
                .iter()
                .map(|&s| (column[s as usize], self.y[s as usize] as u32)),
        );
        self.sort_buffer
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let n = self.sort_buffer.len();
        if self.sort_buffer[0].0 == self.sort_buffer[n - 1].0 {
            return None;
        }
        self.left_counts.iter_mut().for_each(|c| *c = 0);
        self.right_counts.iter_mut().for_each(|c| *c = 0);
        for &(_, label) in &self.sort_buffer {
            self.right_counts[label as usize] += 1;
        }
        let mut best_cost = f64::INFINITY;
        let mut best_position = 0;
        for i in 0..n - 1 {
            let (value, label) = self.sort_buffer[i];
            self.left_counts[label as usize] += 1;
            self.right_counts[label as usize] -= 1;
            if value == self.sort_buffer[i + 1].0 {
                continue;
            }
            let cost = if self.n_classes == 2 {
                let t = self.xlogx;
                let (l0, l1, r0, r1) = (
                    self.left_counts[0],
                    self.left_counts[1],
                    self.right_counts[0],
                    self.right_counts[1],
                );
                t.0[l0 + l1] - t.0[l0] - t.0[l1] + t.0[r0 + r1] - t.0[r0] - t.0[r1]
            } else {
                self.xlogx.weighted_entropy(&self.left_counts, i + 1)
                    + self.xlogx.weighted_entropy(&self.right_counts, n - i - 1)
            };
            if cost < best_cost {
                best_cost = cost;
                best_position = i;
            }
        }
        let low = self.sort_buffer[best_position].0;
        let high = self.sort_buffer[best_position + 1].0;
        let mut threshold = low + (high - low) / 2.0;
        // Rounding can put the midpoint on the upper value; the cut must separate the two.
        if threshold >= high {
            threshold = low;
        }
        Some(Split {
            feature,
            threshold,
            cost: best_cost,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matrix(columns: Vec<Vec<f64>>) -> FeatureMatrix {
        let names = (0..columns.len()).map(|i| format!("f{i}")).collect();
        FeatureMatrix::from_columns(names, columns).unwrap()
    }

    #[test]
    fn weighted_entropy_matches_the_definition() {
        let table = XLogX::new(10);
        // counts (5,5): n·H = 10·ln 2; counts (10,0): 0; counts (2,3,5): 10·H(0.2,0.3,0.5).
        assert!((table.weighted_entropy(&[5, 5], 10) - 10.0 * 2f64.ln()).abs() < 1e-12);
        assert_eq!(table.weighted_entropy(&[10, 0], 10), 0.0);
        let h: f64 = [0.2f64, 0.3, 0.5].iter().map(|p| -p * p.ln()).sum();
        assert!((table.weighted_entropy(&[2, 3, 5], 10) - 10.0 * h).abs() < 1e-12);
    }

    #[test]
    fn split_search_finds_the_information_gain_maximum_at_the_midpoint() {
        // Feature 0 separates the classes perfectly between 3.0 and 5.0; feature 1 is useless.
        let x = matrix(vec![
            vec![1.0, 2.0, 3.0, 5.0, 6.0, 7.0],
            vec![1.0, 2.0, 1.0, 2.0, 1.0, 2.0],
        ]);
        let y = [0, 0, 0, 1, 1, 1];
        let mut builder = TreeBuilder {
            x: &x,
            y: &y,
            n_classes: 2,
            max_features: 2,
            xlogx: &XLogX::new(6),
            rng: ChaCha8Rng::seed_from_u64(1),
            features: vec![0, 1],
            sort_buffer: Vec::new(),
            left_counts: vec![0; 2],
            right_counts: vec![0; 2],
        };
        let samples: Vec<u32> = (0..6).collect();
        let split = builder.best_split(&samples).unwrap();
        assert_eq!(split.feature, 0);
        assert_eq!(split.threshold, 4.0);
        assert!(
            split.cost.abs() < 1e-12,
            "a perfect split leaves zero child entropy"
        );
        // On the useless feature the best cut still exists but leaves entropy: cut between 1 and
        // 2 puts (0,1,0) left… every cut mixes both classes.
        let on_useless = builder.best_cut_on(1, &samples).unwrap();
        assert!(on_useless.cost > 0.0);
        assert_eq!(on_useless.threshold, 1.5);
    }

    #[test]
    fn constant_features_give_no_split_and_an_impure_leaf() {
        let x = matrix(vec![vec![2.0; 4]]);
        let y = [0, 1, 1, 1];
        let forest = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_trees: 1,
                max_features: 1,
                seed: 3,
                n_threads: 1,
            },
        )
        .unwrap();
        let tree = &forest.trees()[0];
        assert_eq!(tree.node_count(), 1);
        let p = forest.predict_positive(&x).unwrap();
        // The single leaf holds the bootstrap sample's class frequency, a multiple of 1/4.
        assert!(p
            .iter()
            .all(|&v| (v * 4.0 - (v * 4.0).round()).abs() < 1e-12 && v == p[0]));
    }

    #[test]
    fn separable_data_is_learnt_exactly_and_probabilities_sum_to_one() {
        let values: Vec<f64> = (0..40).map(f64::from).collect();
        let noise: Vec<f64> = (0..40).map(|i| f64::from((i * 7) % 11)).collect();
        let x = matrix(vec![noise, values]);
        let y: Vec<usize> = (0..40).map(|i| usize::from(i >= 20)).collect();
        let forest = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_trees: 25,
                max_features: 2,
                seed: 9,
                n_threads: 1,
            },
        )
        .unwrap();
        let proba = forest.predict_proba(&x).unwrap();
        for (s, p) in proba.chunks(2).enumerate() {
            assert!((p[0] + p[1] - 1.0).abs() < 1e-12);
            // Every tree sees feature 1 at each split (max_features = all), so samples far from
            // the class boundary are classified by every tree.
            if !(15..25).contains(&s) {
                assert_eq!(p[1], y[s] as f64, "sample {s}");
            }
        }
    }

    #[test]
    fn the_forest_does_not_depend_on_the_number_of_threads() {
        let columns: Vec<Vec<f64>> = (0..5)
            .map(|f| {
                (0..60)
                    .map(|i| f64::from((i * (f + 3) * 37) % 101))
                    .collect()
            })
            .collect();
        let x = matrix(columns);
        let y: Vec<usize> = (0..60).map(|i| usize::from((i * 13) % 7 < 3)).collect();
        let params = ForestParams {
            n_trees: 16,
            max_features: 2,
            seed: 42,
            n_threads: 1,
        };
        let single = RandomForest::fit(&x, &y, 2, &params).unwrap();
        let double = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_threads: 2,
                ..params.clone()
            },
        )
        .unwrap();
        assert_eq!(single, double);
        let other_seed =
            RandomForest::fit(&x, &y, 2, &ForestParams { seed: 43, ..params }).unwrap();
        assert_ne!(single, other_seed);
    }

    #[test]
    fn permutation_importance_ranks_the_informative_feature_first() {
        // Feature 2 decides the class; features 0 and 1 are independent of it.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 300;
        let informative: Vec<f64> = (0..n).map(|_| rng.random::<f64>()).collect();
        let y: Vec<usize> = informative.iter().map(|&v| usize::from(v > 0.5)).collect();
        let x = matrix(vec![
            (0..n).map(|_| rng.random::<f64>()).collect(),
            (0..n).map(|_| rng.random::<f64>()).collect(),
            informative,
        ]);
        let forest = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_trees: 30,
                max_features: 1,
                seed: 1,
                n_threads: 2,
            },
        )
        .unwrap();
        let importance = forest
            .permutation_importance(&x, &y, ImportanceMeasure::Misclassification, 7, 2)
            .unwrap();
        assert_eq!(importance.ranking()[0], 2);
        // Permuting the only informative feature makes a tree's vote a coin flip on its
        // out-of-bag samples: the error rises by roughly 0.5 minus the intact error.
        assert!(importance.error_increase[2] > 0.3, "{:?}", importance);
        assert!(
            importance.error_increase[0].abs() < 0.05 && importance.error_increase[1].abs() < 0.05
        );
    }

    #[test]
    fn balanced_error_finds_a_feature_that_only_separates_a_rare_class() {
        // 5% positives, placed by feature 0 alone (x₀ > 0.95); features 1–3 are noise.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let n = 600;
        let columns: Vec<Vec<f64>> = (0..4)
            .map(|_| (0..n).map(|_| rng.random::<f64>()).collect())
            .collect();
        let y: Vec<usize> = columns[0].iter().map(|&v| usize::from(v > 0.95)).collect();
        let x = matrix(columns);
        let forest = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_trees: 40,
                max_features: 2,
                seed: 2,
                n_threads: 2,
            },
        )
        .unwrap();
        let balanced = forest
            .permutation_importance(&x, &y, ImportanceMeasure::BalancedError, 3, 2)
            .unwrap();
        let plain = forest
            .permutation_importance(&x, &y, ImportanceMeasure::Misclassification, 3, 2)
            .unwrap();
        assert_eq!(balanced.ranking()[0], 0);
        // Permuting feature 0 turns most difficult votes wrong: the positive class' error rate
        // rises by most of 1 − 0.05 (the chance a permuted value still exceeds 0.95), and the
        // balanced error by half of that; the plain rate, diluted by the 95% controls, by less
        // than a tenth as much (permuting also sends some controls above 0.95 → wrong votes).
        assert!(balanced.error_increase[0] > 0.3, "{balanced:?}");
        assert!(
            plain.error_increase[0] < balanced.error_increase[0] / 2.0,
            "{plain:?}"
        );
    }

    #[test]
    fn stored_forests_round_trip_and_corruption_is_detected() {
        let x = matrix(vec![
            (0..30).map(f64::from).collect(),
            (0..30).map(|i| f64::from(i % 4)).collect(),
        ]);
        let y: Vec<usize> = (0..30).map(|i| usize::from(i >= 15)).collect();
        let forest = RandomForest::fit(
            &x,
            &y,
            2,
            &ForestParams {
                n_trees: 5,
                max_features: 1,
                seed: 4,
                n_threads: 1,
            },
        )
        .unwrap();
        let json = serde_json::to_string(&forest).unwrap();
        let loaded: RandomForest = serde_json::from_str(&json).unwrap();
        loaded.validate().unwrap();
        assert_eq!(
            loaded.predict_proba(&x).unwrap(),
            forest.predict_proba(&x).unwrap()
        );

        let mut cyclic = loaded.clone();
        let internal = cyclic.trees[0]
            .nodes
            .iter()
            .position(|n| n.feature != LEAF)
            .unwrap();
        cyclic.trees[0].nodes[internal].left = internal as u32;
        assert!(matches!(
            cyclic.validate(),
            Err(ForestError::Malformed { tree: 0, .. })
        ));
        let mut unknown_feature = loaded.clone();
        unknown_feature.trees[0].nodes[internal].feature = 7;
        assert!(matches!(
            unknown_feature.validate(),
            Err(ForestError::Malformed { .. })
        ));
        let mut short_leaf = loaded;
        short_leaf.trees[1].leaf_probabilities.truncate(1);
        assert!(short_leaf.validate().is_err());
    }

    #[test]
    fn non_finite_values_are_rejected_naming_the_feature() {
        let err = FeatureMatrix::from_columns(vec!["neck_width".into()], vec![vec![1.0, f64::NAN]])
            .unwrap_err();
        assert!(
            matches!(&err, ForestError::NonFinite { feature, sample: 1, .. } if feature == "neck_width")
        );
        assert!(err.to_string().contains("neck_width"));
    }

    #[test]
    fn invalid_parameters_and_labels_are_errors() {
        let x = matrix(vec![vec![1.0, 2.0]]);
        let params = ForestParams {
            n_trees: 2,
            max_features: 1,
            seed: 0,
            n_threads: 1,
        };
        assert!(matches!(
            RandomForest::fit(&x, &[0, 2], 2, &params),
            Err(ForestError::LabelOutOfRange { sample: 1, .. })
        ));
        assert!(matches!(
            RandomForest::fit(
                &x,
                &[0, 1],
                2,
                &ForestParams {
                    max_features: 2,
                    ..params.clone()
                }
            ),
            Err(ForestError::InvalidParameter {
                name: "max_features",
                ..
            })
        ));
        let forest = RandomForest::fit(&x, &[0, 1], 2, &params).unwrap();
        let wider = matrix(vec![vec![1.0], vec![2.0]]);
        assert!(matches!(
            forest.predict_proba(&wider),
            Err(ForestError::FeatureCountMismatch {
                expected: 1,
                found: 2
            })
        ));
    }
}
