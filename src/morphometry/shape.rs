//! Shape alignment and the statistical shape model of thesis 4.3.2, eq. (4.2).
//!
//! Before eigen-analysis the shapes are brought into a common frame by generalised Procrustes
//! analysis (translation, scale and rotation removed; Cootes et al. 1995, the alignment step of
//! the AAM shape model of thesis 3.2.1 / 1.3.1), so that the modes describe the morphology of
//! the face and not where the patient sat or how far from the camera. A new shape is aligned to
//! the mean shape with the same similarity fit and projected on the basis to give its
//! coefficients p.

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

use super::pca::Pca;
use super::MorphometryError;

/// A 2D similarity `x ↦ s·R(θ)·x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    /// Rotation angle θ in radians (counter-clockwise in a y-up frame).
    pub rotation: f64,
    pub translation: Vector2<f64>,
}

impl Similarity {
    pub fn apply(&self, p: &Point2<f64>) -> Point2<f64> {
        let (sin, cos) = self.rotation.sin_cos();
        Point2::new(
            self.scale * (cos * p.x - sin * p.y) + self.translation.x,
            self.scale * (sin * p.x + cos * p.y) + self.translation.y,
        )
    }

    pub fn apply_all(&self, shape: &[Point2<f64>]) -> Vec<Point2<f64>> {
        shape.iter().map(|p| self.apply(p)).collect()
    }
}

/// Centroid of a shape.
pub fn centroid(shape: &[Point2<f64>]) -> Point2<f64> {
    let n = shape.len().max(1) as f64;
    let sum = shape.iter().fold(Vector2::zeros(), |acc, p| acc + p.coords);
    Point2::from(sum / n)
}

/// Root of the summed squared distances to the centroid (the shape's Procrustes size).
pub fn centroid_size(shape: &[Point2<f64>]) -> f64 {
    let c = centroid(shape);
    shape
        .iter()
        .map(|p| (p - c).norm_squared())
        .sum::<f64>()
        .sqrt()
}

/// The least-squares similarity mapping `source` onto `target` point by point (ordinary
/// Procrustes analysis; the closed form of Umeyama 1991 in 2D, which always yields a proper
/// rotation, never a reflection).
pub fn procrustes(
    source: &[Point2<f64>],
    target: &[Point2<f64>],
) -> Result<Similarity, MorphometryError> {
    if source.len() != target.len() || source.len() < 2 {
        return Err(MorphometryError::DegenerateShape {
            what: "Procrustes alignment".to_owned(),
            reason: format!(
                "{} source and {} target points (equal counts of at least 2 needed)",
                source.len(),
                target.len()
            ),
        });
    }
    let (cs, ct) = (centroid(source), centroid(target));
    let (mut dot, mut cross, mut norm) = (0.0, 0.0, 0.0);
    for (a, b) in source.iter().zip(target) {
        let (a, b) = (a - cs, b - ct);
        dot += a.x * b.x + a.y * b.y;
        cross += a.x * b.y - a.y * b.x;
        norm += a.norm_squared();
    }
    if !norm.is_finite() || norm <= 0.0 {
        return Err(MorphometryError::DegenerateShape {
            what: "Procrustes alignment".to_owned(),
            reason: "all source points coincide".to_owned(),
        });
    }
    let rotation = cross.atan2(dot);
    let scale = dot.hypot(cross) / norm;
    let rotated = Similarity {
        scale,
        rotation,
        translation: Vector2::zeros(),
    }
    .apply(&cs);
    Ok(Similarity {
        scale,
        rotation,
        translation: ct - rotated,
    })
}

/// Translates a shape to its centroid and scales it to unit centroid size.
fn normalised(shape: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let c = centroid(shape);
    let size = centroid_size(shape);
    shape.iter().map(|p| Point2::from((p - c) / size)).collect()
}

/// Result of generalised Procrustes analysis.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcrustesAlignment {
    /// The mean shape: centred, unit centroid size, oriented like the first input shape.
    pub mean: Vec<Point2<f64>>,
    /// Every input shape aligned onto the mean by its own least-squares similarity.
    pub aligned: Vec<Vec<Point2<f64>>>,
    pub iterations: usize,
}

/// Generalised Procrustes analysis: alternately aligns every shape to the current mean and
/// re-estimates the mean (normalised to unit size and re-oriented onto the previous mean so
/// that the frame does not drift), until the mean moves less than `1e-10`.
pub fn generalised_procrustes(
    shapes: &[Vec<Point2<f64>>],
) -> Result<ProcrustesAlignment, MorphometryError> {
    const MAX_ITERATIONS: usize = 100;
    const TOLERANCE: f64 = 1e-10;
    let first = shapes
        .first()
        .ok_or_else(|| MorphometryError::DegenerateShape {
            what: "generalised Procrustes analysis".to_owned(),
            reason: "no shapes".to_owned(),
        })?;
    if let Some(index) = shapes.iter().position(|s| s.len() != first.len()) {
        return Err(MorphometryError::DegenerateShape {
            what: "generalised Procrustes analysis".to_owned(),
            reason: format!(
                "shape {index} has {} points, shape 0 has {}",
                shapes[index].len(),
                first.len()
            ),
        });
    }
    let size = centroid_size(first);
    if !size.is_finite() || size <= 0.0 {
        return Err(MorphometryError::DegenerateShape {
            what: "generalised Procrustes analysis".to_owned(),
            reason: "the first shape has all its points at one place".to_owned(),
        });
    }
    let mut mean = normalised(first);
    let mut aligned = Vec::with_capacity(shapes.len());
    for iteration in 1..=MAX_ITERATIONS {
        aligned.clear();
        for shape in shapes {
            aligned.push(procrustes(shape, &mean)?.apply_all(shape));
        }
        let mut average = vec![Point2::origin(); mean.len()];
        for shape in &aligned {
            for (a, p) in average.iter_mut().zip(shape) {
                a.coords += p.coords / shapes.len() as f64;
            }
        }
        let average = normalised(&average);
        let next = procrustes(&average, &mean)?.apply_all(&average);
        let change = next
            .iter()
            .zip(&mean)
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            .sqrt();
        mean = normalised(&next);
        if change < TOLERANCE {
            return Ok(ProcrustesAlignment {
                mean,
                aligned,
                iterations: iteration,
            });
        }
    }
    aligned.clear();
    for shape in shapes {
        aligned.push(procrustes(shape, &mean)?.apply_all(shape));
    }
    Ok(ProcrustesAlignment {
        mean,
        aligned,
        iterations: MAX_ITERATIONS,
    })
}

/// Flattens a shape into the observation vector s = (x₁, y₁, …, x_L, y_L)ᵀ of thesis 4.3.2.
pub fn shape_vector(shape: &[Point2<f64>]) -> Vec<f64> {
    shape.iter().flat_map(|p| [p.x, p.y]).collect()
}

/// The statistical shape model of one template at one protocol step: mean shape s₀ and the
/// modes sᵢ keeping the configured energy (98 % in the thesis), eq. (4.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeModel {
    /// Protocol step id whose shapes were modelled.
    pub step: String,
    /// Scheme key of the modelled points (`ibug68`, `booth_frontal99`, `booth_profile52`).
    pub scheme: String,
    /// The PCA in the Procrustes frame; its mean is s₀ (unit centroid size).
    pub pca: Pca,
}

impl ShapeModel {
    /// Aligns `shapes` (already checked: same count, finite) by generalised Procrustes analysis
    /// and fits the PCA keeping `energy` of the total.
    pub fn fit(
        step: &str,
        scheme: &str,
        shapes: &[Vec<Point2<f64>>],
        energy: f64,
    ) -> Result<ShapeModel, MorphometryError> {
        let what = || format!("shape model of `{step}` ({scheme})");
        let alignment = generalised_procrustes(shapes).map_err(|error| match error {
            MorphometryError::DegenerateShape { reason, .. } => MorphometryError::DegenerateShape {
                what: what(),
                reason,
            },
            other => other,
        })?;
        let observations: Vec<Vec<f64>> =
            alignment.aligned.iter().map(|s| shape_vector(s)).collect();
        let pca = Pca::fit(&observations, energy).map_err(|source| MorphometryError::Pca {
            what: what(),
            source,
        })?;
        Ok(ShapeModel {
            step: step.to_owned(),
            scheme: scheme.to_owned(),
            pca,
        })
    }

    /// The mean shape s₀.
    pub fn mean_shape(&self) -> Vec<Point2<f64>> {
        self.pca
            .mean
            .chunks_exact(2)
            .map(|xy| Point2::new(xy[0], xy[1]))
            .collect()
    }

    /// Shape parameters p of eq. (4.2) for a new shape: the shape is similarity-aligned onto
    /// the mean shape, then projected on the modes.
    pub fn coefficients(&self, shape: &[Point2<f64>]) -> Result<Vec<f64>, MorphometryError> {
        let model = || format!("shape model of `{}` ({})", self.step, self.scheme);
        self.pca
            .validate()
            .map_err(|source| MorphometryError::Pca {
                what: model(),
                source,
            })?;
        if self.pca.dimension() != 2 * shape.len() {
            return Err(MorphometryError::InconsistentModel {
                model: model(),
                reason: format!(
                    "it models {} points, the shape has {}",
                    self.pca.dimension() / 2,
                    shape.len()
                ),
            });
        }
        let aligned = procrustes(shape, &self.mean_shape())?.apply_all(shape);
        self.pca
            .project(&shape_vector(&aligned))
            .map_err(|source| MorphometryError::Pca {
                what: model(),
                source,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morphometry::builtin_scheme;
    use crate::vision::scheme::BuiltinScheme;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn template() -> Vec<Point2<f64>> {
        builtin_scheme(BuiltinScheme::Ibug68)
            .unwrap()
            .template_shape()
    }

    #[test]
    fn procrustes_recovers_a_known_similarity() {
        let source = template();
        let known = Similarity {
            scale: 3.7,
            rotation: -0.61,
            translation: Vector2::new(412.5, -37.25),
        };
        let target = known.apply_all(&source);
        let found = procrustes(&source, &target).unwrap();
        assert!((found.scale - known.scale).abs() < 1e-9);
        assert!((found.rotation - known.rotation).abs() < 1e-9);
        assert!((found.translation - known.translation).norm() < 1e-9);
    }

    #[test]
    fn procrustes_never_reflects() {
        // The mirror image is best matched by a rotation, not by the reflection.
        let source = template();
        let mirrored: Vec<_> = source.iter().map(|p| Point2::new(-p.x, p.y)).collect();
        let found = procrustes(&source, &mirrored).unwrap();
        let mapped = found.apply_all(&source);
        let residual: f64 = mapped
            .iter()
            .zip(&mirrored)
            .map(|(a, b)| (a - b).norm_squared())
            .sum();
        assert!(residual > 1.0, "a reflection was fitted");
    }

    #[test]
    fn procrustes_rejects_degenerate_input() {
        let point = vec![Point2::new(1.0, 1.0); 5];
        assert!(procrustes(&point, &template()[..5]).is_err());
        assert!(procrustes(&template()[..4], &template()[..5]).is_err());
    }

    /// Non-rigid modes for `shape`: random directions with the four similarity directions
    /// (two translations, scale, rotation) projected out, then orthonormalised.
    fn non_rigid_modes(shape: &[Point2<f64>], count: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        let centred = normalised(shape);
        let mut basis: Vec<Vec<f64>> = vec![
            centred.iter().flat_map(|_| [1.0, 0.0]).collect(),
            centred.iter().flat_map(|_| [0.0, 1.0]).collect(),
            centred.iter().flat_map(|p| [p.x, p.y]).collect(),
            centred.iter().flat_map(|p| [-p.y, p.x]).collect(),
        ];
        let orthonormalise = |v: &mut Vec<f64>, basis: &[Vec<f64>]| {
            for b in basis {
                let dot: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
                for (x, y) in v.iter_mut().zip(b) {
                    *x -= dot * y;
                }
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
        };
        let mut rigid = Vec::new();
        for mut v in basis.drain(..) {
            orthonormalise(&mut v, &rigid);
            rigid.push(v);
        }
        let mut modes: Vec<Vec<f64>> = Vec::new();
        for _ in 0..count {
            let mut v: Vec<f64> = (0..2 * shape.len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let all: Vec<Vec<f64>> = rigid.iter().chain(&modes).cloned().collect();
            orthonormalise(&mut v, &all);
            modes.push(v);
        }
        modes
    }

    #[test]
    fn shape_pca_keeps_the_generating_modes_at_98_percent() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mean = normalised(&template());
        for k in [1usize, 3, 5] {
            let modes = non_rigid_modes(&mean, k, &mut rng);
            // Standard deviations decreasing from 0.05 to 0.03 of the unit-size shape; the
            // noise (1e-4 per coordinate) carries ≈0.1 % of the energy.
            let stds: Vec<f64> = (0..k)
                .map(|j| 0.05 - 0.02 * j as f64 / k.max(2) as f64)
                .collect();
            let shapes: Vec<Vec<Point2<f64>>> = (0..120)
                .map(|_| {
                    let mut v = shape_vector(&mean);
                    for (mode, std) in modes.iter().zip(&stds) {
                        let b = std * rng.random_range(-1.7..1.7);
                        for (x, m) in v.iter_mut().zip(mode) {
                            *x += b * m + 1e-4 * rng.random_range(-1.0..1.0);
                        }
                    }
                    let shape: Vec<Point2<f64>> = v
                        .chunks_exact(2)
                        .map(|xy| Point2::new(xy[0], xy[1]))
                        .collect();
                    Similarity {
                        scale: rng.random_range(100.0..400.0),
                        rotation: rng.random_range(-0.4..0.4),
                        translation: Vector2::new(
                            rng.random_range(0.0..1000.0),
                            rng.random_range(0.0..700.0),
                        ),
                    }
                    .apply_all(&shape)
                })
                .collect();
            let model = ShapeModel::fit("frontal_neutral", "ibug68", &shapes, 0.98).unwrap();
            assert_eq!(model.pca.len(), k, "{k} generating modes");
        }
    }

    #[test]
    fn coefficients_are_invariant_to_similarity_transforms() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mean = normalised(&template());
        let modes = non_rigid_modes(&mean, 2, &mut rng);
        let shapes: Vec<Vec<Point2<f64>>> = (0..30)
            .map(|_| {
                let mut v = shape_vector(&mean);
                for mode in &modes {
                    let b = rng.random_range(-0.05..0.05);
                    v.iter_mut().zip(mode).for_each(|(x, m)| *x += b * m);
                }
                v.chunks_exact(2)
                    .map(|xy| Point2::new(xy[0], xy[1]))
                    .collect()
            })
            .collect();
        let model = ShapeModel::fit("frontal_neutral", "ibug68", &shapes, 0.98).unwrap();
        let moved = Similarity {
            scale: 250.0,
            rotation: 0.3,
            translation: Vector2::new(320.0, 240.0),
        }
        .apply_all(&shapes[0]);
        let a = model.coefficients(&shapes[0]).unwrap();
        let b = model.coefficients(&moved).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9);
        }
        assert!(model.coefficients(&shapes[0][..60]).is_err());
    }

    #[test]
    fn generalised_procrustes_of_similar_copies_is_the_normalised_shape() {
        let shape = template();
        let copies: Vec<Vec<Point2<f64>>> = (0..5)
            .map(|i| {
                Similarity {
                    scale: 1.0 + i as f64,
                    rotation: 0.2 * i as f64,
                    translation: Vector2::new(10.0 * i as f64, -3.0),
                }
                .apply_all(&shape)
            })
            .collect();
        let alignment = generalised_procrustes(&copies).unwrap();
        assert!((centroid_size(&alignment.mean) - 1.0).abs() < 1e-12);
        for aligned in &alignment.aligned {
            for (a, m) in aligned.iter().zip(&alignment.mean) {
                assert!((a - m).norm() < 1e-9);
            }
        }
    }
}
