//! Synthetic consultations with known geometry, for tests and the `bench morphometry` figures.
//!
//! Each face is a scheme template (millimetres, `ui-assets/schemes/*.json`) with a few
//! millimetres of per-point variation, lying in the fronto-parallel plane 600 mm in front of a
//! 640×480 pinhole camera, so that its pixel landmarks, its depth map and its true millimetre
//! distances are all known exactly. The data are synthetic and never stand for a patient.

use std::collections::BTreeMap;

use image::GrayImage;
use nalgebra::{Point2, Point3, Vector2};
use rand::Rng;

use super::features::{ConsultationShapes, DepthView, LandmarkedImage};
use super::shape::{centroid, Similarity};
use super::{builtin_scheme, steps, MorphometryError};
use crate::capture::frame::Intrinsics;
use crate::vision::scheme::BuiltinScheme;

/// Distance of the face plane from the camera.
pub const DEPTH_MM: f64 = 600.0;
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;

/// The synthetic camera: f = 500 px, principal point at the image centre.
pub fn intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 319.5,
        cy: 239.5,
    }
}

/// The scheme's template (millimetres) with the mouth opened by `open_mm` at the midline (the
/// templates' mouths are closed; the lower inner contour is lowered along a parabola that
/// vanishes at the mouth corners) and up to `jitter` mm of random variation per coordinate.
pub fn face_mm(
    scheme: BuiltinScheme,
    open_mm: f64,
    jitter: f64,
    rng: &mut impl Rng,
) -> Result<Vec<Point2<f64>>, MorphometryError> {
    let scheme = builtin_scheme(scheme)?;
    Ok(scheme
        .points()
        .iter()
        .map(|p| {
            let mut q = p.template;
            let lower_inner_contour =
                (p.id.starts_with("inner_lip") || p.id.starts_with("inner_mouth")) && q.y > 71.0;
            if lower_inner_contour {
                q.y += open_mm * (1.0 - (q.x / 22.0).powi(2));
            }
            q + Vector2::new(
                rng.random_range(-jitter..=jitter),
                rng.random_range(-jitter..=jitter),
            )
        })
        .collect())
}

/// A face lying in the fronto-parallel plane z = [`DEPTH_MM`], rotated in that plane by
/// `rotation` and centred at `centre_mm` (camera frame), seen by [`intrinsics`]: its pixel
/// landmarks and the depth map of the plane.
pub fn photograph(
    scheme: BuiltinScheme,
    face: &[Point2<f64>],
    rotation: f64,
    centre_mm: Vector2<f64>,
) -> LandmarkedImage {
    let k = intrinsics();
    let placed = Similarity {
        scale: 1.0,
        rotation,
        translation: centre_mm,
    }
    .apply_all(face);
    let points = placed
        .iter()
        .map(|p| {
            let (u, v) = k.project(&Point3::new(p.x, p.y, DEPTH_MM));
            Point2::new(u, v)
        })
        .collect();
    LandmarkedImage {
        scheme,
        points,
        image: None,
        depth: Some(DepthView {
            width: WIDTH,
            height: HEIGHT,
            depth_mm: vec![DEPTH_MM as u16; (WIDTH * HEIGHT) as usize],
            intrinsics: k,
            distortion: crate::capture::calibration::Distortion::default(),
            // A synthetic pinhole camera: no stored calibration stands behind it.
            origin: crate::capture::calibration::IntrinsicsOrigin::Nominal,
        }),
        depth_unavailable: None,
    }
}

/// A grey photo whose oral cavity shows a pattern fixed to the mouth: `a` weights a left–right
/// gradient, `b` a ring around the mouth centre.
pub fn tongue_photo(
    image: &LandmarkedImage,
    a: f64,
    b: f64,
) -> Result<GrayImage, MorphometryError> {
    let scheme = builtin_scheme(image.scheme)?;
    let mouth = scheme
        .region("mouth_opening")
        .ok_or_else(|| MorphometryError::SchemeItem {
            scheme: scheme.id.clone(),
            item: "mouth_opening".to_owned(),
        })?;
    let points: Vec<Point2<f64>> = mouth
        .points
        .iter()
        .filter_map(|&i| image.points.get(i).copied())
        .collect();
    let centre = centroid(&points);
    Ok(GrayImage::from_fn(WIDTH, HEIGHT, |x, y| {
        let d = Point2::new(f64::from(x), f64::from(y)) - centre;
        let value = 120.0 + a * d.x + b * 40.0 * (d.norm() / 6.0).cos();
        image::Luma([value.round().clamp(0.0, 255.0) as u8])
    }))
}

/// A consultation photographed with `frontal` for the frontal steps (neutral, mouth open by
/// 35–50 mm, tongue out with a photo) and the profile template for `profile_neutral` and
/// `head_extension` (tilted back by `extension_deg`), all with depth.
pub fn consultation(
    frontal: BuiltinScheme,
    rng: &mut impl Rng,
    extension_deg: f64,
) -> Result<ConsultationShapes, MorphometryError> {
    let mut steps = BTreeMap::new();
    let centre = Vector2::new(
        rng.random_range(-20.0..20.0),
        rng.random_range(-110.0..-90.0),
    );
    let rotation = rng.random_range(-0.1..0.1);
    let neutral = face_mm(frontal, 0.0, 1.0, rng)?;
    steps.insert(
        steps::FRONTAL_NEUTRAL.to_owned(),
        photograph(frontal, &neutral, rotation, centre),
    );
    let open = rng.random_range(35.0..50.0);
    let mouth_open = face_mm(frontal, open, 1.0, rng)?;
    steps.insert(
        steps::FRONTAL_MOUTH_OPEN.to_owned(),
        photograph(frontal, &mouth_open, rotation, centre),
    );
    let tongue = face_mm(frontal, open, 1.0, rng)?;
    let mut tongue_out = photograph(frontal, &tongue, rotation, centre);
    tongue_out.image = Some(tongue_photo(
        &tongue_out,
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )?);
    steps.insert(steps::FRONTAL_TONGUE_OUT.to_owned(), tongue_out);
    let profile = face_mm(BuiltinScheme::BoothProfile52, 0.0, 1.0, rng)?;
    let profile_centre = Vector2::new(-60.0, -40.0);
    steps.insert(
        steps::PROFILE_NEUTRAL.to_owned(),
        photograph(BuiltinScheme::BoothProfile52, &profile, 0.0, profile_centre),
    );
    steps.insert(
        steps::HEAD_EXTENSION.to_owned(),
        photograph(
            BuiltinScheme::BoothProfile52,
            &profile,
            extension_deg.to_radians(),
            profile_centre,
        ),
    );
    Ok(ConsultationShapes { steps })
}
