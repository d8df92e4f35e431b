//! The pinhole camera with OpenCV's lens distortion (Brown–Conrady: radial k1 k2 k3,
//! tangential p1 p2), the model `calibrateCamera` fits and this module's solver reproduces.

use nalgebra::{Matrix3, Point2, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Lens distortion coefficients in OpenCV's order (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// Distorts normalised coordinates `(x, y) = (X/Z, Y/Z)`:
    /// x'' = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²), y'' likewise.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverse of [`Distortion::apply`] by fixed-point iteration (OpenCV's `undistortPoints`),
    /// polished by Newton steps so that re-distorting gives the input back to 1e-12.
    pub fn remove(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        for _ in 0..5 {
            let (fx, fy) = self.apply(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs() < 1e-15 && ey.abs() < 1e-15 {
                break;
            }
            let h = 1e-7;
            let (ax, ay) = self.apply(x + h, y);
            let (bx, by) = self.apply(x, y + h);
            let j =
                nalgebra::Matrix2::new((ax - fx) / h, (bx - fx) / h, (ay - fy) / h, (by - fy) / h);
            if let Some(inv) = j.try_inverse() {
                let d = inv * nalgebra::Vector2::new(ex, ey);
                x -= d.x;
                y -= d.y;
            }
        }
        (x, y)
    }

    pub fn as_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }
}

/// A camera's intrinsics (focal lengths and principal point in pixels, no skew, as OpenCV's
/// default) and distortion, for images of `width × height` pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

impl CameraModel {
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Pixel of a camera-frame point (pixel centres at integers, OpenCV's convention).
    pub fn project(&self, p: &Point3<f64>) -> Point2<f64> {
        let (x, y) = self.distortion.apply(p.x / p.z, p.y / p.z);
        Point2::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// Undistorted normalised coordinates (X/Z, Y/Z) of the ray through a pixel.
    pub fn normalise(&self, u: f64, v: f64) -> (f64, f64) {
        self.distortion
            .remove((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// The pinhole intrinsics the rest of the program uses (distortion dropped).
    pub fn intrinsics(&self) -> crate::capture::Intrinsics {
        crate::capture::Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }
}

/// A rigid transform taking board (or world) coordinates into a camera's frame:
/// `p_cam = R p + t`, the rotation kept as a Rodrigues vector as in OpenCV's `rvec`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rvec: [f64; 3],
    pub tvec: [f64; 3],
}

impl Pose {
    pub fn from_rotation(r: &Rotation3<f64>, t: &Vector3<f64>) -> Self {
        let v = r.scaled_axis();
        Pose {
            rvec: [v.x, v.y, v.z],
            tvec: [t.x, t.y, t.z],
        }
    }

    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::new(Vector3::new(self.rvec[0], self.rvec[1], self.rvec[2]))
    }

    pub fn translation(&self) -> Vector3<f64> {
        Vector3::new(self.tvec[0], self.tvec[1], self.tvec[2])
    }

    pub fn transform(&self, p: &Point3<f64>) -> Point3<f64> {
        self.rotation() * p + self.translation()
    }

    /// `self` after `first`: the pose taking `first`'s source frame to `self`'s target.
    pub fn compose(&self, first: &Pose) -> Pose {
        let r = self.rotation() * first.rotation();
        let t = self.rotation() * first.translation() + self.translation();
        Pose::from_rotation(&r, &t)
    }

    pub fn inverse(&self) -> Pose {
        let ri = self.rotation().inverse();
        Pose::from_rotation(&ri, &(-(ri * self.translation())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remove_inverts_apply() {
        let d = Distortion {
            k1: -0.28,
            k2: 0.11,
            p1: 0.0015,
            p2: -0.002,
            k3: -0.02,
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.45, 0.35), (0.5, 0.4)] {
            let (xd, yd) = d.apply(x, y);
            let (xu, yu) = d.remove(xd, yd);
            assert!((xu - x).abs() < 1e-10 && (yu - y).abs() < 1e-10, "{x},{y}");
        }
    }

    #[test]
    fn pose_compose_and_inverse() {
        let a = Pose::from_rotation(
            &Rotation3::from_euler_angles(0.1, -0.3, 0.2),
            &Vector3::new(10.0, -5.0, 300.0),
        );
        let id = a.compose(&a.inverse());
        let p = Point3::new(1.0, 2.0, 3.0);
        assert!((id.transform(&p) - p).norm() < 1e-9);
    }
}
