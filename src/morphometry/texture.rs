//! Texture PCA of the oral cavity on the tongue-out image (thesis 4.3.2 and chapter 3).
//!
//! "The texture inside those landmarks is then warped onto the mean shape and normalized to
//! zero mean and unit standard deviation. At training time, the warped and normalized texture
//! from the images in the training set are used to compute a PCA basis … the eigenvectors …
//! explaining 75 % of the texture variance are kept … At testing time, the warped and
//! normalized texture … is then projected on that basis" (thesis 4.3.2). The grey-level
//! normalisation removes the illumination's gain and offset, so the modes describe what is
//! visible in the mouth (the Mallampati structures, thesis 2.2.2), not how bright the booth was.
//!
//! Chapter 3's Mallampati AAM took the texture "inside their convex hull"; chapter 4 takes it
//! "inside those landmarks", the contour of the oral cavity. We follow chapter 4: on a concave
//! contour the hull would add lip and tooth pixels whose amount depends on the mouth's shape.
//!
//! The mean shape of the region is the generalised Procrustes mean of the cohort's region
//! landmarks, scaled to a reference frame `texture_width_px` wide with the mouth-corner axis
//! horizontal, triangulated once ([`super::warp::polygon_triangulation`]).

use image::GrayImage;
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

use super::pca::Pca;
use super::shape::{generalised_procrustes, Similarity};
use super::warp::{polygon_triangulation, SamplingGrid};
use super::MorphometryError;
use crate::vision::scheme::Scheme;

/// Standard deviation below which a warped texture counts as uniform: less than a hundredth of
/// a grey level of contrast is a black, saturated or constant image, not a mouth.
pub const MIN_TEXTURE_STD: f64 = 0.01;

/// Normalises a texture in place to zero mean and unit (population) standard deviation.
pub fn normalise_texture(step: &str, values: &mut [f64]) -> Result<(), MorphometryError> {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    if std.is_nan() || std < MIN_TEXTURE_STD {
        return Err(MorphometryError::FlatTexture {
            step: step.to_owned(),
            std,
        });
    }
    values.iter_mut().for_each(|v| *v = (*v - mean) / std);
    Ok(())
}

/// The fitted texture model of one region at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TextureModel {
    /// Protocol step id (`frontal_tongue_out`).
    pub step: String,
    /// Scheme key the region belongs to.
    pub scheme: String,
    /// Region id in the scheme (`mouth_opening`).
    pub region: String,
    /// The region's mean shape in reference-frame pixels, in the region's contour order.
    pub mean_shape: Vec<[f64; 2]>,
    /// Triangulation of `mean_shape` (indices into it).
    pub triangles: Vec<[usize; 3]>,
    pub width: u32,
    pub height: u32,
    /// PCA of the normalised textures; one value per region pixel of the reference frame.
    pub pca: Pca,
}

/// Largest reference frame side accepted from a stored model, in pixels.
const MAX_FRAME_SIDE: u32 = 1024;

impl TextureModel {
    /// The region's points of a full shape of `scheme` captured at `step`.
    fn region_points(
        step: &str,
        scheme: &Scheme,
        region: &str,
        shape: &[Point2<f64>],
    ) -> Result<Vec<Point2<f64>>, MorphometryError> {
        let definition = scheme
            .region(region)
            .ok_or_else(|| MorphometryError::SchemeItem {
                scheme: scheme.id.clone(),
                item: region.to_owned(),
            })?;
        definition
            .points
            .iter()
            .map(|&i| {
                shape.get(i).copied().ok_or(MorphometryError::PointCount {
                    step: step.to_owned(),
                    scheme: scheme.id.clone(),
                    expected: scheme.len(),
                    actual: shape.len(),
                })
            })
            .collect()
    }

    /// Fits the model on `(image, shape)` samples of `step` (shapes already checked against
    /// `scheme`). Samples whose texture cannot be sampled (region leaving the image, uniform
    /// texture) are skipped and returned with the reason, so one bad photo does not stop the
    /// cohort's fit; the fit fails if fewer than `min_samples` remain.
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        step: &str,
        scheme: &Scheme,
        region: &str,
        samples: &[(&GrayImage, &[Point2<f64>])],
        width_px: u32,
        variance: f64,
        min_samples: usize,
    ) -> Result<(TextureModel, Vec<(usize, MorphometryError)>), MorphometryError> {
        let what = format!("texture model of `{step}` ({}, {region})", scheme.id);
        let regions: Vec<Vec<Point2<f64>>> = samples
            .iter()
            .map(|(_, shape)| Self::region_points(step, scheme, region, shape))
            .collect::<Result<_, _>>()?;
        if regions.len() < min_samples.max(2) {
            return Err(MorphometryError::TooFewSamples {
                what,
                count: regions.len(),
                min: min_samples.max(2),
            });
        }
        let alignment = generalised_procrustes(&regions)?;
        let (mean_shape, width, height) =
            reference_frame(&alignment.mean, width_px).map_err(|reason| {
                MorphometryError::DegenerateShape {
                    what: what.clone(),
                    reason,
                }
            })?;
        let triangles =
            polygon_triangulation(&mean_shape).map_err(|source| MorphometryError::Warp {
                step: step.to_owned(),
                source,
            })?;
        let mut model = TextureModel {
            step: step.to_owned(),
            scheme: scheme.id.clone(),
            region: region.to_owned(),
            mean_shape: mean_shape.iter().map(|p| [p.x, p.y]).collect(),
            triangles,
            width,
            height,
            pca: Pca {
                mean: Vec::new(),
                components: Vec::new(),
                eigenvalues: Vec::new(),
                total_variance: 0.0,
                observations: 0,
            },
        };
        let grid = model.grid()?;
        let mut textures = Vec::new();
        let mut skipped = Vec::new();
        for (index, ((image, _), points)) in samples.iter().zip(&regions).enumerate() {
            match model.sample_region(&grid, image, points) {
                Ok(texture) => textures.push(texture),
                Err(error) => skipped.push((index, error)),
            }
        }
        if textures.len() < min_samples.max(2) {
            return Err(MorphometryError::TooFewSamples {
                what,
                count: textures.len(),
                min: min_samples.max(2),
            });
        }
        model.pca = Pca::fit(&textures, variance)
            .map_err(|source| MorphometryError::Pca { what, source })?;
        Ok((model, skipped))
    }

    /// The mean shape as points.
    pub fn reference_shape(&self) -> Vec<Point2<f64>> {
        self.mean_shape
            .iter()
            .map(|&[x, y]| Point2::new(x, y))
            .collect()
    }

    /// The reference-frame pixels inside the mean shape.
    pub fn grid(&self) -> Result<SamplingGrid, MorphometryError> {
        let model = || format!("texture model of `{}` ({})", self.step, self.scheme);
        if self.width == 0
            || self.height == 0
            || self.width > MAX_FRAME_SIDE
            || self.height > MAX_FRAME_SIDE
        {
            return Err(MorphometryError::InconsistentModel {
                model: model(),
                reason: format!(
                    "reference frame {}×{} (each side must be 1–{MAX_FRAME_SIDE} px)",
                    self.width, self.height
                ),
            });
        }
        SamplingGrid::new(
            &self.triangles,
            &self.reference_shape(),
            self.width,
            self.height,
        )
        .map_err(|source| MorphometryError::Warp {
            step: self.step.clone(),
            source,
        })
    }

    fn sample_region(
        &self,
        grid: &SamplingGrid,
        image: &GrayImage,
        region_points: &[Point2<f64>],
    ) -> Result<Vec<f64>, MorphometryError> {
        let mut texture = grid
            .warp_image(
                &self.triangles,
                &self.reference_shape(),
                region_points,
                image,
            )
            .map_err(|source| MorphometryError::Warp {
                step: self.step.clone(),
                source,
            })?;
        normalise_texture(&self.step, &mut texture)?;
        Ok(texture)
    }

    /// The warped, normalised texture of the region on `image` with the full `shape` of the
    /// model's scheme (checked by the caller).
    pub fn normalised_texture(
        &self,
        scheme: &Scheme,
        image: &GrayImage,
        shape: &[Point2<f64>],
    ) -> Result<Vec<f64>, MorphometryError> {
        let points = Self::region_points(&self.step, scheme, &self.region, shape)?;
        if points.len() != self.mean_shape.len() {
            return Err(MorphometryError::InconsistentModel {
                model: format!("texture model of `{}` ({})", self.step, self.scheme),
                reason: format!(
                    "its mean shape has {} points, region `{}` of `{}` has {}",
                    self.mean_shape.len(),
                    self.region,
                    scheme.id,
                    points.len()
                ),
            });
        }
        self.sample_region(&self.grid()?, image, &points)
    }

    /// Texture coefficients: the normalised texture projected on the basis.
    pub fn coefficients(
        &self,
        scheme: &Scheme,
        image: &GrayImage,
        shape: &[Point2<f64>],
    ) -> Result<Vec<f64>, MorphometryError> {
        let what = || format!("texture model of `{}` ({})", self.step, self.scheme);
        self.pca
            .validate()
            .map_err(|source| MorphometryError::Pca {
                what: what(),
                source,
            })?;
        let texture = self.normalised_texture(scheme, image, shape)?;
        self.pca
            .project(&texture)
            .map_err(|source| MorphometryError::Pca {
                what: what(),
                source,
            })
    }
}

/// Places a unit-size mean shape in a pixel frame `width_px` wide: rotated so that the axis
/// from its first point to its middle point (the two mouth corners of the `mouth_opening`
/// regions) is horizontal, scaled so that the shape spans the frame's pixel centres, and moved
/// to the frame's origin. Returns the shape and the frame size.
fn reference_frame(
    mean: &[Point2<f64>],
    width_px: u32,
) -> Result<(Vec<Point2<f64>>, u32, u32), String> {
    let (Some(first), Some(middle)) = (mean.first(), mean.get(mean.len() / 2)) else {
        return Err("the mean shape has no points".to_owned());
    };
    let axis = middle - first;
    let length = axis.norm();
    if !length.is_finite() || length <= 0.0 {
        return Err("the mouth corners of the mean shape coincide".to_owned());
    }
    let upright = Similarity {
        scale: 1.0,
        rotation: -axis.y.atan2(axis.x),
        translation: Vector2::zeros(),
    }
    .apply_all(mean);
    let min_x = upright.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
    let max_x = upright
        .iter()
        .map(|p| p.x)
        .fold(f64::NEG_INFINITY, f64::max);
    let min_y = upright.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let max_y = upright
        .iter()
        .map(|p| p.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let scale = f64::from(width_px.max(2) - 1) / (max_x - min_x);
    if !scale.is_finite() {
        return Err("the mean shape has no width".to_owned());
    }
    let shape: Vec<Point2<f64>> = upright
        .iter()
        .map(|p| Point2::new((p.x - min_x) * scale, (p.y - min_y) * scale))
        .collect();
    let height = ((max_y - min_y) * scale).ceil() as u32 + 1;
    if height > MAX_FRAME_SIDE {
        return Err(format!(
            "the mean shape is {height} px tall for {width_px} px wide"
        ));
    }
    Ok((shape, width_px.max(2), height))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morphometry::builtin_scheme;
    use crate::vision::scheme::BuiltinScheme;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn normalised_texture_has_zero_mean_and_unit_variance() {
        let mut values: Vec<f64> = (0..500)
            .map(|i| 40.0 + (i as f64 * 0.37).sin() * 30.0)
            .collect();
        normalise_texture("frontal_tongue_out", &mut values).unwrap();
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 1e-12);
        assert!((variance - 1.0).abs() < 1e-12);
        let mut flat = vec![200.0; 50];
        assert!(matches!(
            normalise_texture("frontal_tongue_out", &mut flat),
            Err(MorphometryError::FlatTexture { .. })
        ));
    }

    /// A synthetic tongue-out photo: the ibug68 template placed by a similarity, with a dark
    /// oral cavity whose brightness pattern is `a`·(left–right gradient) + `b`·(ring), under a
    /// gain/offset illumination that the normalisation must remove.
    fn photo(
        scheme: &Scheme,
        placement: &Similarity,
        a: f64,
        b: f64,
        gain: f64,
        offset: f64,
    ) -> (GrayImage, Vec<Point2<f64>>) {
        // The template's mouth is closed; open it by 25 mm for the tongue-out pose.
        let mut template = scheme.template_shape();
        for id in ["inner_lip_5", "inner_lip_6", "inner_lip_7"] {
            template[scheme.index_of(id).unwrap()].y += 25.0;
        }
        let shape = placement.apply_all(&template);
        let centre = {
            let mouth: Vec<Point2<f64>> = scheme
                .region("mouth_opening")
                .unwrap()
                .points
                .iter()
                .map(|&i| shape[i])
                .collect();
            super::super::shape::centroid(&mouth)
        };
        let inverse_scale = 1.0 / placement.scale;
        let image = GrayImage::from_fn(640, 480, |x, y| {
            // Pattern in template units (mm) around the mouth centre, so it moves with the face.
            let d = (Point2::new(f64::from(x), f64::from(y)) - centre) * inverse_scale;
            let (sin, cos) = (-placement.rotation).sin_cos();
            let (u, v) = (cos * d.x - sin * d.y, sin * d.x + cos * d.y);
            let value = 0.5 + a * (u / 25.0) + b * ((u * u + v * v).sqrt() / 10.0).cos() * 0.25;
            image::Luma([(offset + gain * value * 100.0).round().clamp(0.0, 255.0) as u8])
        });
        (image, shape)
    }

    #[test]
    fn texture_pca_finds_the_two_generating_patterns_and_ignores_illumination() {
        let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut photos = Vec::new();
        for _ in 0..12 {
            let placement = Similarity {
                scale: rng.random_range(3.0..3.5),
                rotation: rng.random_range(-0.15..0.15),
                translation: Vector2::new(
                    rng.random_range(300.0..340.0),
                    rng.random_range(60.0..80.0),
                ),
            };
            let (a, b) = (rng.random_range(-0.25..0.25), rng.random_range(-1.0..1.0));
            photos.push(photo(
                scheme,
                &placement,
                a,
                b,
                rng.random_range(0.6..1.4),
                rng.random_range(0.0..60.0),
            ));
        }
        let samples: Vec<(&GrayImage, &[Point2<f64>])> = photos
            .iter()
            .map(|(image, shape)| (image, shape.as_slice()))
            .collect();
        let (model, skipped) = TextureModel::fit(
            "frontal_tongue_out",
            scheme,
            "mouth_opening",
            &samples,
            48,
            0.95,
            5,
        )
        .unwrap();
        assert!(skipped.is_empty(), "{skipped:?}");
        // Two patterns: after removing each image's mean and contrast, every texture is a unit
        // vector in the plane the two centred patterns span, so apart from the 8-bit
        // quantisation the textures have exactly two modes of variation.
        assert_eq!(model.pca.len(), 2, "{:?}", model.pca.eigenvalues);
        // The same patient under another illumination has the same coefficients.
        let placement = Similarity {
            scale: 3.5,
            rotation: 0.05,
            translation: Vector2::new(320.0, 115.0),
        };
        let (dim, shape) = photo(scheme, &placement, 0.2, 0.5, 0.7, 10.0);
        let (bright, _) = photo(scheme, &placement, 0.2, 0.5, 1.3, 40.0);
        let a = model.coefficients(scheme, &dim, &shape).unwrap();
        let b = model.coefficients(scheme, &bright, &shape).unwrap();
        let norm = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            diff < 0.05 * norm.max(1.0),
            "illumination changed the coefficients by {diff} (norm {norm})"
        );
        // A photo in which the mouth leaves the image is an error, not a texture.
        let outside = Similarity {
            scale: 3.5,
            rotation: 0.0,
            translation: Vector2::new(320.0, 470.0),
        };
        let (cut_off, cut_off_shape) = photo(scheme, &outside, 0.1, 0.1, 1.0, 0.0);
        assert!(matches!(
            model.coefficients(scheme, &cut_off, &cut_off_shape),
            Err(MorphometryError::Warp { .. })
        ));
        // The model survives a JSON round trip (it is stored inside the model artefact): the
        // decimal representation may move a value by an ulp, the coefficients must not move.
        let json = serde_json::to_string(&model).unwrap();
        let back: TextureModel = serde_json::from_str(&json).unwrap();
        let again = back.coefficients(scheme, &dim, &shape).unwrap();
        for (x, y) in a.iter().zip(&again) {
            assert!((x - y).abs() < 1e-9);
        }
    }

    #[test]
    fn reference_frame_puts_the_mouth_corners_on_a_horizontal_line() {
        let mean: Vec<Point2<f64>> = (0..8)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 8.0 + 0.3;
                Point2::new(0.4 * t.cos() - 0.1 * t.sin(), 0.1 * t.cos() + 0.2 * t.sin())
            })
            .collect();
        let (shape, width, height) = reference_frame(&mean, 64).unwrap();
        assert_eq!(width, 64);
        assert!((shape[0].y - shape[4].y).abs() < 1e-9);
        let max_x = shape.iter().map(|p| p.x).fold(0.0, f64::max);
        assert!((max_x - 63.0).abs() < 1e-9);
        assert!(shape
            .iter()
            .all(|p| p.x >= -1e-9 && p.y >= -1e-9 && p.y <= f64::from(height - 1) + 1e-9));
    }
}
