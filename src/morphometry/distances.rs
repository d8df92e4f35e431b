//! Normalised distances between landmarks, thesis 4.3.2.
//!
//! The thesis measures five distances on the frontal neutral image, four on the profile neutral
//! image and the mouth opening's height, width and area on the mouth-open image (figure 4.3a,
//! d, b), and divides them by "the distance between the eyes", computed "on all frontal
//! images": it varies little between subjects, is most likely not correlated with difficult
//! intubation, is located reliably, and removes the effect of the patient's distance to the
//! camera and of moderate head-pose changes.
//!
//! A profile image shows one eye only, and the profile camera is a different camera whose
//! distance to the patient changes independently of the frontal one, so dividing profile
//! distances by the frontal inter-ocular distance would not cancel the profile camera's scale.
//! The thesis does not say how it handled this. We divide the profile distances by the
//! nasion–subnasale length of the same profile image: like the inter-ocular distance it is a
//! mid-face length that varies little between adults, both points sit on the facial silhouette
//! where the profile tracker is most reliable (thesis 4.3.1, figure 4.4d: the chin and neck
//! points are the inaccurate ones), the segment lies in the image plane of the profile camera
//! (the mid-sagittal plane), and it belongs to the rigid skull, so neither mouth nor neck
//! posture change it.

use nalgebra::Point2;

use super::{point_at, MorphometryError};
use crate::vision::scheme::Scheme;

/// Shortest normalising length accepted, in pixels. An inter-ocular or nasion–subnasale length
/// below a pixel cannot come from a face in a booth image; dividing by it would produce huge,
/// meaningless features.
pub const MIN_NORMALISER_PX: f64 = 1.0;

/// Inter-ocular measurement id in each frontal scheme (outer eye corners, `right_eye_0` to
/// `left_eye_3`; the same points in both schemes).
pub fn inter_ocular_measurement(scheme: &Scheme) -> Option<&str> {
    ["inter_ocular_outer", "outer_canthal_width"]
        .into_iter()
        .find(|id| scheme.measurement(id).is_some())
}

/// How the distances of one step are made scale-free.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Normaliser {
    /// Divided by the outer eye-corner distance of the same frontal image (thesis 4.3.2).
    InterOcular,
    /// Divided by the nasion–subnasale length of the same profile image (see the module
    /// documentation for why).
    NasionSubnasale,
}

impl Normaliser {
    /// Suffix of the feature name: `<step>.<measurement>/<suffix>`.
    pub fn suffix(self) -> &'static str {
        match self {
            Normaliser::InterOcular => "iod",
            Normaliser::NasionSubnasale => "nasion_subnasale",
        }
    }

    /// The normalising length (pixels) on `shape`, which must already be checked against
    /// `scheme` ([`super::check_points`]).
    pub fn length(
        self,
        step: &str,
        scheme: &Scheme,
        shape: &[Point2<f64>],
    ) -> Result<f64, MorphometryError> {
        let (name, value) = match self {
            Normaliser::InterOcular => {
                let id = inter_ocular_measurement(scheme).ok_or_else(|| {
                    MorphometryError::SchemeItem {
                        scheme: scheme.id.clone(),
                        item: "inter-ocular measurement".to_owned(),
                    }
                })?;
                let value = scheme
                    .measurement(id)
                    .and_then(|m| m.evaluate(shape))
                    .ok_or_else(|| MorphometryError::SchemeItem {
                        scheme: scheme.id.clone(),
                        item: id.to_owned(),
                    })?;
                (id.to_owned(), value)
            }
            Normaliser::NasionSubnasale => {
                let nasion = point_at(scheme, shape, "nasion")?;
                let subnasale = point_at(scheme, shape, "subnasale")?;
                (
                    "nasion_to_subnasale".to_owned(),
                    (subnasale - nasion).norm(),
                )
            }
        };
        if value >= MIN_NORMALISER_PX {
            Ok(value)
        } else {
            Err(MorphometryError::DegenerateNormaliser {
                step: step.to_owned(),
                length: name,
                value,
            })
        }
    }
}

/// The distances one protocol step contributes (thesis 4.3.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepDistances {
    pub step: &'static str,
    /// Measurement ids of the step's scheme.
    pub measurements: &'static [&'static str],
    /// Region ids whose area is a feature, divided by the square of the normalising length.
    pub areas: &'static [&'static str],
    pub normaliser: Normaliser,
}

/// Frontal neutral distances, figure 4.3a lines 1–5 (`neck_width` only in the booth template).
pub const FRONTAL_NEUTRAL_BOOTH: StepDistances = StepDistances {
    step: super::steps::FRONTAL_NEUTRAL,
    measurements: &[
        "nose_to_upper_lip",
        "lower_lip_to_chin",
        "neck_width",
        "face_width",
        "face_height",
    ],
    areas: &[],
    normaliser: Normaliser::InterOcular,
};

/// Frontal neutral distances available on the 68-point markup (it has no neck points).
pub const FRONTAL_NEUTRAL_IBUG68: StepDistances = StepDistances {
    measurements: &[
        "nose_to_upper_lip",
        "lower_lip_to_chin",
        "face_width",
        "face_height",
    ],
    ..FRONTAL_NEUTRAL_BOOTH
};

/// Mouth opening height, width (figure 4.3b lines 1–2) and area (surface 3).
pub const FRONTAL_MOUTH_OPEN: StepDistances = StepDistances {
    step: super::steps::FRONTAL_MOUTH_OPEN,
    measurements: &["mouth_opening_height", "mouth_opening_width"],
    areas: &["mouth_opening"],
    normaliser: Normaliser::InterOcular,
};

/// Profile neutral distances, figure 4.3d lines 1–4 (booth profile template only).
pub const PROFILE_NEUTRAL: StepDistances = StepDistances {
    step: super::steps::PROFILE_NEUTRAL,
    measurements: &[
        "thyromental_distance",
        "mandible_angle_to_chin",
        "hyoid_to_chin",
        "hyoid_to_thyroid",
    ],
    areas: &[],
    normaliser: Normaliser::NasionSubnasale,
};

impl StepDistances {
    /// Feature name of a normalised distance.
    pub fn distance_name(&self, measurement: &str) -> String {
        format!("{}.{}/{}", self.step, measurement, self.normaliser.suffix())
    }

    /// Feature name of a normalised area.
    pub fn area_name(&self, region: &str) -> String {
        format!(
            "{}.{}_area/{}2",
            self.step,
            region,
            self.normaliser.suffix()
        )
    }

    /// Every feature name of the step, measurements first, in declaration order.
    pub fn names(&self) -> Vec<String> {
        self.measurements
            .iter()
            .map(|m| self.distance_name(m))
            .chain(self.areas.iter().map(|r| self.area_name(r)))
            .collect()
    }

    /// The step's normalised features on `shape` (checked against `scheme`), by name. A failure
    /// of the normaliser fails every feature of the step with the same reason.
    pub fn evaluate(
        &self,
        scheme: &Scheme,
        shape: &[Point2<f64>],
    ) -> Vec<(String, Result<f64, MorphometryError>)> {
        let normaliser = self.normaliser.length(self.step, scheme, shape);
        let mut features = Vec::new();
        for id in self.measurements {
            let value = normaliser
                .clone()
                .and_then(|length| normalised_distance(scheme, id, shape, length));
            features.push((self.distance_name(id), value));
        }
        for id in self.areas {
            let value = normaliser
                .clone()
                .and_then(|length| normalised_area(scheme, id, shape, length));
            features.push((self.area_name(id), value));
        }
        features
    }
}

/// d / d_eyes: the measurement `id` of `scheme` on `shape`, divided by the normalising length.
pub fn normalised_distance(
    scheme: &Scheme,
    id: &str,
    shape: &[Point2<f64>],
    normaliser: f64,
) -> Result<f64, MorphometryError> {
    scheme
        .measurement(id)
        .and_then(|m| m.evaluate(shape))
        .map(|d| d / normaliser)
        .ok_or_else(|| MorphometryError::SchemeItem {
            scheme: scheme.id.clone(),
            item: id.to_owned(),
        })
}

/// A / d_eyes²: the area of region `id` (shoelace formula), divided by the square of the
/// normalising length so that it is scale-free like the distances.
pub fn normalised_area(
    scheme: &Scheme,
    id: &str,
    shape: &[Point2<f64>],
    normaliser: f64,
) -> Result<f64, MorphometryError> {
    scheme
        .region(id)
        .and_then(|r| r.area(shape))
        .map(|a| a / (normaliser * normaliser))
        .ok_or_else(|| MorphometryError::SchemeItem {
            scheme: scheme.id.clone(),
            item: id.to_owned(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morphometry::builtin_scheme;
    use crate::morphometry::shape::Similarity;
    use crate::vision::scheme::BuiltinScheme;
    use nalgebra::Vector2;

    #[test]
    fn hand_placed_distances_are_divided_by_the_eye_distance() {
        // A hand-placed set: eyes 60 px apart, face 140 px wide, nasion-to-menton 180 px.
        let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
        let mut shape = scheme.template_shape();
        let mut place = |id: &str, x: f64, y: f64| {
            shape[scheme.index_of(id).unwrap()] = Point2::new(x, y);
        };
        place("right_eye_0", 270.0, 200.0);
        place("left_eye_3", 330.0, 200.0);
        place("jaw_00", 230.0, 210.0);
        place("jaw_16", 370.0, 215.0);
        place("nose_bridge_0", 300.0, 190.0);
        place("jaw_08", 301.0, 370.0);
        place("nose_base_2", 300.0, 265.0);
        place("outer_lip_03", 300.0, 283.0);
        place("outer_lip_09", 300.0, 320.0);
        let values: std::collections::BTreeMap<String, f64> = FRONTAL_NEUTRAL_IBUG68
            .evaluate(scheme, &shape)
            .into_iter()
            .map(|(name, value)| (name, value.unwrap()))
            .collect();
        let expect = |name: &str, value: f64| {
            let got = values[name];
            assert!((got - value).abs() < 1e-12, "{name}: {got} vs {value}");
        };
        expect("frontal_neutral.face_width/iod", 140.0 / 60.0);
        expect("frontal_neutral.face_height/iod", 180.0 / 60.0);
        expect("frontal_neutral.nose_to_upper_lip/iod", 18.0 / 60.0);
        expect("frontal_neutral.lower_lip_to_chin/iod", 50.0 / 60.0);
    }

    #[test]
    fn mouth_area_of_a_hand_placed_rectangle() {
        let scheme = builtin_scheme(BuiltinScheme::Ibug68).unwrap();
        let mut shape = scheme.template_shape();
        // Inner lip contour on a 40 × 30 rectangle, eyes 50 apart.
        let corners = [
            ("inner_lip_0", 0.0, 15.0),
            ("inner_lip_1", 10.0, 0.0),
            ("inner_lip_2", 20.0, 0.0),
            ("inner_lip_3", 30.0, 0.0),
            ("inner_lip_4", 40.0, 15.0),
            ("inner_lip_5", 30.0, 30.0),
            ("inner_lip_6", 20.0, 30.0),
            ("inner_lip_7", 10.0, 30.0),
        ];
        for (id, x, y) in corners {
            shape[scheme.index_of(id).unwrap()] = Point2::new(x + 100.0, y + 100.0);
        }
        shape[scheme.index_of("right_eye_0").unwrap()] = Point2::new(95.0, 40.0);
        shape[scheme.index_of("left_eye_3").unwrap()] = Point2::new(145.0, 40.0);
        let values = FRONTAL_MOUTH_OPEN.evaluate(scheme, &shape);
        let get = |name: &str| {
            values
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.clone().unwrap())
                .unwrap()
        };
        // Octagon = 40×30 rectangle minus four corner triangles of 10×15/2.
        let area = 40.0 * 30.0 - 4.0 * 75.0;
        assert!((get("frontal_mouth_open.mouth_opening_area/iod2") - area / 2500.0).abs() < 1e-12);
        assert!((get("frontal_mouth_open.mouth_opening_height/iod") - 30.0 / 50.0).abs() < 1e-12);
        assert!((get("frontal_mouth_open.mouth_opening_width/iod") - 40.0 / 50.0).abs() < 1e-12);
    }

    #[test]
    fn euclidean_features_are_invariant_to_similarity_transforms() {
        // Horizontal/vertical measurements follow the image axes by definition (thesis 4.3.2
        // "vertical distance"), so only Euclidean ones and the area are rotation invariant;
        // all are invariant to scale and translation.
        for (scheme_id, steps) in [
            (
                BuiltinScheme::BoothFrontal99,
                vec![FRONTAL_NEUTRAL_BOOTH, FRONTAL_MOUTH_OPEN],
            ),
            (BuiltinScheme::BoothProfile52, vec![PROFILE_NEUTRAL]),
        ] {
            let scheme = builtin_scheme(scheme_id).unwrap();
            let shape = scheme.template_shape();
            for (rotation, euclidean_only) in [(0.0, false), (0.37, true)] {
                let moved = Similarity {
                    scale: 7.3,
                    rotation,
                    translation: Vector2::new(640.0, 360.0),
                }
                .apply_all(&shape);
                for step in &steps {
                    let before = step.evaluate(scheme, &shape);
                    let after = step.evaluate(scheme, &moved);
                    for ((name, a), (_, b)) in before.iter().zip(&after) {
                        let id = name
                            .split_once('.')
                            .and_then(|(_, rest)| rest.split_once('/'))
                            .map(|(id, _)| id)
                            .unwrap();
                        let is_euclidean = scheme.measurement(id).is_none_or(|m| {
                            m.kind == crate::vision::scheme::MeasurementKind::Euclidean
                        });
                        if euclidean_only && !is_euclidean {
                            continue;
                        }
                        let (a, b) = (a.clone().unwrap(), b.clone().unwrap());
                        assert!((a - b).abs() < 1e-9, "{name}: {a} vs {b}");
                    }
                }
            }
        }
    }

    #[test]
    fn coincident_eyes_make_every_feature_of_the_step_missing() {
        let scheme = builtin_scheme(BuiltinScheme::BoothFrontal99).unwrap();
        let mut shape = scheme.template_shape();
        shape[scheme.index_of("left_eye_3").unwrap()] =
            shape[scheme.index_of("right_eye_0").unwrap()];
        let features = FRONTAL_NEUTRAL_BOOTH.evaluate(scheme, &shape);
        assert_eq!(features.len(), 5);
        for (name, value) in features {
            let error = value.unwrap_err();
            assert!(
                matches!(error, MorphometryError::DegenerateNormaliser { .. }),
                "{name}: {error}"
            );
            assert!(error.to_string().contains("inter_ocular_outer"));
        }
    }
}
