//! How a booth template's annotations become ERT training objects, and how the booth fits the
//! trained model the same way (issue 13): the face box, the side of a profile, the error
//! normaliser, and the cumulative error distribution curve (thesis figs. 4.4/4.5).
//!
//! **Box.** An ERT model is trained and fitted from a box; a model only works on boxes placed
//! as its training boxes were. The annotations have no detector box, so the box is derived
//! from points the booth also has when it fits:
//! * frontal schemes: the square around the bounding box of the 68 points shared with iBUG 68
//!   (the first 68 of the frontal 99 template, same ids and order). In the booth the same box
//!   is taken from the live 68-point fit of the frame;
//! * the profile scheme: the square around the bounding box of all its points. The booth has no
//!   points before the fit, so it fits twice: from the profile detector's box, then from the
//!   model's own [`super::ert::ShapePredictor::tracking_rect`] of that fit (the box the mean
//!   shape aligned to the fit occupies, i.e. a box placed as the training boxes were).
//!
//! **Side.** The profile template looks toward the image's left (`docs/landmark-schemes.md`).
//! A profile of the other side (nose tip right of the tragion) is mirrored horizontally before
//! training or fitting, and its points reflected about the image's centre column
//! `x' = (w − 1) − x` ([`super::scheme::reflect_points`] with `axis_x = (w − 1)/2`). **The point
//! order does not change:** the profile scheme has no left/right pairs, every point keeps its
//! anatomical meaning (the tragion of the right ear is still `tragion`), so one profile model
//! serves both sides. Points fitted on a mirrored image are reflected back the same way.

use image::GrayImage;

use super::detect::DlibRect;
use super::landmark_error::IBUG68_OUTER_EYE_CORNERS;
use super::scheme::{BuiltinScheme, Scheme};

/// Points of the frontal templates shared with iBUG 68 (its whole point list).
pub const IBUG68_POINTS: usize = 68;

/// Which points place a scheme's box (module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxRule {
    /// The first 68 points, shared with iBUG 68 (frontal schemes).
    SharedWithIbug68,
    /// Every placed point (profile).
    AllPoints,
}

impl BoxRule {
    pub fn of(scheme: BuiltinScheme) -> BoxRule {
        match scheme {
            BuiltinScheme::Ibug68 | BuiltinScheme::BoothFrontal99 => BoxRule::SharedWithIbug68,
            BuiltinScheme::BoothProfile52 => BoxRule::AllPoints,
        }
    }

    /// The rule's name in a model card.
    pub fn describe(self) -> &'static str {
        match self {
            BoxRule::SharedWithIbug68 => {
                "square around the bounding box of the 68 points shared with iBUG 68"
            }
            BoxRule::AllPoints => "square around the bounding box of every placed point",
        }
    }
}

/// The square box (dlib convention, inclusive corners) centred on the bounding box of the
/// rule's placed points, its side the larger extent of that bounding box; `None` with fewer
/// than two placed points or no extent.
pub fn box_from_points(points: &[Option<[f64; 2]>], rule: BoxRule) -> Option<DlibRect> {
    let used = match rule {
        BoxRule::SharedWithIbug68 => &points[..points.len().min(IBUG68_POINTS)],
        BoxRule::AllPoints => points,
    };
    let placed: Vec<[f64; 2]> = used
        .iter()
        .flatten()
        .copied()
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .collect();
    if placed.len() < 2 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &placed {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let side = (x1 - x0).max(y1 - y0);
    if side < 1.0 {
        return None;
    }
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let left = (cx - side / 2.0).round() as i64;
    let top = (cy - side / 2.0).round() as i64;
    let size = side.round() as i64;
    Some(DlibRect {
        left,
        top,
        right: left + size - 1,
        bottom: top + size - 1,
    })
}

/// The pair of points whose annotated distance normalises a scheme's errors: the outer eye
/// corners of the frontal schemes (the 300-W inter-ocular distance, thesis 1.4.2); the profile
/// shows one eye, so there the nasion–menton distance (face height) takes its place.
pub fn normaliser(scheme: &Scheme, which: BuiltinScheme) -> Option<(usize, usize)> {
    match which {
        BuiltinScheme::Ibug68 | BuiltinScheme::BoothFrontal99 => Some(IBUG68_OUTER_EYE_CORNERS),
        BuiltinScheme::BoothProfile52 => {
            Some((scheme.index_of("nasion")?, scheme.index_of("menton")?))
        }
    }
}

/// What the normalised errors are divided by, for labels.
pub fn normaliser_name(which: BuiltinScheme) -> &'static str {
    match which {
        BuiltinScheme::BoothProfile52 => "nasion–menton distance",
        _ => "inter-ocular distance",
    }
}

/// Whether an annotated profile looks toward the image's right (the nose tip right of the
/// tragion), i.e. is the side the template is not; `None` when either point is missing or
/// the scheme is not the profile.
pub fn profile_looks_right(scheme: &Scheme, points: &[Option<[f64; 2]>]) -> Option<bool> {
    let nose = points
        .get(scheme.index_of("nose_tip")?)
        .copied()
        .flatten()?;
    let ear = points.get(scheme.index_of("tragion")?).copied().flatten()?;
    Some(nose[0] > ear[0])
}

/// The horizontally mirrored image and points (order unchanged, module documentation).
pub fn mirror(
    image: &GrayImage,
    points: &[Option<[f64; 2]>],
) -> (GrayImage, Vec<Option<[f64; 2]>>) {
    let axis = (f64::from(image.width()) - 1.0) / 2.0;
    (
        image::imageops::flip_horizontal(image),
        points
            .iter()
            .map(|p| p.map(|[x, y]| [2.0 * axis - x, y]))
            .collect(),
    )
}

/// The cumulative error distribution as a step curve for plotting: from the sorted per-image
/// errors `e₁ ≤ … ≤ eₙ`, the fraction of images with error ≤ `e` rises by `1/n` at every
/// `eᵢ` (thesis figs. 4.4/4.5 plot it over the normalised error). Starts at (0, 0).
pub fn ced_curve(sorted_errors: &[f64]) -> Vec<[f64; 2]> {
    let n = sorted_errors.len() as f64;
    let mut curve = vec![[0.0, 0.0]];
    for (i, &e) in sorted_errors.iter().enumerate() {
        curve.push([e, i as f64 / n]);
        curve.push([e, (i + 1) as f64 / n]);
    }
    curve
}

/// The fraction of images whose error is at most `threshold` (a point of the CED).
pub fn fraction_within(sorted_errors: &[f64], threshold: f64) -> f64 {
    if sorted_errors.is_empty() {
        return 0.0;
    }
    let count = sorted_errors.partition_point(|&e| e <= threshold);
    count as f64 / sorted_errors.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ced_by_hand() {
        // Four images with errors 0.02, 0.05, 0.05, 0.10: a quarter within 0.02, three
        // quarters within 0.05, all within 0.10, none below 0.02.
        let errors = [0.02, 0.05, 0.05, 0.10];
        assert_eq!(fraction_within(&errors, 0.019), 0.0);
        assert_eq!(fraction_within(&errors, 0.02), 0.25);
        assert_eq!(fraction_within(&errors, 0.05), 0.75);
        assert_eq!(fraction_within(&errors, 0.07), 0.75);
        assert_eq!(fraction_within(&errors, 1.0), 1.0);
        assert_eq!(fraction_within(&[], 1.0), 0.0);
        let curve = ced_curve(&errors);
        assert_eq!(
            curve,
            vec![
                [0.0, 0.0],
                [0.02, 0.0],
                [0.02, 0.25],
                [0.05, 0.25],
                [0.05, 0.5],
                [0.05, 0.5],
                [0.05, 0.75],
                [0.10, 0.75],
                [0.10, 1.0]
            ]
        );
    }

    #[test]
    fn box_is_the_square_around_the_rule_points() {
        // Points spanning x 10..50, y 20..40: a 40 px square centred on (30, 30).
        let mut points = vec![Some([10.0, 20.0]), Some([50.0, 40.0])];
        points.extend(std::iter::repeat_n(Some([30.0, 30.0]), 66));
        // A 69th point far away (a neck point) is ignored by the frontal rule.
        points.push(Some([300.0, 400.0]));
        let rect = box_from_points(&points, BoxRule::SharedWithIbug68).unwrap();
        assert_eq!(
            rect,
            DlibRect {
                left: 10,
                top: 10,
                right: 49,
                bottom: 49
            }
        );
        let all = box_from_points(&points, BoxRule::AllPoints).unwrap();
        assert_eq!(
            (all.left, all.top, all.right - all.left + 1),
            (-35, 20, 380)
        );
        assert!(box_from_points(&[Some([1.0, 1.0]), None], BoxRule::AllPoints).is_none());
    }

    #[test]
    fn mirroring_a_profile_twice_is_the_identity_and_flips_the_side() {
        let scheme = BuiltinScheme::BoothProfile52.load().unwrap();
        let width = 101;
        let template = scheme.template_shape();
        // The template looks left: nose tip (x 0) left of the tragion (x 115).
        let points: Vec<Option<[f64; 2]>> = template
            .iter()
            .map(|p| Some([p.x * 0.4 + 20.0, p.y * 0.4 + 50.0]))
            .collect();
        assert_eq!(profile_looks_right(&scheme, &points), Some(false));
        let image = GrayImage::from_fn(width, 80, |x, _| image::Luma([x as u8]));
        let (flipped, mirrored) = mirror(&image, &points);
        assert_eq!(profile_looks_right(&scheme, &mirrored), Some(true));
        assert_eq!(flipped.get_pixel(0, 0).0[0], 100);
        // A point on pixel column 20 lands on column 80 = (101 − 1) − 20.
        let nose = scheme.index_of("nose_tip").unwrap();
        assert!((mirrored[nose].unwrap()[0] - (100.0 - points[nose].unwrap()[0])).abs() < 1e-12);
        let (back_image, back) = mirror(&flipped, &mirrored);
        assert_eq!(back_image, image);
        for (a, b) in back.iter().zip(&points) {
            let (a, b) = (a.unwrap(), b.unwrap());
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
    }
}
