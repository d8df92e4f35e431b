//! The initial rigid 3D registration of thesis 6.2.1: the similarity (scale, rotation,
//! translation) moving the template's landmarks onto the scan's, by weighted least squares
//! with an SVD (Arun et al. 1987; with scale, Umeyama 1991 — `recon::compare::umeyama`).
//! The jaw contour (points 1–17 of the 68-point scheme, indices 0–16) is left out, as in the
//! thesis: its back-projected rays graze the surface, so its 3D positions are unreliable.

use glam::DVec3;

use super::error::RegisterError;
use crate::recon::compare::{umeyama, Similarity};

/// Indices 0–16 of the 68-point scheme: the jaw contour.
pub const JAW: std::ops::Range<usize> = 0..17;

/// The similarity taking `template` landmarks to `scan` landmarks. Landmarks missing on either
/// side (`None`, e.g. a ray that missed the scan) and, for 68-point sets, the jaw are skipped.
pub fn landmark_similarity(
    template: &[Option<DVec3>],
    scan: &[Option<DVec3>],
) -> Result<Similarity, RegisterError> {
    if template.len() != scan.len() {
        return Err(RegisterError::Input {
            what: "landmarks".into(),
            reason: format!(
                "{} template landmarks, {} scan landmarks",
                template.len(),
                scan.len()
            ),
        });
    }
    let skip_jaw = template.len() == 68;
    let (source, target): (Vec<DVec3>, Vec<DVec3>) = template
        .iter()
        .zip(scan)
        .enumerate()
        .filter(|(i, _)| !(skip_jaw && JAW.contains(i)))
        .filter_map(|(_, (a, b))| Some(((*a)?, (*b)?)))
        .unzip();
    umeyama(&source, &target, true).map_err(|e| RegisterError::Input {
        what: "landmarks".into(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    /// A known similarity (scale 1.12, 25° about a tilted axis, 30 mm shift) is recovered from
    /// 68 landmarks, with the jaw corrupted (it must be ignored) and two landmarks missing.
    #[test]
    fn recovers_a_known_similarity() {
        let truth = Similarity {
            rotation: DMat3::from_axis_angle(
                DVec3::new(0.3, 1.0, -0.2).normalize(),
                25f64.to_radians(),
            ),
            translation: DVec3::new(30.0, -12.0, 5.0),
            scale: 1.12,
        };
        let template: Vec<Option<DVec3>> = (0..68)
            .map(|i| {
                let t = i as f64;
                Some(DVec3::new(
                    40.0 * (0.7 * t).sin(),
                    50.0 * (0.31 * t).cos(),
                    20.0 * (1.3 * t).sin(),
                ))
            })
            .collect();
        let mut scan: Vec<Option<DVec3>> =
            template.iter().map(|p| p.map(|p| truth.apply(p))).collect();
        for s in scan.iter_mut().take(17) {
            *s = s.map(|p| p + DVec3::new(15.0, -9.0, 22.0));
        }
        scan[30] = None;
        scan[50] = None;
        let got = landmark_similarity(&template, &scan).unwrap();
        assert!((got.scale - truth.scale).abs() < 1e-9);
        assert!((got.translation - truth.translation).length() < 1e-8);
        assert!((got.rotation - truth.rotation)
            .to_cols_array()
            .iter()
            .all(|d| d.abs() < 1e-10));
        assert!(landmark_similarity(&template[..3], &scan[..4]).is_err());
    }
}
