//! The booth templates fitted with the models chosen by "Use in the booth" (issue 13): the
//! 99-point frontal template on the frontal stream, the 52-point profile template on the
//! profile stream (thesis fig. 4.3), each fitted exactly as its model was trained
//! ([`crate::vision::landmark_training`]): the frontal box from the frame's 68-point fit, the
//! profile box from the profile detector and then from the model's own tracking box, other-side
//! profiles mirrored and their points reflected back ([`crate::vision::model_fit`]). The
//! 68-point model drives the tracking and the frontal gates — the settings' file, or an iBUG-68
//! model trained here when one was chosen; the templates add their points.
//!
//! Fitting is done off the capture loop: live on a worker per template ([`LiveFitWorker`]: the
//! profile 52 for the profile gates and the overlay, the frontal 99 for the overlay, each
//! dropping frames while it is busy), and on the writer thread for the stored sets, which name
//! their model row (provenance). A trained iBUG-68 model chosen for the booth replaces the
//! settings' 68-point model file ([`BoothTemplates::ibug68`]).

use std::sync::Arc;

use image::GrayImage;

use crate::store::{RowId, Store};
use crate::vision::ert::ShapePredictor;
use crate::vision::haar::{HaarDetector, HaarParams, Mirroring};
use crate::vision::landmark_service::load_stored_model;
use crate::vision::model_fit;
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

/// The booth's models trained here, as chosen when the booth started: the templates', and
/// an iBUG-68 model that replaces the settings' 68-point model file for the tracking and the
/// 68-point fit.
#[derive(Clone, Default)]
pub struct BoothTemplates {
    pub ibug68: Option<TemplateModel>,
    pub frontal: Option<TemplateModel>,
    pub profile: Option<TemplateModel>,
}

impl BoothTemplates {
    /// Loads the models chosen for the booth; a model that cannot be loaded, or whose part
    /// count is not its scheme's, is reported and left out (the booth still runs: with the
    /// settings' 68-point model in place of a trained iBUG-68 one).
    pub fn load(store: &Store) -> (BoothTemplates, Vec<String>) {
        let mut templates = BoothTemplates::default();
        let mut problems = Vec::new();
        let chosen = match store.booth_landmark_models() {
            Ok(chosen) => chosen,
            Err(e) => return (templates, vec![e.to_string()]),
        };
        for (scheme, record) in chosen {
            let expected = crate::morphometry::builtin_scheme(scheme).map(|s| s.len());
            match load_stored_model(store, &record) {
                Ok(predictor) if expected.as_ref().ok() != Some(&predictor.num_parts()) => problems
                    .push(format!(
                        "the booth's {} model {} v{} cannot be used: it has {} parts",
                        crate::morphometry::scheme_key(scheme),
                        record.id,
                        record.version,
                        predictor.num_parts()
                    )),
                Ok(predictor) => {
                    let model = TemplateModel {
                        model_id: record.id,
                        version: record.version,
                        predictor: Arc::new(predictor),
                    };
                    match scheme {
                        BuiltinScheme::BoothFrontal99 => templates.frontal = Some(model),
                        BuiltinScheme::BoothProfile52 => templates.profile = Some(model),
                        BuiltinScheme::Ibug68 => templates.ibug68 = Some(model),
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

    /// The template models in use (frontal 99, profile 52; the iBUG-68 model is reported as
    /// the booth's 68-point model).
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
    model_fit::fit_from_ibug68(&model.predictor, gray, ibug68)
}

/// Finds and fits the profile as its model was trained ([`model_fit::fit_profile`]).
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
        model_fit::fit_profile(&self.model.predictor, &self.detector, gray)
    }
}

/// The latest live fit of a template on one stream, for the overlay and the gates.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveFit {
    /// The frame fitted (its timestamp, so the overlay can tell how old it is).
    pub timestamp_ns: i64,
    /// `None`: the template could not be fitted on the frame (no profile found).
    pub points: Option<Vec<[f64; 2]>>,
}

/// A worker that fits a template on the newest frame offered, on its own thread: a queue of
/// one, and a frame offered while it fits is dropped (a live overlay only needs the newest),
/// so the capture loop never waits for a fit. Publishes only its latest result.
pub struct LiveFitWorker<In: Send + 'static> {
    input: Option<crossbeam_channel::Sender<In>>,
    latest: Arc<std::sync::Mutex<Option<LiveFit>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl<In: Send + 'static> LiveFitWorker<In> {
    pub fn spawn(
        name: &str,
        fit: impl Fn(In) -> LiveFit + Send + 'static,
    ) -> std::io::Result<LiveFitWorker<In>> {
        let (tx, rx) = crossbeam_channel::bounded::<In>(1);
        let latest = Arc::new(std::sync::Mutex::new(None));
        let published = Arc::clone(&latest);
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                for input in rx {
                    let result = fit(input);
                    *published.lock().unwrap_or_else(|p| p.into_inner()) = Some(result);
                }
            })?;
        Ok(LiveFitWorker {
            input: Some(tx),
            latest,
            thread: Some(thread),
        })
    }

    /// Offers a frame; dropped when the worker is still busy with the previous one.
    pub fn offer(&self, input: In) {
        if let Some(tx) = &self.input {
            let _ = tx.try_send(input);
        }
    }

    pub fn latest(&self) -> Option<LiveFit> {
        self.latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

impl<In: Send + 'static> Drop for LiveFitWorker<In> {
    fn drop(&mut self) {
        self.input = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The live profile worker: the profile template on the newest profile frame, so the profile
/// gates see real profile points and the screen draws them.
pub type ProfileWorker = LiveFitWorker<crate::capture::Frame>;

pub fn spawn_profile_worker(fitter: Arc<ProfileFitter>) -> std::io::Result<ProfileWorker> {
    LiveFitWorker::spawn("landmarks-profile", move |frame: crate::capture::Frame| {
        let points = frame
            .to_rgb()
            .ok()
            .map(|rgb| crate::vision::ert::dlib_gray(&rgb))
            .and_then(|gray| fitter.fit(&gray));
        LiveFit {
            timestamp_ns: frame.timestamp_ns,
            points,
        }
    })
}

/// A frontal frame the 68-point pipeline has fitted: the frontal template is boxed from
/// those 68 points.
pub struct FrontalFrame {
    pub timestamp_ns: i64,
    pub image: Arc<image::RgbImage>,
    pub ibug68: Vec<[f64; 2]>,
}

/// The live frontal worker: the frontal 99 template on the newest frontal frame with a
/// 68-point fit (issue 13: the booth fits the templates live), off the capture loop.
pub type FrontalWorker = LiveFitWorker<FrontalFrame>;

pub fn spawn_frontal_worker(model: TemplateModel) -> std::io::Result<FrontalWorker> {
    LiveFitWorker::spawn("landmarks-frontal99", move |frame: FrontalFrame| {
        let gray = crate::vision::ert::dlib_gray(&frame.image);
        LiveFit {
            timestamp_ns: frame.timestamp_ns,
            points: fit_frontal(&model, &gray, &frame.ibug68),
        }
    })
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
