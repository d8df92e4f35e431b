//! Depth registered to a colour camera (issue 14): each depth reading becomes a 3D point in
//! the depth camera (back-projection through its calibrated model, thesis eq. 5.1 with the
//! lens distortion removed), is moved into the colour camera with the booth's extrinsics and
//! projected through the colour camera's model (with its distortion), so that a landmark found
//! at a colour pixel can read its depth there (`morphometry::depth`).
//!
//! A depth pixel covers an area, not a point: its footprint — the quadrilateral its four
//! corners project to — is filled in the colour image, so that a colour camera of higher
//! resolution than the depth sensor gets no cracks between neighbouring readings (the
//! approach of RealSense's align, which projects each depth pixel's corners). Where two
//! surfaces land on one colour pixel the nearer wins (z-buffer): the foreground occludes what
//! the depth sensor saw behind it from its own viewpoint. Nothing is interpolated: a hole in
//! the depth (no reading) stays a hole, and colour pixels the depth sensor could not see (its
//! occlusion shadow beside a foreground edge, or outside its field of view) are holes too.
//!
//! The caller picks the depth frame nearest the colour frame's capture timestamp (both streams
//! share one clock, `capture::sync`); the operator itself is timeless.

use nalgebra::Point3;

use super::{CameraModel, Pose};
use crate::capture::Intrinsics;

/// The footprint is grown by this much (colour pixels) on every side: neighbouring readings at
/// slightly different depths project their shared edge to places a parallax of
/// fx·|t|·Δz/z² apart, which would leave sub-pixel seams on a smooth surface. A quarter pixel
/// each side closes seams up to half a pixel (Δz ≈ 6 mm at 600 mm with fx = 1000 and a 30 mm
/// baseline), far below a real depth edge, and never reaches the next pixel centre of a
/// footprint whose edges lie on half-pixels.
pub const FOOTPRINT_MARGIN_PX: f64 = 0.25;

/// A footprint larger than this many colour pixels per side (a surface seen at grazing
/// incidence, or a scale mismatch) is reduced to the pixel under its centre, so one reading
/// can never cost more than this squared in work.
pub const MAX_FOOTPRINT_PX: f64 = 16.0;

/// Why a depth frame could not be registered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReprojectError {
    #[error(
        "depth frame holds {actual} values, the {width}×{height} depth camera needs {expected}"
    )]
    SizeMismatch {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("depth scale must be positive and finite, got {0} mm per unit")]
    Scale(f64),
}

/// A depth map in a colour camera's image: millimetres along the colour camera's optical
/// axis, 0 = no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisteredDepth {
    pub width: u32,
    pub height: u32,
    pub depth_mm: Vec<u16>,
    /// The colour camera the depth was registered to.
    pub camera: CameraModel,
}

impl RegisteredDepth {
    /// The depth at a colour pixel (0: hole or outside).
    pub fn at(&self, u: u32, v: u32) -> u16 {
        if u < self.width && v < self.height {
            self.depth_mm[(v * self.width + u) as usize]
        } else {
            0
        }
    }

    /// The pinhole intrinsics of the registered image.
    pub fn intrinsics(&self) -> Intrinsics {
        self.camera.intrinsics()
    }
}

/// Registers one depth frame (`depth`, row-major, `depth_camera.width × height` values in
/// units of `scale_mm`, 0 = hole) to `colour`: `depth_to_colour` takes depth-camera points to
/// colour-camera points (mm), as `BoothCalibration::transform(Depth, Frontal)` gives it.
pub fn register_depth(
    depth: &[u16],
    scale_mm: f64,
    depth_camera: &CameraModel,
    depth_to_colour: &Pose,
    colour: &CameraModel,
) -> Result<RegisteredDepth, ReprojectError> {
    let (dw, dh) = (depth_camera.width, depth_camera.height);
    let expected = dw as usize * dh as usize;
    if depth.len() != expected {
        return Err(ReprojectError::SizeMismatch {
            width: dw,
            height: dh,
            expected,
            actual: depth.len(),
        });
    }
    if !(scale_mm.is_finite() && scale_mm > 0.0) {
        return Err(ReprojectError::Scale(scale_mm));
    }
    let (cw, ch) = (colour.width, colour.height);
    let mut out = vec![u16::MAX; cw as usize * ch as usize];
    let rotation = depth_to_colour.rotation();
    let translation = depth_to_colour.translation();
    let to_colour = |u: f64, v: f64, z: f64| {
        let (x, y) = depth_camera.normalise(u, v);
        rotation * Point3::new(x * z, y * z, z) + translation
    };
    for v in 0..dh {
        for u in 0..dw {
            let raw = depth[(v * dw + u) as usize];
            if raw == 0 {
                continue;
            }
            let z = f64::from(raw) * scale_mm;
            let (uf, vf) = (f64::from(u), f64::from(v));
            let centre = to_colour(uf, vf, z);
            if centre.z <= 0.0 || centre.z.round() >= f64::from(u16::MAX) {
                continue;
            }
            let z_colour = centre.z.round() as u16;
            let corners = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)].map(|(du, dv)| {
                let p = to_colour(uf + du, vf + dv, z);
                if p.z > 0.0 {
                    Some(colour.project(&p))
                } else {
                    None
                }
            });
            let Some(corners) = corners.into_iter().collect::<Option<Vec<_>>>() else {
                continue;
            };
            let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for c in &corners {
                x0 = x0.min(c.x);
                x1 = x1.max(c.x);
                y0 = y0.min(c.y);
                y1 = y1.max(c.y);
            }
            // Pixel i covers [i − ½, i + ½]: the centres inside the footprint's box.
            let m = FOOTPRINT_MARGIN_PX;
            let (mut i0, mut i1, mut j0, mut j1) = (
                (x0 - m).ceil(),
                (x1 + m).floor(),
                (y0 - m).ceil(),
                (y1 + m).floor(),
            );
            if i1 < i0 || j1 < j0 || x1 - x0 > MAX_FOOTPRINT_PX || y1 - y0 > MAX_FOOTPRINT_PX {
                let c = colour.project(&centre);
                (i0, i1, j0, j1) = (c.x.round(), c.x.round(), c.y.round(), c.y.round());
            }
            let i0 = i0.max(0.0);
            let j0 = j0.max(0.0);
            let i1 = i1.min(f64::from(cw) - 1.0);
            let j1 = j1.min(f64::from(ch) - 1.0);
            if i1 < i0 || j1 < j0 {
                continue;
            }
            for j in j0 as u32..=j1 as u32 {
                for i in i0 as u32..=i1 as u32 {
                    let slot = &mut out[(j * cw + i) as usize];
                    *slot = (*slot).min(z_colour);
                }
            }
        }
    }
    for z in &mut out {
        if *z == u16::MAX {
            *z = 0;
        }
    }
    Ok(RegisteredDepth {
        width: cw,
        height: ch,
        depth_mm: out,
        camera: *colour,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::calibration::Distortion;
    use nalgebra::{Rotation3, Vector3};

    fn camera(width: u32, height: u32, f: f64) -> CameraModel {
        CameraModel {
            width,
            height,
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            distortion: Distortion::default(),
        }
    }

    fn shift(tx: f64) -> Pose {
        Pose::from_rotation(&Rotation3::identity(), &Vector3::new(tx, 0.0, 0.0))
    }

    fn row(r: &RegisteredDepth, v: u32) -> Vec<u16> {
        (0..r.width).map(|u| r.at(u, v)).collect()
    }

    /// A fronto-parallel plane at 600 mm seen by a depth camera 25 mm to the left of the
    /// colour camera (p_colour = p_depth − (25, 0, 0)): every reading keeps its 600 mm and
    /// moves by fx·tx/z = 500·(−25)/600 = −20.83 px, so the last depth column's footprint
    /// [62.5, 63.5] lands on [41.67, 42.67] and colour columns 0..=42 hold 600 mm while
    /// 43..=63 are holes (outside the depth camera's view). A hole in the depth (a 4×4
    /// square of zeros at columns 30..=33) stays a hole: its columns land on [8.67, 12.67], so
    /// colour columns 9..=12 are holes and 8 and 13 keep 600 mm.
    #[test]
    fn plane_at_known_distance_moves_by_the_disparity() {
        let cam = camera(64, 48, 500.0);
        let mut depth = vec![600u16; 64 * 48];
        for v in 20..24 {
            for u in 30..34 {
                depth[v * 64 + u] = 0;
            }
        }
        let r = register_depth(&depth, 1.0, &cam, &shift(-25.0), &cam).unwrap();
        let far = row(&r, 5);
        assert!(far[..=42].iter().all(|&z| z == 600), "{far:?}");
        assert!(far[43..].iter().all(|&z| z == 0), "{far:?}");
        let holed = row(&r, 21);
        assert!(holed[9..=12].iter().all(|&z| z == 0), "{holed:?}");
        assert_eq!(holed[8], 600);
        assert_eq!(holed[13], 600);
    }

    /// A step edge: columns 0..=31 at 500 mm (foreground), 32..=63 at 1000 mm. Shifts are
    /// fx·tx/z: ±24 px for the foreground, ±12 px for the background.
    fn step() -> (CameraModel, Vec<u16>) {
        let cam = camera(64, 8, 500.0);
        let depth = (0..8 * 64)
            .map(|i| if i % 64 < 32 { 500 } else { 1000 })
            .collect();
        (cam, depth)
    }

    /// Colour camera 24 mm to the left (tx = +24): the foreground lands on 24..=55 and the
    /// background on 44..=75, so 44..=55 receive both and the z-buffer keeps 500 mm there;
    /// 56..=63 is background, 0..=23 outside the depth camera's view.
    #[test]
    fn z_buffer_keeps_the_nearer_surface() {
        let (cam, depth) = step();
        let r = register_depth(&depth, 1.0, &cam, &shift(24.0), &cam).unwrap();
        let line = row(&r, 3);
        let mut expected = vec![0u16; 64];
        expected[24..=55].fill(500);
        expected[56..].fill(1000);
        assert_eq!(line, expected);
    }

    /// Colour camera 24 mm to the right (tx = −24): foreground on 0..=7, background on
    /// 20..=51; columns 8..=19 are the background the depth sensor could not see behind the
    /// edge (its occlusion shadow) and stay holes, as do 52..=63.
    #[test]
    fn occlusion_shadow_stays_a_hole() {
        let (cam, depth) = step();
        let r = register_depth(&depth, 1.0, &cam, &shift(-24.0), &cam).unwrap();
        let line = row(&r, 3);
        let mut expected = vec![0u16; 64];
        expected[..=7].fill(500);
        expected[20..=51].fill(1000);
        assert_eq!(line, expected);
    }

    /// A plane tilted 0.2 mm per mm of x, seen from a depth camera and registered to a colour
    /// camera twice its resolution, 30 mm to the side and 5 mm forward: every colour pixel
    /// holds the plane's depth along its own ray, computed in closed form (a ray s·r from the
    /// colour centre meets z_d = 600 + 0.2 x_d with p_d = p_c − t), within the rounding of
    /// input and output (0.5 mm each) plus the plane's change over the reading's footprint
    /// (its centre lies within 1.25 colour pixels, 0.2 · 600 / 1000 ≈ 0.12 mm per pixel:
    /// 0.15 mm); no crack between the 2× upsampled readings.
    #[test]
    fn tilted_plane_matches_the_closed_form_without_cracks() {
        let depth_cam = camera(80, 60, 500.0);
        let colour = camera(160, 120, 1000.0);
        let slope = 0.2;
        // The plane's depth depends on the column only.
        let depth: Vec<u16> = (0..60 * 80)
            .map(|i| {
                let x = (f64::from(i % 80) - depth_cam.cx) / depth_cam.fx;
                (600.0 / (1.0 - slope * x)).round() as u16
            })
            .collect();
        let t = Vector3::new(-30.0, 0.0, -5.0);
        let pose = Pose::from_rotation(&Rotation3::identity(), &t);
        let r = register_depth(&depth, 1.0, &depth_cam, &pose, &colour).unwrap();
        let mut checked = 0;
        for v in 10..110 {
            for u in 10..100 {
                let rx = (f64::from(u) - colour.cx) / colour.fx;
                // s − t.z = 600 + 0.2 (s·rx − t.x)  →  s = (600 − 0.2 t.x + t.z) / (1 − 0.2 rx)
                let s = (600.0 - slope * t.x + t.z) / (1.0 - slope * rx);
                let got = r.at(u, v);
                assert!(got > 0, "crack at ({u}, {v})");
                assert!(
                    (f64::from(got) - s).abs() <= 1.16,
                    "({u}, {v}): {got} vs {s:.2}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 100 * 90);
    }

    /// Same camera both sides with strong barrel distortion and the identity pose: the
    /// distortion is removed and re-applied exactly, so the frame comes back unchanged.
    #[test]
    fn identity_with_distortion_returns_the_frame() {
        let mut cam = camera(40, 30, 300.0);
        cam.distortion = Distortion {
            k1: -0.25,
            k2: 0.08,
            p1: 0.001,
            p2: -0.001,
            k3: 0.0,
        };
        let depth: Vec<u16> = (0..40 * 30).map(|i| 500 + (i % 40) as u16).collect();
        let r = register_depth(&depth, 1.0, &cam, &shift(0.0), &cam).unwrap();
        assert_eq!(r.depth_mm, depth);
    }

    #[test]
    fn bad_input_is_named() {
        let cam = camera(4, 3, 10.0);
        assert_eq!(
            register_depth(&[1; 11], 1.0, &cam, &shift(0.0), &cam),
            Err(ReprojectError::SizeMismatch {
                width: 4,
                height: 3,
                expected: 12,
                actual: 11
            })
        );
        assert!(register_depth(&[1; 12], f64::NAN, &cam, &shift(0.0), &cam).is_err());
    }
}
