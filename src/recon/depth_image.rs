//! Depth maps and pinhole cameras as fusion sees them (thesis 5.3.1): depth in millimetres as
//! `f32`, 0 where the sensor gave no reading, and the calibration matrix K of eq. (5.1) for
//! each pyramid level.

use nalgebra::Vector3;

use crate::capture::Intrinsics;

/// A depth map in millimetres, row-major; 0 marks a hole.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    pub mm: Vec<f32>,
}

impl DepthImage {
    /// An image of holes.
    pub fn empty(width: usize, height: usize) -> DepthImage {
        DepthImage {
            width,
            height,
            mm: vec![0.0; width * height],
        }
    }

    /// Converts a sensor frame (`scale_mm` millimetres per unit, 0 = hole). `None` when the
    /// number of values does not match the size.
    pub fn from_sensor(
        values: &[u16],
        width: usize,
        height: usize,
        scale_mm: f32,
    ) -> Option<DepthImage> {
        (values.len() == width * height).then(|| DepthImage {
            width,
            height,
            mm: values.iter().map(|&v| f32::from(v) * scale_mm).collect(),
        })
    }

    /// Depth at pixel `(x, y)` (no bounds check beyond the slice's own).
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.mm[y * self.width + x]
    }

    /// Number of pixels with a reading.
    pub fn valid_count(&self) -> usize {
        self.mm.iter().filter(|&&d| d > 0.0).count()
    }
}

/// The calibration matrix K (eq. 5.1) in `f32` for the inner loops; OpenCV convention (pixel
/// centres at integer coordinates, x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl PinholeCamera {
    pub fn from_intrinsics(k: &Intrinsics) -> PinholeCamera {
        PinholeCamera {
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
        }
    }

    /// The camera of the next pyramid level, whose pixel (i, j) averages pixels 2i, 2i+1 and
    /// 2j, 2j+1 of this level: its centre sits at 2i + ½, hence c' = (c − ½)/2.
    pub fn half(&self) -> PinholeCamera {
        PinholeCamera {
            fx: self.fx / 2.0,
            fy: self.fy / 2.0,
            cx: (self.cx - 0.5) / 2.0,
            cy: (self.cy - 0.5) / 2.0,
        }
    }

    /// K⁻¹·(u, v, 1)ᵀ: the ray through pixel (u, v) with z = 1 (eq. 5.1).
    pub fn ray(&self, u: f32, v: f32) -> Vector3<f32> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// π(K·p): pixel coordinates of a camera-frame point (z > 0 assumed by the caller).
    pub fn project(&self, p: &Vector3<f32>) -> (f32, f32) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }
}
