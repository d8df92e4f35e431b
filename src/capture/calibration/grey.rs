//! The grey image the corner detector and the sub-pixel refinement work on.

use std::path::Path;

use super::CalibrationError;

/// A grey image, intensities in 0–255 as `f32`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GreyImage {
    pub fn new(width: usize, height: usize, fill: f32) -> Self {
        GreyImage {
            width,
            height,
            data: vec![fill; width * height],
        }
    }

    pub fn from_luma8(img: &image::GrayImage) -> Self {
        GreyImage {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }

    /// Reads any image file the `image` crate decodes (PNG, JPEG) and converts it to grey.
    pub fn open(path: &Path) -> Result<Self, CalibrationError> {
        let img = image::open(path).map_err(|e| CalibrationError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self::from_luma8(&img.to_luma8()))
    }

    /// Rounded and clamped to 8 bits, as a camera would deliver it.
    pub fn to_luma8(&self) -> image::GrayImage {
        let raw = self
            .data
            .iter()
            .map(|&v| v.round().clamp(0.0, 255.0) as u8)
            .collect();
        image::GrayImage::from_raw(self.width as u32, self.height as u32, raw)
            .unwrap_or_else(|| image::GrayImage::new(self.width as u32, self.height as u32))
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Pixel with the border replicated (coordinates clamped), as OpenCV's `getRectSubPix`.
    #[inline]
    pub fn clamped(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        self.at(x, y)
    }

    /// Bilinear sample at `(x, y)` (pixel centres at integers), border replicated.
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        let x0 = x.floor();
        let y0 = y.floor();
        let ax = x - x0;
        let ay = y - y0;
        let (xi, yi) = (x0 as isize, y0 as isize);
        let p00 = f64::from(self.clamped(xi, yi));
        let p10 = f64::from(self.clamped(xi + 1, yi));
        let p01 = f64::from(self.clamped(xi, yi + 1));
        let p11 = f64::from(self.clamped(xi + 1, yi + 1));
        (1.0 - ay) * ((1.0 - ax) * p00 + ax * p10) + ay * ((1.0 - ax) * p01 + ax * p11)
    }

    /// Separable Gaussian blur (kernel radius 3σ), border replicated.
    pub fn gaussian_blur(&self, sigma: f64) -> GreyImage {
        if sigma <= 0.0 {
            return self.clone();
        }
        let radius = (3.0 * sigma).ceil() as isize;
        let kernel: Vec<f32> = (-radius..=radius)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
            .collect();
        let sum: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (k, kv) in kernel.iter().enumerate() {
                    acc += kv * self.clamped(x as isize + k as isize - radius, y as isize);
                }
                tmp[y * w + x] = acc;
            }
        }
        let tmp = GreyImage {
            width: w,
            height: h,
            data: tmp,
        };
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (k, kv) in kernel.iter().enumerate() {
                    acc += kv * tmp.clamped(x as isize, y as isize + k as isize - radius);
                }
                out[y * w + x] = acc;
            }
        }
        GreyImage {
            width: w,
            height: h,
            data: out,
        }
    }
}
