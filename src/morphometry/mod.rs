//! Morphometry: the features of thesis 4.3.2 computed from landmarked captures.
//!
//! - [`distances`]: distances between landmarks divided by the inter-ocular distance of the same
//!   image (frontal) or by the nasion–subnasale length (profile), and the mouth-opening area;
//! - [`depth`]: the same distances in millimetres where the capture has a registered depth map;
//! - [`extension`]: the head-and-neck extension angle between the neutral and extended profiles;
//! - [`shape`] and [`pca`]: generalised Procrustes alignment and the shape PCA of eq. (4.2);
//! - [`warp`] and [`texture`]: the piecewise affine warp of the oral cavity onto the mean shape
//!   and the texture PCA of thesis 4.3.2 and chapter 3;
//! - [`features`]: the feature sets, the fitted extractor and the bedside estimates.
//!
//! Everything here is pure computation on landmarks, images and depth maps handed in by the
//! caller; nothing reads files or touches the store. The feature list is documented in
//! `docs/morphometry.md`.

pub mod bench;
pub mod depth;
pub mod distances;
pub mod extension;
pub mod features;
pub mod pca;
pub mod shape;
pub mod synthetic;
pub mod texture;
pub mod warp;

use std::sync::OnceLock;

use nalgebra::Point2;

use crate::vision::scheme::{BuiltinScheme, Scheme};

pub use depth::DepthError;
pub use features::{
    bedside_estimates, distance_features, BedsideEstimates, ConsultationShapes, DepthView,
    ExtractorConfig, FeatureExtractor, FeatureSetId, FeatureVector, LandmarkedImage,
    MissingFeature,
};
pub use pca::{Pca, PcaError};
pub use shape::{ShapeModel, Similarity};
pub use texture::TextureModel;
pub use warp::{PiecewiseAffineWarp, WarpError};

/// Protocol step ids (`ui-assets/protocols/booth.json`) whose captures carry features.
pub mod steps {
    pub const FRONTAL_NEUTRAL: &str = "frontal_neutral";
    pub const FRONTAL_MOUTH_OPEN: &str = "frontal_mouth_open";
    pub const FRONTAL_TONGUE_OUT: &str = "frontal_tongue_out";
    pub const PROFILE_NEUTRAL: &str = "profile_neutral";
    pub const HEAD_EXTENSION: &str = "head_extension";
}

/// Why a feature could not be computed or a model could not be fitted. Every variant names the
/// protocol step, landmark, scheme or configuration field concerned, so that the message can be
/// shown as the `reason` of a [`MissingFeature`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MorphometryError {
    #[error("step `{step}` was not captured or not landmarked")]
    StepMissing { step: String },
    #[error(
        "step `{step}` is landmarked with scheme `{actual}`, these features need `{expected}`"
    )]
    WrongScheme {
        step: String,
        expected: String,
        actual: String,
    },
    #[error("step `{step}`: scheme `{scheme}` has {expected} points but {actual} were given")]
    PointCount {
        step: String,
        scheme: String,
        expected: usize,
        actual: usize,
    },
    #[error("step `{step}`: landmark `{point}` has a non-finite coordinate ({x}, {y})")]
    NonFinitePoint {
        step: String,
        point: String,
        x: f64,
        y: f64,
    },
    #[error("scheme `{scheme}` has no point `{point}`")]
    SchemePoint { scheme: String, point: String },
    #[error("scheme `{scheme}` has no measurement or region `{item}`")]
    SchemeItem { scheme: String, item: String },
    #[error("built-in scheme `{scheme}` failed to load: {reason}")]
    Scheme { scheme: String, reason: String },
    #[error(
        "step `{step}`: the normalising length `{length}` is {value:.3} px, too small to divide by"
    )]
    DegenerateNormaliser {
        step: String,
        length: String,
        value: f64,
    },
    #[error("step `{step}` has no depth map: {reason}")]
    NoDepth { step: String, reason: String },
    #[error("step `{step}`, landmark `{point}`: {source}")]
    Depth {
        step: String,
        point: String,
        #[source]
        source: DepthError,
    },
    #[error("step `{step}`: depth map: {source}")]
    DepthView {
        step: String,
        #[source]
        source: DepthError,
    },
    #[error("step `{step}` has no image (the oral-cavity texture needs the tongue-out photo)")]
    NoImage { step: String },
    #[error("step `{step}`: {source}")]
    Warp {
        step: String,
        #[source]
        source: WarpError,
    },
    #[error("step `{step}`: the oral-cavity texture is uniform (standard deviation {std:e}), it cannot be normalised")]
    FlatTexture { step: String, std: f64 },
    #[error("{what}: {source}")]
    Pca {
        what: String,
        #[source]
        source: PcaError,
    },
    #[error("{what}: the shape is degenerate ({reason})")]
    DegenerateShape { what: String, reason: String },
    #[error("{what}: {count} usable samples in the cohort, at least {min} are needed to fit it")]
    TooFewSamples {
        what: String,
        count: usize,
        min: usize,
    },
    #[error("no model was fitted for `{what}`: {reason}")]
    NotFitted { what: String, reason: String },
    #[error("{model} is inconsistent: {reason}")]
    InconsistentModel { model: String, reason: String },
    #[error("configuration, field `{field}`: {reason}")]
    InvalidConfig { field: String, reason: String },
}

/// The identifier a built-in scheme has in its file and in stored landmark sets.
pub fn scheme_key(scheme: BuiltinScheme) -> &'static str {
    match scheme {
        BuiltinScheme::Ibug68 => "ibug68",
        BuiltinScheme::BoothFrontal99 => "booth_frontal99",
        BuiltinScheme::BoothProfile52 => "booth_profile52",
    }
}

/// The built-in scheme with this identifier.
pub fn scheme_from_key(key: &str) -> Option<BuiltinScheme> {
    BuiltinScheme::ALL
        .into_iter()
        .find(|&scheme| scheme_key(scheme) == key)
}

/// The parsed built-in scheme, loaded once per process (the embedded JSON is validated on the
/// first call; feature extraction runs per frame on the live panel and must not re-parse it).
pub fn builtin_scheme(scheme: BuiltinScheme) -> Result<&'static Scheme, MorphometryError> {
    static CACHE: [OnceLock<Result<Scheme, String>>; 3] =
        [OnceLock::new(), OnceLock::new(), OnceLock::new()];
    let slot = match scheme {
        BuiltinScheme::Ibug68 => &CACHE[0],
        BuiltinScheme::BoothFrontal99 => &CACHE[1],
        BuiltinScheme::BoothProfile52 => &CACHE[2],
    };
    slot.get_or_init(|| scheme.load().map_err(|error| error.to_string()))
        .as_ref()
        .map_err(|reason| MorphometryError::Scheme {
            scheme: scheme_key(scheme).to_owned(),
            reason: reason.clone(),
        })
}

/// Index of the point `id` in `scheme`, as an error naming both when it is absent.
pub(crate) fn point_index(scheme: &Scheme, id: &str) -> Result<usize, MorphometryError> {
    scheme
        .index_of(id)
        .ok_or_else(|| MorphometryError::SchemePoint {
            scheme: scheme.id.clone(),
            point: id.to_owned(),
        })
}

/// The point `id` of `scheme` on `shape`, as an error naming both when the scheme lacks it or
/// the shape is too short for it.
pub(crate) fn point_at(
    scheme: &Scheme,
    shape: &[Point2<f64>],
    id: &str,
) -> Result<Point2<f64>, MorphometryError> {
    let index = point_index(scheme, id)?;
    shape
        .get(index)
        .copied()
        .ok_or_else(|| MorphometryError::PointCount {
            step: "(unchecked shape)".to_owned(),
            scheme: scheme.id.clone(),
            expected: scheme.len(),
            actual: shape.len(),
        })
}

/// Checks that `points` is a usable shape of `scheme` captured at `step`: one point per scheme
/// point, all coordinates finite. Landmarks come from trackers, annotation files and the store,
/// so a wrong count or a NaN is external bad input, reported with the landmark's id.
pub fn check_points(
    step: &str,
    scheme: &Scheme,
    points: &[Point2<f64>],
) -> Result<(), MorphometryError> {
    if points.len() != scheme.len() {
        return Err(MorphometryError::PointCount {
            step: step.to_owned(),
            scheme: scheme.id.clone(),
            expected: scheme.len(),
            actual: points.len(),
        });
    }
    for (point, definition) in points.iter().zip(scheme.points()) {
        if !point.x.is_finite() || !point.y.is_finite() {
            return Err(MorphometryError::NonFinitePoint {
                step: step.to_owned(),
                point: definition.id.clone(),
                x: point.x,
                y: point.y,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scheme_keys_round_trip_and_match_the_scheme_files() {
        for scheme in BuiltinScheme::ALL {
            assert_eq!(scheme_from_key(scheme_key(scheme)), Some(scheme));
            assert_eq!(builtin_scheme(scheme).unwrap().id, scheme_key(scheme));
        }
        assert_eq!(scheme_from_key("multipie68"), None);
    }

    #[test]
    fn check_points_names_the_bad_landmark() {
        let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
        let mut shape = scheme.template_shape();
        assert!(check_points("frontal_neutral", scheme, &shape).is_ok());
        shape[36].y = f64::NAN;
        let error = check_points("frontal_neutral", scheme, &shape).unwrap_err();
        assert!(error.to_string().contains("right_eye_0"), "{error}");
        shape.pop();
        assert!(matches!(
            check_points("frontal_neutral", scheme, &shape),
            Err(MorphometryError::PointCount {
                expected: 68,
                actual: 67,
                ..
            })
        ));
    }
}
