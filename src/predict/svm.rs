//! Binary C-support-vector classification for the Mallampati classifier of thesis chapter 3,
//! which used LibSVM [Chang and Lin, 2011]: the dual problem is solved by SMO with LibSVM's
//! second-order working-set selection [Fan, Chen and Lin, 2005], the bias from the free support
//! vectors, and decision values are turned into probabilities by Platt's sigmoid fitted with
//! the Newton method of Lin, Lin and Weng (2007) on cross-validated decision values, as LibSVM's
//! `-b 1` does. The kernel matrix is computed once (chapter 3 trains on about 100 images), so
//! training sets are capped at [`MAX_TRAINING_SAMPLES`].

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Largest training set (the kernel matrix is n² doubles: 5000 → 200 MB).
pub const MAX_TRAINING_SAMPLES: usize = 5000;

/// Stopping tolerance on the KKT violation (LibSVM's default `-e 0.001`).
const TOLERANCE: f64 = 1e-3;
/// LibSVM's substitute for a non-positive curvature.
const TAU: f64 = 1e-12;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SvmError {
    #[error("an SVM needs samples of both classes ({positives} positive, {negatives} negative)")]
    OneClass { positives: usize, negatives: usize },
    #[error("{samples} training samples exceed the limit of {MAX_TRAINING_SAMPLES}")]
    TooManySamples { samples: usize },
    #[error("sample {sample} has {found} features, expected {expected}")]
    Dimension {
        sample: usize,
        expected: usize,
        found: usize,
    },
    #[error("sample {sample}, feature {feature} is not a finite number")]
    NonFinite { sample: usize, feature: usize },
    #[error("invalid SVM parameter {name} = {value}")]
    Parameter { name: &'static str, value: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Kernel {
    Linear,
    /// exp(−γ‖x − x′‖²).
    Rbf {
        gamma: f64,
    },
}

impl Kernel {
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        match self {
            Kernel::Linear => a.iter().zip(b).map(|(x, y)| x * y).sum(),
            Kernel::Rbf { gamma } => {
                (-gamma * a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>()).exp()
            }
        }
    }
}

/// A trained binary SVM: f(x) = Σ αᵢyᵢK(xᵢ, x) − ρ over the support vectors; f > 0 is the
/// positive class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BinarySvm {
    kernel: Kernel,
    support_vectors: Vec<Vec<f64>>,
    /// αᵢyᵢ of each support vector.
    coefficients: Vec<f64>,
    rho: f64,
    /// Platt sigmoid P(positive | f) = 1 / (1 + exp(A·f + B)), if fitted.
    platt: Option<(f64, f64)>,
    /// False if SMO stopped at its iteration cap before reaching the tolerance.
    pub converged: bool,
}

fn check_samples(x: &[Vec<f64>]) -> Result<usize, SvmError> {
    let dimension = x.first().map_or(0, Vec::len);
    for (sample, row) in x.iter().enumerate() {
        if row.len() != dimension {
            return Err(SvmError::Dimension {
                sample,
                expected: dimension,
                found: row.len(),
            });
        }
        if let Some(feature) = row.iter().position(|v| !v.is_finite()) {
            return Err(SvmError::NonFinite { sample, feature });
        }
    }
    Ok(dimension)
}

impl BinarySvm {
    /// Trains on samples `x` with labels `positive` and penalty `c`.
    pub fn fit(
        x: &[Vec<f64>],
        positive: &[bool],
        kernel: Kernel,
        c: f64,
    ) -> Result<Self, SvmError> {
        let n = x.len();
        if n > MAX_TRAINING_SAMPLES {
            return Err(SvmError::TooManySamples { samples: n });
        }
        check_samples(x)?;
        if !(c.is_finite() && c > 0.0) {
            return Err(SvmError::Parameter {
                name: "C",
                value: c,
            });
        }
        if let Kernel::Rbf { gamma } = kernel {
            if !(gamma.is_finite() && gamma > 0.0) {
                return Err(SvmError::Parameter {
                    name: "gamma",
                    value: gamma,
                });
            }
        }
        let positives = positive.iter().filter(|&&p| p).count();
        if positives == 0 || positives == n {
            return Err(SvmError::OneClass {
                positives,
                negatives: n - positives,
            });
        }
        let y: Vec<f64> = positive
            .iter()
            .map(|&p| if p { 1.0 } else { -1.0 })
            .collect();
        // Q_ij = yᵢyⱼK(xᵢ, xⱼ), stored in full.
        let mut q = vec![0.0; n * n];
        for i in 0..n {
            for j in i..n {
                let v = y[i] * y[j] * kernel.eval(&x[i], &x[j]);
                q[i * n + j] = v;
                q[j * n + i] = v;
            }
        }
        let (alpha, rho, converged) = solve_dual(&q, &y, c);
        let support: Vec<usize> = (0..n).filter(|&i| alpha[i] > 0.0).collect();
        Ok(Self {
            kernel,
            support_vectors: support.iter().map(|&i| x[i].clone()).collect(),
            coefficients: support.iter().map(|&i| alpha[i] * y[i]).collect(),
            rho,
            platt: None,
            converged,
        })
    }

    /// As [`BinarySvm::fit`], then fits Platt's sigmoid on decision values of a `folds`-fold
    /// cross-validation of the same training set (seeded), so the probabilities are not those
    /// of samples the SVM has already seen.
    pub fn fit_with_probability(
        x: &[Vec<f64>],
        positive: &[bool],
        kernel: Kernel,
        c: f64,
        folds: usize,
        seed: u64,
    ) -> Result<Self, SvmError> {
        let mut svm = Self::fit(x, positive, kernel, c)?;
        let n = x.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        let folds = folds.clamp(2, n);
        let mut decision = vec![0.0; n];
        for fold in 0..folds {
            let held: Vec<usize> = order.iter().copied().skip(fold).step_by(folds).collect();
            let kept: Vec<usize> = order
                .iter()
                .copied()
                .filter(|i| !held.contains(i))
                .collect();
            let x_kept: Vec<Vec<f64>> = kept.iter().map(|&i| x[i].clone()).collect();
            let y_kept: Vec<bool> = kept.iter().map(|&i| positive[i]).collect();
            let positives = y_kept.iter().filter(|&&p| p).count();
            // A fold without one of the classes gives the constant LibSVM uses (±1).
            let model = if positives == 0 || positives == y_kept.len() {
                None
            } else {
                Some(Self::fit(&x_kept, &y_kept, kernel, c)?)
            };
            for &i in &held {
                decision[i] = match &model {
                    Some(m) => m.decision(&x[i]),
                    None if positives == 0 => -1.0,
                    None => 1.0,
                };
            }
        }
        svm.platt = Some(fit_sigmoid(&decision, positive));
        Ok(svm)
    }

    pub fn decision(&self, sample: &[f64]) -> f64 {
        self.support_vectors
            .iter()
            .zip(&self.coefficients)
            .map(|(sv, a)| a * self.kernel.eval(sv, sample))
            .sum::<f64>()
            - self.rho
    }

    /// P(positive | sample) from the Platt sigmoid, if fitted.
    pub fn probability(&self, sample: &[f64]) -> Option<f64> {
        self.platt
            .map(|(a, b)| sigmoid_probability(self.decision(sample), a, b))
    }

    /// The weight vector w = Σ αᵢyᵢxᵢ of a linear SVM (thesis eq. 3.3), `None` for other kernels.
    pub fn linear_weights(&self) -> Option<Vec<f64>> {
        if self.kernel != Kernel::Linear {
            return None;
        }
        let dimension = self.support_vectors.first().map_or(0, Vec::len);
        let mut w = vec![0.0; dimension];
        for (sv, a) in self.support_vectors.iter().zip(&self.coefficients) {
            w.iter_mut().zip(sv).for_each(|(wi, xi)| *wi += a * xi);
        }
        Some(w)
    }
}

/// SMO on min ½αᵀQα − Σα subject to 0 ≤ α ≤ C, yᵀα = 0 (LibSVM's `Solver::Solve` with
/// second-order working-set selection). Returns α, ρ and whether the tolerance was reached.
fn solve_dual(q: &[f64], y: &[f64], c: f64) -> (Vec<f64>, f64, bool) {
    let n = y.len();
    let mut alpha = vec![0.0; n];
    let mut gradient = vec![-1.0; n];
    let upper = |a: f64| a >= c;
    let lower = |a: f64| a <= 0.0;
    let max_iterations = (100 * n).max(10_000_000);
    let mut converged = false;
    for _ in 0..max_iterations {
        // i: the most violating index in I_up.
        let mut g_max = f64::NEG_INFINITY;
        let mut i = usize::MAX;
        for t in 0..n {
            let candidate = if y[t] > 0.0 {
                !upper(alpha[t])
            } else {
                !lower(alpha[t])
            };
            if candidate && -y[t] * gradient[t] >= g_max {
                g_max = -y[t] * gradient[t];
                i = t;
            }
        }
        if i == usize::MAX {
            converged = true;
            break;
        }
        let qd = |k: usize| q[k * n + k];
        let mut g_max2 = f64::NEG_INFINITY;
        let mut j = usize::MAX;
        let mut best_objective = f64::INFINITY;
        for t in 0..n {
            let candidate = if y[t] > 0.0 {
                !lower(alpha[t])
            } else {
                !upper(alpha[t])
            };
            if !candidate {
                continue;
            }
            let minus_yg = -y[t] * gradient[t];
            g_max2 = g_max2.max(-minus_yg);
            let grad_diff = g_max - minus_yg;
            if grad_diff > 0.0 {
                let curvature = qd(i) + qd(t) - 2.0 * y[i] * y[t] * q[i * n + t];
                let objective =
                    -(grad_diff * grad_diff) / if curvature > 0.0 { curvature } else { TAU };
                if objective <= best_objective {
                    best_objective = objective;
                    j = t;
                }
            }
        }
        if g_max + g_max2 < TOLERANCE || j == usize::MAX {
            converged = true;
            break;
        }
        let (old_i, old_j) = (alpha[i], alpha[j]);
        let q_ij = q[i * n + j];
        if y[i] != y[j] {
            let curvature = (qd(i) + qd(j) + 2.0 * q_ij).max(TAU);
            let delta = (-gradient[i] - gradient[j]) / curvature;
            let diff = alpha[i] - alpha[j];
            alpha[i] += delta;
            alpha[j] += delta;
            if diff > 0.0 {
                if alpha[j] < 0.0 {
                    alpha[j] = 0.0;
                    alpha[i] = diff;
                }
            } else if alpha[i] < 0.0 {
                alpha[i] = 0.0;
                alpha[j] = -diff;
            }
            if diff > 0.0 {
                if alpha[i] > c {
                    alpha[i] = c;
                    alpha[j] = c - diff;
                }
            } else if alpha[j] > c {
                alpha[j] = c;
                alpha[i] = c + diff;
            }
        } else {
            let curvature = (qd(i) + qd(j) - 2.0 * q_ij).max(TAU);
            let delta = (gradient[i] - gradient[j]) / curvature;
            let sum = alpha[i] + alpha[j];
            alpha[i] -= delta;
            alpha[j] += delta;
            if sum > c {
                if alpha[i] > c {
                    alpha[i] = c;
                    alpha[j] = sum - c;
                }
            } else if alpha[j] < 0.0 {
                alpha[j] = 0.0;
                alpha[i] = sum;
            }
            if sum > c {
                if alpha[j] > c {
                    alpha[j] = c;
                    alpha[i] = sum - c;
                }
            } else if alpha[i] < 0.0 {
                alpha[i] = 0.0;
                alpha[j] = sum;
            }
        }
        let (delta_i, delta_j) = (alpha[i] - old_i, alpha[j] - old_j);
        for k in 0..n {
            gradient[k] += q[i * n + k] * delta_i + q[j * n + k] * delta_j;
        }
    }
    // ρ: mean of yᵢGᵢ over free αᵢ, else the middle of the feasible interval.
    let (mut upper_bound, mut lower_bound) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut free_sum, mut free_count) = (0.0, 0usize);
    for t in 0..n {
        let yg = y[t] * gradient[t];
        if upper(alpha[t]) {
            if y[t] < 0.0 {
                upper_bound = upper_bound.min(yg)
            } else {
                lower_bound = lower_bound.max(yg)
            }
        } else if lower(alpha[t]) {
            if y[t] > 0.0 {
                upper_bound = upper_bound.min(yg)
            } else {
                lower_bound = lower_bound.max(yg)
            }
        } else {
            free_sum += yg;
            free_count += 1;
        }
    }
    let rho = if free_count > 0 {
        free_sum / free_count as f64
    } else {
        (upper_bound + lower_bound) / 2.0
    };
    (alpha, rho, converged)
}

fn sigmoid_probability(f: f64, a: f64, b: f64) -> f64 {
    let z = f * a + b;
    // Written both ways so exp never overflows.
    if z >= 0.0 {
        (-z).exp() / (1.0 + (-z).exp())
    } else {
        1.0 / (1.0 + z.exp())
    }
}

/// Platt's sigmoid 1/(1 + exp(A·f + B)) by the Newton method with backtracking of Lin, Lin and
/// Weng (2007), with Platt's regularised targets.
fn fit_sigmoid(decision: &[f64], positive: &[bool]) -> (f64, f64) {
    let prior1 = positive.iter().filter(|&&p| p).count() as f64;
    let prior0 = decision.len() as f64 - prior1;
    let (hi, lo) = ((prior1 + 1.0) / (prior1 + 2.0), 1.0 / (prior0 + 2.0));
    let t: Vec<f64> = positive.iter().map(|&p| if p { hi } else { lo }).collect();
    let (min_step, sigma) = (1e-10, 1e-12);
    let mut a = 0.0;
    let mut b = ((prior0 + 1.0) / (prior1 + 1.0)).ln();
    let objective = |a: f64, b: f64| -> f64 {
        decision
            .iter()
            .zip(&t)
            .map(|(&f, &ti)| {
                let z = f * a + b;
                if z >= 0.0 {
                    ti * z + (1.0 + (-z).exp()).ln()
                } else {
                    (ti - 1.0) * z + (1.0 + z.exp()).ln()
                }
            })
            .sum()
    };
    let mut value = objective(a, b);
    for _ in 0..100 {
        let (mut h11, mut h22, mut h21, mut g1, mut g2) = (sigma, sigma, 0.0, 0.0, 0.0);
        for (&f, &ti) in decision.iter().zip(&t) {
            let z = f * a + b;
            let (p, q) = if z >= 0.0 {
                ((-z).exp() / (1.0 + (-z).exp()), 1.0 / (1.0 + (-z).exp()))
            } else {
                (1.0 / (1.0 + z.exp()), z.exp() / (1.0 + z.exp()))
            };
            let d2 = p * q;
            h11 += f * f * d2;
            h22 += d2;
            h21 += f * d2;
            let d1 = ti - p;
            g1 += f * d1;
            g2 += d1;
        }
        if g1.abs() < 1e-5 && g2.abs() < 1e-5 {
            break;
        }
        let det = h11 * h22 - h21 * h21;
        let (da, db) = (-(h22 * g1 - h21 * g2) / det, -(-h21 * g1 + h11 * g2) / det);
        let gd = g1 * da + g2 * db;
        let mut step = 1.0;
        while step >= min_step {
            let (new_a, new_b) = (a + step * da, b + step * db);
            let new_value = objective(new_a, new_b);
            if new_value < value + 1e-4 * step * gd {
                a = new_a;
                b = new_b;
                value = new_value;
                break;
            }
            step /= 2.0;
        }
        if step < min_step {
            break;
        }
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_svm_finds_the_maximum_margin_hyperplane() {
        // Points (±1, y) for any y: the maximum-margin separator is x₀ = 0 with w = (1, 0), ρ = 0
        // (margin 1 on each side, so ‖w‖ = 1 with the hard-margin C large).
        let x = vec![
            vec![1.0, 0.0],
            vec![1.0, 2.0],
            vec![2.0, 1.0],
            vec![-1.0, 0.0],
            vec![-1.0, 2.0],
            vec![-3.0, 1.0],
        ];
        let positive = [true, true, true, false, false, false];
        let svm = BinarySvm::fit(&x, &positive, Kernel::Linear, 1000.0).unwrap();
        assert!(svm.converged);
        let w = svm.linear_weights().unwrap();
        assert!((w[0] - 1.0).abs() < 1e-2 && w[1].abs() < 1e-2, "{w:?}");
        assert!(svm.decision(&[0.0, 5.0]).abs() < 1e-2);
        assert!(svm.decision(&[0.5, -3.0]) > 0.0 && svm.decision(&[-0.5, 9.0]) < 0.0);
    }

    #[test]
    fn rbf_svm_separates_a_ring_and_probabilities_follow_the_decision() {
        // Inner disc (radius ≤ 1) vs outer ring (radius 2–3): not linearly separable.
        let mut x = Vec::new();
        let mut positive = Vec::new();
        for k in 0..40 {
            let angle = k as f64 * 0.157;
            let (r_in, r_out) = (
                0.3 + 0.7 * ((k * 7) % 10) as f64 / 10.0,
                2.0 + ((k * 3) % 10) as f64 / 10.0,
            );
            x.push(vec![r_in * angle.cos(), r_in * angle.sin()]);
            positive.push(true);
            x.push(vec![r_out * angle.cos(), r_out * angle.sin()]);
            positive.push(false);
        }
        let svm =
            BinarySvm::fit_with_probability(&x, &positive, Kernel::Rbf { gamma: 1.0 }, 10.0, 5, 1)
                .unwrap();
        assert!(svm.decision(&[0.0, 0.1]) > 0.0 && svm.decision(&[2.5, 0.0]) < 0.0);
        // LibSVM on the same ring (`libsvm_reference`, set "ring") gives 0.993–0.995 and
        // 0.017–0.019 over ten cross-validation seeds.
        let (p_in, p_out) = (
            svm.probability(&[0.0, 0.1]).unwrap(),
            svm.probability(&[0.0, -2.6]).unwrap(),
        );
        assert!(p_in > 0.97 && p_out < 0.045, "{p_in} {p_out}");
    }

    /// `tests/data/predict/svm_libsvm_reference.json`, made by the script beside it with
    /// scikit-learn's SVC (LibSVM).
    fn libsvm_reference() -> serde_json::Value {
        serde_json::from_str(include_str!(
            "../../tests/data/predict/svm_libsvm_reference.json"
        ))
        .unwrap()
    }

    fn matrix(value: &serde_json::Value) -> Vec<Vec<f64>> {
        value
            .as_array()
            .unwrap()
            .iter()
            .map(|row| {
                row.as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect()
            })
            .collect()
    }

    fn vector(value: &serde_json::Value) -> Vec<f64> {
        value
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    }

    /// The SVM, its Platt sigmoid and the two together against LibSVM on the same data:
    /// - decision values: both solve the same dual by SMO to a KKT violation of 10⁻³
    ///   (LibSVM's `-e 0.001`), so the two solutions, and f(x) = Σ αᵢyᵢK(xᵢ, x) − ρ, agree to
    ///   a few times that tolerance (5·10⁻³);
    /// - the sigmoid fitted on LibSVM's own training decision values: the same convex
    ///   objective (Platt's regularised targets) minimised to a gradient of 10⁻⁵ here and by
    ///   scikit-learn's L-BFGS there, so A and B agree to 10⁻³;
    /// - end to end: both fit the sigmoid on a random 5-fold cross-validation, so the
    ///   probabilities vary with the split (LibSVM: up to 0.08 between seeds on the overlapping
    ///   Gaussians); over ten seeds each, the mean probabilities at every test point must agree
    ///   within three standard errors of their difference (plus 0.002 for the points near 0 or
    ///   1, where both spreads vanish).
    #[test]
    fn decisions_sigmoid_and_probabilities_agree_with_libsvm() {
        let reference = libsvm_reference();
        for set in reference["sets"].as_array().unwrap() {
            let name = set["name"].as_str().unwrap();
            let x = matrix(&set["train_x"]);
            let positive: Vec<bool> = set["train_positive"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_bool().unwrap())
                .collect();
            let kernel = Kernel::Rbf {
                gamma: set["gamma"].as_f64().unwrap(),
            };
            let c = set["c"].as_f64().unwrap();
            let test = matrix(&set["test_x"]);
            let svm = BinarySvm::fit(&x, &positive, kernel, c).unwrap();
            assert!(svm.converged);
            for (point, expected) in test.iter().zip(vector(&set["test_decision"])) {
                let ours = svm.decision(point);
                assert!(
                    (ours - expected).abs() < 5e-3,
                    "{name} {point:?}: ours {ours}, LibSVM {expected}"
                );
            }
            let (a, b) = fit_sigmoid(&vector(&set["train_decision"]), &positive);
            let platt = vector(&set["platt_on_train_decision"]);
            assert!(
                (a - platt[0]).abs() < 1e-3 && (b - platt[1]).abs() < 1e-3,
                "{name}: ours ({a}, {b}), scikit-learn {platt:?}"
            );
            // Mean and variance over cross-validation seeds, point by point.
            let moments = |runs: &[Vec<f64>], i: usize| {
                let n = runs.len() as f64;
                let mean = runs.iter().map(|p| p[i]).sum::<f64>() / n;
                let var = runs.iter().map(|p| (p[i] - mean).powi(2)).sum::<f64>() / (n - 1.0);
                (mean, var, n)
            };
            let libsvm = matrix(&set["test_probability_by_seed"]);
            let ours: Vec<Vec<f64>> = (0..libsvm.len() as u64)
                .map(|seed| {
                    let svm =
                        BinarySvm::fit_with_probability(&x, &positive, kernel, c, 5, seed).unwrap();
                    test.iter().map(|p| svm.probability(p).unwrap()).collect()
                })
                .collect();
            for (i, point) in test.iter().enumerate() {
                let (m_l, v_l, n_l) = moments(&libsvm, i);
                let (m_o, v_o, n_o) = moments(&ours, i);
                let bound = 3.0 * (v_l / n_l + v_o / n_o).sqrt() + 2e-3;
                assert!(
                    (m_o - m_l).abs() <= bound,
                    "{name} {point:?}: ours {m_o:.4}, LibSVM {m_l:.4}, bound {bound:.4}"
                );
            }
        }
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let x = vec![vec![0.0], vec![1.0]];
        assert!(matches!(
            BinarySvm::fit(&x, &[true, true], Kernel::Linear, 1.0),
            Err(SvmError::OneClass { .. })
        ));
        assert!(matches!(
            BinarySvm::fit(&x, &[true, false], Kernel::Linear, 0.0),
            Err(SvmError::Parameter { name: "C", .. })
        ));
        assert!(matches!(
            BinarySvm::fit(
                &[vec![0.0], vec![f64::NAN]],
                &[true, false],
                Kernel::Linear,
                1.0
            ),
            Err(SvmError::NonFinite {
                sample: 1,
                feature: 0
            })
        ));
        assert!(matches!(
            BinarySvm::fit(
                &[vec![0.0], vec![1.0, 2.0]],
                &[true, false],
                Kernel::Linear,
                1.0
            ),
            Err(SvmError::Dimension { sample: 1, .. })
        ));
    }
}
