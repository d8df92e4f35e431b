//! ROC curves, AUC, the three threshold methods of thesis 4.3.3 and the summary statistics of
//! the evaluation protocol (thesis 4.4.2–4.4.3, Tables 4.2–4.3, Figures 4.10–4.11).
//!
//! Convention: a sample is called *difficult* (positive) when its score is **at least** the
//! threshold. The ROC is the step curve of (FPR, TPR) over every distinct score, from (0, 0)
//! (threshold +∞) to (1, 1).

use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RocError {
    #[error("{scores} scores given for {labels} labels")]
    LengthMismatch { scores: usize, labels: usize },
    #[error("a ROC curve needs at least one positive and one negative sample ({positives} positives, {negatives} negatives)")]
    OneClass { positives: usize, negatives: usize },
    #[error("score {index} is not a finite number ({value})")]
    NonFiniteScore { index: usize, value: f64 },
}

/// One vertex of a ROC curve: classifying `score >= threshold` as positive gives this FPR/TPR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RocPoint {
    pub fpr: f64,
    pub tpr: f64,
    /// The score at which this vertex is reached (+∞ for the (0, 0) vertex).
    pub threshold: f64,
}

/// The empirical ROC curve of one set of scores.
#[derive(Debug, Clone, PartialEq)]
pub struct RocCurve {
    points: Vec<RocPoint>,
    positives: usize,
    negatives: usize,
}

impl RocCurve {
    /// Builds the curve; tied scores form one vertex (a diagonal segment), which makes the
    /// trapezoidal area equal to the Mann–Whitney statistic with ties counted one half.
    pub fn new(scores: &[f64], positive: &[bool]) -> Result<Self, RocError> {
        if scores.len() != positive.len() {
            return Err(RocError::LengthMismatch {
                scores: scores.len(),
                labels: positive.len(),
            });
        }
        if let Some((index, &value)) = scores.iter().enumerate().find(|(_, s)| !s.is_finite()) {
            return Err(RocError::NonFiniteScore { index, value });
        }
        let positives = positive.iter().filter(|&&p| p).count();
        let negatives = positive.len() - positives;
        if positives == 0 || negatives == 0 {
            return Err(RocError::OneClass {
                positives,
                negatives,
            });
        }
        let mut order: Vec<usize> = (0..scores.len()).collect();
        order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
        let mut points = vec![RocPoint {
            fpr: 0.0,
            tpr: 0.0,
            threshold: f64::INFINITY,
        }];
        let (mut tp, mut fp) = (0usize, 0usize);
        let mut i = 0;
        while i < order.len() {
            let threshold = scores[order[i]];
            while i < order.len() && scores[order[i]] == threshold {
                if positive[order[i]] {
                    tp += 1;
                } else {
                    fp += 1;
                }
                i += 1;
            }
            points.push(RocPoint {
                fpr: fp as f64 / negatives as f64,
                tpr: tp as f64 / positives as f64,
                threshold,
            });
        }
        Ok(Self {
            points,
            positives,
            negatives,
        })
    }

    pub fn points(&self) -> &[RocPoint] {
        &self.points
    }

    pub fn positives(&self) -> usize {
        self.positives
    }

    pub fn negatives(&self) -> usize {
        self.negatives
    }

    /// Trapezoidal area under the curve.
    pub fn auc(&self) -> f64 {
        self.points
            .windows(2)
            .map(|w| (w[1].fpr - w[0].fpr) * (w[1].tpr + w[0].tpr) / 2.0)
            .sum()
    }

    /// TPR at a given FPR, linear between vertices; at an FPR where the curve rises vertically
    /// the highest TPR is taken (the best operating point available at that FPR).
    pub fn tpr_at(&self, fpr: f64) -> f64 {
        let last_at_or_below = self.points.iter().rposition(|p| p.fpr <= fpr).unwrap_or(0);
        let a = self.points[last_at_or_below];
        match self.points.get(last_at_or_below + 1) {
            Some(b) if a.fpr < fpr => a.tpr + (b.tpr - a.tpr) * (fpr - a.fpr) / (b.fpr - a.fpr),
            _ => a.tpr,
        }
    }

    /// Threshold of the vertex closest to the ideal corner (FPR 0, TPR 1); on equal distances
    /// the higher threshold (the earlier vertex) is kept.
    pub fn closest_to_corner_threshold(&self) -> f64 {
        self.best_vertex(|p| -(p.fpr.powi(2) + (1.0 - p.tpr).powi(2)))
    }

    /// Threshold of the vertex maximising Youden's J = TPR − FPR, the vertical distance to the
    /// line of no discrimination; on equal J the higher threshold is kept.
    pub fn youden_threshold(&self) -> f64 {
        self.best_vertex(|p| p.tpr - p.fpr)
    }

    /// The (0,0) vertex at +∞ is never chosen: a threshold that calls nobody difficult is not an
    /// operating point.
    fn best_vertex(&self, merit: impl Fn(&RocPoint) -> f64) -> f64 {
        let mut best = &self.points[1];
        for p in &self.points[2..] {
            if merit(p) > merit(best) {
                best = p;
            }
        }
        best.threshold
    }
}

/// Area under the ROC curve by the Mann–Whitney statistic: the probability that a random positive
/// scores above a random negative, ties counting one half. Equal to [`RocCurve::auc`].
pub fn mann_whitney_auc(scores: &[f64], positive: &[bool]) -> Result<f64, RocError> {
    let curve = RocCurve::new(scores, positive)?;
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    // Mid-ranks over tie groups, then U = R_pos − n_pos(n_pos+1)/2.
    let mut rank_sum_positive = 0.0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j < order.len() && scores[order[j]] == scores[order[i]] {
            j += 1;
        }
        let mid_rank = (i + 1 + j) as f64 / 2.0;
        rank_sum_positive += mid_rank * order[i..j].iter().filter(|&&k| positive[k]).count() as f64;
        i = j;
    }
    let (p, n) = (curve.positives() as f64, curve.negatives() as f64);
    Ok((rank_sum_positive - p * (p + 1.0) / 2.0) / (p * n))
}

/// The class-imbalance threshold of thesis eq. 4.5: θ = 1 / (1 + p(0)/p(1)), with p(0) and p(1)
/// the proportions of negative (non-difficult) and positive (difficult) samples in the training
/// set, i.e. θ = n₁ / (n₀ + n₁). The thesis also writes θ ≈ p(1)/p(0), which holds only while
/// p(1) ≪ p(0); the exact form is used here.
pub fn class_imbalance_threshold(negatives: usize, positives: usize) -> f64 {
    positives as f64 / (negatives + positives) as f64
}

/// Sensitivity and specificity of calling `score >= threshold` positive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    pub threshold: f64,
    pub sensitivity: f64,
    pub specificity: f64,
}

pub fn operating_point(
    scores: &[f64],
    positive: &[bool],
    threshold: f64,
) -> Result<OperatingPoint, RocError> {
    let curve = RocCurve::new(scores, positive)?;
    let true_positives = scores
        .iter()
        .zip(positive)
        .filter(|&(&s, &p)| p && s >= threshold)
        .count();
    let true_negatives = scores
        .iter()
        .zip(positive)
        .filter(|&(&s, &p)| !p && s < threshold)
        .count();
    Ok(OperatingPoint {
        threshold,
        sensitivity: true_positives as f64 / curve.positives() as f64,
        specificity: true_negatives as f64 / curve.negatives() as f64,
    })
}

/// Vertical average of ROC curves on a common FPR grid (Fawcett 2006, "vertical averaging"),
/// how the mean curves of thesis Figures 4.10–4.11 are drawn. Returns (FPR, mean TPR) pairs.
pub fn mean_roc(curves: &[RocCurve], grid_points: usize) -> Vec<(f64, f64)> {
    let steps = grid_points.max(2) - 1;
    (0..=steps)
        .map(|i| {
            let fpr = i as f64 / steps as f64;
            let mean =
                curves.iter().map(|c| c.tpr_at(fpr)).sum::<f64>() / curves.len().max(1) as f64;
            (fpr, mean)
        })
        .collect()
}

/// Mean of a quantity over the R partitions with two 95% intervals.
///
/// `ci95` is the interval the thesis reports in Tables 4.2–4.3: the normal-approximation
/// confidence interval of the *mean*, mean ± 1.96·s/√R. (The thesis' widths — e.g. ±2.3 points
/// of sensitivity with 12 difficult test patients per partition, whose per-partition standard
/// deviation is about 12 points — are only consistent with s/√R, R = 100.) With fewer than 30
/// partitions the normal quantile understates the interval by more than 4%; the protocol's
/// default is 100. `spread95` is the 2.5th–97.5th percentile of the per-partition values, what
/// one should expect on a single test set of that size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub sd: f64,
    pub ci95: [f64; 2],
    pub spread95: [f64; 2],
    pub n: usize,
}

impl Summary {
    /// `None` for an empty slice.
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let half = 1.96 * sd / (n as f64).sqrt();
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(Self {
            mean,
            sd,
            ci95: [mean - half, mean + half],
            spread95: [percentile(&sorted, 2.5), percentile(&sorted, 97.5)],
            n,
        })
    }
}

impl Summary {
    /// The same summary with the confidence interval clipped to the range the quantity can take
    /// (the normal approximation can pass 100% sensitivity when most partitions reach it).
    pub fn clipped_to(mut self, low: f64, high: f64) -> Self {
        self.ci95 = [self.ci95[0].clamp(low, high), self.ci95[1].clamp(low, high)];
        self
    }
}

/// Linear-interpolation percentile of sorted values (numpy's default "linear" method).
fn percentile(sorted: &[f64], percent: f64) -> f64 {
    let position = percent / 100.0 * (sorted.len() - 1) as f64;
    let low = position.floor() as usize;
    let high = position.ceil() as usize;
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-12;

    #[test]
    fn auc_of_hand_worked_cases() {
        // Perfect ranking, reversed ranking, and a worked case: positives {0.9, 0.4},
        // negatives {0.8, 0.3}: pairs (0.9>0.8, 0.9>0.3, 0.4<0.8, 0.4>0.3) → 3/4.
        let labels = [true, true, false, false];
        assert!((RocCurve::new(&[0.9, 0.8, 0.2, 0.1], &labels).unwrap().auc() - 1.0).abs() < EPS);
        assert!((RocCurve::new(&[0.1, 0.2, 0.8, 0.9], &labels).unwrap().auc()).abs() < EPS);
        let scores = [0.9, 0.4, 0.8, 0.3];
        assert!((RocCurve::new(&scores, &labels).unwrap().auc() - 0.75).abs() < EPS);
        assert!((mann_whitney_auc(&scores, &labels).unwrap() - 0.75).abs() < EPS);
    }

    #[test]
    fn ties_count_one_half_in_both_definitions() {
        // All scores equal: AUC 0.5. Positives {0.5, 0.7}, negatives {0.5, 0.2}: pairs
        // (0.5=0.5 → ½, 0.5>0.2, 0.7>0.5, 0.7>0.2) → 3.5/4.
        let labels = [true, true, false, false];
        assert!((RocCurve::new(&[0.3; 4], &labels).unwrap().auc() - 0.5).abs() < EPS);
        let scores = [0.5, 0.7, 0.5, 0.2];
        assert!((RocCurve::new(&scores, &labels).unwrap().auc() - 0.875).abs() < EPS);
        assert!((mann_whitney_auc(&scores, &labels).unwrap() - 0.875).abs() < EPS);
    }

    #[test]
    fn curve_vertices_and_interpolation() {
        // Scores 0.9(+) 0.8(−) 0.7(+) 0.1(−): vertices (0,0) (0,.5) (.5,.5) (.5,1) (1,1).
        let curve = RocCurve::new(&[0.9, 0.8, 0.7, 0.1], &[true, false, true, false]).unwrap();
        let fpr_tpr: Vec<(f64, f64)> = curve.points().iter().map(|p| (p.fpr, p.tpr)).collect();
        assert_eq!(
            fpr_tpr,
            vec![(0.0, 0.0), (0.0, 0.5), (0.5, 0.5), (0.5, 1.0), (1.0, 1.0)]
        );
        assert_eq!(curve.tpr_at(0.0), 0.5);
        assert_eq!(curve.tpr_at(0.25), 0.5);
        assert_eq!(curve.tpr_at(0.5), 1.0);
        let mean = mean_roc(&[curve.clone(), curve], 3);
        assert_eq!(mean, vec![(0.0, 0.5), (0.5, 1.0), (1.0, 1.0)]);
    }

    #[test]
    fn thresholds_on_a_hand_made_roc() {
        // Positives 0.9 0.6 0.35; negatives 0.7 0.3 0.2 0.1.
        // Vertices: t=.9 (0,1/3) t=.7 (1/4,1/3) t=.6 (1/4,2/3) t=.35 (1/4,1) t=.3 (1/2,1) …
        // Youden J: 1/3, 1/12, 5/12, 3/4, 1/2 → t = 0.35. Distance² to (0,1): 4/9, 4/9+1/16,
        // 1/16+1/9, 1/16, 1/4 → t = 0.35.
        let scores = [0.9, 0.6, 0.35, 0.7, 0.3, 0.2, 0.1];
        let labels = [true, true, true, false, false, false, false];
        let curve = RocCurve::new(&scores, &labels).unwrap();
        assert_eq!(curve.youden_threshold(), 0.35);
        assert_eq!(curve.closest_to_corner_threshold(), 0.35);
        let op = operating_point(&scores, &labels, 0.35).unwrap();
        assert_eq!((op.sensitivity, op.specificity), (1.0, 0.75));
    }

    #[test]
    fn youden_and_corner_can_disagree() {
        // With vertices A = (a, 1−a) and B = (b, 1), Youden prefers B when b < 2a while the
        // corner distance prefers A when b > √2·a; a = 0.2, b = 0.35 satisfies both:
        // A: J 0.60, d² 0.08; B: J 0.65, d² 0.1225. Built from 20 positives and 20 negatives.
        let groups: [(f64, bool, usize); 6] = [
            (0.95, true, 12), // (0, 0.6)
            (0.90, false, 4), // (0.2, 0.6)
            (0.85, true, 4),  // A = (0.2, 0.8)
            (0.70, false, 3), // (0.35, 0.8)
            (0.60, true, 4),  // B = (0.35, 1.0)
            (0.10, false, 13),
        ];
        let mut scores = Vec::new();
        let mut labels = Vec::new();
        for (score, positive, count) in groups {
            scores.extend(std::iter::repeat_n(score, count));
            labels.extend(std::iter::repeat_n(positive, count));
        }
        let curve = RocCurve::new(&scores, &labels).unwrap();
        assert_eq!(curve.closest_to_corner_threshold(), 0.85);
        assert_eq!(curve.youden_threshold(), 0.60);
    }

    #[test]
    fn class_imbalance_threshold_is_the_positive_prior() {
        // Thesis 4.4.2 training set: 448 easy, 48 difficult → θ = 48/496.
        assert!((class_imbalance_threshold(448, 48) - 48.0 / 496.0).abs() < EPS);
        assert!((class_imbalance_threshold(1, 1) - 0.5).abs() < EPS);
    }

    #[test]
    fn one_class_and_bad_scores_are_errors() {
        assert_eq!(
            RocCurve::new(&[0.1, 0.2], &[true, true]).unwrap_err(),
            RocError::OneClass {
                positives: 2,
                negatives: 0
            }
        );
        assert!(matches!(
            RocCurve::new(&[0.1, f64::NAN], &[true, false]),
            Err(RocError::NonFiniteScore { index: 1, .. })
        ));
        assert!(matches!(
            RocCurve::new(&[0.1], &[true, false]),
            Err(RocError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn summary_intervals() {
        let values = [1.0, 2.0, 3.0, 4.0, 5.0];
        let s = Summary::of(&values).unwrap();
        assert!((s.mean - 3.0).abs() < EPS);
        assert!((s.sd - 2.5f64.sqrt()).abs() < EPS);
        let half = 1.96 * 2.5f64.sqrt() / 5f64.sqrt();
        assert!((s.ci95[0] - (3.0 - half)).abs() < EPS && (s.ci95[1] - (3.0 + half)).abs() < EPS);
        // numpy.percentile([1..5], 2.5) = 1.1, 97.5 → 4.9.
        assert!((s.spread95[0] - 1.1).abs() < EPS && (s.spread95[1] - 4.9).abs() < EPS);
        assert!(Summary::of(&[]).is_none());
        let near_one = Summary::of(&[1.0, 1.0, 0.5]).unwrap().clipped_to(0.0, 1.0);
        assert_eq!(near_one.ci95[1], 1.0);
        assert!(near_one.ci95[0] < near_one.mean);
    }
}
