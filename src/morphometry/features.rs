//! Feature sets, the fitted feature extractor and the bedside estimates (thesis 4.3.2; issue 6).
//!
//! A consultation's features come from the landmarked captures of its protocol steps. Two
//! feature sets exist, and every feature vector records which one it follows:
//! - [`FeatureSetId::BoothTemplatesV1`]: the thesis's features on the booth templates (99-point
//!   frontal, 52-point profile, thesis figure 4.3);
//! - [`FeatureSetId::Ibug68V1`]: what the 68-point markup supports (no neck, no profile), usable
//!   with dlib's bundled model before booth-template models are trained. A `booth_frontal99`
//!   set gives these features too, through its first 68 points.
//!
//! Feature names are `<step>.<measurement>/iod` (distance ÷ inter-ocular distance),
//! `<step>.<measurement>/nasion_subnasale` (profile), `<step>.mouth_opening_area/iod2`,
//! `<step>.<measurement>_mm` (depth), `head_extension.extension_angle_deg`,
//! `<step>.shape_pcNN` and `frontal_tongue_out.texture_pcNN`; `docs/morphometry.md` lists them.

use std::borrow::{Borrow, Cow};
use std::collections::BTreeMap;

use image::GrayImage;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::depth::{back_project, check_depth_view, distance_mm, DepthWindow};
use super::distances::{
    StepDistances, FRONTAL_MOUTH_OPEN, FRONTAL_NEUTRAL_BOOTH, FRONTAL_NEUTRAL_IBUG68,
    PROFILE_NEUTRAL,
};
use super::extension::head_extension_deg;
use super::shape::ShapeModel;
use super::texture::TextureModel;
use super::{builtin_scheme, check_points, scheme_from_key, scheme_key, steps, MorphometryError};
use crate::capture::calibration::{Distortion, IntrinsicsOrigin};
use crate::capture::frame::Intrinsics;
use crate::vision::scheme::{BuiltinScheme, Scheme};

/// A depth map registered to the colour image the landmarks were placed on: pixel (u, v) of
/// the depth map sees the same scene point as pixel (u, v) of the colour image.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthView {
    pub width: u32,
    pub height: u32,
    /// Row-major depths in millimetres; 0 = no reading.
    pub depth_mm: Vec<u16>,
    /// Intrinsics of the (registered) image, K of thesis eq. (5.1).
    pub intrinsics: Intrinsics,
    /// The lens distortion of the image the landmarks were placed on (zero for a pinhole
    /// image): a landmark's ray is K⁻¹(u, v, 1)ᵀ after the distortion is removed.
    pub distortion: Distortion,
    /// Whether the millimetres read from this map rest on a stored calibration or on nominal
    /// intrinsics; every millimetre feature carries it ([`FeatureVector::millimetre_origins`]).
    pub origin: IntrinsicsOrigin,
}

/// One landmarked capture of a protocol step.
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkedImage {
    /// Which scheme the points follow.
    pub scheme: BuiltinScheme,
    /// Pixel coordinates, in scheme order.
    pub points: Vec<Point2<f64>>,
    /// The photo, needed for the oral-cavity texture (`frontal_tongue_out`).
    pub image: Option<GrayImage>,
    pub depth: Option<DepthView>,
    /// Why `depth` is absent when the step was expected to have one (no depth frame near the
    /// capture, no calibrated transform to this camera, an unreadable depth frame…); the
    /// millimetre features of the step are missing with this reason.
    pub depth_unavailable: Option<String>,
}

/// The landmarked captures of one consultation, keyed by protocol step id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConsultationShapes {
    pub steps: BTreeMap<String, LandmarkedImage>,
}

/// Which features a vector contains; recorded with every prediction.
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Eq, Debug, Hash, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureSetId {
    Ibug68V1,
    BoothTemplatesV1,
}

impl FeatureSetId {
    pub const ALL: [FeatureSetId; 2] = [FeatureSetId::Ibug68V1, FeatureSetId::BoothTemplatesV1];

    pub fn as_str(self) -> &'static str {
        match self {
            FeatureSetId::Ibug68V1 => "ibug68-v1",
            FeatureSetId::BoothTemplatesV1 => "booth-templates-v1",
        }
    }

    /// One sentence for the UI and the model card.
    pub fn describe(self) -> &'static str {
        match self {
            FeatureSetId::Ibug68V1 => {
                "Features from the 68-point face markup: frontal face and mouth-opening distances \
                 divided by the eye distance, millimetre distances where depth was captured, \
                 shape PCA of the frontal poses and texture PCA of the oral cavity; no neck or \
                 profile features (thesis 4.3.2, reduced)."
            }
            FeatureSetId::BoothTemplatesV1 => {
                "Features from the booth templates (99-point frontal, 52-point profile): the \
                 face, neck, profile and mouth-opening distances of thesis 4.3.2 divided by the \
                 eye distance (profile: by the nasion–subnasale length), millimetre distances \
                 where depth was captured, the head-extension angle, shape PCA per template and \
                 texture PCA of the oral cavity."
            }
        }
    }

    pub fn parse(text: &str) -> Option<FeatureSetId> {
        FeatureSetId::ALL
            .into_iter()
            .find(|set| set.as_str() == text)
    }
}

impl std::fmt::Display for FeatureSetId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A feature that could not be computed for this consultation, and why.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct MissingFeature {
    pub name: String,
    pub reason: String,
}

/// The features of one consultation. Every name of the extractor is either in `values` or in
/// `missing`, never both.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct FeatureVector {
    pub feature_set: FeatureSetId,
    pub values: BTreeMap<String, f64>,
    pub missing: Vec<MissingFeature>,
    /// For every millimetre value (`…_mm`) in `values`: the intrinsics it rests on, a stored
    /// calibration by version or nominal ones (issue 14: every millimetre carries its origin).
    #[serde(default)]
    pub millimetre_origins: BTreeMap<String, IntrinsicsOrigin>,
}

/// The origin of the depth map behind a millimetre feature `<step>.<measurement>_mm`.
fn millimetre_origin(shapes: &ConsultationShapes, name: &str) -> Option<IntrinsicsOrigin> {
    if !name.ends_with("_mm") {
        return None;
    }
    let step = name.split('.').next()?;
    Some(shapes.steps.get(step)?.depth.as_ref()?.origin)
}

impl FeatureVector {
    fn from_results(
        feature_set: FeatureSetId,
        shapes: &ConsultationShapes,
        results: Vec<(String, Result<f64, MorphometryError>)>,
    ) -> FeatureVector {
        let mut values = BTreeMap::new();
        let mut missing = Vec::new();
        for (name, result) in results {
            match result {
                Ok(value) if value.is_finite() => {
                    values.insert(name, value);
                }
                Ok(value) => missing.push(MissingFeature {
                    name,
                    reason: format!("computed value {value} is not finite"),
                }),
                Err(error) => missing.push(MissingFeature {
                    name,
                    reason: error.to_string(),
                }),
            }
        }
        let millimetre_origins = values
            .keys()
            .filter_map(|name| Some((name.clone(), millimetre_origin(shapes, name)?)))
            .collect();
        FeatureVector {
            feature_set,
            values,
            missing,
            millimetre_origins,
        }
    }
}

/// Parameters of the fitted parts and of the depth look-up.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ExtractorConfig {
    /// Fraction of the shape energy the shape modes keep (thesis eq. 4.2: 0.98).
    pub shape_energy: f64,
    /// Fraction of the texture variance the texture modes keep (thesis 4.3.2: 0.75).
    pub texture_variance: f64,
    /// Width in pixels of the reference frame the oral cavity is warped into. 64 px keeps about
    /// the resolution of the mouth in the booth's HD frontal photos at 40 cm.
    pub texture_width_px: u32,
    /// Fewest usable captures of a step for its shape or texture model to be fitted; a PCA on
    /// fewer observations describes the individuals, not the population.
    pub min_samples: usize,
    /// How a landmark's depth is read from the depth map.
    pub depth_window: DepthWindow,
}

impl Default for ExtractorConfig {
    fn default() -> Self {
        ExtractorConfig {
            shape_energy: 0.98,
            texture_variance: 0.75,
            texture_width_px: 64,
            min_samples: 10,
            depth_window: DepthWindow::default(),
        }
    }
}

impl ExtractorConfig {
    pub fn validate(&self) -> Result<(), MorphometryError> {
        let invalid = |field: &str, reason: String| {
            Err(MorphometryError::InvalidConfig {
                field: field.to_owned(),
                reason,
            })
        };
        for (field, value) in [
            ("shape_energy", self.shape_energy),
            ("texture_variance", self.texture_variance),
        ] {
            if !(value > 0.0 && value <= 1.0) {
                return invalid(field, format!("{value} must lie in (0, 1]"));
            }
        }
        if !(8..=256).contains(&self.texture_width_px) {
            return invalid(
                "texture_width_px",
                format!("{} must lie in 8–256", self.texture_width_px),
            );
        }
        if self.min_samples < 2 {
            return invalid(
                "min_samples",
                format!("{} (a PCA needs at least 2 observations)", self.min_samples),
            );
        }
        if self.depth_window.radius > 10 {
            return invalid(
                "depth_window.radius",
                format!("{} px (at most 10)", self.depth_window.radius),
            );
        }
        let band = self.depth_window.foreground_band_mm;
        if !(band.is_finite() && band >= 0.0) {
            return invalid(
                "depth_window.foreground_band_mm",
                format!("{band} must be finite and non-negative"),
            );
        }
        Ok(())
    }
}

/// Steps photographed by the frontal camera, whose features use a frontal scheme.
const FRONTAL_STEPS: [&str; 3] = [
    steps::FRONTAL_NEUTRAL,
    steps::FRONTAL_MOUTH_OPEN,
    steps::FRONTAL_TONGUE_OUT,
];
/// Steps whose features use the profile scheme.
const PROFILE_STEPS: [&str; 2] = [steps::PROFILE_NEUTRAL, steps::HEAD_EXTENSION];

/// Name of the extension-angle feature.
pub const EXTENSION_ANGLE_FEATURE: &str = "head_extension.extension_angle_deg";

/// The distance groups of a feature set.
fn distance_groups(set: FeatureSetId) -> &'static [StepDistances] {
    match set {
        FeatureSetId::Ibug68V1 => &[FRONTAL_NEUTRAL_IBUG68, FRONTAL_MOUTH_OPEN],
        FeatureSetId::BoothTemplatesV1 => {
            &[FRONTAL_NEUTRAL_BOOTH, FRONTAL_MOUTH_OPEN, PROFILE_NEUTRAL]
        }
    }
}

/// The (step, scheme) pairs a feature set has shape models for: the four templates of thesis
/// figure 4.3 (or the three frontal poses on the 68-point markup).
fn shape_model_specs(set: FeatureSetId) -> Vec<(&'static str, BuiltinScheme)> {
    match set {
        FeatureSetId::Ibug68V1 => FRONTAL_STEPS
            .iter()
            .map(|&step| (step, BuiltinScheme::Ibug68))
            .collect(),
        FeatureSetId::BoothTemplatesV1 => FRONTAL_STEPS
            .iter()
            .map(|&step| (step, BuiltinScheme::BoothFrontal99))
            .chain([(steps::PROFILE_NEUTRAL, BuiltinScheme::BoothProfile52)])
            .collect(),
    }
}

/// The scheme a step's features are computed on under a feature set.
fn feature_scheme(set: FeatureSetId, step: &str) -> BuiltinScheme {
    match (set, PROFILE_STEPS.contains(&step)) {
        (_, true) => BuiltinScheme::BoothProfile52,
        (FeatureSetId::Ibug68V1, false) => BuiltinScheme::Ibug68,
        (FeatureSetId::BoothTemplatesV1, false) => BuiltinScheme::BoothFrontal99,
    }
}

/// A step's points in the scheme its features are computed on (borrowed from the capture).
type ResolvedPoints<'a> = Cow<'a, [Point2<f64>]>;
/// A step's capture, the scheme its features are computed on, and its points in that scheme.
type ResolvedStep<'a> = (&'a LandmarkedImage, &'static Scheme, ResolvedPoints<'a>);

/// The landmarked image of `step` as a checked shape of the scheme `set` computes the step's
/// features on. Under [`FeatureSetId::Ibug68V1`] a `booth_frontal99` set is reduced to its first
/// 68 points, which are the iBUG 68 with the same ids (`docs/landmark-schemes.md`).
fn resolve<'a>(
    set: FeatureSetId,
    shapes: &'a ConsultationShapes,
    step: &str,
) -> Result<ResolvedStep<'a>, MorphometryError> {
    let image = shapes
        .steps
        .get(step)
        .ok_or_else(|| MorphometryError::StepMissing {
            step: step.to_owned(),
        })?;
    let wanted = feature_scheme(set, step);
    let own = builtin_scheme(image.scheme)?;
    check_points(step, own, &image.points)?;
    if image.scheme == wanted {
        return Ok((image, own, Cow::Borrowed(&image.points)));
    }
    let reduces_to_ibug68 =
        wanted == BuiltinScheme::Ibug68 && image.scheme == BuiltinScheme::BoothFrontal99;
    if reduces_to_ibug68 {
        let target = builtin_scheme(wanted)?;
        return Ok((image, target, Cow::Borrowed(&image.points[..target.len()])));
    }
    Err(MorphometryError::WrongScheme {
        step: step.to_owned(),
        expected: scheme_key(wanted).to_owned(),
        actual: scheme_key(image.scheme).to_owned(),
    })
}

/// The millimetre length of measurement `id` at `step`: the 3D Euclidean distance between its
/// two landmarks back-projected with the step's depth map, whatever the measurement's 2D kind.
/// A "vertical" or "horizontal" image distance (thesis 4.3.2) projects onto the camera's axes
/// to be robust to the patient leaning; in 3D the segment itself is the anatomical length.
fn measurement_mm(
    set: FeatureSetId,
    shapes: &ConsultationShapes,
    step: &str,
    id: &str,
    window: &DepthWindow,
) -> Result<f64, MorphometryError> {
    let (image, scheme, shape) = resolve(set, shapes, step)?;
    let measurement = scheme
        .measurement(id)
        .ok_or_else(|| MorphometryError::SchemeItem {
            scheme: scheme.id.clone(),
            item: id.to_owned(),
        })?;
    let view = image
        .depth
        .as_ref()
        .ok_or_else(|| MorphometryError::NoDepth {
            step: step.to_owned(),
            reason: image
                .depth_unavailable
                .clone()
                .unwrap_or_else(|| "none was captured".to_owned()),
        })?;
    check_depth_view(view).map_err(|source| MorphometryError::DepthView {
        step: step.to_owned(),
        source,
    })?;
    let point = |index: usize| {
        back_project(view, &shape[index], window).map_err(|source| MorphometryError::Depth {
            step: step.to_owned(),
            point: scheme.points()[index].id.clone(),
            source,
        })
    };
    Ok(distance_mm(
        &point(measurement.from)?,
        &point(measurement.to)?,
    ))
}

fn extension_angle(shapes: &ConsultationShapes) -> Result<f64, MorphometryError> {
    let set = FeatureSetId::BoothTemplatesV1;
    let (_, scheme, neutral) = resolve(set, shapes, steps::PROFILE_NEUTRAL)?;
    let (_, _, extended) = resolve(set, shapes, steps::HEAD_EXTENSION)?;
    head_extension_deg(scheme, &neutral, &extended)
}

/// Names of the model-free features of a set, in their stable order.
fn model_free_names(set: FeatureSetId) -> Vec<String> {
    let mut names = Vec::new();
    for group in distance_groups(set) {
        names.extend(group.names());
    }
    for group in distance_groups(set) {
        names.extend(
            group
                .measurements
                .iter()
                .map(|m| format!("{}.{m}_mm", group.step)),
        );
    }
    if set == FeatureSetId::BoothTemplatesV1 {
        names.push(EXTENSION_ANGLE_FEATURE.to_owned());
    }
    names
}

/// The model-free features with their results, in [`model_free_names`] order.
fn model_free_features(
    shapes: &ConsultationShapes,
    set: FeatureSetId,
    window: &DepthWindow,
) -> Vec<(String, Result<f64, MorphometryError>)> {
    let mut results = Vec::new();
    for group in distance_groups(set) {
        match resolve(set, shapes, group.step) {
            Ok((_, scheme, shape)) => results.extend(group.evaluate(scheme, &shape)),
            Err(error) => {
                results.extend(group.names().into_iter().map(|n| (n, Err(error.clone()))))
            }
        }
    }
    for group in distance_groups(set) {
        for m in group.measurements {
            results.push((
                format!("{}.{m}_mm", group.step),
                measurement_mm(set, shapes, group.step, m, window),
            ));
        }
    }
    if set == FeatureSetId::BoothTemplatesV1 {
        results.push((EXTENSION_ANGLE_FEATURE.to_owned(), extension_angle(shapes)));
    }
    results
}

/// The features that need no fitted model — normalised distances, millimetre distances and the
/// extension angle — usable before any cohort exists (live panel, tests). Depth is read with the
/// default [`DepthWindow`].
pub fn distance_features(shapes: &ConsultationShapes, set: FeatureSetId) -> FeatureVector {
    FeatureVector::from_results(
        set,
        shapes,
        model_free_features(shapes, set, &DepthWindow::default()),
    )
}

/// Bedside fields of the airway assessment measurable from the captures (thesis tables
/// 2.3–2.4: thyromental distance, interincisor gap, head-and-neck movement).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct BedsideEstimates {
    /// Thyroid cartilage to chin tip on the neutral profile, from the profile step's depth map.
    pub thyromental_distance_mm: Option<f64>,
    /// Inner-lip midline gap on the mouth-open image (`inner_lip_2`–`inner_lip_6`) from the
    /// step's depth map. This approximates the interincisor gap: the inner contour follows the
    /// teeth where they are visible and the lips otherwise (thesis 4.3.1), so with lips covering
    /// the incisors it reads a few millimetres short.
    pub interincisor_gap_mm: Option<f64>,
    /// Extension from the neutral profile to the `head_extension` profile, degrees
    /// ([`super::extension`]).
    pub head_extension_deg: Option<f64>,
    /// Why each absent estimate is absent (names: the field names above).
    #[serde(default)]
    pub missing: Vec<MissingFeature>,
    /// The intrinsics each millimetre estimate rests on (names: the field names above).
    #[serde(default)]
    pub origins: BTreeMap<String, IntrinsicsOrigin>,
}

/// Bedside fields measurable from the captures: millimetres need the step's depth map, the
/// extension angle the profile-template landmarks of `profile_neutral` and `head_extension`.
pub fn bedside_estimates(shapes: &ConsultationShapes) -> BedsideEstimates {
    let window = DepthWindow::default();
    let mut estimates = BedsideEstimates::default();
    let mut record = |name: &str, result: Result<f64, MorphometryError>| match result {
        Ok(value) if value.is_finite() => Some(value),
        Ok(value) => {
            estimates.missing.push(MissingFeature {
                name: name.to_owned(),
                reason: format!("computed value {value} is not finite"),
            });
            None
        }
        Err(error) => {
            estimates.missing.push(MissingFeature {
                name: name.to_owned(),
                reason: error.to_string(),
            });
            None
        }
    };
    let tmd = record(
        "thyromental_distance_mm",
        measurement_mm(
            FeatureSetId::BoothTemplatesV1,
            shapes,
            steps::PROFILE_NEUTRAL,
            "thyromental_distance",
            &window,
        ),
    );
    // Both frontal schemes carry `mouth_opening_height` (inner_lip_2 → inner_lip_6), and the
    // 68-point view of a 99-point set has it at the same indices.
    let gap = record(
        "interincisor_gap_mm",
        measurement_mm(
            FeatureSetId::Ibug68V1,
            shapes,
            steps::FRONTAL_MOUTH_OPEN,
            "mouth_opening_height",
            &window,
        ),
    );
    let extension = record("head_extension_deg", extension_angle(shapes));
    let origin = |step: &str| shapes.steps.get(step)?.depth.as_ref().map(|d| d.origin);
    for (name, value, step) in [
        ("thyromental_distance_mm", tmd, steps::PROFILE_NEUTRAL),
        ("interincisor_gap_mm", gap, steps::FRONTAL_MOUTH_OPEN),
    ] {
        if let (Some(_), Some(origin)) = (value, origin(step)) {
            estimates.origins.insert(name.to_owned(), origin);
        }
    }
    estimates.thyromental_distance_mm = tmd;
    estimates.interincisor_gap_mm = gap;
    estimates.head_extension_deg = extension;
    estimates
}

/// The fitted feature extractor: a feature set, its shape models per template, its texture
/// model of the oral cavity, and the configuration. Stored inside the difficulty model, so that
/// a prediction computes exactly the features the model was trained on.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct FeatureExtractor {
    feature_set: FeatureSetId,
    config: ExtractorConfig,
    shape_models: Vec<ShapeModel>,
    texture_model: Option<TextureModel>,
    /// Models of the set that could not be fitted on the cohort, and why (their features are
    /// not produced).
    unfitted: Vec<MissingFeature>,
    /// Captures left out of the fits, and why.
    #[serde(default)]
    left_out: Vec<MissingFeature>,
}

/// The shape as the shape model sees it: profile shapes facing the template's way
/// ([`super::extension::facing_left`]), frontal shapes as they are. A shape collapsed to less
/// than a pixel (a failed tracker) is refused here, so that it is left out of a fit instead of
/// breaking the alignment of the whole cohort.
fn model_frame(
    scheme: &Scheme,
    shape: ResolvedPoints<'_>,
) -> Result<Vec<Point2<f64>>, MorphometryError> {
    let size = super::shape::centroid_size(&shape);
    if !size.is_finite() || size < super::distances::MIN_NORMALISER_PX {
        return Err(MorphometryError::DegenerateShape {
            what: format!("`{}` shape", scheme.id),
            reason: format!("its points lie within {size:.3} px of their centroid"),
        });
    }
    if scheme.view == crate::vision::scheme::View::Profile {
        super::extension::facing_left(scheme, &shape)
    } else {
        Ok(shape.into_owned())
    }
}

/// Records that consultation `index` was left out of the fit of `features`, unless it simply
/// lacks the step (consultations need not have every step).
fn note_left_out(
    left_out: &mut Vec<MissingFeature>,
    features: &str,
    index: usize,
    error: MorphometryError,
) {
    if !matches!(error, MorphometryError::StepMissing { .. }) {
        left_out.push(MissingFeature {
            name: features.to_owned(),
            reason: format!("consultation {index} of the cohort: {error}"),
        });
    }
}

/// Step and scheme of the oral-cavity texture.
const TEXTURE_STEP: &str = steps::FRONTAL_TONGUE_OUT;
const TEXTURE_REGION: &str = "mouth_opening";

fn pc_name(step: &str, kind: &str, index: usize) -> String {
    format!("{step}.{kind}_pc{:02}", index + 1)
}

impl FeatureExtractor {
    /// The richest set every consultation of the cohort supports: the booth templates only if
    /// every consultation has its frontal feature steps on `booth_frontal99` (at least one of
    /// them) and its profile steps, where captured, on `booth_profile52`; otherwise the 68-point
    /// set, which a `booth_frontal99` set also supports through its first 68 points. An empty
    /// cohort gets the 68-point set, the one that needs no trained booth model.
    pub fn choose_feature_set(cohort: &[ConsultationShapes]) -> FeatureSetId {
        let booth_ready = |shapes: &ConsultationShapes| {
            let frontal: Vec<BuiltinScheme> = FRONTAL_STEPS
                .iter()
                .filter_map(|step| shapes.steps.get(*step).map(|image| image.scheme))
                .collect();
            let profile_ok = PROFILE_STEPS.iter().all(|step| {
                shapes
                    .steps
                    .get(*step)
                    .is_none_or(|image| image.scheme == BuiltinScheme::BoothProfile52)
            });
            !frontal.is_empty()
                && frontal.iter().all(|&s| s == BuiltinScheme::BoothFrontal99)
                && profile_ok
        };
        if !cohort.is_empty() && cohort.iter().all(booth_ready) {
            FeatureSetId::BoothTemplatesV1
        } else {
            FeatureSetId::Ibug68V1
        }
    }

    /// Fits the unsupervised parts on the cohort: for each template, generalised Procrustes
    /// alignment and the shape PCA keeping `shape_energy` of the energy (eq. 4.2, 98 %), and the
    /// texture PCA of the oral cavity keeping `texture_variance` (75 %), thesis 4.3.2.
    ///
    /// No label enters the fit, but the fit is still learnt from the consultations it is given:
    /// an evaluation must fit it on each training set alone and apply it to the held-out
    /// patients (`predict::refit`), or they shape the coordinates they are scored in.
    ///
    /// A model whose step has fewer than `min_samples` usable captures is not fitted; its
    /// features are absent from [`Self::feature_names`] and listed in [`Self::unfitted`]. The
    /// fit itself fails only on an invalid configuration or an empty cohort.
    pub fn fit<S: Borrow<ConsultationShapes>>(
        cohort: &[S],
        set: FeatureSetId,
        config: &ExtractorConfig,
    ) -> Result<Self, MorphometryError> {
        config.validate()?;
        if cohort.is_empty() {
            return Err(MorphometryError::TooFewSamples {
                what: "feature extractor".to_owned(),
                count: 0,
                min: 1,
            });
        }
        let mut shape_models = Vec::new();
        let mut unfitted = Vec::new();
        let mut left_out = Vec::new();
        for (step, scheme) in shape_model_specs(set) {
            let what = format!("shape model of `{step}` ({})", scheme_key(scheme));
            let features = format!("{step}.shape_pc*");
            let mut shapes: Vec<Vec<Point2<f64>>> = Vec::new();
            for (index, consultation) in cohort.iter().enumerate() {
                match resolve(set, consultation.borrow(), step)
                    .and_then(|(_, scheme, shape)| model_frame(scheme, shape))
                {
                    Ok(shape) => shapes.push(shape),
                    Err(error) => note_left_out(&mut left_out, &features, index, error),
                }
            }
            let fitted = if shapes.len() < config.min_samples {
                Err(MorphometryError::TooFewSamples {
                    what: what.clone(),
                    count: shapes.len(),
                    min: config.min_samples,
                })
            } else {
                ShapeModel::fit(step, scheme_key(scheme), &shapes, config.shape_energy)
            };
            match fitted {
                Ok(model) => shape_models.push(model),
                Err(error) => unfitted.push(MissingFeature {
                    name: format!("{step}.shape_pc*"),
                    reason: error.to_string(),
                }),
            }
        }
        let texture_model = match Self::fit_texture(cohort, set, config, &mut left_out) {
            Ok(model) => Some(model),
            Err(error) => {
                unfitted.push(MissingFeature {
                    name: format!("{TEXTURE_STEP}.texture_pc*"),
                    reason: error.to_string(),
                });
                None
            }
        };
        Ok(FeatureExtractor {
            feature_set: set,
            config: config.clone(),
            shape_models,
            texture_model,
            unfitted,
            left_out,
        })
    }

    fn fit_texture<S: Borrow<ConsultationShapes>>(
        cohort: &[S],
        set: FeatureSetId,
        config: &ExtractorConfig,
        left_out: &mut Vec<MissingFeature>,
    ) -> Result<TextureModel, MorphometryError> {
        let features = format!("{TEXTURE_STEP}.texture_pc*");
        let scheme = builtin_scheme(feature_scheme(set, TEXTURE_STEP))?;
        // (consultation index, photo, region shape) of every usable capture.
        let mut resolved: Vec<(usize, &GrayImage, ResolvedPoints<'_>)> = Vec::new();
        for (index, consultation) in cohort.iter().enumerate() {
            let usable =
                resolve(set, consultation.borrow(), TEXTURE_STEP).and_then(|(image, _, shape)| {
                    let photo = image
                        .image
                        .as_ref()
                        .ok_or_else(|| MorphometryError::NoImage {
                            step: TEXTURE_STEP.to_owned(),
                        })?;
                    Ok((photo, shape))
                });
            match usable {
                Ok((photo, shape)) => resolved.push((index, photo, shape)),
                Err(error) => note_left_out(left_out, &features, index, error),
            }
        }
        let samples: Vec<(&GrayImage, &[Point2<f64>])> = resolved
            .iter()
            .map(|(_, photo, shape)| (*photo, shape.as_ref()))
            .collect();
        let (model, skipped) = TextureModel::fit(
            TEXTURE_STEP,
            scheme,
            TEXTURE_REGION,
            &samples,
            config.texture_width_px,
            config.texture_variance,
            config.min_samples,
        )?;
        for (sample, error) in skipped {
            note_left_out(left_out, &features, resolved[sample].0, error);
        }
        Ok(model)
    }

    pub fn feature_set(&self) -> FeatureSetId {
        self.feature_set
    }

    pub fn config(&self) -> &ExtractorConfig {
        &self.config
    }

    pub fn shape_models(&self) -> &[ShapeModel] {
        &self.shape_models
    }

    pub fn texture_model(&self) -> Option<&TextureModel> {
        self.texture_model.as_ref()
    }

    /// Models of the feature set that were not fitted, with the reason (shown on the model card).
    pub fn unfitted(&self) -> &[MissingFeature] {
        &self.unfitted
    }

    /// Captures of the cohort that had the step but were left out of a model's fit (malformed
    /// landmarks, wrong scheme, no photo, oral cavity leaving the image…): `name` is the model's
    /// features, `reason` starts with the consultation's index in the cohort.
    pub fn left_out(&self) -> &[MissingFeature] {
        &self.left_out
    }

    /// Every feature name this extractor can produce, in a stable order: normalised distances,
    /// millimetre distances, the extension angle (booth set), shape coefficients per template,
    /// texture coefficients.
    pub fn feature_names(&self) -> Vec<String> {
        let mut names = model_free_names(self.feature_set);
        for model in &self.shape_models {
            names.extend((0..model.pca.len()).map(|k| pc_name(&model.step, "shape", k)));
        }
        if let Some(model) = &self.texture_model {
            names.extend((0..model.pca.len()).map(|k| pc_name(&model.step, "texture", k)));
        }
        names
    }

    /// Checks a deserialised extractor: configuration, known schemes, model dimensions.
    pub fn validate(&self) -> Result<(), MorphometryError> {
        self.config.validate()?;
        for model in &self.shape_models {
            let what = format!("shape model of `{}` ({})", model.step, model.scheme);
            let scheme = scheme_from_key(&model.scheme).ok_or_else(|| {
                MorphometryError::InconsistentModel {
                    model: what.clone(),
                    reason: format!("unknown scheme `{}`", model.scheme),
                }
            })?;
            model
                .pca
                .validate()
                .map_err(|source| MorphometryError::Pca {
                    what: what.clone(),
                    source,
                })?;
            let points = builtin_scheme(scheme)?.len();
            if model.pca.dimension() != 2 * points {
                return Err(MorphometryError::InconsistentModel {
                    model: what,
                    reason: format!(
                        "{} values per shape for a {points}-point scheme",
                        model.pca.dimension()
                    ),
                });
            }
        }
        if let Some(model) = &self.texture_model {
            let what = format!("texture model of `{}` ({})", model.step, model.scheme);
            model
                .pca
                .validate()
                .map_err(|source| MorphometryError::Pca {
                    what: what.clone(),
                    source,
                })?;
            let pixels = model.grid()?.pixels.len();
            if model.pca.dimension() != pixels {
                return Err(MorphometryError::InconsistentModel {
                    model: what,
                    reason: format!(
                        "{} values per texture for {pixels} region pixels",
                        model.pca.dimension()
                    ),
                });
            }
        }
        Ok(())
    }

    /// Features of one consultation. What cannot be computed (step not captured, wrong scheme,
    /// point count or non-finite landmark, no depth or no depth reading, degenerate normaliser,
    /// region leaving the image…) is listed in `missing` with the reason; nothing is made up.
    pub fn extract(&self, shapes: &ConsultationShapes) -> FeatureVector {
        let set = self.feature_set;
        let mut results = model_free_features(shapes, set, &self.config.depth_window);
        for model in &self.shape_models {
            let coefficients = resolve(set, shapes, &model.step)
                .and_then(|(_, scheme, shape)| model.coefficients(&model_frame(scheme, shape)?));
            push_coefficients(
                &mut results,
                &model.step,
                "shape",
                model.pca.len(),
                coefficients,
            );
        }
        if let Some(model) = &self.texture_model {
            let coefficients =
                resolve(set, shapes, &model.step).and_then(|(image, scheme, shape)| {
                    let photo = image
                        .image
                        .as_ref()
                        .ok_or_else(|| MorphometryError::NoImage {
                            step: model.step.clone(),
                        })?;
                    model.coefficients(scheme, photo, &shape)
                });
            push_coefficients(
                &mut results,
                &model.step,
                "texture",
                model.pca.len(),
                coefficients,
            );
        }
        FeatureVector::from_results(set, shapes, results)
    }
}

fn push_coefficients(
    results: &mut Vec<(String, Result<f64, MorphometryError>)>,
    step: &str,
    kind: &str,
    count: usize,
    coefficients: Result<Vec<f64>, MorphometryError>,
) {
    match coefficients {
        Ok(values) if values.len() == count => results.extend(
            values
                .into_iter()
                .enumerate()
                .map(|(k, v)| (pc_name(step, kind, k), Ok(v))),
        ),
        Ok(values) => {
            let error = MorphometryError::InconsistentModel {
                model: format!("{kind} model of `{step}`"),
                reason: format!("{} coefficients for {count} modes", values.len()),
            };
            results.extend((0..count).map(|k| (pc_name(step, kind, k), Err(error.clone()))));
        }
        Err(error) => {
            results.extend((0..count).map(|k| (pc_name(step, kind, k), Err(error.clone()))))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morphometry::shape::Similarity;
    use nalgebra::Vector2;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use crate::morphometry::synthetic::{consultation, face_mm, intrinsics, photograph, DEPTH_MM};

    fn template_distance_mm(scheme: BuiltinScheme, face: &[Point2<f64>], id: &str) -> f64 {
        let m = builtin_scheme(scheme).unwrap().measurement(id).unwrap();
        (face[m.to] - face[m.from]).norm()
    }

    fn assert_partition(extractor_names: &[String], vector: &FeatureVector) {
        let mut seen: Vec<&String> = vector
            .values
            .keys()
            .chain(vector.missing.iter().map(|m| &m.name))
            .collect();
        seen.sort();
        let mut expected: Vec<&String> = extractor_names.iter().collect();
        expected.sort();
        assert_eq!(
            seen, expected,
            "every feature is either a value or missing, once"
        );
    }

    #[test]
    fn distance_features_of_a_hand_placed_face_are_known() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let face = face_mm(BuiltinScheme::Ibug68, 0.0, 0.0, &mut rng).unwrap();
        let image = photograph(BuiltinScheme::Ibug68, &face, 0.0, Vector2::new(5.0, -20.0));
        let shapes = ConsultationShapes {
            steps: BTreeMap::from([(steps::FRONTAL_NEUTRAL.to_owned(), image)]),
        };
        let vector = distance_features(&shapes, FeatureSetId::Ibug68V1);
        // Template: jaw_00 (−66, 10) to jaw_16 (66, 10), eye corners (−45, 0) to (45, 0).
        let width = vector.values["frontal_neutral.face_width/iod"];
        assert!((width - 132.0 / 90.0).abs() < 1e-9, "{width}");
        // Fronto-parallel plane at 600 mm: the millimetre width is the template's.
        let width_mm = vector.values["frontal_neutral.face_width_mm"];
        assert!((width_mm - 132.0).abs() < 1.0, "{width_mm}");
        assert_partition(&model_free_names(FeatureSetId::Ibug68V1), &vector);
        // The mouth-open step was not captured: its features are missing, with the reason.
        let reason = &vector
            .missing
            .iter()
            .find(|m| m.name == "frontal_mouth_open.mouth_opening_height/iod")
            .unwrap()
            .reason;
        assert!(reason.contains("frontal_mouth_open"), "{reason}");
    }

    #[test]
    fn normalised_distances_ignore_where_the_patient_sits() {
        // Scale (distance to the camera) and translation leave every normalised feature
        // unchanged; the millimetre ones too.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let face = face_mm(BuiltinScheme::BoothFrontal99, 0.0, 1.0, &mut rng).unwrap();
        let near = photograph(
            BuiltinScheme::BoothFrontal99,
            &face,
            0.0,
            Vector2::new(0.0, -100.0),
        );
        let mut far = near.clone();
        let moved = Similarity {
            scale: 0.6,
            rotation: 0.0,
            translation: Vector2::new(90.0, 40.0),
        };
        far.points = moved.apply_all(&near.points);
        let features = |image: LandmarkedImage| {
            distance_features(
                &ConsultationShapes {
                    steps: BTreeMap::from([(steps::FRONTAL_NEUTRAL.to_owned(), image)]),
                },
                FeatureSetId::BoothTemplatesV1,
            )
        };
        let (a, b) = (features(near), features(far));
        for name in FRONTAL_NEUTRAL_BOOTH.names() {
            assert!((a.values[&name] - b.values[&name]).abs() < 1e-9, "{name}");
        }
    }

    #[test]
    fn bedside_estimates_from_depth_and_profiles() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let shapes = consultation(BuiltinScheme::BoothFrontal99, &mut rng, 30.0).unwrap();
        let estimates = bedside_estimates(&shapes);
        let profile = &shapes.steps[steps::PROFILE_NEUTRAL];
        // Rebuild the profile in millimetres from its pixels (plane at 600 mm, f = 500 px).
        let k = intrinsics();
        let to_mm = |p: &Point2<f64>| {
            Point2::new(
                (p.x - k.cx) * DEPTH_MM / k.fx,
                (p.y - k.cy) * DEPTH_MM / k.fy,
            )
        };
        let profile_mm: Vec<Point2<f64>> = profile.points.iter().map(to_mm).collect();
        let tmd = template_distance_mm(
            BuiltinScheme::BoothProfile52,
            &profile_mm,
            "thyromental_distance",
        );
        assert!((estimates.thyromental_distance_mm.unwrap() - tmd).abs() < 1.0);
        let open = &shapes.steps[steps::FRONTAL_MOUTH_OPEN];
        let open_mm: Vec<Point2<f64>> = open.points.iter().map(to_mm).collect();
        let gap = template_distance_mm(
            BuiltinScheme::BoothFrontal99,
            &open_mm,
            "mouth_opening_height",
        );
        assert!((estimates.interincisor_gap_mm.unwrap() - gap).abs() < 1.0);
        assert!((estimates.head_extension_deg.unwrap() - 30.0).abs() < 1e-6);
        assert!(estimates.missing.is_empty(), "{:?}", estimates.missing);

        // Without depth the millimetre fields are absent and say why.
        let mut no_depth = shapes.clone();
        no_depth
            .steps
            .values_mut()
            .for_each(|image| image.depth = None);
        no_depth.steps.remove(steps::HEAD_EXTENSION);
        let estimates = bedside_estimates(&no_depth);
        assert_eq!(estimates.thyromental_distance_mm, None);
        assert_eq!(estimates.interincisor_gap_mm, None);
        assert_eq!(estimates.head_extension_deg, None);
        let reasons: Vec<&str> = estimates
            .missing
            .iter()
            .map(|m| m.reason.as_str())
            .collect();
        assert!(reasons[0].contains("no depth map"), "{reasons:?}");
        assert!(reasons[2].contains("head_extension"), "{reasons:?}");
    }

    #[test]
    fn malformed_landmarks_and_depth_give_missing_entries() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let good = consultation(BuiltinScheme::BoothFrontal99, &mut rng, 20.0).unwrap();
        let names = model_free_names(FeatureSetId::BoothTemplatesV1);

        let mut short = good.clone();
        short
            .steps
            .get_mut(steps::FRONTAL_NEUTRAL)
            .unwrap()
            .points
            .pop();
        let mut nan = good.clone();
        nan.steps.get_mut(steps::PROFILE_NEUTRAL).unwrap().points[20].x = f64::NAN;
        let mut bad_depth = good.clone();
        bad_depth
            .steps
            .get_mut(steps::FRONTAL_MOUTH_OPEN)
            .unwrap()
            .depth
            .as_mut()
            .unwrap()
            .width = 320;
        let mut wrong_scheme = good.clone();
        let relabelled = wrong_scheme.steps.get_mut(steps::FRONTAL_NEUTRAL).unwrap();
        relabelled.scheme = BuiltinScheme::Ibug68;
        relabelled.points.truncate(68);

        for (shapes, name, expected) in [
            (&short, "frontal_neutral.face_width/iod", "98 were given"),
            (
                &nan,
                "profile_neutral.hyoid_to_chin/nasion_subnasale",
                "`hyoid`",
            ),
            (&nan, EXTENSION_ANGLE_FEATURE, "non-finite"),
            (
                &bad_depth,
                "frontal_mouth_open.mouth_opening_width_mm",
                "depth map",
            ),
            (
                &wrong_scheme,
                "frontal_neutral.neck_width/iod",
                "booth_frontal99",
            ),
        ] {
            let vector = distance_features(shapes, FeatureSetId::BoothTemplatesV1);
            assert_partition(&names, &vector);
            let missing = vector.missing.iter().find(|m| m.name == name).unwrap();
            assert!(
                missing.reason.contains(expected),
                "{name}: {}",
                missing.reason
            );
        }
        // The unaffected steps are still computed.
        let vector = distance_features(&short, FeatureSetId::BoothTemplatesV1);
        assert!(vector
            .values
            .contains_key("frontal_mouth_open.mouth_opening_area/iod2"));
        assert!(vector
            .values
            .contains_key("profile_neutral.thyromental_distance_mm"));
    }

    #[test]
    fn feature_set_follows_the_cohort_schemes() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let booth = consultation(BuiltinScheme::BoothFrontal99, &mut rng, 20.0).unwrap();
        let ibug = consultation(BuiltinScheme::Ibug68, &mut rng, 20.0).unwrap();
        assert_eq!(
            FeatureExtractor::choose_feature_set(&[booth.clone(), booth.clone()]),
            FeatureSetId::BoothTemplatesV1
        );
        assert_eq!(
            FeatureExtractor::choose_feature_set(&[booth.clone(), ibug]),
            FeatureSetId::Ibug68V1
        );
        assert_eq!(
            FeatureExtractor::choose_feature_set(&[]),
            FeatureSetId::Ibug68V1
        );
        // A booth consultation also gives the 68-point features, from its first 68 points.
        let vector = distance_features(&booth, FeatureSetId::Ibug68V1);
        assert!(vector.missing.is_empty(), "{:?}", vector.missing);
        assert_eq!(
            FeatureSetId::parse("booth-templates-v1"),
            Some(FeatureSetId::BoothTemplatesV1)
        );
        assert_eq!(
            serde_json::to_string(&FeatureSetId::Ibug68V1).unwrap(),
            "\"ibug68-v1\""
        );
    }

    #[test]
    fn fitted_extractor_produces_every_feature_and_round_trips() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let cohort: Vec<ConsultationShapes> = (0..12)
            .map(|_| consultation(BuiltinScheme::BoothFrontal99, &mut rng, 25.0).unwrap())
            .collect();
        let set = FeatureExtractor::choose_feature_set(&cohort);
        let config = ExtractorConfig {
            min_samples: 8,
            ..ExtractorConfig::default()
        };
        // A tracker failure collapsing one shape to a point leaves that capture out only.
        let mut with_collapsed = cohort.clone();
        let collapsed = with_collapsed[5]
            .steps
            .get_mut(steps::FRONTAL_NEUTRAL)
            .unwrap();
        let first = collapsed.points[0];
        collapsed.points.iter_mut().for_each(|p| *p = first);
        let tolerant = FeatureExtractor::fit(&with_collapsed, set, &config).unwrap();
        assert_eq!(tolerant.shape_models().len(), 4);
        assert_eq!(tolerant.left_out().len(), 1, "{:?}", tolerant.left_out());
        assert!(tolerant.left_out()[0]
            .reason
            .starts_with("consultation 5 of the cohort"));

        let extractor = FeatureExtractor::fit(&cohort, set, &config).unwrap();
        assert!(
            extractor.unfitted().is_empty(),
            "{:?}",
            extractor.unfitted()
        );
        assert!(
            extractor.left_out().is_empty(),
            "{:?}",
            extractor.left_out()
        );
        assert_eq!(extractor.shape_models().len(), 4);
        let names = extractor.feature_names();
        assert!(names.contains(&"profile_neutral.shape_pc01".to_owned()));
        assert!(names.contains(&"frontal_tongue_out.texture_pc01".to_owned()));
        let vector = extractor.extract(&cohort[0]);
        assert_partition(&names, &vector);
        assert!(vector.missing.is_empty(), "{:?}", vector.missing);
        assert_eq!(vector.feature_set, FeatureSetId::BoothTemplatesV1);

        let json = serde_json::to_string(&extractor).unwrap();
        let back: FeatureExtractor = serde_json::from_str(&json).unwrap();
        back.validate().unwrap();
        let again = back.extract(&cohort[0]);
        for (name, value) in &vector.values {
            assert!((again.values[name] - value).abs() < 1e-9, "{name}");
        }

        // The same profile seen facing right (the patient's other side) has the same shape.
        let mut mirrored = cohort[0].clone();
        let profile = mirrored.steps.get_mut(steps::PROFILE_NEUTRAL).unwrap();
        profile.points = crate::vision::scheme::reflect_points(&profile.points, 319.5);
        let mirrored = extractor.extract(&mirrored);
        for name in names
            .iter()
            .filter(|n| n.starts_with("profile_neutral.shape_pc"))
        {
            assert!(
                (mirrored.values[name] - vector.values[name]).abs() < 1e-9,
                "{name}"
            );
        }

        // A consultation without the tongue-out photo keeps its other features.
        let mut no_photo = cohort[1].clone();
        no_photo
            .steps
            .get_mut(steps::FRONTAL_TONGUE_OUT)
            .unwrap()
            .image = None;
        let vector = extractor.extract(&no_photo);
        assert_partition(&names, &vector);
        let missing = vector
            .missing
            .iter()
            .find(|m| m.name == "frontal_tongue_out.texture_pc01")
            .unwrap();
        assert!(missing.reason.contains("no image"), "{}", missing.reason);
        assert!(vector.values.contains_key("frontal_tongue_out.shape_pc01"));
    }

    #[test]
    fn models_without_enough_captures_are_reported_not_invented() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut cohort: Vec<ConsultationShapes> = (0..4)
            .map(|_| consultation(BuiltinScheme::Ibug68, &mut rng, 10.0).unwrap())
            .collect();
        for shapes in &mut cohort[1..3] {
            shapes.steps.remove(steps::FRONTAL_TONGUE_OUT);
        }
        // The last one has the step, but its landmarks are malformed: left out, and said so.
        cohort[3]
            .steps
            .get_mut(steps::FRONTAL_TONGUE_OUT)
            .unwrap()
            .points
            .truncate(60);
        let config = ExtractorConfig {
            min_samples: 3,
            ..ExtractorConfig::default()
        };
        let extractor = FeatureExtractor::fit(&cohort, FeatureSetId::Ibug68V1, &config).unwrap();
        let unfitted: Vec<&str> = extractor
            .unfitted()
            .iter()
            .map(|m| m.name.as_str())
            .collect();
        assert_eq!(
            unfitted,
            [
                "frontal_tongue_out.shape_pc*",
                "frontal_tongue_out.texture_pc*"
            ]
        );
        assert!(extractor.unfitted()[0].reason.contains("1 usable samples"));
        let left_out: Vec<&str> = extractor
            .left_out()
            .iter()
            .map(|m| m.reason.as_str())
            .collect();
        assert_eq!(left_out.len(), 2, "{left_out:?}");
        assert!(left_out
            .iter()
            .all(|r| r.starts_with("consultation 3 of the cohort")));
        assert!(!extractor
            .feature_names()
            .iter()
            .any(|n| n.starts_with("frontal_tongue_out.")));
        let invalid = ExtractorConfig {
            shape_energy: 1.5,
            ..ExtractorConfig::default()
        };
        assert!(matches!(
            FeatureExtractor::fit(&cohort, FeatureSetId::Ibug68V1, &invalid),
            Err(MorphometryError::InvalidConfig { .. })
        ));
        assert!(
            FeatureExtractor::fit::<ConsultationShapes>(&[], FeatureSetId::Ibug68V1, &config)
                .is_err()
        );
    }

    #[test]
    fn a_corrupt_stored_extractor_is_rejected_by_validate_and_extract_does_not_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let cohort: Vec<ConsultationShapes> = (0..5)
            .map(|_| consultation(BuiltinScheme::Ibug68, &mut rng, 10.0).unwrap())
            .collect();
        let config = ExtractorConfig {
            min_samples: 5,
            ..ExtractorConfig::default()
        };
        let extractor = FeatureExtractor::fit(&cohort, FeatureSetId::Ibug68V1, &config).unwrap();
        let mut json: serde_json::Value = serde_json::to_value(&extractor).unwrap();
        json["shape_models"][0]["pca"]["mean"]
            .as_array_mut()
            .unwrap()
            .truncate(10);
        json["texture_model"]["triangles"][0] = serde_json::json!([0, 1, 500]);
        let corrupt: FeatureExtractor = serde_json::from_value(json).unwrap();
        assert!(corrupt.validate().is_err());
        let vector = corrupt.extract(&cohort[0]);
        assert_partition(&corrupt.feature_names(), &vector);
        assert!(vector
            .missing
            .iter()
            .any(|m| m.name == "frontal_neutral.shape_pc01"));
        assert!(vector
            .missing
            .iter()
            .any(|m| m.name == "frontal_tongue_out.texture_pc01"));
    }
}
