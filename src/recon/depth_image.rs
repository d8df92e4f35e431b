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

    /// The smallest window holding every reading, its corner on multiples of `align` pixels,
    /// and that corner (x, y); `None` without readings. Fusion works on the window: a face
    /// fills a tenth of the sensor's image, and everything outside it is holes. Seen through
    /// [`PinholeCamera::shifted`] by the corner, the window is the same measurement.
    pub fn crop_to_readings(&self, align: usize) -> Option<(DepthImage, [usize; 2])> {
        let align = align.max(1);
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        for y in 0..self.height {
            let row = &self.mm[y * self.width..(y + 1) * self.width];
            let Some(first) = row.iter().position(|&d| d > 0.0) else {
                continue;
            };
            let last = row.iter().rposition(|&d| d > 0.0).unwrap_or(first);
            x0 = x0.min(first);
            x1 = x1.max(last);
            y0 = y0.min(y);
            y1 = y;
        }
        if x0 == usize::MAX {
            return None;
        }
        let (x0, y0) = (x0 / align * align, y0 / align * align);
        // One hole column and row past the last reading, rounded up to whole aligned blocks
        // within the image.
        let x1 = ((x1 + 2).div_ceil(align) * align).min(self.width);
        let y1 = ((y1 + 2).div_ceil(align) * align).min(self.height);
        let (w, h) = (x1 - x0, y1 - y0);
        let mut mm = Vec::with_capacity(w * h);
        for y in y0..y1 {
            mm.extend_from_slice(&self.mm[y * self.width + x0..y * self.width + x1]);
        }
        Some((
            DepthImage {
                width: w,
                height: h,
                mm,
            },
            [x0, y0],
        ))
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

    /// The camera of a window of this camera's image whose corner is pixel (x0, y0).
    pub fn shifted(&self, x0: usize, y0: usize) -> PinholeCamera {
        PinholeCamera {
            cx: self.cx - x0 as f32,
            cy: self.cy - y0 as f32,
            ..*self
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_holds_every_reading_where_the_shifted_camera_sees_it() {
        let mut depth = DepthImage::empty(40, 30);
        depth.mm[7 * 40 + 9] = 600.0;
        depth.mm[12 * 40 + 21] = 650.0;
        let (window, [x0, y0]) = depth.crop_to_readings(4).unwrap();
        assert_eq!((x0, y0), (8, 4));
        // Readings at x 9..=21, y 7..=12, one hole past them, whole blocks of 4.
        assert_eq!((window.width, window.height), (16, 12));
        assert_eq!(window.valid_count(), 2);
        assert_eq!(window.at(9 - x0, 7 - y0), 600.0);
        assert_eq!(window.at(21 - x0, 12 - y0), 650.0);
        // The same point projects to the same reading through either camera.
        let camera = PinholeCamera {
            fx: 50.0,
            fy: 50.0,
            cx: 19.5,
            cy: 14.5,
        };
        let p = camera.ray(21.0, 12.0) * 650.0;
        let (u, v) = camera.shifted(x0, y0).project(&p);
        assert!((u - 13.0).abs() < 1e-4 && (v - 8.0).abs() < 1e-4);
        assert!(DepthImage::empty(4, 4).crop_to_readings(4).is_none());
    }
}
