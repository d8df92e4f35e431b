//! Inter-annotator agreement on doubly annotated images (issue 13): the mean point-to-point
//! distance between two people's landmark sets, divided by the inter-ocular distance — the
//! distance between the outer eye corners, the 300-W convention of thesis 1.4.2 — per image,
//! per point and per annotator, with the images where they disagree most.
//!
//! Thesis 1.4.1 notes that manual annotations vary between annotators; this is the number that
//! says by how much, and the one a disputed item is judged by.
//!
//! The normalising length of an image is the mean of its two annotations' lengths, so that the
//! measure is symmetric in the two annotators. Points either annotator marked as outside the
//! image (`None`) are left out. The profile scheme has one eye: its length is the nasion–menton
//! distance (the morphological face height, Farkas n–gn), declared in [`normaliser`].

use std::collections::BTreeMap;

use serde::Serialize;

use super::scheme::Scheme;

/// The two points whose distance normalises a scheme's errors: the outer eye corners
/// (`right_eye_0`, `left_eye_3`) of the frontal schemes, nasion and menton on a profile.
pub fn normaliser(scheme: &Scheme) -> Option<(usize, usize)> {
    let pair = |a: &str, b: &str| Some((scheme.index_of(a)?, scheme.index_of(b)?));
    pair("right_eye_0", "left_eye_3").or_else(|| pair("nasion", "menton"))
}

/// Two annotations of one image.
#[derive(Debug, Clone)]
pub struct AnnotationPair<'a> {
    /// What the report lists the image as (study id and step, for instance).
    pub image: String,
    pub annotators: [&'a str; 2],
    /// Points of each annotation, `None` where marked outside the image.
    pub points: [&'a [Option<[f64; 2]>]; 2],
}

/// The agreement of one image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageAgreement {
    pub image: String,
    pub annotators: [String; 2],
    /// Mean normalised point-to-point error over the points both placed.
    pub error: f64,
    pub points: usize,
}

/// Why a pair could not be compared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AgreementError {
    #[error("image {image}: the annotations have {first} and {second} points")]
    PointCount {
        image: String,
        first: usize,
        second: usize,
    },
    #[error(
        "image {image}: the normalising points are not placed in both annotations, or coincide"
    )]
    NoNormaliser { image: String },
    #[error("image {image}: no point is placed in both annotations")]
    NoCommonPoint { image: String },
}

/// The agreement of a pair: mean over the common points of ‖a − b‖ / ((d_a + d_b) / 2), where
/// d is the distance between the normalising points in each annotation.
pub fn image_agreement(
    pair: &AnnotationPair<'_>,
    normaliser: (usize, usize),
) -> Result<(ImageAgreement, Vec<Option<f64>>), AgreementError> {
    let [a, b] = pair.points;
    if a.len() != b.len() {
        return Err(AgreementError::PointCount {
            image: pair.image.clone(),
            first: a.len(),
            second: b.len(),
        });
    }
    let length = |points: &[Option<[f64; 2]>]| match (
        points.get(normaliser.0).copied().flatten(),
        points.get(normaliser.1).copied().flatten(),
    ) {
        (Some(p), Some(q)) => Some(distance(p, q)),
        _ => None,
    };
    let scale = match (length(a), length(b)) {
        (Some(da), Some(db)) if (da + db) / 2.0 > f64::EPSILON => (da + db) / 2.0,
        _ => {
            return Err(AgreementError::NoNormaliser {
                image: pair.image.clone(),
            })
        }
    };
    let per_point: Vec<Option<f64>> = a
        .iter()
        .zip(b)
        .map(|(p, q)| match (p, q) {
            (Some(p), Some(q)) => Some(distance(*p, *q) / scale),
            _ => None,
        })
        .collect();
    let placed: Vec<f64> = per_point.iter().flatten().copied().collect();
    if placed.is_empty() {
        return Err(AgreementError::NoCommonPoint {
            image: pair.image.clone(),
        });
    }
    Ok((
        ImageAgreement {
            image: pair.image.clone(),
            annotators: pair.annotators.map(str::to_owned),
            error: placed.iter().sum::<f64>() / placed.len() as f64,
            points: placed.len(),
        },
        per_point,
    ))
}

/// The report over every doubly annotated image of a scheme.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AgreementReport {
    pub images: usize,
    /// Mean of the per-image errors.
    pub mean_error: Option<f64>,
    /// Mean normalised error of each point over the images where both placed it.
    pub per_point: Vec<Option<f64>>,
    /// Mean of the per-image errors of the images each annotator took part in.
    pub per_annotator: BTreeMap<String, f64>,
    /// Images by decreasing error.
    pub worst: Vec<ImageAgreement>,
    /// Pairs that could not be compared, with the reason.
    pub skipped: Vec<String>,
}

/// Agreement over `pairs` of a scheme with `num_points` points.
pub fn agreement_report(
    pairs: &[AnnotationPair<'_>],
    num_points: usize,
    normaliser: (usize, usize),
) -> AgreementReport {
    let mut point_sums = vec![(0.0, 0usize); num_points];
    let mut annotator_sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut images = Vec::new();
    let mut skipped = Vec::new();
    for pair in pairs {
        match image_agreement(pair, normaliser) {
            Ok((image, per_point)) => {
                for (sum, error) in point_sums.iter_mut().zip(&per_point) {
                    if let Some(error) = error {
                        sum.0 += error;
                        sum.1 += 1;
                    }
                }
                for annotator in pair.annotators {
                    let entry = annotator_sums.entry(annotator.to_owned()).or_default();
                    entry.0 += image.error;
                    entry.1 += 1;
                }
                images.push(image);
            }
            Err(problem) => skipped.push(problem.to_string()),
        }
    }
    images.sort_by(|x, y| y.error.total_cmp(&x.error));
    AgreementReport {
        images: images.len(),
        mean_error: (!images.is_empty())
            .then(|| images.iter().map(|i| i.error).sum::<f64>() / images.len() as f64),
        per_point: point_sums
            .into_iter()
            .map(|(sum, n)| (n > 0).then(|| sum / n as f64))
            .collect(),
        per_annotator: annotator_sums
            .into_iter()
            .map(|(name, (sum, n))| (name, sum / n as f64))
            .collect(),
        worst: images,
        skipped,
    }
}

fn distance(p: [f64; 2], q: [f64; 2]) -> f64 {
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::scheme::BuiltinScheme;

    /// Three points, the first two the "eyes" 10 px apart in one annotation and 12 px in the
    /// other: scale 11. Point 2 differs by (3, 4) → 5/11; the eyes by 0 and 2 → 0 and 2/11.
    /// Image error = (0 + 2/11 + 5/11) / 3 = 7/33, by hand.
    #[test]
    fn pair_error_matches_the_hand_computed_value() {
        let a = [Some([0.0, 0.0]), Some([10.0, 0.0]), Some([5.0, 5.0])];
        let b = [Some([0.0, 0.0]), Some([12.0, 0.0]), Some([8.0, 9.0])];
        let pair = AnnotationPair {
            image: "one".into(),
            annotators: ["ann", "bob"],
            points: [&a, &b],
        };
        let (image, per_point) = image_agreement(&pair, (0, 1)).unwrap();
        assert!((image.error - 7.0 / 33.0).abs() < 1e-12, "{}", image.error);
        assert_eq!(per_point[0], Some(0.0));
        assert!((per_point[1].unwrap() - 2.0 / 11.0).abs() < 1e-12);
        assert!((per_point[2].unwrap() - 5.0 / 11.0).abs() < 1e-12);
    }

    /// Two images: the first as above (7/33), the second with both eye pairs 10 px apart, the
    /// second annotation moved 1 px right, point 2 placed by one annotator only (left out):
    /// (1/10 + 1/10) / 2 = 1/10. Per point 0: mean(0, 1/10); point 1: mean(2/11, 1/10);
    /// point 2: 5/11 (first image only); per annotator: ann took part in both, bob only in the
    /// first, cy only in the second; the worst image is the first.
    #[test]
    fn report_aggregates_per_point_and_per_annotator() {
        let a1 = [Some([0.0, 0.0]), Some([10.0, 0.0]), Some([5.0, 5.0])];
        let b1 = [Some([0.0, 0.0]), Some([12.0, 0.0]), Some([8.0, 9.0])];
        let a2 = [Some([0.0, 0.0]), Some([10.0, 0.0]), None];
        let b2 = [Some([1.0, 0.0]), Some([11.0, 0.0]), Some([1.0, 1.0])];
        let pairs = [
            AnnotationPair {
                image: "one".into(),
                annotators: ["ann", "bob"],
                points: [&a1, &b1],
            },
            AnnotationPair {
                image: "two".into(),
                annotators: ["ann", "cy"],
                points: [&a2, &b2],
            },
        ];
        let report = agreement_report(&pairs, 3, (0, 1));
        assert_eq!(report.images, 2);
        let first = 7.0 / 33.0;
        let second = 1.0 / 10.0;
        assert!((report.mean_error.unwrap() - (first + second) / 2.0).abs() < 1e-12);
        assert!((report.per_point[0].unwrap() - 0.05).abs() < 1e-12);
        assert!((report.per_point[1].unwrap() - (2.0 / 11.0 + 0.1) / 2.0).abs() < 1e-12);
        assert!((report.per_point[2].unwrap() - 5.0 / 11.0).abs() < 1e-12);
        assert!((report.per_annotator["ann"] - (first + second) / 2.0).abs() < 1e-12);
        assert!((report.per_annotator["bob"] - first).abs() < 1e-12);
        assert!((report.per_annotator["cy"] - second).abs() < 1e-12);
        assert_eq!(report.worst[0].image, "one");
    }

    #[test]
    fn pairs_without_eyes_or_with_other_counts_are_skipped_with_their_reason() {
        let a = [None, Some([10.0, 0.0])];
        let b = [Some([0.0, 0.0]), Some([10.0, 0.0])];
        let c = [Some([0.0, 0.0])];
        let pairs = [
            AnnotationPair {
                image: "no eyes".into(),
                annotators: ["ann", "bob"],
                points: [&a, &b],
            },
            AnnotationPair {
                image: "short".into(),
                annotators: ["ann", "bob"],
                points: [&b, &c],
            },
        ];
        let report = agreement_report(&pairs, 2, (0, 1));
        assert_eq!(report.images, 0);
        assert_eq!(report.mean_error, None);
        assert!(report.skipped[0].contains("no eyes"));
        assert!(report.skipped[1].contains("2 and 1 points"));
    }

    #[test]
    fn every_builtin_scheme_has_a_normaliser() {
        let expected = [
            (BuiltinScheme::Ibug68, (36, 45)),
            (BuiltinScheme::BoothFrontal99, (36, 45)),
        ];
        for (scheme, pair) in expected {
            assert_eq!(normaliser(&scheme.load().unwrap()), Some(pair));
        }
        let profile = BuiltinScheme::BoothProfile52.load().unwrap();
        assert_eq!(
            normaliser(&profile),
            Some((
                profile.index_of("nasion").unwrap(),
                profile.index_of("menton").unwrap()
            ))
        );
    }
}
