//! Synthetic demo patients as landmark shapes, so that the whole chain — morphometry features
//! (thesis 4.3.2), the feature selection and forest (4.3.3) and the evaluation protocol (4.4)
//! — can be trained and shown in the application before any real ground truth exists. The
//! resulting model carries [`super::cohort::DEMO_BANNER`] wherever it appears.
//!
//! Generating model. Each patient starts from the 68-point scheme's template face (millimetres)
//! and gets four anatomical variations, each N(0, 1) in its own unit: face width (5 % x-scale
//! of the jaw contour), nose-to-upper-lip height (1.5 mm), mandible height below the lower lip
//! (2.5 mm) and, for the mouth-open step, the mouth opening (8 mm around 40 mm). Difficult
//! patients have a mandible height and a mouth opening one standard deviation smaller
//! (retrognathia and limited mouth opening are the classic bedside signs, thesis chapter 2);
//! intermediate ones a quarter of that. Each face is then placed in a 640×480 image with a
//! random similarity (about 1.6 px/mm, ±3° roll) and 1 px landmark noise, about the accuracy of
//! the 68-point fit on a booth image. With two independent signals of d′ = 1, the best
//! achievable easy-vs-difficult AUC is Φ(1) ≈ 0.84 (before the landmark noise), which tests use.

use std::collections::BTreeMap;

use nalgebra::{Point2, Rotation2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::cohort::DifficultyLabel;
use super::demo::{standard_normal, thesis_labels};
use crate::morphometry::{ConsultationShapes, LandmarkedImage};
use crate::vision::scheme::BuiltinScheme;

/// Cohort source recorded in a demo model's card.
pub const DEMO_SHAPES_SOURCE: &str = "synthetic demo landmark shapes";

#[derive(Debug, Clone, PartialEq)]
pub struct DemoShapeSpec {
    pub patients: usize,
    /// Shift of the mandible height and of the mouth opening of *difficult* patients, in
    /// standard deviations (d′ of each signal).
    pub effect_size: f64,
    pub seed: u64,
}

impl Default for DemoShapeSpec {
    /// The thesis's 966 patients (Table 4.1c proportions).
    fn default() -> Self {
        Self {
            patients: 966,
            effect_size: 1.0,
            seed: 1,
        }
    }
}

/// The generated patients.
#[derive(Debug, Clone)]
pub struct DemoShapeCohort {
    pub ids: Vec<String>,
    pub labels: Vec<DifficultyLabel>,
    pub shapes: Vec<ConsultationShapes>,
}

/// How much each jaw-contour point (indices 0–16 of the 68-point scheme) follows the mandible
/// when the mouth opens or the mandible is taller: nothing at the ears, fully at the chin.
const JAW_WEIGHT: [f64; 17] = [
    0.0, 0.0, 0.0, 0.15, 0.35, 0.55, 0.75, 0.9, 1.0, 0.9, 0.75, 0.55, 0.35, 0.15, 0.0, 0.0, 0.0,
];
/// Outer and inner lower-lip points, which move with the mandible.
const LOWER_LIP: [usize; 8] = [55, 56, 57, 58, 59, 65, 66, 67];
/// Mouth corners, half-way between the lips.
const MOUTH_CORNERS: [usize; 4] = [48, 54, 60, 64];
/// Mean mouth opening (inner lips) and its spread, mm: a normal adult opens about 40 mm.
const MOUTH_OPENING_MM: (f64, f64) = (40.0, 8.0);

impl DemoShapeSpec {
    pub fn generate(&self) -> DemoShapeCohort {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let labels = thesis_labels(self.patients, &mut rng);
        // The embedded scheme is validated by the vision tests; an empty template would only
        // give an empty cohort, which training reports as not enough data.
        let template = BuiltinScheme::Ibug68
            .load()
            .map(|s| s.template_shape())
            .unwrap_or_default();
        let width = self.patients.to_string().len().max(4);
        let shapes = labels
            .iter()
            .map(|&label| self.patient(&template, label, &mut rng))
            .collect();
        DemoShapeCohort {
            ids: (1..=labels.len())
                .map(|i| format!("DEMO-{i:0width$}"))
                .collect(),
            labels,
            shapes,
        }
    }

    fn patient(
        &self,
        template: &[Point2<f64>],
        label: DifficultyLabel,
        rng: &mut ChaCha8Rng,
    ) -> ConsultationShapes {
        let signal = match label {
            DifficultyLabel::Easy => 0.0,
            DifficultyLabel::Intermediate => 0.25 * self.effect_size,
            DifficultyLabel::Difficult => self.effect_size,
        };
        let face_width = 1.0 + 0.05 * standard_normal(rng);
        let nose_to_lip = 1.5 * standard_normal(rng);
        let mandible = 2.5 * (standard_normal(rng) - signal);
        let opening =
            (MOUTH_OPENING_MM.0 + MOUTH_OPENING_MM.1 * (standard_normal(rng) - signal)).max(5.0);
        let neutral = anatomy(template, face_width, nose_to_lip, mandible, 0.0);
        let open = anatomy(template, face_width, nose_to_lip, mandible, opening);
        // One placement per consultation: the patient sits once; both steps see the same pose.
        let scale = 1.6 * (1.0 + 0.1 * standard_normal(rng));
        let roll = (3.0 * standard_normal(rng)).to_radians();
        let offset = Vector2::new(
            320.0 + 15.0 * standard_normal(rng),
            220.0 + 15.0 * standard_normal(rng),
        );
        let mut steps = BTreeMap::new();
        for (step, shape) in [("frontal_neutral", neutral), ("frontal_mouth_open", open)] {
            let points = place(&shape, scale, roll, offset, rng);
            steps.insert(
                step.to_string(),
                LandmarkedImage {
                    scheme: BuiltinScheme::Ibug68,
                    points,
                    image: None,
                    depth: None,
                    depth_unavailable: None,
                },
            );
        }
        ConsultationShapes { steps }
    }
}

/// The template face with the patient's anatomy, in millimetres.
fn anatomy(
    template: &[Point2<f64>],
    face_width: f64,
    nose_to_lip: f64,
    mandible: f64,
    opening: f64,
) -> Vec<Point2<f64>> {
    let mut shape = template.to_vec();
    for (i, p) in shape.iter_mut().enumerate() {
        let jaw = JAW_WEIGHT.get(i).copied();
        if jaw.is_some() {
            p.x *= face_width;
        }
        let mouth = (48..68).contains(&i);
        let lower_lip = LOWER_LIP.contains(&i);
        let corner = MOUTH_CORNERS.contains(&i);
        // The mouth and the mandible hang below the nose.
        let below_nose = if mouth { 1.0 } else { jaw.unwrap_or(0.0) };
        // A taller mandible lengthens the chin below the lower lip; the lips stay.
        let mandible_share = jaw.unwrap_or(0.0);
        let opening_share = match (jaw, lower_lip, corner) {
            (Some(w), _, _) => w,
            (None, true, _) => 1.0,
            (None, false, true) => 0.5,
            _ => 0.0,
        };
        p.y += below_nose * nose_to_lip + mandible_share * mandible + opening_share * opening;
    }
    shape
}

/// The face in image pixels with landmark noise.
fn place(
    shape: &[Point2<f64>],
    scale: f64,
    roll: f64,
    offset: Vector2<f64>,
    rng: &mut ChaCha8Rng,
) -> Vec<Point2<f64>> {
    let rotation = Rotation2::new(roll);
    shape
        .iter()
        .map(|p| {
            let noise = Vector2::new(standard_normal(rng), standard_normal(rng));
            Point2::from(rotation * (p.coords * scale) + offset + noise)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cohort_has_the_thesis_proportions_and_is_seeded() {
        let spec = DemoShapeSpec::default();
        let a = spec.generate();
        let b = spec.generate();
        assert_eq!(a.labels.len(), 966);
        let difficult = a
            .labels
            .iter()
            .filter(|&&l| l == DifficultyLabel::Difficult)
            .count();
        assert_eq!(difficult, 60);
        assert_eq!(a.labels, b.labels);
        assert_eq!(
            a.shapes[0].steps["frontal_neutral"].points,
            b.shapes[0].steps["frontal_neutral"].points
        );
    }

    #[test]
    fn difficult_patients_open_their_mouth_less() {
        let cohort = DemoShapeSpec {
            patients: 2000,
            ..Default::default()
        }
        .generate();
        // Inner-lip gap (points 62 and 66) over the outer eye-corner distance (36 and 45):
        // 40 mm over 90 mm for an average patient, one 8 mm SD less for a difficult one.
        let mean_gap = |wanted: DifficultyLabel| {
            let gaps: Vec<f64> = cohort
                .labels
                .iter()
                .zip(&cohort.shapes)
                .filter(|(l, _)| **l == wanted)
                .map(|(_, s)| {
                    let p = &s.steps["frontal_mouth_open"].points;
                    (p[66] - p[62]).norm() / (p[45] - p[36]).norm()
                })
                .collect();
            gaps.iter().sum::<f64>() / gaps.len() as f64
        };
        let easy = mean_gap(DifficultyLabel::Easy);
        let difficult = mean_gap(DifficultyLabel::Difficult);
        assert!((easy - 42.0 / 90.0).abs() < 0.03, "easy {easy}");
        assert!(
            ((easy - difficult) - 8.0 / 90.0).abs() < 0.03,
            "easy {easy} difficult {difficult}"
        );
    }
}
