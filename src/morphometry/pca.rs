//! Principal component analysis with the retained-energy criterion of thesis eq. (4.2).
//!
//! The shape model keeps the eigenvectors explaining 98 % of the energy and the texture model
//! those explaining 75 % of the variance (thesis 4.3.2). Both are eigen-decompositions of the
//! sample covariance of centred observations, so "energy" and "variance" are the same sum of
//! eigenvalues here. Texture observations have thousands of pixels for a few hundred images
//! (n ≪ d), so the decomposition is done on the n×n Gram matrix and mapped back
//! (Turk & Pentland's trick); shapes (d = 2·99) use whichever matrix is smaller.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Why a PCA could not be fitted or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PcaError {
    #[error("{count} observations, at least 2 are needed")]
    TooFewObservations { count: usize },
    #[error("observation {index} has {actual} values, the others have {expected}")]
    DimensionMismatch {
        index: usize,
        expected: usize,
        actual: usize,
    },
    #[error("observation {index} contains a non-finite value")]
    NonFinite { index: usize },
    #[error("the observations do not vary (total variance {total_variance:e})")]
    NoVariance { total_variance: f64 },
    #[error("retained fraction {fraction} must lie in (0, 1]")]
    InvalidFraction { fraction: f64 },
    #[error("the model expects {expected} values, got {actual}")]
    ProjectionDimension { expected: usize, actual: usize },
    #[error("the model is malformed: {reason}")]
    Malformed { reason: String },
}

/// A fitted PCA basis: `x ≈ mean + Σ pᵢ·componentᵢ` (eq. 4.2 with s₀ = `mean`, sᵢ the
/// components, p the coefficients).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    /// s₀, the mean observation.
    pub mean: Vec<f64>,
    /// The retained eigenvectors sᵢ (unit length, mutually orthogonal), by decreasing eigenvalue.
    pub components: Vec<Vec<f64>>,
    /// Sample variance along each retained component (eigenvalues of the covariance).
    pub eigenvalues: Vec<f64>,
    /// Total sample variance of the training observations (trace of the covariance).
    pub total_variance: f64,
    /// Number of observations the basis was fitted on.
    pub observations: usize,
}

/// The number of leading eigenvalues whose sum reaches `fraction` of the total (the criterion of
/// eq. 4.2: "keeping 98 % of energy"). `eigenvalues` must be sorted in decreasing order.
pub fn components_for_fraction(eigenvalues: &[f64], total: f64, fraction: f64) -> usize {
    let target = fraction * total;
    let mut cumulative = 0.0;
    for (index, &value) in eigenvalues.iter().enumerate() {
        cumulative += value;
        // The relative slack absorbs rounding when the data has exactly `k` modes and the
        // fraction is 1.
        if cumulative >= target * (1.0 - 1e-12) {
            return index + 1;
        }
    }
    eigenvalues.len()
}

impl Pca {
    /// Fits the basis on `observations` (one row per observation), keeping the fewest
    /// components explaining at least `fraction` of the total variance.
    pub fn fit(observations: &[Vec<f64>], fraction: f64) -> Result<Pca, PcaError> {
        if !(fraction > 0.0 && fraction <= 1.0) {
            return Err(PcaError::InvalidFraction { fraction });
        }
        let n = observations.len();
        if n < 2 {
            return Err(PcaError::TooFewObservations { count: n });
        }
        let d = observations[0].len();
        for (index, row) in observations.iter().enumerate() {
            if row.len() != d {
                return Err(PcaError::DimensionMismatch {
                    index,
                    expected: d,
                    actual: row.len(),
                });
            }
            if row.iter().any(|v| !v.is_finite()) {
                return Err(PcaError::NonFinite { index });
            }
        }
        let mut mean = vec![0.0; d];
        for row in observations {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        let centred = DMatrix::from_fn(n, d, |i, j| observations[i][j] - mean[j]);
        let dof = (n - 1) as f64;
        let total_variance = centred.iter().map(|v| v * v).sum::<f64>() / dof;
        if !total_variance.is_finite() || total_variance <= f64::EPSILON * d as f64 {
            return Err(PcaError::NoVariance { total_variance });
        }

        // Eigenpairs (λ, v) of the covariance C = XᵀX/(n−1), by decreasing λ.
        let mut pairs: Vec<(f64, DVector<f64>)> = if n <= d {
            // XXᵀ u = (n−1)λ u  ⇒  C (Xᵀu) = λ (Xᵀu), and |Xᵀu|² = (n−1)λ.
            let gram = &centred * centred.transpose() / dof;
            let eigen = gram.symmetric_eigen();
            (0..n)
                .filter(|&k| eigen.eigenvalues[k] > total_variance * 1e-12)
                .map(|k| {
                    let lambda = eigen.eigenvalues[k];
                    let direction = centred.transpose() * eigen.eigenvectors.column(k);
                    let norm = direction.norm();
                    (lambda, direction / norm)
                })
                .collect()
        } else {
            let covariance = centred.transpose() * &centred / dof;
            let eigen = covariance.symmetric_eigen();
            (0..d)
                .filter(|&k| eigen.eigenvalues[k] > total_variance * 1e-12)
                .map(|k| {
                    (
                        eigen.eigenvalues[k],
                        eigen.eigenvectors.column(k).into_owned(),
                    )
                })
                .collect()
        };
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let eigenvalues: Vec<f64> = pairs.iter().map(|(lambda, _)| *lambda).collect();
        let kept = components_for_fraction(&eigenvalues, total_variance, fraction);
        Ok(Pca {
            mean,
            components: pairs
                .iter()
                .take(kept)
                .map(|(_, v)| v.iter().copied().collect())
                .collect(),
            eigenvalues: eigenvalues[..kept].to_vec(),
            total_variance,
            observations: n,
        })
    }

    /// Length of an observation.
    pub fn dimension(&self) -> usize {
        self.mean.len()
    }

    /// Number of retained components (the length of a coefficient vector).
    pub fn len(&self) -> usize {
        self.components.len()
    }

    pub fn is_empty(&self) -> bool {
        self.components.is_empty()
    }

    /// Fraction of the training variance the retained components explain.
    pub fn explained_fraction(&self) -> f64 {
        self.eigenvalues.iter().sum::<f64>() / self.total_variance
    }

    /// Checks the invariants a deserialised basis must satisfy before it is used.
    pub fn validate(&self) -> Result<(), PcaError> {
        let malformed = |reason: String| Err(PcaError::Malformed { reason });
        let d = self.mean.len();
        if self.eigenvalues.len() != self.components.len() {
            return malformed(format!(
                "{} eigenvalues for {} components",
                self.eigenvalues.len(),
                self.components.len()
            ));
        }
        if let Some(k) = self.components.iter().position(|c| c.len() != d) {
            return malformed(format!("component {k} does not have {d} values"));
        }
        let all_finite = self.mean.iter().all(|v| v.is_finite())
            && self.eigenvalues.iter().all(|v| v.is_finite() && *v >= 0.0)
            && self.components.iter().flatten().all(|v| v.is_finite())
            && self.total_variance.is_finite()
            && self.total_variance > 0.0;
        if !all_finite {
            return malformed("non-finite or negative values".to_owned());
        }
        Ok(())
    }

    /// The coefficients p = Sᵀ(x − s₀) of an observation (the orthogonal projection onto the
    /// retained basis, the inverse of eq. 4.2 for the retained modes).
    pub fn project(&self, observation: &[f64]) -> Result<Vec<f64>, PcaError> {
        if observation.len() != self.mean.len() {
            return Err(PcaError::ProjectionDimension {
                expected: self.mean.len(),
                actual: observation.len(),
            });
        }
        if observation.iter().any(|v| !v.is_finite()) {
            return Err(PcaError::NonFinite { index: 0 });
        }
        Ok(self
            .components
            .iter()
            .map(|component| {
                component
                    .iter()
                    .zip(observation.iter().zip(&self.mean))
                    .map(|(c, (x, m))| c * (x - m))
                    .sum()
            })
            .collect())
    }

    /// The observation `s₀ + Σ pᵢ sᵢ` of eq. (4.2) for the given coefficients.
    pub fn reconstruct(&self, coefficients: &[f64]) -> Vec<f64> {
        let mut x = self.mean.clone();
        for (p, component) in coefficients.iter().zip(&self.components) {
            for (value, c) in x.iter_mut().zip(component) {
                *value += p * c;
            }
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Observations `mean + Σ_k b_k·e_k` along orthonormal axes with standard deviations
    /// `stds`, plus isotropic noise.
    fn synthetic(n: usize, d: usize, stds: &[f64], noise: f64, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let mut row: Vec<f64> = (0..d)
                    .map(|j| j as f64 + noise * rng.random_range(-1.0..1.0))
                    .collect();
                for (k, std) in stds.iter().enumerate() {
                    // Axis k mixes coordinates 2k and 2k+1 so that the basis is not the identity.
                    let b = std * rng.random_range(-1.7..1.7);
                    row[2 * k] += b * std::f64::consts::FRAC_1_SQRT_2;
                    row[2 * k + 1] += b * std::f64::consts::FRAC_1_SQRT_2;
                }
                row
            })
            .collect()
    }

    #[test]
    fn keeps_the_generating_modes_in_both_regimes() {
        // n > d (covariance) and n < d (Gram matrix) must agree on the retained modes.
        for (n, d) in [(200, 12), (30, 400)] {
            let data = synthetic(n, d, &[6.0, 3.0, 1.5], 1e-3, 7);
            let pca = Pca::fit(&data, 0.98).unwrap();
            assert_eq!(pca.len(), 3, "n={n} d={d}");
            assert!(pca.explained_fraction() >= 0.98);
            // The first component lies in the span of coordinates 0 and 1, up to the sampling
            // error of a principal axis, ≈ σ₁σ₂/((σ₁² − σ₂²)·√n) ≈ 0.05 rad for 30 samples.
            let c = &pca.components[0];
            let in_plane = (c[0] * c[0] + c[1] * c[1]).sqrt();
            assert!(in_plane > 0.99, "n={n} d={d}: {in_plane}");
            for (a, component) in pca.components.iter().enumerate() {
                for other in &pca.components[a..] {
                    let dot: f64 = component.iter().zip(other).map(|(x, y)| x * y).sum();
                    let expected = if std::ptr::eq(component, other) {
                        1.0
                    } else {
                        0.0
                    };
                    assert!((dot - expected).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn projection_inverts_reconstruction_on_the_retained_modes() {
        let data = synthetic(40, 10, &[2.0, 1.0], 0.0, 3);
        let pca = Pca::fit(&data, 1.0).unwrap();
        assert_eq!(pca.len(), 2);
        for row in &data {
            let p = pca.project(row).unwrap();
            let back = pca.reconstruct(&p);
            for (a, b) in back.iter().zip(row) {
                assert!((a - b).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn retained_fraction_counts_leading_eigenvalues() {
        assert_eq!(components_for_fraction(&[5.0, 3.0, 2.0], 10.0, 0.5), 1);
        assert_eq!(components_for_fraction(&[5.0, 3.0, 2.0], 10.0, 0.8), 2);
        assert_eq!(components_for_fraction(&[5.0, 3.0, 2.0], 10.0, 0.81), 3);
        assert_eq!(components_for_fraction(&[5.0, 3.0, 2.0], 10.0, 1.0), 3);
    }

    #[test]
    fn rejects_bad_observations() {
        assert!(matches!(
            Pca::fit(&[vec![1.0, 2.0]], 0.9),
            Err(PcaError::TooFewObservations { count: 1 })
        ));
        assert!(matches!(
            Pca::fit(&[vec![1.0, 2.0], vec![1.0]], 0.9),
            Err(PcaError::DimensionMismatch { index: 1, .. })
        ));
        assert!(matches!(
            Pca::fit(&[vec![1.0, 2.0], vec![1.0, f64::NAN]], 0.9),
            Err(PcaError::NonFinite { index: 1 })
        ));
        assert!(matches!(
            Pca::fit(&[vec![1.0, 2.0], vec![1.0, 2.0]], 0.9),
            Err(PcaError::NoVariance { .. })
        ));
        assert!(matches!(
            Pca::fit(&[vec![1.0, 2.0], vec![1.0, 3.0]], 1.5),
            Err(PcaError::InvalidFraction { .. })
        ));
        let pca = Pca::fit(&[vec![1.0, 2.0], vec![1.0, 3.0]], 0.9).unwrap();
        assert!(matches!(
            pca.project(&[1.0]),
            Err(PcaError::ProjectionDimension {
                expected: 2,
                actual: 1
            })
        ));
    }
}
