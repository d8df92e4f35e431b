//! Face detection: the detector interface shared by every detector and the face box it returns.
//!
//! Detection is the first step of the facial image analysis pipeline (thesis 1.2, and 4.3.1
//! "Detecting the face and tracking the landmarks"): it gives the rough location and scale of the
//! face that initialises the landmark fit. Two implementations live beside this module:
//! [`super::seeta`] (SeetaFace's funnel-structured cascade through `rustface`) and
//! [`super::haar`] (Viola-Jones, thesis 1.2.1, on OpenCV's cascade files).

use image::GrayImage;

/// Smallest face box, in pixels, the booth's detectors need to search for in a 640×480 frame.
///
/// The thesis booth films the patient with webcams "at approximately 40 cm" (thesis 4.2.1). A
/// frontal Viola-Jones box (`haarcascade_frontalface_alt2`) is about 2.2 times the eye-centre
/// distance (2.16 and 2.25 on the committed astronaut images), and most adults' interpupillary
/// distances lie between 50 and 75 mm (Dodgson 2004, "Variation and extrema of human
/// interpupillary distance", mean ≈ 63 mm), so a small adult face box is ≈ 110 mm wide. A
/// 640×480 webcam with a 60° horizontal field of view (the `--fov-deg` default of
/// `airway-booth landmarks`; webcams have 55–70°) has a focal length of 320 / tan 30° ≈ 554 px
/// and images that box at 554 · 0.11 m / Z: 152 px at the thesis' 0.4 m, 80 px at 0.76 m.
/// 80 px therefore keeps every such face up to almost twice the thesis distance; a patient
/// seated 1 m away with a small face (≈ 61 px) would need a smaller minimum.
pub const BOOTH_MIN_FACE: u32 = 80;

/// An axis-aligned face box in image pixels, with the detector's confidence.
///
/// Coordinates are continuous: `x`, `y` are the top-left corner and the box covers
/// `[x, x + width) × [y, y + height)`. `score` is detector-specific (SeetaFace's MLP score, or the
/// number of grouped neighbour windows for Viola-Jones); it only orders boxes of one detector.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FaceBox {
    pub x: f32,
    pub y: f32,
    pub width: f32,
    pub height: f32,
    pub score: f32,
}

/// dlib's `rectangle`: inclusive integer corners, so a box of width `w` starting at `left` has
/// `right = left + w - 1` (dlib `rectangle::width()` is `right - left + 1`). The ERT landmarker
/// (Kazemi & Sullivan, thesis Algorithm 1) is initialised from boxes in this convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DlibRect {
    pub left: i64,
    pub top: i64,
    pub right: i64,
    pub bottom: i64,
}

impl FaceBox {
    pub fn new(x: f32, y: f32, width: f32, height: f32, score: f32) -> Self {
        Self {
            x,
            y,
            width,
            height,
            score,
        }
    }

    pub fn area(&self) -> f32 {
        self.width.max(0.0) * self.height.max(0.0)
    }

    pub fn right(&self) -> f32 {
        self.x + self.width
    }

    pub fn bottom(&self) -> f32 {
        self.y + self.height
    }

    pub fn center(&self) -> (f32, f32) {
        (self.x + 0.5 * self.width, self.y + 0.5 * self.height)
    }

    /// Intersection over union, the overlap measure used to compare our boxes with OpenCV's.
    /// Two empty boxes have IoU 0.
    pub fn iou(&self, other: &FaceBox) -> f32 {
        let ix = (self.right().min(other.right()) - self.x.max(other.x)).max(0.0);
        let iy = (self.bottom().min(other.bottom()) - self.y.max(other.y)).max(0.0);
        let intersection = ix * iy;
        let union = self.area() + other.area() - intersection;
        if union <= 0.0 {
            0.0
        } else {
            intersection / union
        }
    }

    /// The same box in a horizontally mirrored image of width `image_width`. Used to run the
    /// one-sided profile cascade on the other side of the face (mirror image, detect, mirror back).
    pub fn mirrored(&self, image_width: u32) -> FaceBox {
        FaceBox {
            x: image_width as f32 - self.right(),
            ..*self
        }
    }

    /// Rounds to dlib's inclusive integer rectangle (corners rounded to the nearest pixel).
    pub fn to_dlib_rect(&self) -> DlibRect {
        let left = self.x.round() as i64;
        let top = self.y.round() as i64;
        let right = (self.x + self.width).round() as i64 - 1;
        let bottom = (self.y + self.height).round() as i64 - 1;
        DlibRect {
            left,
            top,
            right,
            bottom,
        }
    }

    /// A box from dlib's inclusive rectangle, with the given score.
    pub fn from_dlib_rect(rect: DlibRect, score: f32) -> FaceBox {
        FaceBox {
            x: rect.left as f32,
            y: rect.top as f32,
            width: (rect.right - rect.left + 1) as f32,
            height: (rect.bottom - rect.top + 1) as f32,
            score,
        }
    }
}

/// Why a detector could not run on an image.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("image is empty ({width}×{height} pixels); a face detector needs at least one pixel")]
    EmptyImage { width: u32, height: u32 },
    #[error(
        "image of {width}×{height} pixels exceeds the detector limit of {max_pixels} pixels \
         (integral image sums would overflow)"
    )]
    ImageTooLarge {
        width: u32,
        height: u32,
        max_pixels: u64,
    },
    #[error("invalid detector parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
}

/// A face detector on grey-level images. `Send` so that each camera stream can own one on its
/// worker thread (thesis 4.3.1: detect, then fit and track).
pub trait FaceDetector: Send {
    /// Faces found in `image`, best first (highest score first).
    fn detect(&self, image: &GrayImage) -> Result<Vec<FaceBox>, DetectError>;
}

/// Rejects images a detector cannot process; shared by the implementations.
pub(crate) fn check_image(image: &GrayImage, max_pixels: u64) -> Result<(), DetectError> {
    let (width, height) = image.dimensions();
    if width == 0 || height == 0 {
        return Err(DetectError::EmptyImage { width, height });
    }
    if u64::from(width) * u64::from(height) > max_pixels {
        return Err(DetectError::ImageTooLarge {
            width,
            height,
            max_pixels,
        });
    }
    Ok(())
}

/// Orders boxes best first; ties keep their input order.
pub(crate) fn sort_best_first(boxes: &mut [FaceBox]) {
    boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_identical_disjoint_and_half_overlapping_boxes() {
        let a = FaceBox::new(10.0, 20.0, 100.0, 50.0, 1.0);
        assert!((a.iou(&a) - 1.0).abs() < 1e-6);
        let far = FaceBox::new(200.0, 20.0, 100.0, 50.0, 1.0);
        assert_eq!(a.iou(&far), 0.0);
        // Shifted by half its width: intersection 50×50, union 150×50.
        let half = FaceBox::new(60.0, 20.0, 100.0, 50.0, 1.0);
        assert!((a.iou(&half) - 1.0 / 3.0).abs() < 1e-6);
        let empty = FaceBox::new(0.0, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(empty.iou(&empty), 0.0);
    }

    #[test]
    fn dlib_rect_round_trip_uses_inclusive_corners() {
        let b = FaceBox::new(10.0, 20.0, 100.0, 80.0, 3.0);
        let r = b.to_dlib_rect();
        assert_eq!(
            r,
            DlibRect {
                left: 10,
                top: 20,
                right: 109,
                bottom: 99
            }
        );
        assert_eq!(FaceBox::from_dlib_rect(r, 3.0), b);
    }

    #[test]
    fn mirroring_twice_is_identity_and_swaps_sides() {
        let b = FaceBox::new(10.0, 5.0, 30.0, 30.0, 1.0);
        let m = b.mirrored(100);
        assert_eq!(m.x, 60.0);
        assert_eq!(m.mirrored(100), b);
    }

    #[test]
    fn empty_and_oversized_images_are_rejected() {
        let empty = GrayImage::new(0, 10);
        assert!(matches!(
            check_image(&empty, 100),
            Err(DetectError::EmptyImage { .. })
        ));
        let big = GrayImage::new(20, 10);
        assert!(matches!(
            check_image(&big, 100),
            Err(DetectError::ImageTooLarge { .. })
        ));
        assert!(check_image(&GrayImage::new(10, 10), 100).is_ok());
    }
}
