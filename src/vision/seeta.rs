//! SeetaFace frontal face detection through the `rustface` crate.
//!
//! SeetaFace's funnel-structured cascade (Wu et al., "Funnel-structured cascade for multi-view
//! face detection with alignment awareness", Neurocomputing 2017): fast LAB-feature boosted
//! cascades propose windows, SURF-feature MLP cascades refine and re-locate them. It is more
//! robust to pose and expression than the holistic Viola-Jones detector (the limitation noted in
//! thesis 1.2.1), which matters for the mouth-open and tongue-out poses of the protocol
//! (thesis 4.3.1). The model ships with the application in `ui-assets/models/` (copied from
//! the `rustface` package, with its BSD-2-Clause licence) and is embedded here, so no model path
//! is configured and no build step has to find the crate's sources.

use image::GrayImage;

use super::detect::{check_image, sort_best_first, DetectError, FaceBox, FaceDetector};

/// The SeetaFace frontal model (`ui-assets/models/seeta_fd_frontal_v1.0.bin`, BSD-2-Clause),
/// embedded at build time.
static SEETA_FRONTAL_MODEL: &[u8] =
    include_bytes!("../../ui-assets/models/seeta_fd_frontal_v1.0.bin");

/// SeetaFace's detection window: faces smaller than this are not searched for.
pub const SEETA_WINDOW: u32 = 40;
/// Images beyond this many pixels are refused (the pyramid would allocate without bound).
const MAX_PIXELS: u64 = 8 * 1024 * 1024;

/// Parameters of the SeetaFace scan (the values `rustface`'s own example uses by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeetaParams {
    /// Minimum MLP score of a returned face (> 0; SeetaFace suggests 0.95, 2.8 or 4.5).
    pub score_threshold: f64,
    /// Ratio between successive pyramid levels, in (0.01, 0.99).
    pub pyramid_scale_factor: f32,
    /// Sliding-window step in pixels (≥ 1).
    pub window_step: u32,
    /// Smallest face searched for, in pixels (≥ [`SEETA_WINDOW`]). SeetaFace's pyramid always
    /// starts at the full image (rustface does not apply its own minimum face size), so larger
    /// values shrink the frame by `SEETA_WINDOW / min_face_size` before the scan: the booth's
    /// faces are large, and this is where the time goes.
    pub min_face_size: u32,
}

impl Default for SeetaParams {
    fn default() -> Self {
        Self {
            score_threshold: 2.0,
            pyramid_scale_factor: 0.8,
            window_step: 4,
            min_face_size: SEETA_WINDOW,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SeetaError {
    #[error("the embedded SeetaFace model cannot be read: {0}")]
    Model(std::io::Error),
    #[error(transparent)]
    Parameters(#[from] DetectError),
}

/// SeetaFace frontal detector.
pub struct SeetaDetector {
    model: rustface::Model,
    params: SeetaParams,
}

impl SeetaDetector {
    /// Parses the embedded model and validates `params` (rustface panics on out-of-range
    /// settings, so they are checked here first).
    pub fn new(params: SeetaParams) -> Result<Self, SeetaError> {
        if !(params.score_threshold.is_finite() && params.score_threshold > 0.0) {
            return Err(invalid(
                "score_threshold",
                format!("{} must be > 0", params.score_threshold),
            )
            .into());
        }
        if !(params.pyramid_scale_factor >= 0.01 && params.pyramid_scale_factor <= 0.99) {
            return Err(invalid(
                "pyramid_scale_factor",
                format!("{} must lie in [0.01, 0.99]", params.pyramid_scale_factor),
            )
            .into());
        }
        if params.min_face_size < SEETA_WINDOW {
            return Err(invalid(
                "min_face_size",
                format!(
                    "{} is below SeetaFace's {SEETA_WINDOW}-pixel window",
                    params.min_face_size
                ),
            )
            .into());
        }
        if params.window_step == 0 {
            return Err(invalid("window_step", "must be at least 1 pixel".into()).into());
        }
        let model = rustface::read_model(SEETA_FRONTAL_MODEL).map_err(SeetaError::Model)?;
        Ok(Self { model, params })
    }

    pub fn params(&self) -> &SeetaParams {
        &self.params
    }
}

fn invalid(name: &'static str, reason: String) -> DetectError {
    DetectError::InvalidParameter { name, reason }
}

impl FaceDetector for SeetaDetector {
    /// Square boxes with SeetaFace's final MLP score.
    fn detect(&self, image: &GrayImage) -> Result<Vec<FaceBox>, DetectError> {
        check_image(image, MAX_PIXELS)?;
        if image.width().min(image.height()) < SEETA_WINDOW {
            return Ok(Vec::new());
        }
        // rustface's detector needs `&mut self` and is not `Send`; a fresh one per frame on a
        // copy of the parsed model keeps this type shareable across stream workers.
        let mut detector = rustface::create_detector_with_model(self.model.clone());
        detector.set_min_face_size(SEETA_WINDOW);
        detector.set_score_thresh(self.params.score_threshold);
        detector.set_pyramid_scale_factor(self.params.pyramid_scale_factor);
        detector.set_slide_window_step(self.params.window_step, self.params.window_step);
        let shrink = SEETA_WINDOW as f32 / self.params.min_face_size as f32;
        let (width, height) = (
            ((image.width() as f32 * shrink).round() as u32).max(1),
            ((image.height() as f32 * shrink).round() as u32).max(1),
        );
        if width.min(height) < SEETA_WINDOW {
            return Ok(Vec::new());
        }
        let mut shrunk = Vec::new();
        let pixels: &[u8] = if (width, height) == image.dimensions() {
            image.as_raw()
        } else {
            let mut rows = [Vec::new(), Vec::new()];
            super::haar::resize::resize_linear_exact(
                image.as_raw(),
                image.width() as usize,
                image.height() as usize,
                &mut shrunk,
                width as usize,
                height as usize,
                &mut rows,
            );
            &shrunk
        };
        let (back_x, back_y) = (
            image.width() as f32 / width as f32,
            image.height() as f32 / height as f32,
        );
        let data = rustface::ImageData::new(pixels, width, height);
        let mut boxes: Vec<FaceBox> = detector
            .detect(&data)
            .into_iter()
            .map(|face| {
                let b = face.bbox();
                FaceBox::new(
                    b.x() as f32 * back_x,
                    b.y() as f32 * back_y,
                    b.width() as f32 * back_x,
                    b.height() as f32 * back_y,
                    face.score() as f32,
                )
            })
            .collect();
        sort_best_first(&mut boxes);
        Ok(boxes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The embedded model is the file shipped in `ui-assets/models/` — the one its README
    /// names by SHA-256, with its licence beside it — not a copy found in a cargo registry.
    #[test]
    fn the_embedded_model_is_the_shipped_file_with_its_licence() {
        use sha2::{Digest, Sha256};
        let dir = std::path::Path::new(crate::protocol::spec::UI_ASSETS_DIR).join("models");
        let shipped = std::fs::read(dir.join("seeta_fd_frontal_v1.0.bin")).unwrap();
        assert_eq!(SEETA_FRONTAL_MODEL, &shipped[..]);
        let hash: String = Sha256::digest(&shipped)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
        assert!(readme.contains(&hash), "README lacks {hash}");
        let licence = std::fs::read_to_string(dir.join("seeta_fd_frontal_v1.0.LICENSE")).unwrap();
        assert!(licence.contains("Redistributions in binary form must reproduce"));
        assert!(rustface::read_model(SEETA_FRONTAL_MODEL).is_ok());
    }

    #[test]
    fn out_of_range_parameters_are_refused_instead_of_panicking() {
        for params in [
            SeetaParams {
                score_threshold: 0.0,
                ..SeetaParams::default()
            },
            SeetaParams {
                pyramid_scale_factor: 1.0,
                ..SeetaParams::default()
            },
            SeetaParams {
                window_step: 0,
                ..SeetaParams::default()
            },
        ] {
            assert!(matches!(
                SeetaDetector::new(params),
                Err(SeetaError::Parameters(DetectError::InvalidParameter { .. }))
            ));
        }
    }

    #[test]
    fn tiny_and_blank_images_give_no_faces() {
        let detector = SeetaDetector::new(SeetaParams::default()).expect("embedded model parses");
        assert!(detector
            .detect(&GrayImage::new(30, 200))
            .expect("runs")
            .is_empty());
        assert!(detector
            .detect(&GrayImage::from_pixel(320, 240, image::Luma([128])))
            .expect("runs")
            .is_empty());
        assert!(matches!(
            detector.detect(&GrayImage::new(0, 0)),
            Err(DetectError::EmptyImage { .. })
        ));
    }
}
