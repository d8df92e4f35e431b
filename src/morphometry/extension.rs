//! Head-and-neck extension angle from the profile camera.
//!
//! The bedside scores grade the range of head and neck movement (Wilson risk sum score, thesis
//! table 2.3; Arné's simplified score, table 2.4: > 100°, about 90°, < 80°). The booth's
//! `head_extension` step asks the patient to tilt the head back as far as possible; the profile
//! camera looks along the patient's left–right axis (thesis 4.2.1: "one on the left side of the
//! patient"), which is the axis of that movement, so the head's extension appears as an
//! in-plane rotation of the profile image and the angle between a line fixed to the head in the
//! neutral and in the extended profile is the extension angle.
//!
//! The line is glabella → subnasale on the profile template: both points lie on the silhouette
//! (where the profile tracker is most accurate, thesis 4.3.1, figure 4.4d) and on the skull, so
//! the jaw — which tends to drop when the head goes back — does not move it. A line ending at
//! the chin (nasion → pogonion) would add the mouth opening to the extension.
//!
//! This is the extension from the neutral posture only; the full flexion–extension range the
//! scores use would also need the flexed pose, which the step does not capture as a still.

use nalgebra::{Point2, Vector2};

use super::{point_at, MorphometryError};
use crate::vision::scheme::Scheme;

/// Whether a profile shape faces the image's left (nose tip left of the tragion), as the
/// `booth_profile52` template does.
pub fn looks_left(scheme: &Scheme, shape: &[Point2<f64>]) -> Result<bool, MorphometryError> {
    let at = |id: &str| point_at(scheme, shape, id);
    Ok(at("nose_tip")?.x < at("tragion")?.x)
}

/// A profile shape facing the image's left: shapes of a profile facing right (the patient's
/// other side, or a shape fitted on a mirrored image and reflected back) are reflected about
/// the vertical axis. Shape alignment allows no reflection, so the shape model needs one facing.
pub fn facing_left(
    scheme: &Scheme,
    shape: &[Point2<f64>],
) -> Result<Vec<Point2<f64>>, MorphometryError> {
    Ok(if looks_left(scheme, shape)? {
        shape.to_vec()
    } else {
        shape.iter().map(|p| Point2::new(-p.x, p.y)).collect()
    })
}

/// The head-fixed line on a profile shape, oriented glabella → subnasale, mirrored if needed so
/// that the face looks towards the image's left (the template's orientation,
/// `booth_profile52.json`): a profile fitted on a mirrored image of the patient's right side
/// ([`crate::vision::scheme::reflect_points`]) then gives the same sign.
pub fn face_line(scheme: &Scheme, shape: &[Point2<f64>]) -> Result<Vector2<f64>, MorphometryError> {
    let at = |id: &str| point_at(scheme, shape, id);
    let line = at("subnasale")? - at("glabella")?;
    let line = if looks_left(scheme, shape)? {
        line
    } else {
        Vector2::new(-line.x, line.y)
    };
    let length = line.norm();
    if length.is_nan() || length < super::distances::MIN_NORMALISER_PX {
        return Err(MorphometryError::DegenerateShape {
            what: "glabella–subnasale line".to_owned(),
            reason: format!("glabella and subnasale are {:.3} px apart", line.norm()),
        });
    }
    Ok(line)
}

/// Extension angle in degrees between the neutral and the extended profile: positive when the
/// head tilted back (chin forward and up), negative when it flexed.
///
/// With the face looking to the image's left and y pointing down, tilting the head back turns
/// the glabella → subnasale line from pointing down towards pointing left, i.e. clockwise on
/// screen, which is a positive angle in image coordinates.
pub fn head_extension_deg(
    scheme: &Scheme,
    neutral: &[Point2<f64>],
    extended: &[Point2<f64>],
) -> Result<f64, MorphometryError> {
    let a = face_line(scheme, neutral)?;
    let b = face_line(scheme, extended)?;
    let cross = a.x * b.y - a.y * b.x;
    Ok(cross.atan2(a.dot(&b)).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::morphometry::builtin_scheme;
    use crate::morphometry::shape::Similarity;
    use crate::vision::scheme::{reflect_points, BuiltinScheme};

    /// Rotates a profile about the tragion (roughly the atlanto-occipital joint's position in
    /// the image) the way extension does: the face turns up and forward.
    fn extend(scheme: &Scheme, shape: &[Point2<f64>], degrees: f64) -> Vec<Point2<f64>> {
        let pivot = shape[scheme.index_of("tragion").unwrap()];
        let rotation = Similarity {
            scale: 1.0,
            rotation: degrees.to_radians(),
            translation: nalgebra::Vector2::zeros(),
        };
        shape
            .iter()
            .map(|p| rotation.apply(&Point2::from(p - pivot)) + pivot.coords)
            .collect()
    }

    #[test]
    fn recovers_a_known_extension_in_both_facing_directions() {
        let scheme = builtin_scheme(BuiltinScheme::BoothProfile52).unwrap();
        let neutral = Similarity {
            scale: 4.0,
            rotation: 0.05,
            translation: nalgebra::Vector2::new(700.0, 300.0),
        }
        .apply_all(&scheme.template_shape());
        for degrees in [35.0, -12.0] {
            let extended = extend(scheme, &neutral, degrees);
            let got = head_extension_deg(scheme, &neutral, &extended).unwrap();
            assert!((got - degrees).abs() < 1e-9, "{got} vs {degrees}");
            // The same poses seen on a mirrored image (face looking right).
            let (n, e) = (
                reflect_points(&neutral, 640.0),
                reflect_points(&extended, 640.0),
            );
            let mirrored = head_extension_deg(scheme, &n, &e).unwrap();
            assert!((mirrored - degrees).abs() < 1e-9, "{mirrored} vs {degrees}");
        }
    }

    #[test]
    fn extension_moves_the_chin_forward_in_the_template_frame() {
        // Guards the sign convention against the template itself: a positive extension brings
        // the chin towards the face's front (smaller x, the template looks to the left).
        let scheme = builtin_scheme(BuiltinScheme::BoothProfile52).unwrap();
        let neutral = scheme.template_shape();
        let extended = extend(scheme, &neutral, 20.0);
        let chin = scheme.index_of("chin_tip").unwrap();
        let forehead = scheme.index_of("forehead_0").unwrap();
        assert!(extended[chin].x < neutral[chin].x);
        assert!(extended[forehead].x > neutral[forehead].x);
        assert!(head_extension_deg(scheme, &neutral, &extended).unwrap() > 0.0);
    }

    #[test]
    fn coincident_line_points_are_an_error() {
        let scheme = builtin_scheme(BuiltinScheme::BoothProfile52).unwrap();
        let mut shape = scheme.template_shape();
        shape[scheme.index_of("subnasale").unwrap()] = shape[scheme.index_of("glabella").unwrap()];
        assert!(head_extension_deg(scheme, &shape, &scheme.template_shape()).is_err());
    }
}
