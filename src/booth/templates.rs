//! The booth templates fitted with the models chosen by "Use in the booth" (issue 13): the
//! 99-point frontal template on the frontal stream, the 52-point profile template on the
//! profile stream (thesis fig. 4.3), each fitted exactly as its model was trained
//! ([`crate::vision::landmark_training`]): the frontal box from the frame's 68-point fit, the
//! profile box from the profile detector and then from the model's own tracking box, other-side
//! profiles mirrored and their points reflected back. The booth's 68-point model (Settings)
//! still drives the tracking and the frontal gates; the templates add their points.
//!
//! Fitting is done off the capture loop: on the profile worker for the live profile gates and
//! on the writer thread for the stored sets, which name their model row (provenance).

use std::sync::Arc;

use image::GrayImage;

use crate::store::{RowId, Store};
use crate::vision::detect::{FaceBox, FaceDetector};
use crate::vision::ert::ShapePredictor;
use crate::vision::haar::{HaarDetector, HaarParams, Mirroring};
use crate::vision::landmark_service::load_stored_model;
use crate::vision::landmark_training::{box_from_points, mirror, BoxRule};
use crate::vision::scheme::BuiltinScheme;

/// One chosen model.
#[derive(Clone)]
pub struct TemplateModel {
    pub model_id: RowId,
    pub version: u32,
    pub predictor: Arc<ShapePredictor>,
}

/// What the booth reports of a template's model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TemplateModelView {
    pub scheme: BuiltinScheme,
    pub model_id: RowId,
    pub version: u32,
}

/// The booth's template models, as chosen when the booth started.
#[derive(Clone, Default)]
pub struct BoothTemplates {
    pub frontal: Option<TemplateModel>,
    pub profile: Option<TemplateModel>,
}

impl BoothTemplates {
    /// Loads the models chosen for the booth templates; a model that cannot be loaded is
    /// reported and left out (the booth still runs with its 68-point model).
    pub fn load(store: &Store) -> (BoothTemplates, Vec<String>) {
        let mut templates = BoothTemplates::default();
        let mut problems = Vec::new();
        let chosen = match store.booth_landmark_models() {
            Ok(chosen) => chosen,
            Err(e) => return (templates, vec![e.to_string()]),
        };
        for (scheme, record) in chosen {
            match load_stored_model(store, &record) {
                Ok(predictor) => {
                    let model = TemplateModel {
                        model_id: record.id,
                        version: record.version,
                        predictor: Arc::new(predictor),
                    };
                    match scheme {
                        BuiltinScheme::BoothFrontal99 => templates.frontal = Some(model),
                        BuiltinScheme::BoothProfile52 => templates.profile = Some(model),
                        BuiltinScheme::Ibug68 => {}
                    }
                }
                Err(e) => problems.push(format!(
                    "the booth's {} model cannot be used: {e}",
                    crate::morphometry::scheme_key(scheme)
                )),
            }
        }
        (templates, problems)
    }

    pub fn views(&self) -> Vec<TemplateModelView> {
        [
            (BuiltinScheme::BoothFrontal99, &self.frontal),
            (BuiltinScheme::BoothProfile52, &self.profile),
        ]
        .into_iter()
        .filter_map(|(scheme, model)| {
            model.as_ref().map(|m| TemplateModelView {
                scheme,
                model_id: m.model_id,
                version: m.version,
            })
        })
        .collect()
    }
}

/// The 99 frontal points on `gray`, boxed from the frame's 68-point fit.
pub fn fit_frontal(
    model: &TemplateModel,
    gray: &GrayImage,
    ibug68: &[[f64; 2]],
) -> Option<Vec<[f64; 2]>> {
    let parts: Vec<Option<[f64; 2]>> = ibug68.iter().copied().map(Some).collect();
    let rect = box_from_points(&parts, BoxRule::SharedWithIbug68)?;
    Some(model.predictor.fit(gray, rect).points)
}

/// Finds and fits the profile: detects a face turned to the image's left (the template's
/// side) on the frame, else on the mirrored frame; fits from the detector's box, then again
/// from the model's tracking box; points of a mirrored frame are reflected back.
pub struct ProfileFitter {
    model: TemplateModel,
    detector: HaarDetector,
}

impl ProfileFitter {
    pub fn new(model: TemplateModel) -> Result<ProfileFitter, String> {
        let detector = HaarDetector::profile(HaarParams::default(), Mirroring::AsTrained)
            .map_err(|e| format!("profile detector: {e}"))?;
        Ok(ProfileFitter { model, detector })
    }

    pub fn model(&self) -> &TemplateModel {
        &self.model
    }

    /// The 52 profile points in `gray`'s coordinates, or `None` when no profile is found.
    pub fn fit(&self, gray: &GrayImage) -> Option<Vec<[f64; 2]>> {
        let largest = |faces: Vec<FaceBox>| {
            faces
                .into_iter()
                .max_by(|a, b| a.area().total_cmp(&b.area()))
        };
        if let Some(face) = self.detector.detect(gray).ok().and_then(largest) {
            return Some(self.refit(gray, face));
        }
        let (flipped, _) = mirror(gray, &[]);
        let face = self.detector.detect(&flipped).ok().and_then(largest)?;
        let points = self.refit(&flipped, face);
        let (_, back) = mirror(
            &flipped,
            &points.iter().copied().map(Some).collect::<Vec<_>>(),
        );
        Some(back.into_iter().flatten().collect())
    }

    fn refit(&self, gray: &GrayImage, face: FaceBox) -> Vec<[f64; 2]> {
        let first = self.model.predictor.fit(gray, face.to_dlib_rect());
        match self.model.predictor.tracking_rect(&first) {
            Some(rect) => self.model.predictor.fit(gray, rect).points,
            None => first.points,
        }
    }
}

/// The latest profile fit of the live profile worker.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileResult {
    pub frame_index: u64,
    /// `None`: no profile found on the frame.
    pub points: Option<Vec<[f64; 2]>>,
}

/// The live profile worker: fits the profile template on the newest profile frame on its own
/// thread (a queue of one: a frame arriving while it fits replaces nothing, it is dropped),
/// so the profile gates see real profile points without slowing the capture loop.
pub struct ProfileWorker {
    frames: Option<crossbeam_channel::Sender<crate::capture::Frame>>,
    latest: Arc<std::sync::Mutex<Option<ProfileResult>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ProfileWorker {
    pub fn spawn(fitter: Arc<ProfileFitter>) -> std::io::Result<ProfileWorker> {
        let (tx, rx) = crossbeam_channel::bounded::<crate::capture::Frame>(1);
        let latest = Arc::new(std::sync::Mutex::new(None));
        let published = Arc::clone(&latest);
        let thread = std::thread::Builder::new()
            .name("landmarks-profile".into())
            .spawn(move || {
                for frame in rx {
                    let points = frame
                        .to_rgb()
                        .ok()
                        .map(|rgb| crate::vision::ert::dlib_gray(&rgb))
                        .and_then(|gray| fitter.fit(&gray));
                    *published.lock().unwrap_or_else(|p| p.into_inner()) = Some(ProfileResult {
                        frame_index: frame.index,
                        points,
                    });
                }
            })?;
        Ok(ProfileWorker {
            frames: Some(tx),
            latest,
            thread: Some(thread),
        })
    }

    /// Offers a frame; dropped when the worker is still busy with the previous one.
    pub fn offer(&self, frame: &crate::capture::Frame) {
        if let Some(tx) = &self.frames {
            let _ = tx.try_send(frame.clone());
        }
    }

    pub fn latest(&self) -> Option<ProfileResult> {
        self.latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

impl Drop for ProfileWorker {
    fn drop(&mut self) {
        self.frames = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl std::fmt::Debug for BoothTemplates {
    /// The models by row and version, not their trees.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.views()).finish()
    }
}

impl std::fmt::Debug for ProfileFitter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProfileFitter")
            .field("model_id", &self.model.model_id)
            .field("version", &self.model.version)
            .finish()
    }
}
