//! Stratified partitions (thesis 4.3.3, "Data partition for training and testing"): random
//! train/test splits and K folds that keep the class proportions of the whole set.

use rand::seq::SliceRandom;
use rand::Rng;

/// One train/test partition, as indices into the labelled samples, each list ascending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

/// Number of test samples per class for a stratified split.
///
/// The test set holds ⌈fraction·n⌉ samples, shared between classes in proportion to their size
/// by largest remainder (ties to the lower class index) — the allocation of scikit-learn's
/// `StratifiedShuffleSplit`. With the thesis' cohort this reproduces the counts of 4.4.2
/// (561 easy + 60 difficult → 113 + 12 test) and 4.4.3 (906 + 60 → 182 + 12).
pub fn stratified_test_counts(class_sizes: &[usize], test_fraction: f64) -> Vec<usize> {
    let n: usize = class_sizes.iter().sum();
    let n_test = ((test_fraction * n as f64).ceil() as usize).min(n);
    if n == 0 {
        return vec![0; class_sizes.len()];
    }
    let exact: Vec<f64> = class_sizes
        .iter()
        .map(|&c| c as f64 * n_test as f64 / n as f64)
        .collect();
    let mut counts: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut remaining = n_test - counts.iter().sum::<usize>();
    let mut by_remainder: Vec<usize> = (0..class_sizes.len()).collect();
    by_remainder.sort_by(|&a, &b| {
        (exact[b] - exact[b].floor())
            .total_cmp(&(exact[a] - exact[a].floor()))
            .then(a.cmp(&b))
    });
    for &class in by_remainder.iter().cycle().take(class_sizes.len() * 2) {
        if remaining == 0 {
            break;
        }
        if counts[class] < class_sizes[class] {
            counts[class] += 1;
            remaining -= 1;
        }
    }
    counts
}

/// A random stratified train/test partition of samples with labels `labels` (class indices
/// below `n_classes`).
pub fn stratified_split(
    labels: &[usize],
    n_classes: usize,
    test_fraction: f64,
    rng: &mut impl Rng,
) -> Partition {
    let mut by_class: Vec<Vec<usize>> = vec![Vec::new(); n_classes];
    for (i, &label) in labels.iter().enumerate() {
        by_class[label].push(i);
    }
    let sizes: Vec<usize> = by_class.iter().map(Vec::len).collect();
    let test_counts = stratified_test_counts(&sizes, test_fraction);
    let mut partition = Partition {
        train: Vec::new(),
        test: Vec::new(),
    };
    for (members, n_test) in by_class.iter_mut().zip(test_counts) {
        members.shuffle(rng);
        partition.test.extend_from_slice(&members[..n_test]);
        partition.train.extend_from_slice(&members[n_test..]);
    }
    partition.train.sort_unstable();
    partition.test.sort_unstable();
    partition
}

/// Stratified K-fold assignment: each class is shuffled and dealt round-robin over the folds,
/// continuing where the previous class stopped so fold sizes differ by at most one. Returns,
/// per fold, the ascending indices of its validation samples.
pub fn stratified_folds(
    labels: &[usize],
    n_classes: usize,
    n_folds: usize,
    rng: &mut impl Rng,
) -> Vec<Vec<usize>> {
    let n_folds = n_folds.max(1);
    let mut folds = vec![Vec::new(); n_folds];
    let mut next = 0;
    for class in 0..n_classes {
        let mut members: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == class).collect();
        members.shuffle(rng);
        for i in members {
            folds[next % n_folds].push(i);
            next += 1;
        }
    }
    folds.iter_mut().for_each(|f| f.sort_unstable());
    folds
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn test_counts_reproduce_the_thesis_partitions() {
        // 4.4.2: 561 easy, 60 difficult → 125 test = 113 + 12; 4.4.3: 906 + 60 → 182 + 12.
        assert_eq!(stratified_test_counts(&[561, 60], 0.2), vec![113, 12]);
        assert_eq!(stratified_test_counts(&[906, 60], 0.2), vec![182, 12]);
        assert_eq!(stratified_test_counts(&[0, 0], 0.2), vec![0, 0]);
    }

    #[test]
    fn split_is_stratified_disjoint_and_complete() {
        let labels: Vec<usize> = (0..621).map(|i| usize::from(i < 60)).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let partition = stratified_split(&labels, 2, 0.2, &mut rng);
        assert_eq!(partition.test.len(), 125);
        assert_eq!(partition.train.len(), 496);
        assert_eq!(
            partition.test.iter().filter(|&&i| labels[i] == 1).count(),
            12
        );
        assert_eq!(
            partition.train.iter().filter(|&&i| labels[i] == 1).count(),
            48
        );
        let mut all: Vec<usize> = partition
            .train
            .iter()
            .chain(&partition.test)
            .copied()
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..621).collect::<Vec<_>>());
        let again = stratified_split(&labels, 2, 0.2, &mut ChaCha8Rng::seed_from_u64(11));
        assert_eq!(partition, again);
    }

    #[test]
    fn folds_balance_every_class() {
        let labels: Vec<usize> = (0..103).map(|i| usize::from(i % 10 == 0)).collect(); // 11 positives
        let folds = stratified_folds(&labels, 2, 4, &mut ChaCha8Rng::seed_from_u64(2));
        let positives: Vec<usize> = folds
            .iter()
            .map(|f| f.iter().filter(|&&i| labels[i] == 1).count())
            .collect();
        let sizes: Vec<usize> = folds.iter().map(Vec::len).collect();
        assert!(positives.iter().all(|&p| p == 2 || p == 3), "{positives:?}");
        assert_eq!(positives.iter().sum::<usize>(), 11);
        assert!(
            sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1,
            "{sizes:?}"
        );
        let mut all: Vec<usize> = folds.concat();
        all.sort_unstable();
        assert_eq!(all, (0..103).collect::<Vec<_>>());
    }
}
