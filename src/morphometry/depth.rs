//! Millimetre distances from a depth map registered to the colour image (issue 6; the thesis
//! has the Kinect depth maps, 4.2.1, but measures in pixels only).
//!
//! A landmark at pixel (u, v) with depth z is the camera-frame point z·K⁻¹(u, v, 1)ᵀ (pinhole
//! back-projection with the intrinsics K of thesis eq. 5.1, see
//! [`crate::capture::frame::Intrinsics::ray`]); the distance between two landmarks is then the
//! Euclidean distance of their 3D points. Depth sensors leave holes (no reading) exactly where
//! landmarks tend to be — on silhouettes, at the lips' edge against the dark mouth cavity — so
//! the depth of a landmark is taken from a small window around it:
//! the valid readings that belong to the nearest surface (within [`DepthWindow::foreground_band_mm`]
//! of the nearest reading; in the booth the face is the nearest object, and a window straddling
//! the face contour or the mouth opening also sees the background or the throat behind), and
//! their median.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use super::features::DepthView;
use crate::capture::calibration::Distortion;

/// Why a depth could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DepthError {
    #[error("{width}×{height} depth map holds {actual} values, expected {expected}")]
    SizeMismatch {
        width: u32,
        height: u32,
        expected: u64,
        actual: usize,
    },
    #[error("intrinsics must have positive finite focal lengths and a finite principal point, got fx={fx} fy={fy} cx={cx} cy={cy}")]
    Intrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("pixel ({u:.1}, {v:.1}) lies outside the {width}×{height} depth map")]
    OutsideMap {
        u: f64,
        v: f64,
        width: u32,
        height: u32,
    },
    #[error("no depth reading within {radius} px of ({u:.1}, {v:.1})")]
    NoReading { u: f64, v: f64, radius: u32 },
}

/// The neighbourhood a landmark's depth is taken from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthWindow {
    /// Half-size of the square window in pixels (2 → 5×5).
    pub radius: u32,
    /// Readings farther than this behind the nearest reading in the window belong to another
    /// surface and are ignored. The face's own relief within a 5×5 window at booth distance
    /// (≈ 40 cm, a few mm of skin per pixel) is well under this.
    pub foreground_band_mm: f64,
}

impl Default for DepthWindow {
    fn default() -> Self {
        DepthWindow {
            radius: 2,
            foreground_band_mm: 25.0,
        }
    }
}

/// Checks that the depth map's size matches its buffer and that its intrinsics are usable.
pub fn check_depth_view(view: &DepthView) -> Result<(), DepthError> {
    let expected = u64::from(view.width) * u64::from(view.height);
    if view.depth_mm.len() as u64 != expected || expected == 0 {
        return Err(DepthError::SizeMismatch {
            width: view.width,
            height: view.height,
            expected,
            actual: view.depth_mm.len(),
        });
    }
    let k = view.intrinsics;
    let usable = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
    if !usable {
        return Err(DepthError::Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        });
    }
    Ok(())
}

/// Depth (mm) at a landmark: the median of the foreground readings in the window around the
/// nearest pixel. `view` must have passed [`check_depth_view`].
pub fn landmark_depth_mm(
    view: &DepthView,
    p: &Point2<f64>,
    window: &DepthWindow,
) -> Result<f64, DepthError> {
    let outside = DepthError::OutsideMap {
        u: p.x,
        v: p.y,
        width: view.width,
        height: view.height,
    };
    let (u, v) = (p.x.round(), p.y.round());
    if !(u >= 0.0 && v >= 0.0 && u < f64::from(view.width) && v < f64::from(view.height)) {
        return Err(outside);
    }
    let (u, v) = (u as i64, v as i64);
    let r = i64::from(window.radius);
    let (w, h) = (i64::from(view.width), i64::from(view.height));
    let mut readings = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    for y in (v - r).max(0)..=(v + r).min(h - 1) {
        for x in (u - r).max(0)..=(u + r).min(w - 1) {
            let z = view.depth_mm[(y * w + x) as usize];
            if z > 0 {
                readings.push(f64::from(z));
            }
        }
    }
    readings.sort_by(f64::total_cmp);
    let nearest = *readings.first().ok_or(DepthError::NoReading {
        u: p.x,
        v: p.y,
        radius: window.radius,
    })?;
    let foreground: Vec<f64> = readings
        .into_iter()
        .take_while(|&z| z <= nearest + window.foreground_band_mm)
        .collect();
    let mid = foreground.len() / 2;
    Ok(if foreground.len() % 2 == 1 {
        foreground[mid]
    } else {
        (foreground[mid - 1] + foreground[mid]) / 2.0
    })
}

/// Back-projection X = z·K⁻¹(u, v, 1)ᵀ of a landmark, in millimetres in the camera frame
/// (thesis eq. 5.1), with the image's lens distortion removed from (u, v) first when it has
/// one (a calibrated camera, `capture::calibration`): the depth is along the optical axis, so
/// X = z·(x, y, 1) with (x, y) the undistorted normalised coordinates.
pub fn back_project(
    view: &DepthView,
    p: &Point2<f64>,
    window: &DepthWindow,
) -> Result<Point3<f64>, DepthError> {
    let z = landmark_depth_mm(view, p, window)?;
    if view.distortion == Distortion::default() {
        return Ok(Point3::from(view.intrinsics.ray(p.x, p.y) * z));
    }
    let k = view.intrinsics;
    let (x, y) = view
        .distortion
        .remove((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy);
    Ok(Point3::new(x * z, y * z, z))
}

/// Euclidean distance ‖X_a − X_b‖ in millimetres between two back-projected points.
pub fn distance_mm(a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    (a - b).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::frame::Intrinsics;

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 319.5,
            cy: 239.5,
        }
    }

    /// A depth map of the plane z = 500 mm tilted by `slope` mm per mm along x, rendered
    /// exactly: along the ray through (u, v), z = z₀ + slope·x with x = z·(u − cx)/fx.
    fn tilted_plane(slope: f64) -> DepthView {
        let k = intrinsics();
        let (width, height) = (640u32, 480u32);
        let depth_mm = (0..height)
            .flat_map(|_row| {
                (0..width).map(move |u| {
                    let ray_x = (f64::from(u) - k.cx) / k.fx;
                    (500.0 / (1.0 - slope * ray_x)).round() as u16
                })
            })
            .collect();
        DepthView {
            width,
            height,
            depth_mm,
            intrinsics: k,
            distortion: Distortion::default(),
            origin: Default::default(),
        }
    }

    /// A sphere of radius 90 mm centred 600 mm in front of the camera: the nearest intersection
    /// of each pixel's ray, 0 where the ray misses.
    fn sphere() -> (DepthView, Point3<f64>, f64) {
        let k = intrinsics();
        let centre = Point3::new(0.0, 0.0, 600.0);
        let radius = 90.0;
        let (width, height) = (640u32, 480u32);
        let depth_mm = (0..height)
            .flat_map(|v| {
                (0..width).map(move |u| {
                    let d = k.ray(f64::from(u), f64::from(v));
                    // |t·d − c|² = R²  →  t²|d|² − 2t d·c + |c|² − R² = 0.
                    let (a, b, c) = (
                        d.norm_squared(),
                        -2.0 * d.dot(&centre.coords),
                        centre.coords.norm_squared() - radius * radius,
                    );
                    let disc = b * b - 4.0 * a * c;
                    if disc < 0.0 {
                        0
                    } else {
                        ((-b - disc.sqrt()) / (2.0 * a)).round() as u16
                    }
                })
            })
            .collect();
        (
            DepthView {
                width,
                height,
                depth_mm,
                intrinsics: k,
                distortion: Distortion::default(),
                origin: Default::default(),
            },
            centre,
            radius,
        )
    }

    #[test]
    fn distances_on_a_tilted_plane_are_within_a_millimetre() {
        let view = tilted_plane(0.3);
        let window = DepthWindow::default();
        // Two points on the plane 80 mm apart along x at y = 0: x = ±40 mm.
        let point = |x: f64| {
            let z = 500.0 + 0.3 * x;
            Point3::new(x, 0.0, z)
        };
        let (a, b) = (point(-40.0), point(40.0));
        let (pa, pb) = (view.intrinsics.project(&a), view.intrinsics.project(&b));
        let xa = back_project(&view, &Point2::new(pa.0, pa.1), &window).unwrap();
        let xb = back_project(&view, &Point2::new(pb.0, pb.1), &window).unwrap();
        let truth = (b - a).norm();
        assert!(
            (distance_mm(&xa, &xb) - truth).abs() < 1.0,
            "{} vs {truth}",
            distance_mm(&xa, &xb)
        );
    }

    #[test]
    fn distances_on_a_sphere_are_within_a_millimetre() {
        let (view, centre, radius) = sphere();
        let window = DepthWindow::default();
        // Two points on the front of the sphere, 30° either side of the axis towards the camera.
        // The circle at height y = 10 mm has radius √(R² − 10²).
        let circle = (radius * radius - 100.0_f64).sqrt();
        let on_sphere = |angle: f64| {
            Point3::new(
                centre.x + circle * angle.sin(),
                centre.y + 10.0,
                centre.z - circle * angle.cos(),
            )
        };
        let (a, b) = (on_sphere(-0.5), on_sphere(0.5));
        let (pa, pb) = (view.intrinsics.project(&a), view.intrinsics.project(&b));
        let xa = back_project(&view, &Point2::new(pa.0, pa.1), &window).unwrap();
        let xb = back_project(&view, &Point2::new(pb.0, pb.1), &window).unwrap();
        let truth = (b - a).norm();
        assert!(
            (distance_mm(&xa, &xb) - truth).abs() < 1.0,
            "{} vs {truth}",
            distance_mm(&xa, &xb)
        );
    }

    #[test]
    fn holes_and_background_in_the_window_are_ignored() {
        let mut view = tilted_plane(0.0);
        let window = DepthWindow::default();
        let (u, v) = (100usize, 100usize);
        // The landmark's own pixel is a hole and two neighbours see the wall 1.5 m behind.
        view.depth_mm[v * 640 + u] = 0;
        view.depth_mm[v * 640 + u + 1] = 2000;
        view.depth_mm[(v + 1) * 640 + u] = 2000;
        let z = landmark_depth_mm(&view, &Point2::new(u as f64, v as f64), &window).unwrap();
        assert_eq!(z, 500.0);
        // Only holes: an error naming the window, not a made-up depth.
        for y in v - 2..=v + 2 {
            for x in u - 2..=u + 2 {
                view.depth_mm[y * 640 + x] = 0;
            }
        }
        assert!(matches!(
            landmark_depth_mm(&view, &Point2::new(u as f64, v as f64), &window),
            Err(DepthError::NoReading { radius: 2, .. })
        ));
        assert!(matches!(
            landmark_depth_mm(&view, &Point2::new(-3.0, 10.0), &window),
            Err(DepthError::OutsideMap { .. })
        ));
        assert!(matches!(
            landmark_depth_mm(&view, &Point2::new(f64::NAN, 10.0), &window),
            Err(DepthError::OutsideMap { .. })
        ));
    }

    #[test]
    fn malformed_depth_views_are_rejected() {
        let mut view = tilted_plane(0.0);
        assert!(check_depth_view(&view).is_ok());
        view.depth_mm.pop();
        assert!(matches!(
            check_depth_view(&view),
            Err(DepthError::SizeMismatch {
                expected: 307_200,
                actual: 307_199,
                ..
            })
        ));
        let mut view = tilted_plane(0.0);
        view.intrinsics.fx = 0.0;
        assert!(matches!(
            check_depth_view(&view),
            Err(DepthError::Intrinsics { .. })
        ));
    }
}
