//! Where the annotation workspace places a scheme's points before the annotator moves them
//! (issue 13): the points a model already fitted on the image (the booth's 68-point fit shares
//! its ids and positions with the first 68 points of the frontal template), and for the other
//! points the scheme's mean shape (its template, `docs/landmark-schemes.md`) mapped by the
//! least-squares similarity that best carries the shared template points onto the fitted ones
//! (Umeyama 1991 in 2D). Without a fit, the template is fitted to the detected face box, and
//! without a face to the middle of the image.

use nalgebra::{Point2, Vector2};

use super::detect::FaceBox;
use super::scheme::Scheme;

/// Where an initial point came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// Copied from a fitted or annotated set with the same point id.
    Fitted,
    /// The template mapped onto the shared fitted points.
    MeanShapeOnFit,
    /// The template fitted to the detected face box.
    MeanShapeOnFace,
    /// The template in the middle of the image (nothing was detected).
    MeanShapeCentred,
}

/// The initial shape of `scheme` on an image of `size` pixels: `known` holds (point id,
/// position) of a set already on the image, `face` the detected face, if any.
pub fn initial_shape(
    scheme: &Scheme,
    known: &[(String, Point2<f64>)],
    face: Option<FaceBox>,
    size: [u32; 2],
) -> Vec<(Point2<f64>, Origin)> {
    let template = scheme.template_shape();
    let shared: Vec<(usize, Point2<f64>)> = known
        .iter()
        .filter(|(_, p)| p.x.is_finite() && p.y.is_finite())
        .filter_map(|(id, p)| scheme.index_of(id).map(|i| (i, *p)))
        .collect();
    if shared.len() >= 2 {
        let source: Vec<Point2<f64>> = shared.iter().map(|(i, _)| template[*i]).collect();
        let target: Vec<Point2<f64>> = shared.iter().map(|(_, p)| *p).collect();
        if let Some(map) = similarity(&source, &target) {
            return template
                .iter()
                .enumerate()
                .map(|(i, t)| match shared.iter().find(|(j, _)| *j == i) {
                    Some((_, p)) => (*p, Origin::Fitted),
                    None => (map(t), Origin::MeanShapeOnFit),
                })
                .collect();
        }
    }
    let (min, max) = bounds(&template);
    let extent = (max - min).x.max(f64::EPSILON);
    // The face box covers about the eyebrows to the chin and ear to ear: the template's face
    // width (its jaw) spans the box width; a template without it spans 60 % of the image.
    let (scale, centre, origin) = match face {
        Some(face) => {
            let (cx, cy) = face.center();
            (
                f64::from(face.width) / extent,
                Point2::new(f64::from(cx), f64::from(cy)),
                Origin::MeanShapeOnFace,
            )
        }
        None => (
            0.6 * f64::from(size[0].min(size[1])) / extent,
            Point2::new(f64::from(size[0]) / 2.0, f64::from(size[1]) / 2.0),
            Origin::MeanShapeCentred,
        ),
    };
    let middle = Point2::from((min.coords + max.coords) / 2.0);
    template
        .iter()
        .map(|t| (centre + (t - middle) * scale, origin))
        .collect()
}

fn bounds(points: &[Point2<f64>]) -> (Point2<f64>, Point2<f64>) {
    let mut min = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut max = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for p in points {
        min = Point2::new(min.x.min(p.x), min.y.min(p.y));
        max = Point2::new(max.x.max(p.x), max.y.max(p.y));
    }
    (min, max)
}

/// The least-squares similarity (scale, rotation, translation) carrying `source` onto
/// `target`, as a function; `None` when the source points coincide.
fn similarity(
    source: &[Point2<f64>],
    target: &[Point2<f64>],
) -> Option<impl Fn(&Point2<f64>) -> Point2<f64>> {
    let n = source.len() as f64;
    let cs = source.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let ct = target.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n;
    let (mut dot, mut cross, mut norm) = (0.0, 0.0, 0.0);
    for (s, t) in source.iter().zip(target) {
        let (a, b) = (s.coords - cs, t.coords - ct);
        dot += a.x * b.x + a.y * b.y;
        cross += a.x * b.y - a.y * b.x;
        norm += a.norm_squared();
    }
    if norm <= f64::EPSILON {
        return None;
    }
    // In complex numbers: target − ct ≈ c (source − cs) with c = Σ conj(a) b / Σ |a|².
    let (re, im) = (dot / norm, cross / norm);
    Some(move |p: &Point2<f64>| {
        let a = p.coords - cs;
        Point2::new(re * a.x - im * a.y + ct.x, im * a.x + re * a.y + ct.y)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::scheme::BuiltinScheme;

    /// The 68 points of a fit that is the frontal template scaled by 2, turned 90° and moved:
    /// the 99-point shape keeps the 68 fitted points and puts the other 31 exactly where the
    /// same similarity carries their template positions.
    #[test]
    fn the_booth_template_extends_a_68_point_fit_by_its_similarity() {
        let ibug = BuiltinScheme::Ibug68.load().unwrap();
        let booth = BuiltinScheme::BoothFrontal99.load().unwrap();
        let map = |p: &Point2<f64>| Point2::new(300.0 - 2.0 * p.y, 200.0 + 2.0 * p.x);
        let booth_template = booth.template_shape();
        let known: Vec<(String, Point2<f64>)> = ibug
            .points()
            .iter()
            .map(|p| {
                let i = booth.index_of(&p.id).unwrap();
                (p.id.clone(), map(&booth_template[i]))
            })
            .collect();
        let shape = initial_shape(&booth, &known, None, [640, 480]);
        assert_eq!(shape.len(), 99);
        for (i, (p, origin)) in shape.iter().enumerate() {
            let expected = map(&booth_template[i]);
            assert!((p - expected).norm() < 1e-9, "point {i}: {p} vs {expected}");
            let fitted = i < 68;
            assert_eq!(*origin == Origin::Fitted, fitted, "point {i}");
        }
    }

    #[test]
    fn without_a_fit_the_template_fills_the_face_box_or_the_image_middle() {
        let profile = BuiltinScheme::BoothProfile52.load().unwrap();
        let face = FaceBox::new(100.0, 50.0, 200.0, 220.0, 1.0);
        let shape = initial_shape(&profile, &[], Some(face), [640, 480]);
        let points: Vec<Point2<f64>> = shape.iter().map(|(p, _)| *p).collect();
        let (min, max) = bounds(&points);
        assert!(((max - min).x - 200.0).abs() < 1e-9);
        assert!(((min.x + max.x) / 2.0 - 200.0).abs() < 1e-9);
        assert!(((min.y + max.y) / 2.0 - 160.0).abs() < 1e-9);
        assert!(shape.iter().all(|(_, o)| *o == Origin::MeanShapeOnFace));
        let centred = initial_shape(&profile, &[], None, [640, 480]);
        let points: Vec<Point2<f64>> = centred.iter().map(|(p, _)| *p).collect();
        let (min, max) = bounds(&points);
        assert!(((max - min).x - 288.0).abs() < 1e-9, "60 % of 480");
        assert!(((min.x + max.x) / 2.0 - 320.0).abs() < 1e-9);
    }
}
