//! Timings of feature extraction (`airway-booth bench morphometry`).
//!
//! The live panel recomputes the model-free features for every tracked frame, so
//! [`distance_features`] has to stay far below a frame period (33 ms at 30 fps); the full
//! extraction (shape projections, oral-cavity warp and texture projection) runs once per
//! consultation; fitting runs when a model is trained. The cohort is synthetic
//! ([`super::synthetic`]), booth templates, 640×480 images with depth.

use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::features::{
    bedside_estimates, distance_features, ExtractorConfig, FeatureExtractor, FeatureSetId,
};
use super::synthetic::consultation;
use super::MorphometryError;
use crate::vision::scheme::BuiltinScheme;

/// Cohort sizes accepted: enough for the PCA to be fitted, few enough to stay in memory (each
/// synthetic consultation holds a 640×480 photo).
pub const CONSULTATIONS: std::ops::RangeInclusive<usize> = 10..=2000;

/// What was measured.
#[derive(Debug, Clone, Serialize)]
pub struct MorphometryBench {
    pub consultations: usize,
    pub feature_set: FeatureSetId,
    pub features: usize,
    /// Fitting the shape and texture models on the cohort.
    pub fit_ms: f64,
    /// Model-free features of one consultation (live panel), mean over the cohort.
    pub distance_features_us: f64,
    /// Bedside estimates of one consultation, mean.
    pub bedside_estimates_us: f64,
    /// Every feature of one consultation with the fitted extractor, mean.
    pub extract_us: f64,
}

impl std::fmt::Display for MorphometryBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "morphometry, {} synthetic consultations ({}, {} features)",
            self.consultations, self.feature_set, self.features
        )?;
        writeln!(f, "  fit (shape + texture PCA)   {:>10.1} ms", self.fit_ms)?;
        writeln!(
            f,
            "  distance_features           {:>10.1} µs / consultation",
            self.distance_features_us
        )?;
        writeln!(
            f,
            "  bedside_estimates           {:>10.1} µs / consultation",
            self.bedside_estimates_us
        )?;
        write!(
            f,
            "  extract (all features)      {:>10.1} µs / consultation",
            self.extract_us
        )
    }
}

fn micros_per(total: Duration, count: usize) -> f64 {
    total.as_secs_f64() * 1e6 / count.max(1) as f64
}

/// Generates a seeded synthetic cohort of `consultations` and times fitting and extraction.
/// The fit sees the cohort without its depth maps (fitting never reads depth), so that memory
/// stays at one photo per consultation; extraction is timed on freshly generated consultations
/// with depth, one at a time.
pub fn run(consultations: usize, seed: u64) -> Result<MorphometryBench, MorphometryError> {
    if !CONSULTATIONS.contains(&consultations) {
        return Err(MorphometryError::InvalidConfig {
            field: "consultations".to_owned(),
            reason: format!(
                "{consultations} (between {} and {})",
                CONSULTATIONS.start(),
                CONSULTATIONS.end()
            ),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cohort = Vec::with_capacity(consultations);
    for _ in 0..consultations {
        let mut shapes = consultation(BuiltinScheme::BoothFrontal99, &mut rng, 25.0)?;
        shapes
            .steps
            .values_mut()
            .for_each(|image| image.depth = None);
        cohort.push(shapes);
    }
    let set = FeatureExtractor::choose_feature_set(&cohort);
    let started = Instant::now();
    let extractor = FeatureExtractor::fit(&cohort, set, &ExtractorConfig::default())?;
    let fit = started.elapsed();
    drop(cohort);

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut distances, mut bedside, mut extract) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut checksum = 0.0;
    for _ in 0..consultations {
        let shapes = consultation(BuiltinScheme::BoothFrontal99, &mut rng, 25.0)?;
        let started = Instant::now();
        let vector = distance_features(&shapes, set);
        distances += started.elapsed();
        let started = Instant::now();
        let estimates = bedside_estimates(&shapes);
        bedside += started.elapsed();
        let started = Instant::now();
        let full = extractor.extract(&shapes);
        extract += started.elapsed();
        // Keeps the results observable so that no call can be optimised away.
        checksum += vector.values.len() as f64
            + estimates.head_extension_deg.unwrap_or(0.0)
            + full.values.len() as f64;
    }
    std::hint::black_box(checksum);
    Ok(MorphometryBench {
        consultations,
        feature_set: set,
        features: extractor.feature_names().len(),
        fit_ms: fit.as_secs_f64() * 1e3,
        distance_features_us: micros_per(distances, consultations),
        bedside_estimates_us: micros_per(bedside, consultations),
        extract_us: micros_per(extract, consultations),
    })
}
