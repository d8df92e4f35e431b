//! Fitting a landmark model trained here exactly as it was trained (issue 13), for every
//! place that fits one: the booth (live and stored templates, the 68-point tracking with a
//! trained iBUG-68 model) and the annotation editor's pre-annotation. A model only works on
//! boxes placed as its training boxes were ([`super::landmark_training`]), so:
//!
//! * **frontal schemes** (iBUG 68, booth frontal 99) are boxed from the 68 points they share
//!   with iBUG 68. With a 68-point fit of the frame at hand the box is taken from it
//!   ([`fit_from_ibug68`]); with only a detector box the model is fitted from that box first
//!   and then again from the box of its own first 68 fitted points ([`fit_from_face`]), the
//!   training rule applied to the model's own estimate;
//! * **the profile scheme** is found by the Haar profile cascade on the frame as captured (the
//!   template's side, looking toward the image's left), else on the mirrored frame; fitted from
//!   the detector's box and then from the model's tracking box; the points of a mirrored frame
//!   are reflected back ([`fit_profile`]).
//!
//! Cascaded shape regression converges from a box near the training boxes (thesis 1.3.3,
//! Alg. 1), which is why one refit from a training-rule box suffices.

use image::GrayImage;

use super::detect::{FaceBox, FaceDetector};
use super::ert::ShapePredictor;
use super::haar::HaarDetector;
use super::landmark_training::{box_from_points, mirror, BoxRule};

/// The frontal model's points on `gray`, boxed from the frame's 68 points (shared with
/// iBUG 68, same ids and order); `None` when those points span no box.
pub fn fit_from_ibug68(
    predictor: &ShapePredictor,
    gray: &GrayImage,
    ibug68: &[[f64; 2]],
) -> Option<Vec<[f64; 2]>> {
    let parts: Vec<Option<[f64; 2]>> = ibug68.iter().copied().map(Some).collect();
    let rect = box_from_points(&parts, BoxRule::SharedWithIbug68)?;
    Some(predictor.fit(gray, rect).points)
}

/// The frontal model's points on `gray` from a detector box: a first fit from the box, then a
/// fit from the training-rule box of the first fit's 68 shared points.
pub fn fit_from_face(predictor: &ShapePredictor, gray: &GrayImage, face: FaceBox) -> Vec<[f64; 2]> {
    let first = predictor.fit(gray, face.to_dlib_rect()).points;
    let shared: Vec<Option<[f64; 2]>> = first.iter().copied().map(Some).collect();
    match box_from_points(&shared, BoxRule::SharedWithIbug68) {
        Some(rect) => predictor.fit(gray, rect).points,
        None => first,
    }
}

/// The profile model's points on `gray` (module documentation); `None` when the profile
/// detector finds no face on either side. `detector` is the profile cascade on the image as
/// captured ([`super::haar::Mirroring::AsTrained`]).
pub fn fit_profile(
    predictor: &ShapePredictor,
    detector: &HaarDetector,
    gray: &GrayImage,
) -> Option<Vec<[f64; 2]>> {
    let largest = |faces: Vec<FaceBox>| {
        faces
            .into_iter()
            .max_by(|a, b| a.area().total_cmp(&b.area()))
    };
    let refit = |gray: &GrayImage, face: FaceBox| {
        let first = predictor.fit(gray, face.to_dlib_rect());
        match predictor.tracking_rect(&first) {
            Some(rect) => predictor.fit(gray, rect).points,
            None => first.points,
        }
    };
    if let Some(face) = detector.detect(gray).ok().and_then(largest) {
        return Some(refit(gray, face));
    }
    let (flipped, _) = mirror(gray, &[]);
    let face = detector.detect(&flipped).ok().and_then(largest)?;
    let points = refit(&flipped, face);
    let (_, back) = mirror(
        &flipped,
        &points.iter().copied().map(Some).collect::<Vec<_>>(),
    );
    Some(back.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::ert_train::{train, TrainOptions, TrainingImage, TrainingObject};
    use crate::vision::scheme::BuiltinScheme;

    /// The iBUG-68 template `side` px wide at (x, y), and a dark photo with a smooth bright
    /// blob on every point, so the pixels carry the shape and vary smoothly around it.
    fn face(side: f64, x: f64, y: f64) -> (GrayImage, Vec<[f64; 2]>) {
        let template = BuiltinScheme::Ibug68.load().unwrap().template_shape();
        let (min_x, min_y) = template
            .iter()
            .fold((f64::MAX, f64::MAX), |(a, b), p| (a.min(p.x), b.min(p.y)));
        let max_x = template.iter().fold(f64::MIN, |a, p| a.max(p.x));
        let unit = side / (max_x - min_x);
        let points: Vec<[f64; 2]> = template
            .iter()
            .map(|p| [x + (p.x - min_x) * unit, y + (p.y - min_y) * unit])
            .collect();
        let image = GrayImage::from_fn(320, 320, |u, v| {
            let nearest = points
                .iter()
                .map(|p| (p[0] - f64::from(u)).hypot(p[1] - f64::from(v)))
                .fold(f64::MAX, f64::min);
            let blob = (-nearest * nearest / (2.0 * 6.0 * 6.0)).exp();
            image::Luma([(25.0 + 205.0 * blob) as u8])
        });
        (image, points)
    }

    fn mean_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
            .sum::<f64>()
            / a.len() as f64
    }

    /// A model trained on 68-point boxes (with dlib's translation jitter, so it learnt to
    /// correct a box that is off), fitted from a detector-like box off-centre by a tenth of the
    /// face, then refitted from the box of its own 68 points: it lands where the fit from the
    /// true 68 points' box does, up to the rounding of both boxes (≤ 0.5 px per corner) and of
    /// the parts (≤ 0.71 px): 2 px. (On this easy data the first fit already converges; the
    /// refit matters where the detector's box differs in size from the training boxes.)
    #[test]
    fn a_frontal_model_fitted_from_a_face_box_is_reboxed_by_its_training_rule() {
        let images: Vec<TrainingImage> = (0..8)
            .map(|i| {
                let (image, points) = face(
                    150.0 + 10.0 * f64::from(i),
                    20.0 + 8.0 * f64::from(i),
                    30.0 + 5.0 * f64::from(i),
                );
                let parts: Vec<Option<[f64; 2]>> = points.iter().copied().map(Some).collect();
                TrainingImage {
                    name: format!("face {i}"),
                    image,
                    objects: vec![TrainingObject {
                        rect: box_from_points(&parts, BoxRule::SharedWithIbug68).unwrap(),
                        parts,
                    }],
                }
            })
            .collect();
        let options = TrainOptions {
            cascade_depth: 6,
            tree_depth: 3,
            num_trees_per_cascade_level: 20,
            oversampling_amount: 10,
            oversampling_translation_jitter: 0.15,
            feature_pool_size: 200,
            num_test_splits: 10,
            num_threads: 1,
            ..TrainOptions::default()
        };
        let model = train(&images, &options).unwrap();
        let (image, truth) = face(175.0, 60.0, 50.0);
        let from_points = fit_from_ibug68(&model, &image, &truth).unwrap();
        let parts: Vec<Option<[f64; 2]>> = truth.iter().copied().map(Some).collect();
        let rect = box_from_points(&parts, BoxRule::SharedWithIbug68).unwrap();
        let side = (rect.right - rect.left + 1) as f32;
        let detector_box = FaceBox::new(
            rect.left as f32 + 0.1 * side,
            rect.top as f32 - 0.1 * side,
            side,
            side,
            1.0,
        );
        let from_face = fit_from_face(&model, &image, detector_box);
        let once = model.fit(&image, detector_box.to_dlib_rect()).points;
        let reboxed = mean_distance(&from_face, &from_points);
        assert!(
            reboxed < 2.0,
            "refit {reboxed:.2} px from the 68-point box's fit; single fit {:.2} px",
            mean_distance(&once, &from_points)
        );
        assert!(mean_distance(&from_points, &truth) < 2.0);
    }
}
